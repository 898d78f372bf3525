"""Tune DeePC and MPC on the lattice the same way, on tuning seeds kept apart from the reported ones.

For each controller a small grid is run in closed loop on both scenarios and on
every tuning seed (each seed with its own data, MFD fit and controllers, as a
reported run): the input weight (the same grid for both: ``R`` for DeePC,
``R_mpc`` for MPC) and each controller's own knob (DeePC: the regulariser weight
``lambda_g``; MPC: the ARX order of its model); each controller then takes its
own best pair. The feedback-gating baseline gets its own grid of its two gains
(``K_P``, ``K_I``). The score is the mean, over the scenarios and seeds, of the travel
time plus the insertion delay relative to no control (lower is better): a
controller gains nothing by holding vehicles out of the network.

Run: ``python examples/tune_lattice.py --plant sumo --seeds 100 101``
(``--only deepc`` / ``--only mpc`` / ``--only gating`` runs one controller's grid, e.g. one per core).
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import logging

import numpy as np

from toolbox.lattice import (SCENARIOS, LatticeSettings, build_controllers, collect_data, fit_lattice_mfd,
                             make_plant, parse_overrides, region_names, run_scenario)

log = logging.getLogger("tune_lattice")

GRID_R = (20.0, 80.0, 300.0)
GRID_LAMBDA_G = (30.0, 300.0, 1000.0)
GRID_ARX = (1, 2, 3)
GRID_GATING_KP = (0.0, 0.02)  # the feedback-gating baseline: (K_P, K_I) in green ratio per veh/km
GRID_GATING_KI = (0.005, 0.01, 0.02, 0.05)
KNOBS = {"deepc": ("R", "lambda_g"), "mpc": ("R_mpc", "arx_order"), "gating": ("gating_kp", "gating_ki")}


def _prepare(base):
    """Data, MFD fits, a probe plant and the no-control reference of one tuning seed."""
    data, road = collect_data(base)
    probe = make_plant(base, "uncongested", base.seed)
    regions = region_names(probe)
    fits = fit_lattice_mfd(road, regions, base.mfd_degree)
    ctrls, rho_cr, _ = build_controllers(base, data, fits, probe, ("none",))
    ref = {s: run_scenario(base, s, ctrls, rho_cr)["no_control"][0] for s in SCENARIOS}
    return data, fits, probe, ref


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=["sumo", "mfd", "city"], default="sumo",
                    help="the SUMO lattice, its MFD model, or the Bad Hersfeld city (models.city)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101],
                    help="tuning seeds (not among the reported seeds 0-4)")
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default="two_sided")
    ap.add_argument("--only", choices=["deepc", "mpc", "gating"], default=None, help="tune one controller only")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        over = {"tracking": args.tracking, **parse_overrides(args.set)}
        bases = [LatticeSettings(**{**over, "plant": args.plant, "seed": s, "progress": False}) for s in args.seeds]
    except ValueError as exc:
        ap.error(str(exc))
    prepared = [_prepare(b) for b in bases]
    for b, (_, _, _, ref) in zip(bases, prepared):
        print(f"seed {b.seed} no control (travel time / with insertion delay, min): "
              + "  ".join(f"{sc}: {ref[sc]['travel_time_min']:.2f}/{ref[sc]['travel_time_with_delay_min']:.2f}"
                          for sc in SCENARIOS), flush=True)
    rows = []
    grids = {"deepc": itertools.product(GRID_R, GRID_LAMBDA_G), "mpc": itertools.product(GRID_R, GRID_ARX),
             "gating": itertools.product(GRID_GATING_KP, GRID_GATING_KI)}
    for kind, R, knob in ((k,) + x for k, grid in grids.items() for x in grid):
        if args.only and kind != args.only:
            continue
        rel, cells = [], []
        for base, (data, fits, probe, ref) in zip(bases, prepared):
            first, second = KNOBS[kind]
            s = dataclasses.replace(base, **{first: R, second: int(knob) if second == "arx_order" else knob})
            c, rc, _ = build_controllers(s, data, fits, probe, (kind,))
            for scen in SCENARIOS:
                m = run_scenario(s, scen, c, rc)[kind][0]
                rel.append(m["travel_time_with_delay_min"] / ref[scen]["travel_time_with_delay_min"])
                cells.append(f"{m['travel_time_min']:.2f}/{m['travel_time_with_delay_min']:.2f}")
        rows.append((kind, R, knob, float(np.mean(rel)), cells))
        print(f"{kind:6s} {KNOBS[kind][0]}={R:<6g} {KNOBS[kind][1]}={knob:<5g} score={np.mean(rel):.3f}  "
              + "  ".join(cells) + f"  (seed x scenario: {', '.join(f'{b.seed}/{sc[:3]}' for b in bases for sc in SCENARIOS)})",
              flush=True)
    for kind in KNOBS if not args.only else (args.only,):
        best = min((r for r in rows if r[0] == kind), key=lambda r: r[3])
        print(f"best {kind}: {KNOBS[kind][0]}={best[1]:g}, {KNOBS[kind][1]}={best[2]:g}, score {best[3]:.3f}")
    for _, _, probe, _ in prepared:
        probe.close()
    return rows


if __name__ == "__main__":
    main()
