"""What a study's run reports: the results table, Fig. 3, the regime figures, JSON written atomically.

Read by :mod:`toolbox.studies.pipeline` (which re-exports these names) and by the scripts that
report a sweep or a city run; nothing here simulates.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from identification.atomic import atomic_path, write_text_atomic
from models.aggregates import aggregate_rows

from .data import unsigned_inputs

__all__ = ["format_table", "input_bound_share", "json_value", "plot_fig3", "regime_figures", "region_columns", "region_series", "save_json", "unfinished_excess",
           "TABLE_ORDER"]

TABLE_ORDER = ("deepc", "mpc", "mpc_mfd", "nmpc", "gating", "rule", "oracle", "no_control", "no_control_twin")  # the table's column order


def region_columns(names, regions) -> dict:
    """Region -> the indices of its columns in road data whose columns are labelled ``names``."""
    return {r: [i for i, n in enumerate(names) if n == r] for r in regions}


def regime_figures(rec, road, names, region: str = "inner", aggregate: str = "mean") -> dict:
    """Peak density of a region over a run and its mean flow at that sample.

    Parameters
    ----------
    rec : ClosedLoopResult
        The run (its outputs ``y`` are the region densities, in the order of ``names``).
    road : dict
        The plant's ``road_data()`` (per-road or per-region flows, time-major).
    names : sequence of str
        Region names in output order.
    region : str
        The region.
    aggregate : {"mean", "length_weighted"}
        How the region's flow is made from its roads' (as the plant makes its densities:
        :attr:`~toolbox.studies.settings.LatticeSettings.density_aggregate`).

    Returns
    -------
    dict
        ``inner_density_peak_veh_km`` and ``inner_flow_at_peak_veh_h`` (NaN where the flow of
        that sample is not known), for ``region="inner"``.
    """
    y = np.asarray(rec.y, float)[:, list(names).index(region)]
    k = int(np.nanargmax(y)) if np.isfinite(y).any() else 0
    flow = region_series(road, "flow", region, aggregate)
    q = float(flow[k]) if k < len(flow) and np.isfinite(flow[k]) else float("nan")
    return {f"{region}_density_peak_veh_km": float(y[k]), f"{region}_flow_at_peak_veh_h": q}


SIGN_WORDS = {1: "holds", -1: "does NOT hold", 0: "is not confirmed"}
"""Feedback gating's sign, in words, by the density gain's sign (the gate check's ``density["sign"]``)."""

BOUND_NOTE = 0.25
"""The table notes a controller whose inputs' :func:`input_bound_share` reaches this share."""


def input_bound_share(u, u_min, u_max, tol: float = 1e-3) -> float:
    """The largest share of samples any one input spends at one of its bounds (within ``tol``).

    A diagnostic of a run: a controller that holds a group of lights at its bound (all of a city's
    interior lights at one extreme ratio, say) acts past anything its data showed.

    Parameters
    ----------
    u : array_like, shape (T, m)
        The inputs applied, time-major.
    u_min, u_max : array_like, shape (m,)
        Their bounds.
    tol : float
        Distance from a bound that counts as at it.

    Returns
    -------
    float
        In [0, 1]; 0 for a run of no samples.
    """
    u = np.asarray(u, float)
    if u.ndim != 2:
        raise ValueError(f"u must be time-major (T, m), got shape {u.shape}")
    if u.shape[0] == 0:
        return 0.0
    lo, hi = np.broadcast_to(np.asarray(u_min, float), u.shape[1:]), np.broadcast_to(np.asarray(u_max, float), u.shape[1:])
    at = (u <= lo + tol) | (u >= hi - tol)
    return float(at.mean(axis=0).max())


def region_series(road, key, region="inner", aggregate="mean"):
    """One reading of a plant's ``road_data()`` (``"flow"``, ``"density"``) aggregated over a region, per sample.

    ``aggregate`` as :func:`models.aggregates.aggregate_rows` (``"length_weighted"`` weights each
    column by its ``road["lane_km"]``); NaN where a sample has no valid column.
    """
    cols = region_columns(road["region"], [region])[region]
    lane_km = np.asarray(road["lane_km"], float)[cols] if road.get("lane_km") is not None else None
    return aggregate_rows(np.asarray(road[key], float)[:, cols], lane_km, aggregate)


def plot_fig3(results, rho_cr, path, aggregate="mean"):
    """Density and flow of the inner region and the control inputs, per scenario (like Fig. 3).

    ``aggregate`` is how the inner flow is made from its roads' (:func:`regime_figures`). A run
    whose record has ``extra["ensemble_spread"]`` (an ensemble DeePC, :func:`run_scenario`) gets
    a band of that spread about its inner density: where and when its data sets disagreed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = list(results)
    fig, axes = plt.subplots(3, len(scen), figsize=(6 * len(scen), 9), squeeze=False, sharex="col")
    for j, s in enumerate(scen):
        for key, (metrics, rec, road) in results[s].items():
            t = rec.t / 60
            line, = axes[0, j].plot(t, rec.y[:, 0], label=key)
            spread = getattr(rec, "extra", {}).get("ensemble_spread")
            if spread is not None and np.isfinite(spread[:, 0]).any():  # an ensemble: where its data sets disagreed
                axes[0, j].fill_between(t, rec.y[:, 0] - spread[:, 0], rec.y[:, 0] + spread[:, 0],
                                        color=line.get_color(), alpha=0.25, lw=0,
                                        label=f"{key}: ± the data sets' spread")
            fl = region_series(road, "flow", "inner", aggregate)
            axes[1, j].plot(t, fl[:len(t)] if len(fl) >= len(t) else np.pad(fl, (0, len(t) - len(fl)),
                                                                             constant_values=np.nan), label=key)
            if key not in ("no_control", "no_control_twin"):  # the plan's ratios: nothing to draw
                for i in range(rec.u.shape[1]):
                    axes[2, j].step(t, rec.u[:, i], where="post", label=f"{key}: {('boundary', 'interior')[i]}")
        axes[0, j].axhline(rho_cr[s][0], color="k", ls="--", lw=1, label="reference")
        axes[0, j].set_title(f"{s}: (a) density, inner region")
        axes[0, j].set_ylabel("density (veh/km)")
        axes[1, j].set_title("(b) flow, inner region")
        axes[1, j].set_ylabel("flow (veh/h)")
        axes[2, j].set_title("(c) green ratios")
        axes[2, j].set_ylabel(r"$\lambda$")
        axes[2, j].set_xlabel("time (min)")
        for a in axes[:, j]:
            if a.get_legend_handles_labels()[0]:  # (no green ratios to show for no control alone)
                a.legend(fontsize=7)
            a.grid(alpha=0.3)
    fig.tight_layout()
    _atomic_save(fig, path)
    plt.close(fig)


def check_out_folder(out) -> Path:
    """An output folder that a run can write into, checked before the run.

    Parameters
    ----------
    out : str or os.PathLike
        The folder: it may not exist yet.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ValueError
        If ``out`` is a file, or its nearest existing parent is not a writable folder.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output folder {out} exists and is not a folder")
    parent = out if out.exists() else next((q for q in out.absolute().parents if q.exists()), Path("/"))
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"output folder {out}: {parent} is not writable")
    return out


