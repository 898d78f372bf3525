"""Tune every controller of the lattice comparison by one procedure, on tuning seeds kept apart.

One procedure for every controller: the same tuning seeds (100 and up, never the reported
0-9), the same budget (a 3 x 3 grid, nine points each), run in closed loop on both
scenarios and every seed (each seed with its own data, MFD fit and controllers, as a
reported run). Each grid reaches no control at one end: the input weight's grid ends at a
weight so large that the plan barely moves (DeePC's ``R``, MPC's ``R_mpc``: the same grid),
and the gating's gains start next to zero (``K_P = 0``, ``K_I = 1e-5``: nearly the fixed plan). Second knobs:
DeePC's regulariser weight ``lambda_g``, MPC's ARX order, the gating's ``K_P``. The static rule
(``"rule"``, :class:`toolbox.rule.ExcessFeedback`) has no weight: its two knobs are its gains on
the boundary and on the interior (``rule_gains[0]``, ``rule_gains[1]``), each grid starting at
zero, where the rule is no control exactly.

The score is the mean, over the scenarios and seeds, of the time in the system of every
vehicle of the demand (``time_in_system_min``: insertion delay plus travel time, vehicles
still running or never inserted counted up to the end) relative to no control (lower is
better): a controller gains nothing by holding vehicles out of the network, their wait
counts. Each controller takes its best point; ``--write`` stores them
for the plant in ``toolbox/tuned.json``, which the settings read
(:func:`toolbox.studies.casestudy.tuned_values`): re-tune for each plant. The rule's gains are
not stored (``rule_gains`` is no tuned field, a run always names them): the best point is printed
as the ``--set rule_gains=...`` to pass.

A congested SUMO run is chaotic: ``--twin`` also runs no control's twin on the tuning seeds
(``"twin"``: the plan on the same trips, SUMO's own draws from another seed) and scores it like a
grid point. The twin controls nothing, so its score's distance from 1 and its interval are what
chance alone gives on these seeds: the best point is flagged when it does not beat no control
by more than that floor (:func:`noise_floor`, :func:`against_floor`).

Every grid is a sweep (:mod:`toolbox.studies.sweep`) on Dask, in ``--out`` (default
``out/tune-<plant>``): ``none/`` (no control, once per seed and scenario; ``twin/`` its twin) and one folder per
controller, each with its ``sweep.csv``; the runs of one seed share their excitation runs
(``--out``/``data``, or the folder of ``--set data_cache=DIR``, :mod:`toolbox.studies.data`). A
rerun of the same command recomputes nothing that finished.

Run: ``python examples/tune_lattice.py --plant sumo --seeds 100 101 --write``
(``--only deepc mpc`` tunes those controllers only). The scenarios are the case study's: a
user's city is tuned on its own ``scale_<S>`` scenarios with ``--plant city --set
sumocfg=FILE --set demand_scales=1,2``; there ``--write`` stores the values beside the
configuration (``city.sumocfg`` -> ``city.tuned.json``, :attr:`toolbox.studies.city.ScenarioCity.tuned_file`),
which every later run of that scenario reads over the ``"city"`` entry of ``toolbox/tuned.json``.
"""
from __future__ import annotations

import argparse
import itertools
import logging
import re
from pathlib import Path

import numpy as np
from scipy import stats

from toolbox.studies.casestudy import INT_FIELDS, write_tuned_values
from toolbox.studies.controllers import CONTROLLER_KEYS
from toolbox.studies.report import unfinished_excess
from toolbox.studies.settings import PLANTS, LatticeSettings, case_study, parse_overrides
from toolbox.studies.sweep import dask_client, plan_sweep, run_sweep

log = logging.getLogger("tune_lattice")

SCORE = "time_in_system_min"

