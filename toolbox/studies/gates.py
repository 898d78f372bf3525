"""Check a case study's gates in SUMO before a comparison: which meter, and which way the region goes.

``deepc-traffic gates`` (:func:`check_gates`) runs the study's plant with random green ratios
(below), once per data level of the study (its scenarios and demand scales), and measures:

* per gate (the ``boundary`` group), the net flow into the ``inner`` region over its links
  against its own ratio (:func:`identification.gates.metering_gains`): a gate whose slope is not
  significantly positive does not meter the inflow (e.g. its re-timed stage lets as much out as
  in, or the light was left uncontrolled); with ``stages=True`` every other green stage of each
  gate is tried as the one re-timed, and the best that meters recommended;
* for the region, the static effect of the gates' mean ratio on its density
  (:func:`identification.gates.density_gain`): feedback gating assumes that closing the gates
  lowers it (a positive sign).

The plans alternate: one with a ratio drawn for each light (the gates' own slopes show), the
next with one ratio drawn for all the gates (the region's response to all of them at once shows),
each held for 1..``excitation_cycles`` cycles (1 by default). The other lights always draw their
own (gates left out by ``exclude_gates`` among them: they are not checked); their mean ratio and
the scheduled demand are regressors of the density model. The schedule, not the measured inflow:
a city's measured inflow counts what the gates let in, and holding it fixed would take the gates'
effect out of their coefficient.

The runs are seeded from ``settings.seed`` (``2000 + 17 seed + i``, apart from the data runs'
``1000 + 17 seed + i``); use a tuning seed (100 and up). It writes ``gates.json`` and
``gates.png`` into ``out``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import shutil
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from identification.atomic import exclusive_lock
from identification.gates import density_gain, metering_gains

from .data import data_key, data_steps
from .report import SIGN_WORDS, _atomic_save, check_out_folder, save_json
from .settings import LatticeSettings, case_study

log = logging.getLogger(__name__)

__all__ = ["check_gates", "format_gates", "apply_gate_check", "require_gates", "GATE_FILES"]

GATE_FILES = ("gates.json", "gates.png")
"""The files the gate check writes."""


def require_gates(plant, study) -> None:
    """Check that a study's plant is one the gate check can measure: SUMO, with a ``boundary`` group.

    Parameters
    ----------
    plant : models.wrappers.GroupedPlant
        A plant of the study (:meth:`CaseStudy.make_plant`).
    study : CaseStudy
        The study (named in the error).

    Raises
    ------
    ValueError
        If the plant is not a SUMO plant (no ``network``) or has no ``boundary`` group of lights.
    """
    raw = getattr(plant, "plant", None)
    if raw is None or "boundary" not in getattr(plant, "members", {}) or not hasattr(raw, "network"):
        raise ValueError(f"the gate check needs a SUMO plant with a 'boundary' group of lights; case study "
                         f"{study.name!r} gives {type(raw if raw is not None else plant).__name__}")


def _gate_run(settings, study, scenario, scale, seed, steps, bar):
    """One run with per-light random ratios: the gates' ratios and net inflows, the inner density, the demand."""
    from models.city import gate_roads

    plant = study.make_plant(settings, scenario, seed, scale=scale, sensors=False)
    try:
        require_gates(plant, study)
    except ValueError:
        plant.close()
        raise
    raw, members = plant.plant, plant.members
    gates = list(members["boundary"])
    names = list(raw.input_names)
    at = np.array([names.index(g) for g in gates])
    rng = np.random.default_rng(seed)
    try:
        roads = gate_roads(raw.network, gates)
        raw.reset(seed)
        U, D, left, u, common = [], [], 0, None, True
        for k in range(steps):
            if k % raw.hold == 0:
                if left == 0:
                    common = not common
                    u = rng.uniform(raw.u_min, raw.u_max)
                    if common:
                        c = rng.uniform(raw.u_min[at].max(), raw.u_max[at].min())
                        u[at] = c
                    left = int(rng.integers(1, settings.excitation_cycles + 1))
                left -= 1
            D.append(plant.exogenous())  # the schedule (demand profile, or route file at free flow): no gate moves it
            raw.step(u)
            U.append(u)
            bar.update(1)
        raw.finish(cap=0.0)
        road = raw.road_data()
        y = raw.history()["y"]
        uncontrolled = sorted(raw.uncontrolled_lights)
        light_stages = raw.light_stages()
    finally:
        plant.close()
    col = {e: i for i, e in enumerate(road["edges"])}
    inflow = np.asarray(road["inflow"], float)[:steps]
    outflow = np.asarray(road["outflow"], float)[:steps]
    q = np.column_stack([inflow[:, [col[e] for e in roads[g][0]]].sum(axis=1)
                         - outflow[:, [col[e] for e in roads[g][1]]].sum(axis=1) for g in gates])
    if not np.all(np.isfinite(q)):
        raise RuntimeError("SUMO's edgeData output is missing samples: the gates' flows cannot be measured")
    U = np.array(U)
    rest = np.delete(U, at, axis=1)  # the other lights' mean ratio: a regressor of the density
    rest = rest.mean(axis=1, keepdims=True) if rest.shape[1] else np.zeros((len(U), 0))
    inner = [n.replace("density_", "") for n in raw.output_names].index("inner")
    return gates, U[:, at], q, y[:steps, inner], np.hstack([np.array(D), rest]), uncontrolled, light_stages


