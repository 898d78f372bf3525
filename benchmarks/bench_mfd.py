"""Benchmark of the MFD region plant: wall time of one simulated hour and of the finish.

Run from the repository root::

    .venv/bin/python benchmarks/bench_mfd.py [--repeat 20]

Target: at most 50 ms for one simulated hour (120 samples of 30 s).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from models.mfd import MFDRegionPlant


def time_run(scenario: str, repeat: int, cap: float) -> dict:
    """Best-of-``repeat`` wall times (ms) of an hour and of ``finish(cap)``.

    Parameters
    ----------
    scenario : str
        Lattice preset scenario.
    repeat : int
        Number of repetitions (the minimum is reported).
    cap : float
        Simulation time (s) the finish runs to at the latest.

    Returns
    -------
    dict
        ``hour_ms``, ``finish_ms``, ``reset_ms`` and the finished run's metrics.
    """
    plant = MFDRegionPlant.lattice(scenario)
    steps = int(round(3600.0 / plant.dt))
    best = {"hour_ms": np.inf, "finish_ms": np.inf, "reset_ms": np.inf}
    metrics = {}
    for _ in range(repeat):
        t0 = time.perf_counter()
        plant.reset(0)
        t1 = time.perf_counter()
        u = plant.u_nominal
        for _ in range(steps):
            plant.exogenous()
            plant.step(u)
        t2 = time.perf_counter()
        metrics = plant.finish(cap=cap)
        t3 = time.perf_counter()
        best["reset_ms"] = min(best["reset_ms"], 1e3 * (t1 - t0))
        best["hour_ms"] = min(best["hour_ms"], 1e3 * (t2 - t1))
        best["finish_ms"] = min(best["finish_ms"], 1e3 * (t3 - t2))
    best["metrics"] = metrics
    return best


def main(argv=None) -> None:
    """Command-line entry point.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="repetitions (best is reported)")
    ap.add_argument("--cap", type=float, default=7200.0, help="finish cap (s)")
    args = ap.parse_args(argv)
    for sc in ("uncongested", "congested"):
        r = time_run(sc, args.repeat, args.cap)
        m = r["metrics"]
        print(f"{sc:12s} hour {r['hour_ms']:6.1f} ms  finish to t={m['time_s']:.0f} s "
              f"{r['finish_ms']:6.1f} ms  (target hour <= 50 ms)  "
              f"travel {m['travel_time_min']:.2f} min, vehicles {m['vehicles']:.0f}, "
              f"unfinished {m['unfinished']:.2f}")
    # worst case for the finish: a gridlock that never clears runs to the cap
    plant = MFDRegionPlant.lattice("congested", peak=30000.0)
    plant.reset(0)
    for _ in range(120):
        plant.step(plant.u_nominal)
    t0 = time.perf_counter()
    m = plant.finish(cap=args.cap)
    print(f"{'gridlock':12s} finish 3600 s -> {m['time_s']:.0f} s {1e3 * (time.perf_counter() - t0):6.1f} ms"
          f"  (unfinished {m['unfinished']:.0f})")


if __name__ == "__main__":
    main()