GRID_R = (20.0, 300.0, 1e5)  # 1e5: the plan barely leaves the fixed one (no control inside the grid)
GRID_LAMBDA_G = (30.0, 300.0, 1000.0)
GRID_ARX = (1, 2, 3)
GRID_GATING_KI = (1e-5, 0.01, 0.05)  # the feedback-gating baseline, green ratio per veh/km (and cycle)
GRID_GATING_KP = (0.0, 0.02, 0.05)  # K_P = 0, K_I = 1e-5: the fixed plan, nearly
GRID_MFD_DENSITY = (0.8, 1.0, 1.2)  # mpc_mfd: where the MFD model is linearised, in rho_cr
GRID_R_NMPC = (0.1, 1.0, 1e5)  # nmpc (total time spent, veh h): 1e5 keeps the fixed plan
GRID_NMPC_HORIZON = (6, 10, 20)
GRID_RULE_BOUNDARY = (0.0, 0.02, 0.04)  # the rule's gains, green ratio per veh/km above the reference
GRID_RULE_INTERIOR = (0.0, 0.01, 0.02)  # both 0: no control exactly
KNOBS = {"deepc": ("R", "lambda_g"), "mpc": ("R_mpc", "arx_order"), "gating": ("gating_ki", "gating_kp"),
         "mpc_mfd": ("R_mpc_mfd", "mpc_mfd_density"), "nmpc": ("R_nmpc", "nmpc_horizon"),
         "rule": ("rule_gains[0]", "rule_gains[1]")}
"""Each controller's two knobs: a setting, or ``FIELD[i]``, the ``i``-th element of a tuple setting."""
GRIDS = {"deepc": (GRID_R, GRID_LAMBDA_G), "mpc": (GRID_R, GRID_ARX), "gating": (GRID_GATING_KI, GRID_GATING_KP),
         "mpc_mfd": (GRID_R, GRID_MFD_DENSITY), "nmpc": (GRID_R_NMPC, GRID_NMPC_HORIZON),
         "rule": (GRID_RULE_BOUNDARY, GRID_RULE_INTERIOR)}
assert len({len(a) * len(b) for a, b in GRIDS.values()}) == 1, "every controller gets the same budget"


def _element(knob: str):
    """``(field, index)`` of a knob ``FIELD[i]``, None for a knob that is a setting itself."""
    found = re.fullmatch(r"(\w+)\[(\d+)\]", knob)
    return (found.group(1), int(found.group(2))) if found else None


def sweep_grid(kind: str) -> dict:
    """The sweep grid of a controller's knobs: setting name -> values (text).

    Two knobs that are the elements of one tuple setting (the rule's ``rule_gains[0]`` and
    ``rule_gains[1]``) give that setting's values, ``"a,b"``, over the product of their grids.
    """
    knobs, grids = KNOBS[kind], GRIDS[kind]
    parts = [_element(k) for k in knobs]
    if all(p is None for p in parts):
        return {name: [str(v) for v in values] for name, values in zip(knobs, grids)}
    fields = {p[0] for p in parts if p is not None}
    if None in parts or len(fields) != 1 or sorted(p[1] for p in parts) != list(range(len(parts))):
        raise ValueError(f"{kind}: knobs {knobs} must be settings, or the elements 0, 1, ... of one tuple setting")
    order = [p[1] for p in parts]
    values = []
    for combo in itertools.product(*grids):
        element = dict(zip(order, combo))
        values.append(",".join(repr(float(element[i])) for i in range(len(order))))
    return {fields.pop(): values}


def knob_values(row: dict, kind: str) -> tuple:
    """The values of a controller's two knobs at a sweep row (floats; grid columns are text)."""
    out = []
    for knob in KNOBS[kind]:
        part = _element(knob)
        out.append(float(row[knob]) if part is None else float(str(row[part[0]]).split(",")[part[1]]))
    return tuple(out)


def score_table(table, kind: str, ref: dict) -> list:
    """The grid points of one controller's sweep table, scored against no control.

    Parameters
    ----------
    table : list of dict
        Rows of the controller's sweep (``toolbox.studies.sweep.read_table``).
    kind : str
        The controller.
    ref : dict
        ``(seed, scenario) -> no control's metrics row``.

    Returns
    -------
    list of tuple
        ``(first knob value, second knob value, score, half width, cells)`` per grid point: the
        score is the mean over seeds and scenarios of the time in the system relative to no
        control's (inf when a run of the point failed), the half width that of its t-based 95%
        interval over those cells (congested SUMO runs are chaotic: the plan barely moved by
        a large input weight still lands 10% either side of no control on some seeds).
    """
    points = {}
    for row in table:
        if row["controller"] != CONTROLLER_KEYS[kind]:
            continue
        points.setdefault(knob_values(row, kind), []).append(row)
    out = []
    for (a, b), rows in points.items():
        rel, cells = [], []
        for row in rows:
            base = ref.get((row["seed"], row["scenario"]))
            if row["status"] != "ok" or base is None:
                rel.append(float("inf"))
                cells.append(f"{row['seed']}/{row['scenario'][:3]}: error")
                continue
            held = unfinished_excess(row, base)  # vehicles held out beyond no control's
            rel.append(row[SCORE] / base[SCORE])
            cells.append(f"{row['travel_time_min']:.2f}/{row[SCORE]:.2f}" + (f" (+{held:.0f} unfinished)" if held else ""))
        out.append((a, b, float(np.mean(rel)), _half_width(rel), cells))
    return out