def _measure(settings, study, levels, steps, desc):
    """The gate runs at every data level, stacked: gates, ratios, net inflows, densities, demand, runs."""
    U, Q, Y, D, runs, unc, stages = [], [], [], [], [], set(), {}
    gates = None
    with tqdm(total=len(levels) * steps, desc=desc, unit="sample", disable=not settings.progress,
              leave=False) as bar:
        for i, (scenario, scale) in enumerate(levels):
            seed = 2000 + 17 * settings.seed + i
            gates, ug, q, y, d, uncontrolled, stages = _gate_run(settings, study, scenario, scale, seed, steps, bar)
            U.append(ug), Q.append(q), Y.append(y), D.append(d)
            unc |= set(uncontrolled)
            runs.append({"scenario": scenario, "scale": float(scale), "seed": seed})
    return gates, U, Q, Y, D, runs, sorted(unc), stages


def check_gates(settings: LatticeSettings, out=None, z: float = 2.0, stages: bool = False, warn: bool = True) -> dict:
    """Measure whether each gate of the settings' case study meters, and the region's response.

    Parameters
    ----------
    settings : LatticeSettings
        The case study (``plant``, ``sumocfg``, ``net_file``, ``inner`` ...), ``seed`` (use a
        tuning seed), ``data_duration`` and ``excitation_cycles`` as for the data runs, and
        ``gate_stages`` (the stages re-timed) and ``exclude_gates`` (gates not checked).
    out : str or os.PathLike, optional
        Folder for ``gates.json`` and ``gates.png`` (None: nothing written).
    z : float
        A gate meters when its slope exceeds ``z`` standard errors (default 2).
    stages : bool
        Also measure every other green stage of every gate as its primary one (the same runs
        again, once per stage index), and recommend per gate the stage that meters best (the
        largest slope in standard errors among those that meter).

    Returns
    -------
    dict
        ``gates`` (:meth:`~identification.gates.MeteringGains.as_dict`: per gate its slope, error,
        mean net inflow and verdict, and ``non_metering``), ``by_scenario`` (the same from each
        scenario's runs alone: a gate may meter only in congestion), ``density``
        (:meth:`~identification.gates.DensityGain.as_dict`), ``gating_sign_holds`` (whether
        opening the gates measurably raises the inner density), ``stages`` (per gate its green
        stages and the primary one), ``uncontrolled`` (lights SUMO's programs did not let the plant
        re-time), ``runs`` (scenario, scale and seed of each run). With ``stages=True`` also
        ``stage_search`` (per gate and stage index its slope, error and verdict) and
        ``recommended``: ``gate_stages`` (``"id=k"`` for the gates best metered by another stage
        than the rule's, with those already chosen by hand) and ``exclude_gates`` (gates no stage
        meters, with those already left out), ready for ``--set``.
    warn : bool
        Log a warning naming the gates that do not meter, and one when feedback gating's sign does
        not hold (default). False leaves that to the caller: :func:`apply_gate_check` logs its
        verdict's warnings, each once.

    Raises
    ------
    ValueError
        If the case study has no SUMO plant with gates, ``out`` is not a writable folder, or the
        measurement is impossible (too few samples: raise ``data_duration``).
    models.base.PlantError
        If SUMO fails during a run.
    RuntimeError
        If SUMO's ``edgeData`` output misses samples.
    """
    if out is not None:  # before any run
        out = check_out_folder(out)
    study = case_study(settings)
    steps = data_steps(settings, study)
    levels = list(study.data_levels)
    if not levels:
        raise ValueError(f"case study {study.name!r} has no data levels to run the gate check at")
    gates, U, Q, Y, D, runs, unc, light_stages = _measure(settings, study, levels, steps, "gate check")
    gains = metering_gains(np.vstack(U), np.vstack(Q), names=gates, z=z)
    by_scenario = {}
    for sc in dict.fromkeys(r["scenario"] for r in runs):  # a gate may meter only when its approach queues
        idx = [i for i, r in enumerate(runs) if r["scenario"] == sc]
        by_scenario[sc] = metering_gains(np.vstack([U[i] for i in idx]), np.vstack([Q[i] for i in idx]),
                                         names=gates, z=z).as_dict()
    dens = density_gain(np.concatenate(Y), np.vstack(U).mean(axis=1), np.vstack(D), runs=[len(y) for y in Y])
    result = {"case_study": study.name, "gates": gains.as_dict(), "by_scenario": by_scenario,
              "density": dens.as_dict(z), "gating_sign_holds": dens.sign(z) > 0,
              "stages": {g: {"green_stages": light_stages[g][0], "primary": light_stages[g][1]}
                         for g in gates if g in light_stages},
              "uncontrolled": unc, "runs": runs, "samples_per_run": steps, "dt_s": study.dt(settings)}
    if stages:
        result.update(_search_stages(settings, study, levels, steps, gates, gains, light_stages, z))
    if warn and gains.non_metering():
        log.warning("%d of %d gates do not meter the inflow: %s", len(gains.non_metering()), len(gates),
                    ", ".join(gains.non_metering()))
    if warn and dens.sign(z) < 0:
        log.warning("opening the gates lowers the inner density (static gain %.3g +- %.2g veh/km): feedback "
                    "gating's sign does not hold on this network", dens.static, dens.se)
    if out is not None:
        _write_check(result, out)
    return result


