"""Benchmark of DeePC's predictor and of the watch on it, side by side in one run.

Run from the repository root::

    .venv/bin/python benchmarks/bench_predict.py [--calls 200] [--seed 0]

Problem (the lattice controller's size, as ``benchmarks/bench_deepc.py``): m = 16 inputs (12
chosen, 4 exogenous), p = 2 outputs, ``T_ini = 6``, ``horizon = 12``, about 650 Hankel columns
from a random stable LTI system of order 6 with small measurement noise; projection regulariser
and squared-l2 slack, as the studies' DeePC.

It measures

1. :meth:`toolbox.DeePC.predict` (the linear map built once, ``_prediction_map``) against the
   same prediction solved per window (``_predict_direct``, two SVDs per call): median time per
   call, their ratio, and the largest difference of the two;
2. a closed loop of 60 samples on ``models.LTIPlant`` with DeePC alone and under
   :class:`toolbox.PredictionMonitor` (one prediction per sample): the wall time of each and the
   watch's cost per sample relative to a DeePC solve.

Targets: ``predict`` at least 10x faster than the per-window solve, the two equal to 1e-9
relative; the watch adds at most 20% to a closed-loop sample.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from models import LTIPlant
from models.lti import random_system
from toolbox import DeePC, PredictionMonitor, closed_loop

M_CHOSEN, M_EXO, P, T_INI, HORIZON, COLUMNS = 12, 4, 2, 6, 12, 650


def make_data(seed: int):
    sys_ = random_system(6, M_CHOSEN + M_EXO, P, seed=seed)
    rng = np.random.default_rng(seed)
    T = COLUMNS + T_INI + HORIZON - 1
    plant = LTIPlant(sys_, measurement_noise=1e-3, seed=seed, u_min=-1, u_max=1)
    plant.reset(seed)
    u = rng.uniform(-1, 1, (T, M_CHOSEN + M_EXO))
    y = np.array([plant.step(uk) for uk in u])
    return sys_, u, y


def median_ms(fn, calls: int) -> float:
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    sys_, u, y = make_data(args.seed)
    opts = dict(lambda_g=300.0, g_norm="projection", lambda_y=1000.0)
    ctrl = DeePC(u, y, T_INI, HORIZON, Q=1.0, R=0.1, u_min=-1, u_max=1, pe_check="off", **opts)
    rng = np.random.default_rng(args.seed + 1)
    ks = rng.integers(T_INI, len(u) - HORIZON, args.calls)
    windows = [(u[k - T_INI:k], y[k - T_INI:k], u[k:k + HORIZON]) for k in ks]
    t0 = time.perf_counter()
    ctrl.predict(*windows[0])  # the map's one-off build
    build_ms = 1e3 * (time.perf_counter() - t0)
    it = iter(windows * 2)
    fast = median_ms(lambda: ctrl.predict(*next(it)), args.calls)
    it = iter(windows * 2)
    direct = median_ms(lambda: ctrl._predict_direct(*next(it)), args.calls)
    scale = max(1.0, float(np.abs(y).max()))
    diff = max(float(np.abs(ctrl.predict(*w) - ctrl._predict_direct(*w)).max()) for w in windows[:50]) / scale
    print(f"DeePC.predict, {ctrl.H.shape[1]} data columns, m = {M_CHOSEN + M_EXO}, p = {P}, T_ini = {T_INI}, "
          f"horizon = {HORIZON}")
    print(f"  linear map (built once in {build_ms:.1f} ms)  {fast:8.3f} ms per call")
    print(f"  solved per window                 {direct:8.3f} ms per call")
    print(f"  ratio per window / map            {direct / fast:8.1f}x   (target >= 10x: "
          f"{'met' if direct / fast >= 10 else 'NOT met'})")
    print(f"  largest difference                {diff:8.1e}   (relative to the outputs; target <= 1e-9: "
          f"{'met' if diff <= 1e-9 else 'NOT met'})")

    # the watch in a closed loop: one prediction per sample beside the solve
    ref = np.zeros(P)
    exo = np.zeros((200, M_EXO))

    def loop(controller):
        plant = LTIPlant(sys_, n_exogenous=M_EXO, exogenous_signal=exo, u_min=-1, u_max=1, seed=args.seed)
        t = time.perf_counter()
        closed_loop(plant, controller, 60, ref, u_ref=np.zeros(M_CHOSEN), seed=args.seed, progress=False)
        return time.perf_counter() - t

    loop_ctrl = DeePC(u, y, T_INI, HORIZON, Q=1.0, R=0.1, u_min=-1, u_max=1, pe_check="off",
                      exogenous=list(range(M_CHOSEN, M_CHOSEN + M_EXO)), **opts)
    loop_ctrl.setup()
    watched = PredictionMonitor(loop_ctrl, [0, 1], [1.0, 1.0], ahead=5, threshold=1e9)  # never switches
    loop(loop_ctrl)  # warm: the first solves and the map
    bare, under = [], []
    for _ in range(5):  # A/B pairs, the best of each (the machine's other load falls on both)
        bare.append(loop(loop_ctrl))
        under.append(loop(watched))
    bare, under = min(bare), min(under)
    extra_ms = 1e3 * (under - bare) / 60
    print(f"closed loop of 60 samples (best of 5 pairs): DeePC alone {bare:.3f} s, under the watch {under:.3f} s")
    print(f"  the watch adds {100 * (under / bare - 1):+.1f}% ({extra_ms:+.3f} ms per sample; target <= +20%: "
          f"{'met' if under <= 1.2 * bare else 'NOT met'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