def _atomic_save(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)


def save_json(obj, path):
    """Write ``obj`` as JSON (NumPy values converted) atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, default=json_value))


def json_value(o):
    """A NumPy scalar or array as a JSON value (a list for an array); anything else as its ``str``."""
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _change(gain_percent: float) -> str:
    return f"{abs(gain_percent):.1f}% {'lower' if gain_percent >= 0 else 'higher'}"


def unfinished_excess(m, base, share: float = 0.01) -> float:
    """Vehicles left unfinished beyond no control's, when above ``share`` of the demand (else 0)."""
    total = float(base.get("vehicles", 0)) + float(base.get("unfinished", 0))
    extra = float(m.get("unfinished", 0)) - float(base.get("unfinished", 0))
    return extra if total > 0 and extra > share * total else 0.0


def format_table(results_json) -> str:
    """Tables I/II layout: measured beside the paper's values (``results_json["paper"]``, where the study has them)."""
    lines = []
    rows = [("Travel time (min)", "travel_time_min"), ("  + insertion delay (min)", "travel_time_with_delay_min"),
            ("Time in system, all (min)", "time_in_system_min"),
            ("Waiting time (min)", "waiting_time_min"), ("Time loss (min)", "time_loss_min"),
            ("CO (kg)", "co_kg"), ("CO2 (kg)", "co2_kg"), ("HC (1e-4 kg)", "hc_kg"), ("PMx (1e-4 kg)", "pmx_kg"),
            ("NOx (1e-4 kg)", "nox_kg"), ("Vehicles completed", "vehicles"), ("Unfinished", "unfinished"),
            ("Solve time median (ms)", "solve_time_median_ms"), ("Solver failures", "solver_failures")]
    paper = results_json.get("paper") or {}
    for scen, ctrls in results_json["scenarios"].items():
        keys = [k for k in TABLE_ORDER if k in ctrls]
        lines.append(f"\n{scen.capitalize()} scenario (measured | paper)" if paper else f"\n{scen.capitalize()} scenario")
        lines.append(f"{'':28s}" + "".join(f"{k:>22s}" for k in keys))
        for label, key in rows:
            cells = []
            for k in keys:
                v = ctrls[k].get(key, np.nan)
                if key in ("hc_kg", "pmx_kg", "nox_kg"):
                    v = v * 1e4
                pv = paper.get(scen, {}).get(k, {}).get(key)
                cell = f"{v:10.3f}" if isinstance(v, float) else f"{v:10}"
                cell += f" | {pv:7.3f}" if pv is not None else " |        "
                cells.append(f"{cell:>22s}")
            lines.append(f"{label:28s}" + "".join(cells))
        if "no_control" in ctrls:
            base = ctrls["no_control"]["travel_time_min"]
            for k in keys:
                if k != "no_control":
                    gain = 100 * (1 - ctrls[k]["travel_time_min"] / base)
                    bd = ctrls["no_control"]["travel_time_with_delay_min"]
                    gd = 100 * (1 - ctrls[k]["travel_time_with_delay_min"] / bd)
                    line = (f"  {k}: travel time {_change(gain)} than no control "
                            f"(with the insertion delay added: {_change(gd)}")
                    bt = ctrls["no_control"].get("time_in_system_min")
                    if bt and np.isfinite(bt) and "time_in_system_min" in ctrls[k]:
                        line += f"; time in system of every vehicle: {_change(100 * (1 - ctrls[k]['time_in_system_min'] / bt))}"
                    line += ")"
                    held = ctrls[k].get("input_at_bound_share", 0.0)
                    if held >= BOUND_NOTE:
                        line += (f"; an input sat at its bound for {100 * held:.0f}% of the controlled samples "
                                 "(input_at_bound_share: past anything the data runs showed)")
                    switched = ctrls[k].get("monitor_switched_min")
                    if switched is not None:
                        line += (f"; the prediction monitor handed it over to the plan at {switched:.1f} min "
                                 "(monitor_switched_min)")
                    extra = unfinished_excess(ctrls[k], ctrls["no_control"])
                    if extra:
                        line += (f"; NOT COMPARABLE on completed trips: {extra:.0f} more vehicles than with no control "
                                 "never finished (the completed-trip averages leave them out; the time in system "
                                 "counts them)")
                    lines.append(line)
    gate = (results_json.get("info") or {}).get("gate_check")
    if gate:
        lines.append(f"\nGate check ({gate['mode']}, seed {gate['seed']}): {len(gate['metering'])} of "
                     f"{len(gate['gates'])} gates meter the inflow on the stages as re-timed" +
                     (f" ({', '.join(gate['metering'])})" if 0 < len(gate["metering"]) <= 8 else "") +
                     f"; feedback gating's sign {SIGN_WORDS[gate['gating_sign']]}")
        if "metering_applied" in gate:
            lines.append(f"  after the stage search the run controls {len(gate['controlled_gates'])} of them, "
                         f"{len(gate['metering_applied'])} metering on the stage it re-times")
        if "applied" in gate:
            applied = " ".join(f"--set {f}={','.join(v)}" for f, v in gate["applied"].items() if v)
            lines.append(f"  the run used: {applied or 'the gates as they are'}")
        lines.extend(f"  WARNING: {w}" for w in gate["warnings"])
    info = results_json.get("info") or {}
    gains = info.get("data_gains")
    if isinstance(gains, dict) and gains:
        inner = next(iter(next(iter(gains.values()))))
        unsigned = unsigned_inputs(gains, inner)
        if unsigned:
            lines.append(f"\nNOTE: the data runs do not sign the effect of {', '.join(unsigned)} on the {inner} "
                         "density (a first-order ARX model's effect one sample on is within two standard errors "
                         "of zero: info.data_gains): what the data-driven controllers do with it is a guess")
    used = info.get("mfd_reference_used", {})  # results before it was kept: every region counts
    unmeasured = [r for r, ok in info.get("mfd_capacity_observed", {}).items() if not ok and used.get(r, True)]
    if unmeasured:
        lines.append(f"\nNOTE: the data runs end before the MFD's flow falls past its maximum in region(s) "
                     f"{', '.join(unmeasured)}: their critical density (the reference) is not measured "
                     "(info.mfd_capacity_observed; raise the data runs' demand)")
    return "\n".join(lines)
