"""Benchmark of the l1-regularised DeePC (full formulation) as the data grow: the old setting against the new.

Run from the repository root::

    .venv/bin/python benchmarks/bench_l1.py [--sizes 500 1000 2000] [--solves 3]

Problem: the lattice controller's size (as ``benchmarks/bench_deepc.py``: m = 16 inputs, 12
chosen in [0.1, 0.9] and 4 exogenous, p = 2, T_ini = 6, horizon = 12), ``g_norm="l1"`` with
``lambda_g`` = 0.1 and a squared-l2 slack on ``y_ini`` (``lambda_y`` = 1e3).

- old: OSQP with the solver table's options before issue 13 (eps_abs = eps_rel = 1e-10,
  200,000 iterations; minutes per solve from 1,000 columns on);
- new: the default, the interior point ``"ipm"`` (:class:`toolbox.native.InteriorPointWorkspace`).

Both solve the same QP (``g = g+ - g-``). It prints, per size, the median solve time, the
failures, the optimal costs, and the ratio old / new. Target: 2,000 columns in <= 2 s, solved.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_deepc import (EXO, HORIZON, LAMBDA_G, LAMBDA_Y, Q_W, R_W, T_INI, U_MAX, U_MIN, System,  # noqa: E402
                         make_data, make_scenarios, quiet_stdout)

from toolbox import DeePC  # noqa: E402

log = logging.getLogger("bench_l1")

OLD_OPTIONS = {"osqp": {"verbose": False, "eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polishing": True}}


def build(u, y, y_max, solver=None, solver_options=None):
    """The l1-regularised DeePC of the benchmark and its build time (s)."""
    t0 = time.perf_counter()
    with quiet_stdout():
        ctrl = DeePC(u, y, T_INI, HORIZON, Q=Q_W, R=R_W, u_min=U_MIN, u_max=U_MAX, y_min=0.0, y_max=y_max,
                     exogenous=EXO, lambda_g=LAMBDA_G, g_norm="l1", lambda_y=LAMBDA_Y, slack_norm="l2",
                     solver=solver, solver_options=solver_options or {})
        ctrl.setup()
    return ctrl, time.perf_counter() - t0


def run(ctrl, scen):
    """Median solve time (s), failures, costs and statuses over the scenarios."""
    times, costs, fails, statuses = [], [], 0, set()
    for ui, yi, yr, d in scen:
        res = ctrl.solve(ui, yi, yr, d=d)
        times.append(res.solve_time)
        costs.append(res.cost)
        fails += not res.success
        statuses.add(res.status)
    return float(np.median(times)), fails, np.array(costs), statuses


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 1000, 2000], help="numbers of data columns")
    ap.add_argument("--solves", type=int, default=3, help="solves per size and setting")
    ap.add_argument("--old-sizes", type=int, nargs="*", default=[500],
                    help="sizes at which the old setting is run too (it takes minutes per solve above 500)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    rng = np.random.default_rng(args.seed)
    plant = System(rng)
    data = {n: make_data(plant, n) for n in args.sizes}
    y_max = 1.5 * float(max(data[n][1].max() for n in args.sizes))
    scen = make_scenarios(plant, args.solves, y_max)
    old_opts = OLD_OPTIONS
    log.info("l1-regularised DeePC (full formulation), lattice size, lambda_g=%s, lambda_y=%s, %d solves per cell",
             LAMBDA_G, LAMBDA_Y, args.solves)
    hdr = (f"{'columns':>8} {'old: osqp 1e-10':>16} {'fail':>5} {'new: ipm':>10} {'fail':>5} {'build new':>10} "
           f"{'old/new':>8} {'max |dJ|/J':>11}  new status / old status")
    log.info(hdr)
    log.info("-" * len(hdr))
    for n in args.sizes:
        u, y = data[n]
        new, t_build = build(u, y, y_max)
        t_new, f_new, c_new, s_new = run(new, scen)
        if n in args.old_sizes:
            old, _ = build(u, y, y_max, solver="osqp", solver_options=old_opts)
            t_old, f_old, c_old, s_old = run(old, scen)
        else:
            t_old, f_old, c_old, s_old = np.nan, 0, np.full(len(c_new), np.nan), {"not run"}
        dj = float(np.nanmax(np.abs(c_old - c_new) / np.abs(c_new))) if np.isfinite(c_old).any() else np.nan
        log.info(f"{n:8d} {t_old:14.3f} s {f_old:5d} {t_new:8.3f} s {f_new:5d} {t_build:8.2f} s "
                 f"{t_old / t_new:8.1f} {dj:11.2e}  {'/'.join(sorted(s_new))} / {'/'.join(sorted(s_old))}")
    log.info("(median solve time per cell; dJ/J: relative difference of the optimal costs old vs new, "
             "where the old solve returned one)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
