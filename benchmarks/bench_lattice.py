"""Benchmark of the main job: the whole lattice comparison (``deepc-traffic lattice``) against its time budget.

Run from the repository root::

    .venv/bin/python benchmarks/bench_lattice.py [--plant sumo] [--seed 0]

It runs :func:`toolbox.lattice.run_lattice` with the defaults (both scenarios,
DeePC, MPC and no control; the SUMO plant unless ``--plant mfd``) into a
temporary folder and prints the wall time of each part: the excitation runs
(data collection), the MFD fit and controller build, and each closed-loop run,
and the whole beside the issue's budget of 3 minutes, as a ratio.

Target: the whole main job in at most 180 s.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time

from toolbox import lattice
from toolbox.studies.processes import usable_cores

BUDGET_S = 180.0


def main(argv=None) -> int:
    """Command-line entry point; returns 0 when the budget is met, 1 otherwise.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["sumo", "mfd"], default="sumo")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    settings = lattice.LatticeSettings(plant=args.plant, seed=args.seed, progress=False)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = lattice.run_lattice(settings, out)
        total = time.perf_counter() - t0
    parts = {"data collection": summary["wall_data_s"]}
    runs = {f"{scen} / {ctrl}": m.get("wall_s", float("nan"))
            for scen, res in summary["scenarios"].items() for ctrl, m in res.items()}
    print(f"main job ({args.plant}, seed {args.seed}): {total:.1f} s")
    for name, sec in {**parts, **runs}.items():
        print(f"  {name:28s} {sec:7.1f} s")
    # the closed-loop runs go side by side (settings.jobs): their stage's own clock
    runs_wall = summary["wall_runs_s"]
    rest = total - sum(parts.values()) - runs_wall
    parallel = (settings.jobs or usable_cores()) > 1
    print(f"  {'runs on the clock':28s} {runs_wall:7.1f} s" + (" (runs in parallel processes)" if parallel else ""))
    print(f"  {'fit, build, plots, files':28s} {rest:7.1f} s")
    ok = total <= BUDGET_S
    print(f"{'PASS' if ok else 'MISS'}  whole main job <= {BUDGET_S:.0f} s: {total:.1f} s "
          f"(ratio to the budget {total / BUDGET_S:.2f})")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
