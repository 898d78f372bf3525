"""Benchmark of the ensemble DeePC against DeePC, side by side in one run.

Run from the repository root::

    .venv/bin/python benchmarks/bench_ensemble.py [--solves 60] [--seed 0]

Problem (the lattice controller's size, as ``benchmarks/bench_predict.py``): m = 16 inputs (12
chosen, 4 exogenous), p = 2 outputs, ``T_ini = 6``, ``horizon = 12``, data sets of about 650
Hankel columns each, recorded on one random stable LTI system of order 6 with measurement noise
(each set its own inputs and noise); projection regulariser and squared-l2 slack, as the studies'
DeePC.

For K = 1, 2 and 4 data sets it measures :class:`toolbox.EnsembleDeePC` (build: constructor and
QP; median solve time over ``--solves`` windows; QP variables) against :class:`toolbox.DeePC` on
the first data set and against :class:`toolbox.DeePC` on the K sets pooled into one mosaic
Hankel matrix (the other way to use the same data), and prints the ratios. With K = 1 the
ensemble must equal DeePC (the largest difference of the inputs is printed).

Targets: K = 1 equal to DeePC (the same QP) to 1e-9; a solve of K = 4 at most 10x one DeePC's.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from models import LTIPlant
from models.lti import random_system
from toolbox import DeePC, EnsembleDeePC

M_CHOSEN, M_EXO, P, T_INI, HORIZON, COLUMNS = 12, 4, 2, 6, 12, 650
OPTIONS = dict(Q=1.0, R=0.1, u_min=-1, u_max=1, pe_check="off", lambda_g=300.0, g_norm="projection",
               lambda_y=1000.0, exogenous=list(range(M_CHOSEN, M_CHOSEN + M_EXO)))


def data_set(sys_, seed: int):
    rng = np.random.default_rng(seed)
    T = COLUMNS + T_INI + HORIZON - 1
    plant = LTIPlant(sys_, measurement_noise=1e-2, seed=seed, u_min=-1, u_max=1)
    plant.reset(seed)
    u = rng.uniform(-1, 1, (T, M_CHOSEN + M_EXO))
    return u, np.array([plant.step(uk) for uk in u])


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, 1e3 * (time.perf_counter() - t0)


def solve_ms(ctrl, windows) -> tuple[float, np.ndarray]:
    times, first = [], None
    for ui, yi, d in windows:
        res = ctrl.solve(ui, yi, np.full(P, 0.5), d=d)
        if not res.success:
            raise RuntimeError(f"{type(ctrl).__name__}: a solve failed ({res.status})")
        times.append(res.solve_time)
        first = res.u if first is None else first
    return 1e3 * float(np.median(times)), first


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--solves", type=int, default=60)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sys_ = random_system(6, M_CHOSEN + M_EXO, P, seed=args.seed)
    sets = [data_set(sys_, args.seed + 10 * k) for k in range(4)]
    u0, y0 = sets[0]
    rng = np.random.default_rng(args.seed + 1)
    ks = rng.integers(T_INI, len(u0) - HORIZON, args.solves)
    windows = [(u0[k - T_INI:k], y0[k - T_INI:k], u0[k:k + HORIZON, M_CHOSEN:]) for k in ks]

    def build(make):
        ctrl, ms = timed(lambda: make().setup())
        return ctrl, ms

    base, base_build = build(lambda: DeePC(u0, y0, T_INI, HORIZON, **OPTIONS))
    base_solve, base_u = solve_ms(base, windows)
    print(f"DeePC and EnsembleDeePC, m = {M_CHOSEN + M_EXO} ({M_CHOSEN} chosen), p = {P}, T_ini = {T_INI}, "
          f"horizon = {HORIZON}, {base.H.shape[1]} data columns per set, solver {base.solver}")
    print(f"  {'':28s} {'build ms':>9s} {'solve ms':>9s} {'x DeePC':>8s} {'QP vars':>8s}")
    print(f"  {'DeePC, one set':28s} {base_build:9.1f} {base_solve:9.3f} {1.0:8.2f} {base.n_variables:8d}")
    worst = 0.0
    for K in (1, 2, 4):
        ens, ens_build = build(lambda: EnsembleDeePC(sets[:K], T_INI, HORIZON, **OPTIONS))
        ens_solve, ens_u = solve_ms(ens, windows)
        label = f"EnsembleDeePC, K = {K}"
        print(f"  {label:28s} {ens_build:9.1f} {ens_solve:9.3f} {ens_solve / base_solve:8.2f} {ens.n_variables:8d}")
        if K == 1:
            worst = float(np.abs(ens_u - base_u).max())
        if K > 1:
            pooled, pool_build = build(lambda: DeePC([s[0] for s in sets[:K]], [s[1] for s in sets[:K]], T_INI,
                                                     HORIZON, **OPTIONS))
            pool_solve, _ = solve_ms(pooled, windows)
            label = f"DeePC, K = {K} sets pooled"
            print(f"  {label:28s} {pool_build:9.1f} {pool_solve:9.3f} {pool_solve / base_solve:8.2f} "
                  f"{pooled.n_variables:8d}")
        if K == 4:
            four = ens_solve / base_solve
    print(f"K = 1 against DeePC: largest input difference {worst:.2e} (target 1e-9)")
    print(f"K = 4: a solve costs {four:.2f}x one DeePC's (target at most 10x)")
    return 0 if worst <= 1e-9 and four <= 10 else 1


if __name__ == "__main__":
    raise SystemExit(main())