def _half_width(rel) -> float:
    """Half width of the t-based 95% interval of a mean score (NaN with one cell or a failed run)."""
    return (float(stats.t.ppf(0.975, len(rel) - 1) * np.std(rel, ddof=1) / np.sqrt(len(rel)))
            if len(rel) > 1 and np.all(np.isfinite(rel)) else float("nan"))


def noise_floor(table, ref: dict) -> tuple[float, float]:
    """The score of no control's twin and the floor it sets under every score.

    The twin runs the plan on the same trips as no control, with the simulator's own randomness
    drawn from another seed: it controls nothing, so how far its score lands from 1 (no control
    itself) is chance alone.

    Parameters
    ----------
    table : list of dict
        Rows of the twin's sweep (controller ``"twin"``).
    ref : dict
        ``(seed, scenario) -> no control's metrics row``.

    Returns
    -------
    tuple
        ``(score, floor, cells)``: the twin's score (as :func:`score_table`'s), the floor (the
        larger of its distance from 1 and its interval's half width) and the number of cells
        (seed and scenario) it rests on. A grid point whose score lies within ``floor`` of 1 is
        not told apart from no control on these seeds.

    Raises
    ------
    ValueError
        If no run of the twin finished with a no-control run to compare.
    """
    rel = [row[SCORE] / ref[row["seed"], row["scenario"]][SCORE] for row in table
           if row["controller"] == CONTROLLER_KEYS["twin"] and row["status"] == "ok"
           and (row["seed"], row["scenario"]) in ref]
    if not rel:
        raise ValueError("no run of no control's twin finished beside a no-control run")
    score = float(np.mean(rel))
    half = _half_width(rel)
    return score, max(abs(1.0 - score), 0.0 if np.isnan(half) else half), len(rel)


