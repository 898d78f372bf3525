"""How right DeePC's data model was about the inputs a run applied: its prediction errors.

For every run folder given (of ``deepc-traffic lattice`` or ``city``, or a sweep folder, whose
``runs/*`` are read), rebuilds the predictor of the run's DeePC from the run's own data
(:func:`toolbox.studies.predictions.run_prediction_errors`) and prints, per closed-loop run
(every controller's, no control's too) and region, the mean error and the RMS error ``ahead``
samples on. Both are in units of the predictor's RMS error on the held-out data run. The
error is the measured density minus the predicted one, so a positive mean means the density was
higher than predicted.

A run whose errors look like the held-out run's (mean near 0, RMS near 1) was one the data model
describes. Errors that stand out on the runs that went wrong point to where the model failed.
Errors that do not stand out say that a monitor of them would not have caught the failure
(``docs/city.rst``, "A band around the plan").

With ``--cusum REGION DRIFT THRESHOLD`` it also prints the sample at which a
:class:`toolbox.monitor.PredictionMonitor` of that region's errors (the upper side) would have
switched on each recorded run, as ``--set monitor=REGION --set monitor_ahead=A --set
monitor_drift=DRIFT --set monitor_threshold=THRESHOLD`` would: its tuning on recorded runs, before
any run with it.

Run: ``python examples/closed_loop_predictions.py SWEEP_DIR --ahead 1 5 --cusum outer 0.5 10``.
"""
from __future__ import annotations

import argparse
import json

import numpy as np
from tqdm.auto import tqdm

from toolbox.monitor import cusum
from toolbox.studies.predictions import run_prediction_errors
from toolbox.studies.sweep import run_folders


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="run folders or sweep folders")
    ap.add_argument("--ahead", type=int, nargs="+", default=[1], help="samples ahead (1 to the horizon)")
    ap.add_argument("--cusum", nargs=3, metavar=("REGION", "DRIFT", "THRESHOLD"),
                    help="the sample a monitor of REGION's errors would switch at")
    args = ap.parse_args(argv)
    watch = None
    if args.cusum:
        watch = (args.cusum[0], float(args.cusum[1]), float(args.cusum[2]))
    try:
        folders = run_folders(args.folders)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None
    rows = []
    for folder in tqdm(folders, desc="runs", unit="run"):
        settings = json.loads((folder / "results.json").read_text())["settings"]
        for ahead in args.ahead:
            res = run_prediction_errors(folder, ahead)
            for (scenario, controller), fig in res["runs"].items():
                switch = None
                if watch is not None:
                    if watch[0] not in res["regions"]:
                        raise SystemExit(f"--cusum: {watch[0]} is not among the regions {res['regions']}")
                    S = cusum(fig["errors"][:, res["regions"].index(watch[0])], watch[1])
                    over = np.flatnonzero(S > watch[2])
                    switch = int(res["T_ini"] + over[0] + ahead) if over.size else None
                rows.append(dict(folder=folder.name, seed=settings["seed"], data_seed=settings.get("data_seed"),
                                 scenario=scenario, controller=controller, ahead=ahead, regions=res["regions"],
                                 bias=fig["bias"], rms=fig["rms"], switch=switch))
    print(f"{'folder':14s} {'seed':>5s} {'data':>5s} {'scenario':12s} {'controller':12s} {'ahead':>5s}  "
          "mean error | RMS error, per region (units of the held-out run's RMS error)"
          + ("" if watch is None else f"; the sample a monitor of {watch[0]} would switch at"))
    for r in sorted(rows, key=lambda r: (r["ahead"], r["scenario"], r["controller"], r["seed"])):
        figs = "  ".join(f"{name} {b:+.2f} | {s:.2f}" for name, b, s in zip(r["regions"], r["bias"], r["rms"]))
        data = "-" if r["data_seed"] is None else str(r["data_seed"])
        tail = "" if watch is None else f"  switch {'-' if r['switch'] is None else r['switch']}"
        print(f"{r['folder']:14s} {r['seed']:5d} {data:>5s} {r['scenario']:12s} {r['controller']:12s} {r['ahead']:5d}  "
              f"{figs}{tail}")
    return rows


if __name__ == "__main__":
    main()
