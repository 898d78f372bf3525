"""Step 1 of the pipeline: the excitation runs, and a cache of them shared by runs that need the same.

:func:`collect_data` runs the case study's plant with random green ratios at its demand levels
(:attr:`~toolbox.studies.casestudy.CaseStudy.data_levels`). The data of a run depend only on the
settings that shape the plant and the excitation, never on the controllers' weights, so runs
that differ only in their controllers (a tuning grid, a sweep over ``R``) can share them:
with ``LatticeSettings.data_cache`` set to a folder, the data are written there once as
``data-<key>.h5`` (:func:`data_key`; an HDF5 data set with checksums, written atomically) and
read back by every later run with the same key. A file that fails its checksums is computed
again (and replaced), never used. Runs in parallel that need one key (the seeds of a sweep at one
data seed, the points of a tuning grid) take the key's lock (``.data-<key>.lock``,
:func:`identification.atomic.exclusive_lock`): one runs the data, the others wait and read them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from identification.atomic import exclusive_lock
from identification.datasets import CorruptDatasetError, Dataset, Trajectory, load_dataset, save_dataset

from .casestudy import CaseStudy
from .processes import fork_jobs, fork_map
from .settings import ADDED_FIELDS, LatticeSettings, case_study, key_fields

__all__ = ["collect_data", "ensemble_data", "data_gains", "unsigned_inputs", "data_settings", "data_steps", "data_key", "region_lane_km",
           "short_road_share", "CONTROLLER_FIELDS", "SHORT_ROAD_KM"]

log = logging.getLogger(__name__)

CONTROLLER_FIELDS = frozenset({
    "T_ini", "horizon", "Q", "Q_outer", "tracking", "tracking_outer", "tracking_below", "tts_weight", "R", "R_mpc",
    "R_delta", "lambda_g",
    "lambda_y", "deepc_online", "arx_order", "gating_kp", "gating_ki", "R_mpc_mfd", "mpc_mfd_density", "R_nmpc", "nmpc_horizon",
    "oracle_horizon", "oracle_R", "y_soft", "mfd_method", "mfd_degree", "mfd_plateau_share", "mfd_plateau", "reference_share",
    "gate_reference", "plan_floor", "plan_hold", "plan_band", "hold_unsigned", "deepc_regimes",
    "monitor", "monitor_ahead", "monitor_drift", "monitor_threshold", "deepc_ensemble", "deepc_risk", "deepc_pool", "mpc_pool",
    "rule_gains", "duration",
    "sensor_failure", "forecast_bias", "jobs", "progress", "data_cache",
    "gate_check", "gate_check_seed"})
"""Settings the data runs do not depend on (the controllers', the MFD fit's, the evaluation's, and the
gate check's, whose applied stages and exclusions are in the key themselves): left
out of :func:`data_key`. Every other setting is in the key, so a setting added later is in it too."""


def data_settings(settings: LatticeSettings) -> LatticeSettings:
    """The settings the data runs see: ``seed`` is ``data_seed`` where that is set (and ``data_seed`` None).

    So a run with ``data_seed = s`` collects (and keys) the data of a run at ``seed = s``.
    """
    if settings.data_seed is None:
        return settings
    return dataclasses.replace(settings, seed=settings.data_seed, data_seed=None)


def data_key(settings: LatticeSettings) -> str:
    """Short hash of what the data runs depend on: every setting but :data:`CONTROLLER_FIELDS`.

    The settings are those of :func:`data_settings`: a run with ``data_seed`` set has the key of a
    run at ``seed = data_seed``.

    Settings added since the first keys (:data:`~toolbox.studies.settings.ADDED_FIELDS`) are left
    out at their defaults, so earlier caches stay valid.

    Parameters
    ----------
    settings : LatticeSettings
        The run's settings.

    Returns
    -------
    str
        16 hexadecimal digits.
    """
    fields = key_fields(data_settings(settings), CONTROLLER_FIELDS, ADDED_FIELDS)
    if settings.data_runs > RUN_SEED_STRIDE:  # runs past the stride take seeds of their own since (run_seed)
        fields["run_seeds"] = 2
    text = json.dumps({"fields": fields, "version": 1}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


RUN_SEED_STRIDE = 17
"""Data runs per seed with the first seed scheme: run ``i < 17`` of seed ``s`` has seed
``1000 + 17 s + i`` (:func:`run_seed`)."""


def run_seed(seed: int, i: int) -> int:
    """The seed of data run ``i`` of a study at ``seed``.

    Runs ``i < 17`` keep the first scheme, ``1000 + 17 seed + i``, so every data set of up to 17
    runs is what it was. Later runs take ``1,000,000 + 1000 seed + i``: under the first scheme
    run 17 of seed ``s`` was run 0 of seed ``s + 1``, so data sets of adjacent seeds shared runs.
    """
    if i < RUN_SEED_STRIDE:
        return 1000 + RUN_SEED_STRIDE * seed + i
    return 1_000_000 + 1000 * seed + i


def data_steps(settings: LatticeSettings, study: CaseStudy | None = None) -> int:
    """Samples of each excitation run: ``data_duration``, at most the study's window, in samples."""
    study = case_study(settings) if study is None else study
    length = settings.data_duration if study.window is None else min(settings.data_duration, study.window)
    return int(round(length / study.dt(settings)))


def _data_run(settings: LatticeSettings, study: CaseStudy, steps: int, i: int, bar=None) -> tuple:
    """Excitation run ``i``: its trajectory, and its road data (``density``/``flow`` cut to ``steps``).

    The run depends on ``settings`` and ``i`` alone (its demand level, seed and plans), not on
    the runs before it, so the runs may go in any order or side by side.
    """
    scenario, scale = study.data_levels[i % len(study.data_levels)]
    seed = run_seed(settings.seed, i)
    plant = study.make_plant(settings, scenario, seed, scale=scale, sensors=False)
    rng = np.random.default_rng(seed)
    try:
        plant.reset(seed)
        U, D, Y = [], [], []
        left = 0  # cycles the current plan is still held for
        for k in range(steps):
            if k % plant.hold == 0:  # plans change only at the start of a cycle
                if left == 0:
                    u = rng.uniform(plant.u_min, plant.u_max)
                    # (no extra draw for single-cycle plans: the default data stay as they were)
                    left = int(rng.integers(1, settings.excitation_cycles + 1)) if settings.excitation_cycles > 1 else 1
                left -= 1
            Y.append(plant.step(u))
            D.append(plant.measured_exogenous())  # what entered over the sample (or the schedule)
            U.append(u)
            if bar is not None:
                bar.update(1)
        plant.finish(cap=0.0)  # end the run where it is (a cap already passed)
        road = plant.road_data()
    finally:
        plant.close()
    U, D, Y = np.array(U), np.array(D), np.array(Y)
    rd, rf = np.asarray(road["density"], float), np.asarray(road["flow"], float)
    traj = Trajectory(u=np.hstack([U, D]), y=Y, dt=plant.dt,
                      input_names=list(plant.input_names) + list(plant.exogenous_names),
                      output_names=list(plant.output_names),
                      input_units=["-"] * plant.n_inputs + ["veh/h"] * plant.n_exogenous,
                      output_units=["veh/km"] * plant.n_outputs,
                      extra={"road_density": rd, "road_flow": rf},
                      metadata={"scenario": scenario, "demand_scale": scale, "seed": seed,
                                "plant": settings.plant, "case_study": study.name,
                                "excitation": f"uniform, held 1..{settings.excitation_cycles} cycles"})
    return traj, {"density": rd[:steps], "flow": rf[:steps], "region": list(road["region"]),
                  "lane_km": np.asarray(road["lane_km"], float)}


def _run_data(settings: LatticeSettings):
    """The excitation runs themselves (:func:`collect_data` without the cache).

    With more than one job (``settings.jobs``, :func:`~toolbox.studies.processes.fork_jobs`) the
    runs go side by side, each in a forked process of its own
    (:func:`~toolbox.studies.processes.fork_map`; libsumo runs one simulation per process), with
    a progress bar per run; their data are those of the runs made one after another
    (tests/test_data_cache.py).
    """
    study = case_study(settings)
    steps = data_steps(settings, study)
    jobs = fork_jobs(settings.jobs, settings.data_runs)
    n = settings.data_runs
    if jobs > 1:
        from .stop import stop_point

        def one(i):
            with tqdm(total=steps, desc=f"data run {i + 1}/{n}", unit="sample", disable=not settings.progress,
                      leave=False, position=i % jobs) as bar:
                return _data_run(settings, study, steps, i, bar)

        runs = fork_map(one, range(n), jobs, check=stop_point, label="data run",
                        hint="run with --set jobs=1 to make the data runs in this process")
    else:
        with tqdm(total=n * steps, desc="data runs", unit="sample", disable=not settings.progress,
                  leave=False) as bar:
            runs = [_data_run(settings, study, steps, i, bar) for i in range(n)]
    trajs = [traj for traj, _ in runs]
    road = runs[-1][1]
    log.info("data: %d runs of %d samples (%d at a time)", n, steps, jobs)
    return trajs, {"density": np.vstack([r["density"] for _, r in runs]),
                   "flow": np.vstack([r["flow"] for _, r in runs]), "regions": road["region"],
                   "region_lane_km": region_lane_km(road), "lane_km": road["lane_km"].tolist()}


def region_lane_km(road: dict) -> dict:
    """Lane-kilometres of each region: the sum over its columns of ``road_data()["lane_km"]``."""
    names, lane = list(road["region"]), np.asarray(road["lane_km"], float)
    return {r: float(lane[[i for i, n in enumerate(names) if n == r]].sum()) for r in dict.fromkeys(names)}


SHORT_ROAD_KM = 0.03
"""Roads with less lane than this (km: length times lanes) are junction connectors to
:func:`short_road_share`."""


def short_road_share(road: dict, max_km: float = SHORT_ROAD_KM) -> dict | None:
    """Per region, the share of its plain-mean density that its roads shorter than ``max_km`` carry.

    On a network built from OpenStreetMap many roads are connectors a few metres long, where one
    queued car reads hundreds of veh/km; with ``density_aggregate="mean"`` they can make most of
    a region's density (``docs/city.rst``: 72% at Bad Hersfeld's centre).

    Parameters
    ----------
    road : dict
        Road data (:func:`collect_data`): ``density`` (T, n), ``regions`` (n,), ``lane_km`` (n,).
    max_km : float
        Lane-km (length times lanes, ``road["lane_km"]``) below which a road counts as short.

    Returns
    -------
    dict or None
        ``{region: share in [0, 1]}`` (NaN for a region without traffic); None when the road
        data carry no lane lengths (a cache made before they were kept).
    """
    if road.get("lane_km") is None:
        return None
    dens = np.nan_to_num(np.asarray(road["density"], float), nan=0.0)
    km = np.asarray(road["lane_km"], float)
    names = list(road["regions"])
    out = {}
    for region in dict.fromkeys(names):
        cols = np.array([i for i, n in enumerate(names) if n == region])
        total = dens[:, cols].sum()
        out[region] = float(dens[:, cols[km[cols] < max_km]].sum() / total) if total > 0 else float("nan")
    return out


def data_gains(trajectories, n_inputs: int, regions) -> dict | str:
    """Which way the data runs say each green ratio moves each region's density, and whether they say it.

    :func:`identification.gates.input_gains` on the stacked runs: per chosen input and region, a
    first-order ARX model with the other inputs (the demand included) as regressors. Its effect
    one sample on (``one_step``, with its standard error) is signed at two standard errors
    (``one_step_sign``; 0: not identified); the static gain is there too, but a region whose
    density accumulates (a pole at 1) has none. A warning names the inputs whose effect on the
    first region (the inner one) the data leave unsigned: the data-driven controllers learn their
    lever from these data, and where the data do not sign it their moves of that input can go
    either way from one data set to the next (``docs/city.rst``, "Which data set DeePC learns
    from"; ``hold_unsigned`` holds such inputs at the plan).

    Parameters
    ----------
    trajectories : sequence of Trajectory
        The data runs (:func:`collect_data`), ``u = (green ratios, exogenous)``.
    n_inputs : int
        The chosen inputs (green ratios) among ``u``'s columns.
    regions : sequence of str
        The outputs' region names, the inner one first.

    Returns
    -------
    dict or str
        Input -> region -> :meth:`~identification.gates.DensityGain.as_dict`; the reason as text
        when the data are too short for the models.
    """
    from identification.gates import input_gains

    names = list(trajectories[0].input_names)[:n_inputs] or None
    try:
        gains = input_gains(np.vstack([t.u for t in trajectories]), np.vstack([t.y for t in trajectories]), n_inputs,
                            runs=[len(t.y) for t in trajectories], input_names=names, output_names=regions)
    except ValueError as exc:
        return str(exc)
    out = {i: {r: g.as_dict() for r, g in per.items()} for i, per in gains.items()}
    unsigned = unsigned_inputs(out, regions[0])
    if unsigned:
        log.warning("the data runs do not sign the effect of %s on the %s density (its effect one sample on is within "
                    "two standard errors of zero: info.data_gains): a data-driven controller's moves of it are a guess",
                    ", ".join(unsigned), regions[0])
    return out


def unsigned_inputs(gains, region: str) -> list:
    """The inputs whose effect one sample on ``region``'s density :func:`data_gains` leave unsigned."""
    return [i for i, per in gains.items() if per.get(region, {}).get("one_step_sign") == 0]


def collect_data(settings: LatticeSettings):
    """The excitation runs of the settings, from ``settings.data_cache`` when it holds them.

    Parameters
    ----------
    settings : LatticeSettings
        ``data_runs`` runs of ``data_duration`` (at most the study's window), seeds derived from
        ``seed`` (or ``data_seed``, :func:`data_settings`), plans held for 1..``excitation_cycles``
        cycles; ``data_cache`` a folder (None: no cache).

    Returns
    -------
    trajectories : list of Trajectory
        One per run, ``u = (green ratios, measured exogenous input)``, ``y`` the region densities.
    road : dict
        The runs' road sensors stacked: ``density`` and ``flow`` (time-major, a column per road
        or region), ``regions`` (the region of each column), ``region_lane_km`` (region -> lane-km),
        ``lane_km`` (the lane-km of each column; missing from caches made before it was kept).
    """
    settings = data_settings(settings)
    if settings.data_cache is None:
        return _run_data(settings)
    key = data_key(settings)
    path = Path(settings.data_cache) / f"data-{key}.h5"
    # one process runs the data of a key, the others (parallel seeds of a sweep) wait and read them
    with exclusive_lock(path.parent / f".data-{key}.lock"):
        if path.is_file():
            try:
                return _from_dataset(load_dataset(path), settings)
            except (CorruptDatasetError, KeyError, ValueError, OSError) as exc:
                log.warning("data cache %s unusable (%s): running the data again", path, exc)
        trajs, road = _run_data(settings)
        save_dataset(path, Dataset(trajs, metadata={"data_key": key, "regions": list(road["regions"]),
                                                   "region_lane_km": road["region_lane_km"],
                                                   "lane_km": list(road["lane_km"]),
                                                   "settings": dataclasses.asdict(settings)}))
    log.info("data cached in %s", path)
    return trajs, road


def ensemble_data(settings: LatticeSettings) -> list:
    """The data sets of ``settings.deepc_ensemble``: one list of trajectories per seed, each the data
    a run with ``data_seed`` at that seed collects (:func:`collect_data`, from the cache when it
    holds them)."""
    return [collect_data(dataclasses.replace(settings, data_seed=s, deepc_ensemble=(), deepc_pool=False,
                                             mpc_pool=False))[0]
            for s in settings.deepc_ensemble]


def _from_dataset(ds: Dataset, settings: LatticeSettings):
    """``collect_data``'s result from a cached data set (checked against the settings)."""
    meta = ds.metadata
    if meta.get("data_key") != data_key(settings) or len(ds) != settings.data_runs:
        raise ValueError("the file holds other data")
    steps = data_steps(settings)
    trajs = list(ds)
    road = {"density": np.vstack([np.asarray(t.extra["road_density"], float)[:steps] for t in trajs]),
            "flow": np.vstack([np.asarray(t.extra["road_flow"], float)[:steps] for t in trajs]),
            "regions": list(meta["regions"]), "region_lane_km": dict(meta["region_lane_km"])}
    if "lane_km" in meta:  # caches made before the columns' lane-km were kept have none
        road["lane_km"] = [float(v) for v in meta["lane_km"]]
    log.info("data: %d runs of %d samples read from the cache", len(trajs), steps)
    return trajs, road