def against_floor(score: float, floor: float | None) -> str:
    """What a grid point's score says against the twin's noise floor (``""`` without a floor)."""
    if floor is None:
        return ""
    if not np.isfinite(score):
        return " (a run failed)"
    if score >= 1 + floor:
        return f" (worse than no control beyond the twin's noise floor +-{floor:.3f})"
    if score > 1 - floor:
        return f" (within the twin's noise floor +-{floor:.3f}: not told apart from no control)"
    return f" (better than no control beyond the twin's noise floor +-{floor:.3f})"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=list(PLANTS), default="sumo",
                    help="the SUMO lattice, its MFD model, or a city (models.city)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101],
                    help="tuning seeds (not among the reported seeds 0-9)")
    ap.add_argument("--tracking", choices=["two_sided", "upper"], default=None,
                    help="default: the case study's (two-sided on the lattice, upper on the cities)")
    ap.add_argument("--only", choices=sorted(KNOBS), nargs="+", default=None, help="tune these controllers only")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="override a LatticeSettings field")
    ap.add_argument("--out", default=None, help="folder of the sweeps (default out/tune-<plant>); a rerun resumes")
    ap.add_argument("--scheduler", default=None, help="a running Dask scheduler (default: a local cluster)")
    ap.add_argument("--workers", type=int, default=None, help="workers of the local cluster (default: the cores)")
    ap.add_argument("--twin", action="store_true",
                    help="also run no control's twin (the plan, SUMO's own draws from another seed): the noise floor of the scores")
    ap.add_argument("--write", action="store_true",
                    help="store each tuned controller's best point for the plant in toolbox/tuned.json")
    args = ap.parse_args(argv)
    if any(s < 100 for s in args.seeds):
        ap.error("tuning seeds must be 100 or more (seeds 0-9 are kept for reporting)")
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.out or f"out/tune-{args.plant}")
    kinds = tuple(args.only or KNOBS)
    try:
        # the excitation runs are cached in --out unless --set data_cache=DIR names another folder
        overrides = parse_overrides(args.set)
        if overrides.get("data_cache") is not None:  # absolute: the workers of a remote scheduler read it too
            overrides["data_cache"] = str(Path(overrides["data_cache"]).absolute())
        fixed = {**({"tracking": args.tracking} if args.tracking else {}), "data_cache": str(out.absolute() / "data"),
                 **overrides}
        for kind in kinds:
            plan_sweep(args.plant, args.seeds, None, (kind,), sweep_grid(kind), fixed)
    except ValueError as exc:
        ap.error(str(exc))
    with dask_client(args.scheduler, args.workers) as client:
        ref_sweep = run_sweep(out / "none", args.plant, args.seeds, None, ("none",), None, fixed, client=client)
        ref = {(r["seed"], r["scenario"]): r for r in ref_sweep.table if r["status"] == "ok"}
        for seed in args.seeds:
            print(f"seed {seed} no control (travel time / time in system, min): "
                  + "  ".join(f"{sc}: {ref[seed, sc]['travel_time_min']:.2f}/{ref[seed, sc][SCORE]:.2f}"
                              for sc in dict.fromkeys(r["scenario"] for r in ref_sweep.table) if (seed, sc) in ref),
                  flush=True)
        floor = None
        if args.twin:
            twin = run_sweep(out / "twin", args.plant, args.seeds, None, ("twin",), None, fixed, client=client)
            try:
                twin_score, floor, used = noise_floor(twin.table, ref)
            except ValueError as exc:
                log.warning("%s: the scores are given without a noise floor", exc)
            else:
                print(f"no control's twin: score={twin_score:.3f}  noise floor +-{floor:.3f} over {used} of "
                      f"{len(twin.table)} cells (a score within it of 1 is not told apart from no control on "
                      f"these seeds)", flush=True)
        rows, tuned = [], {}
        for kind in kinds:
            sweep = run_sweep(out / kind, args.plant, args.seeds, None, (kind,), sweep_grid(kind), fixed, client=client)
            scored = score_table(sweep.table, kind, ref)
            for a, b, score, half, cells in scored:
                rows.append((kind, a, b, score, cells))
                print(f"{kind:7s} {KNOBS[kind][0]}={a:<6g} {KNOBS[kind][1]}={b:<5g} score={score:.3f}+-{half:.3f}  "
                      + "  ".join(cells), flush=True)
            a, b, score, _, _ = min(scored, key=lambda r: r[2])
            print(f"best {kind}: {KNOBS[kind][0]}={a:g}, {KNOBS[kind][1]}={b:g}, score {score:.3f}"
                  + against_floor(score, floor), flush=True)
            if any(_element(k) for k in KNOBS[kind]):  # a tuple setting: no tuned field, the runs name it
                (field, values), = sweep_grid(kind).items()
                best = next(v for v in values if knob_values({field: v}, kind) == (a, b))
                print(f"  {kind} is not stored by --write; run it with --set {field}={best}", flush=True)
                continue
            tuned.update({KNOBS[kind][0]: a, KNOBS[kind][1]: int(b) if KNOBS[kind][1] in INT_FIELDS else b})
    stored = tuple(k for k in kinds if not any(_element(x) for x in KNOBS[k]))
    if args.write and stored:
        # the command that reproduces the values: the data cache's folder is left out (it changes no result)
        sets = [item for item in args.set or () if item.partition("=")[0] != "data_cache"]
        command = (f"examples/tune_lattice.py --plant {args.plant} --seeds {' '.join(map(str, args.seeds))}"
                   + (f" --tracking {args.tracking}" if args.tracking else "")
                   + (f" --only {' '.join(args.only)}" if args.only else "")
                   + (f" --set {' --set '.join(sets)}" if sets else ""))
        own = getattr(case_study(LatticeSettings(plant=args.plant, **fixed)), "tuned_file", None)
        path = write_tuned_values(args.plant, tuned, stored, command, path=own)  # a scenario's own file, else ours
        print(f"wrote the tuned {', '.join(sorted(tuned))} for plant {args.plant!r} to {path}")
    return rows


if __name__ == "__main__":
    main()
