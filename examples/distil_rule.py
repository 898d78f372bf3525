"""Distil a static rule from a controller's closed-loop runs: the plan shifted by the density's excess.

For the run folders given (of ``deepc-traffic lattice`` or ``city``, or sweep folders, whose
``runs/*`` are read), fits the gains of :class:`toolbox.rule.ExcessFeedback` to what one
controller (default DeePC) applied: per chosen input, its move from the plan against the inner
density's excess over its reference one sample before, least squares through the origin
(:func:`toolbox.studies.distil.distil_gains`). It prints the gains, how much of the moves they
explain, and the option that runs the rule as a controller of its own (``--controllers rule
--set rule_gains=...``); ``--plot`` draws the moves against the excess with the fitted lines.

Fit on tuning seeds, compare on the reported ones: if the rule does as well as the controller
it was distilled from, that controller's gain lies in a fixed response to the density, not in
its predictions.

Run: ``python examples/distil_rule.py SWEEP_DIR [SWEEP_DIR ...] --controller deepc [--where deepc_risk=1]
--plot rule.png``.
"""
from __future__ import annotations

import argparse
import json

import numpy as np

from toolbox.rule import fit_gains
from toolbox.studies.distil import distil_samples
from toolbox.studies.settings import parse_overrides
from toolbox.studies.sweep import run_folders


def main(argv=None) -> np.ndarray:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="run folders or sweep folders")
    ap.add_argument("--controller", default="deepc", help="the controller's key in the runs (default deepc)")
    ap.add_argument("--scenario", default=None, help="only this scenario's runs (default: all)")
    ap.add_argument("--where", action="append", metavar="FIELD=VALUE",
                    help="only the runs whose settings have this value (e.g. a grid point: deepc_risk=1)")
    ap.add_argument("--plot", default=None, metavar="PNG", help="draw the moves against the excess")
    args = ap.parse_args(argv)
    try:
        folders = [f for f in run_folders(args.folders) if _matches(f, parse_overrides(args.where))]
        if not folders:
            raise ValueError(f"no run folder has {' and '.join(args.where or [])}")
        excess, moves = distil_samples(folders, args.controller, args.scenario)
        gains = fit_gains(excess, moves)
    except (ValueError, FileNotFoundError) as exc:
        raise SystemExit(str(exc)) from None
    fitted = np.outer(excess, gains)
    explained = 1 - np.sum((moves - fitted) ** 2, axis=0) / np.maximum(np.sum(moves ** 2, axis=0), 1e-300)
    print(f"{len(folders)} run folders, {len(excess)} controlled samples of {args.controller!r}, "
          f"{int(np.sum(excess > 0))} above the reference")
    for j, (g, r2) in enumerate(zip(gains, explained)):
        print(f"  input {j}: gain {g:+.5f} per unit of excess; explains {100 * r2:.0f}% of its moves' sum of squares")
    print("run it: --controllers rule --set rule_gains=" + ",".join(f"{g:.5g}" for g in gains))
    if args.plot:
        _plot(excess, moves, gains, args.controller, args.plot)
        print(f"wrote {args.plot}")
    return gains


def _matches(folder, where: dict) -> bool:
    """Whether the run's settings have every value of ``where`` (typed as ``--set`` types them)."""
    settings = json.loads((folder / "results.json").read_text())["settings"]
    return all((tuple(settings.get(k)) if isinstance(settings.get(k), list) else settings.get(k)) == v
               for k, v in where.items())


def _plot(excess, moves, gains, controller, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from identification.atomic import atomic_path

    fig, axes = plt.subplots(1, moves.shape[1], figsize=(5 * moves.shape[1], 4), squeeze=False)
    grid = np.linspace(0.0, max(float(excess.max()), 1e-9), 50)
    for j, ax in enumerate(axes[0]):
        ax.plot(excess, moves[:, j], ".", ms=3, alpha=0.4, label=f"{controller}, per sample")
        ax.plot(grid, gains[j] * grid, "k-", lw=1.5, label=f"rule: gain {gains[j]:+.4f}")
        ax.set_xlabel("inner density above its reference, one sample before")
        ax.set_ylabel(f"input {j} minus the plan")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