def _search_stages(settings, study, levels, steps, gates, gains, light_stages, z) -> dict:
    """Every other green stage of every gate as its primary one: slopes, and the stage that meters best."""
    fixed = settings.stage_map()
    search = {g: {} for g in gates}
    for g, row in gains.as_dict()["gates"].items():
        if g in light_stages:
            search[g][light_stages[g][1]] = row
    most = max((n for n, _ in light_stages.values()), default=0)
    for k in range(most):
        trial = {g: k for g in gates if g in light_stages and light_stages[g][0] > k and light_stages[g][1] != k}
        if not trial:
            continue
        entries = tuple(f"{lid}={j}" for lid, j in {**fixed, **trial}.items())
        trial_settings = dataclasses.replace(settings, gate_stages=entries)
        names, U, Q, *_ = _measure(trial_settings, study, levels, steps, f"gate check, stage {k}")
        rows = metering_gains(np.vstack(U), np.vstack(Q), names=names, z=z).as_dict()["gates"]
        for g in trial:
            search[g][k] = rows[g]
    chosen = dict(fixed)  # the stages already chosen by hand and the gates already left out stay so
    exclude = list(settings.exclude_gates)
    for g in gates:
        metering = {k: r for k, r in search[g].items() if r["meters"]}
        if not metering:
            exclude.append(g)
            chosen.pop(g, None)
            continue
        best = max(metering, key=lambda k: metering[k]["gain_veh_h"] / max(metering[k]["se_veh_h"], 1e-12))
        if g in light_stages and (best != light_stages[g][1] or g in fixed):
            chosen[g] = best
    chosen = [f"{g}={k}" for g, k in chosen.items()]
    return {"stage_search": {g: {str(k): r for k, r in sorted(v.items())} for g, v in search.items()},
            "recommended": {"gate_stages": chosen, "exclude_gates": exclude}}


def _plot_gates(result: dict, path) -> None:
    """``gates.png``: each gate's slope with ``z`` standard errors, green where it meters; the density gain."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, z = result["gates"]["gates"], result["gates"]["z"]
    names = list(rows)
    n = len(names)
    fig, ax = plt.subplots(figsize=(max(5.0, 0.5 * n + 2), 3.6))
    colors = ["tab:green" if rows[g]["meters"] else "tab:red" for g in names]
    ax.bar(range(n), [rows[g]["gain_veh_h"] for g in names], yerr=[z * rows[g]["se_veh_h"] for g in names],
           color=colors, capsize=3)  # bars: z standard errors
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_xticks(range(n))
    ax.set_xticklabels([g if len(g) <= 20 else g[:18] + "..." for g in names],  # cluster ids run long
                       rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("net inflow per unit ratio (veh/h)")
    d = result["density"]
    gain = (f"{d['static_veh_km']:+.2f} +- {d['se_veh_km']:.2f} veh/km" if d["static_veh_km"] is not None
            else f"none (pole {d['pole']:.3f} >= 1)")
    ax.set_title(f"gates: green meters (slope > {z:g} s.e.), red does not\ninner density static gain on the "
                 f"gates' mean ratio: {gain}", fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    _atomic_save(fig, path)
    plt.close(fig)


def format_gates(result: dict) -> str:
    """The gate check as a text table (one row per gate, then the region's response, the stage search)."""
    g = result["gates"]
    st = result.get("stages", {})
    lines = [f"{'slope veh/h':>12} {'s.e.':>8} {'net in veh/h':>13} {'stage':>6}  meters  gate"]
    for name, row in g["gates"].items():
        stage = f"{st[name]['primary']}/{st[name]['green_stages']}" if name in st else "-"
        lines.append(f"{row['gain_veh_h']:>12.1f} {row['se_veh_h']:>8.1f} {row['mean_net_inflow_veh_h']:>13.1f} "
                     f"{stage:>6}  {'yes' if row['meters'] else 'NO ':<6}  {name}")
    d = result["density"]
    lines.append(f"\n{len(g['gates']) - len(g['non_metering'])} of {len(g['gates'])} gates meter "
                 f"({g['samples']} samples, slope > {g['z']:g} s.e.; stage: the one re-timed / green stages)")
    for sc, b in result.get("by_scenario", {}).items():
        lines.append(f"  {sc}: {len(b['gates']) - len(b['non_metering'])} meter ({b['samples']} samples)")
    if d["static_veh_km"] is None:
        gain = (f"no static gain: the density's own coefficient is {d['pole']:.3f} >= 1 in these runs (it does "
                f"not settle)")
    else:
        gain = f"static gain {d['static_veh_km']:+.2f} +- {d['se_veh_km']:.2f} veh/km"
    lines.append(f"inner density when the gates' mean ratio rises by 1: {gain} (one sample after: "
                 f"{d['one_step_veh_km']:+.2f}); feedback gating's sign {SIGN_WORDS[d['sign']]}")
    if result["uncontrolled"]:
        lines.append(f"left uncontrolled: {', '.join(result['uncontrolled'])}")
    if "stage_search" in result:
        lines.append("\nevery stage as the primary one (slope / s.e. per stage index):")
        for name, by in result["stage_search"].items():
            cells = "  ".join(f"{k}: {r['gain_veh_h']:+.0f}/{r['se_veh_h']:.0f}{'*' if r['meters'] else ''}"
                              for k, r in by.items())
            lines.append(f"  {cells}  {name}")
        rec = result["recommended"]
        lines.append("recommended (* meters): " + (" ".join(
            f"--set {f}={','.join(rec[f])}" for f in ("gate_stages", "exclude_gates") if rec[f]) or "as they are"))
    return "\n".join(lines)


def apply_gate_check(settings: LatticeSettings, out) -> tuple[LatticeSettings, dict | None]:
    """Run the gate check a run asks for (``settings.gate_check``); return the settings the run uses.

    The check runs at ``gate_check_seed`` (a tuning seed, the same for every seed of a sweep),
    with the stage search for ``"apply"``. With ``data_cache`` set its files are kept there
    (``gates-<key>/``, one process at a time computing them) and read back by every run that
    needs the same check.

    Parameters
    ----------
    settings : LatticeSettings
        The run's settings (:attr:`~toolbox.studies.settings.LatticeSettings.gate_check`).
    out : str or os.PathLike
        The run's (temporary) output folder: ``gates.json`` and ``gates.png`` are written there.

    Returns
    -------
    settings : LatticeSettings
        ``settings`` for ``"off"`` and ``"report"``; for ``"apply"`` the settings with the
        recommended ``gate_stages`` and ``exclude_gates`` (unchanged when no gate meters on any
        stage: a group cannot be empty).
    verdict : dict or None
        None for ``"off"``. Else ``mode``, ``seed``, ``gates`` (those checked), ``metering`` and
        ``non_metering`` (on the stages as re-timed), ``gating_sign`` (+1: opening the gates
        raises the inner density, -1: it lowers it, 0: not significant) and
        ``gating_sign_holds``, ``density_static_veh_km`` and ``density_se_veh_km`` (None when the
        density does not settle), ``warnings`` and ``wall_s`` (the check's time, about 0 when read
        from the cache). For ``"apply"`` also ``checked_with`` (the ``gate_stages`` and
        ``exclude_gates`` the check started from), ``applied`` (those the run uses),
        ``controlled_gates`` (the checked gates the run still controls) and ``metering_applied``
        (those of them that meter on the stage it re-times).

    Raises
    ------
    ValueError
        If the case study has no SUMO plant with gates, or the check has too few samples.
    models.base.PlantError
        If SUMO fails during a run of the check.
    RuntimeError
        If SUMO's ``edgeData`` output misses samples.
    """
    if settings.gate_check == "off":
        return settings, None
    t0 = time.perf_counter()
    stages = settings.gate_check == "apply"
    checked = dataclasses.replace(settings, seed=settings.gate_check_seed, data_seed=None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = _cached_check(checked, out, stages)
    rows, non_metering = result["gates"]["gates"], list(result["gates"]["non_metering"])
    metering = [g for g in rows if g not in set(non_metering)]
    dens = result["density"]
    verdict = {"mode": settings.gate_check, "seed": settings.gate_check_seed, "gates": list(rows),
               "metering": metering, "non_metering": non_metering,
               "gating_sign": int(dens["sign"]), "gating_sign_holds": bool(result["gating_sign_holds"]),
               "density_static_veh_km": dens["static_veh_km"], "density_se_veh_km": dens["se_veh_km"],
               "warnings": []}
    lever = bool(metering)
    if stages:
        rec, search = result["recommended"], result["stage_search"]
        verdict["checked_with"] = {"gate_stages": list(settings.gate_stages),
                                   "exclude_gates": list(settings.exclude_gates)}
        usable = [g for g in rows if g not in set(rec["exclude_gates"])]
        if usable:
            settings = dataclasses.replace(settings, gate_stages=tuple(rec["gate_stages"]),
                                           exclude_gates=tuple(rec["exclude_gates"]))
            chosen = settings.stage_map()
            primary = {g: v["primary"] for g, v in result["stages"].items()}
            verdict["metering_applied"] = [g for g in usable
                                           if search[g].get(str(chosen.get(g, primary.get(g))), {}).get("meters")]
            lever = bool(verdict["metering_applied"])
            verdict["controlled_gates"] = usable
        else:
            verdict["controlled_gates"], verdict["metering_applied"] = list(rows), []
            verdict["warnings"].append("no gate meters on any of its green stages: the run keeps the gates as "
                                       "they are")
        verdict["applied"] = {"gate_stages": list(settings.gate_stages), "exclude_gates": list(settings.exclude_gates)}
    if not lever:
        verdict["warnings"].append(f"no gate of the {len(rows)} meters the inflow into the inner region (slope "
                                   f"of the net inflow on the gate's ratio > {result['gates']['z']:g} s.e.)"
                                   + (" on any stage" if stages else "") +
                                   ": perimeter control has no measured lever on this network (gates.png)")
    if verdict["gating_sign"] < 0:
        verdict["warnings"].append("opening the gates lowers the inner density in the check's runs: feedback "
                                   "gating's sign does not hold on this network")
    for w in verdict["warnings"]:
        log.warning("gate check: %s", w)
    verdict["wall_s"] = time.perf_counter() - t0
    return settings, verdict


def _cached_check(settings, out: Path, stages: bool) -> dict:
    """:func:`check_gates` into ``out``, from ``settings.data_cache`` when it holds the same check.

    One process at a time checks or reads a cache entry (an exclusive ``flock`` on
    ``.gates-<key>.lock``): the seeds of a parallel sweep, which all need the same check, wait for
    the first to compute it, then read it. An entry is used only when both files are there and
    ``gates.json`` names its key; anything else is checked again and replaced.
    """
    if settings.data_cache is None:
        return check_gates(settings, out, stages=stages, warn=False)
    key = hashlib.sha256(f"{data_key(settings)} stages={stages}".encode()).hexdigest()[:16]
    cache = Path(settings.data_cache) / f"gates-{key}"
    with exclusive_lock(cache.parent / f".gates-{key}.lock"):
        try:
            if not all((cache / f).is_file() for f in GATE_FILES):  # json first, then png, each atomically
                raise FileNotFoundError(f"{cache}: no complete check")
            result = json.loads((cache / "gates.json").read_text())
            if not isinstance(result, dict) or result.get("cache_key") != key or "gates" not in result:
                raise ValueError("it holds another check")
            log.info("gate check read from the cache %s", cache)
        except (OSError, ValueError) as exc:
            if (cache / "gates.json").exists():
                log.warning("gate check cache %s unusable (%s): checking again", cache, exc)
            result = check_gates(settings, None, stages=stages, warn=False)
            result["cache_key"] = key
            _write_check(result, cache)
    for f in GATE_FILES:
        shutil.copyfile(cache / f, out / f)
    return result


def _write_check(result: dict, folder: Path) -> None:
    """``gates.json`` and ``gates.png`` of a check's result (each written atomically, the json first)."""
    folder.mkdir(parents=True, exist_ok=True)
    save_json(result, folder / "gates.json")
    _plot_gates(result, folder / "gates.png")
