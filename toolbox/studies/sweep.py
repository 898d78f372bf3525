"""Sweeps of the lattice comparison on Dask: seeds x grid points, one table, paired comparisons.

A sweep runs one whole :func:`toolbox.studies.pipeline.run_study` (its own data, MFD fit, controllers
and evaluation runs) per seed and grid point, as tasks of a Dask cluster: by default a
:class:`distributed.LocalCluster` on this machine (processes, one thread each, one worker per
core), or any running scheduler (``scheduler="tcp://host:8786"``). Every run writes its own
folder ``DIR/runs/<key>``, where ``<key>`` is a short hash of the run's resolved settings, its
scenarios and its controllers: a finished run (``results.json`` and ``manifest.json`` present)
is read back instead of recomputed, so running the same sweep again recomputes only what had
not finished. :func:`run_lattice` replaces a run folder whole at its end, so an interrupted run
leaves no ``results.json`` behind. Runs that differ only in the controllers' settings (the points
of a tuning grid on one seed) share their excitation runs through ``DIR/data``
(:mod:`toolbox.studies.data`).

The table ``DIR/sweep.csv`` has one row per run, scenario and controller: a column per grid
setting (the columns before ``seed``), ``seed``, ``scenario``, ``controller``, ``status``
(``ok`` or ``error``), ``error`` (the message), ``run`` (the key) and every metric of
``results.json``. A grid point whose values are refused by :class:`LatticeSettings`, or whose
run fails, gives ``error`` rows with empty metrics; the other runs go on.

:func:`paired_differences` compares two controllers over the seeds of a table (per scenario and
grid point), with a t-based confidence interval of the mean difference.

With a remote scheduler the workers write the run folders at the same path as the client
names them, so ``DIR`` must be on a file system they share for the runs to be kept; the table
is built from what the workers return either way.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import itertools
import json
import logging
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .lattice import SCENARIOS
from .controllers import CONTROLLER_KEYS, CONTROLLERS
from .pipeline import run_lattice
from .processes import usable_cores
from .settings import ADDED_FIELDS, STUDY_FIELDS, LatticeSettings, case_study, key_fields, parse_overrides
from .sweep_plot import FIGURE, plot_paired
from .sweep_table import (FIXED_COLUMNS, point_label, comparisons, format_jams, format_paired, format_summary,
                          grid_columns, jam_days, paired_differences, read_table, seeds_for_power, signed_rank_p, summarize, t_interval,
                          write_table)

__all__ = ["SweepRun", "Sweep", "run_folders", "parse_grid", "grid_points", "plan_sweep", "run_key", "run_sweep", "folder_lock",
           "dask_client", "finished_results", "paired_figure", "plot_paired", "read_table", "write_table",
           "grid_columns", "paired_differences", "comparisons", "t_interval", "signed_rank_p", "seeds_for_power",
           "summarize", "format_summary", "format_paired", "jam_days", "format_jams", "FIXED_COLUMNS", "RESERVED"]

log = logging.getLogger(__name__)

RESERVED = {"plant": "the sweep's plant", "seed": "the sweep's seeds", "jobs": "the sweep (1: no process pool "
            "inside a Dask worker)", "progress": "the sweep (off inside the workers)"}
"""Settings a sweep sets itself, which ``grid`` and ``fixed`` may not name (and what sets them)."""
TABLE = "sweep.csv"
RUNS = "runs"
DATA = "data"
"""The sweep's data cache (``LatticeSettings.data_cache``): runs that differ only in their controllers'
settings, e.g. the points of a tuning grid on one seed, share one set of excitation runs."""
LOCK = ".sweep.lock"
"""The file whose ``flock`` holds a sweep's folder (:func:`folder_lock`)."""


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: a seed at a grid point.

    Attributes
    ----------
    key : str
        Short hash of the run (its folder is ``DIR/runs/<key>``).
    seed : int
        The seed.
    point : dict
        The grid point, setting name -> value as given (text).
    scenarios : tuple of str
        Scenarios of the run.
    controllers : tuple of str
        Controllers of the run (``toolbox.studies.pipeline.CONTROLLERS`` names).
    settings : LatticeSettings or None
        The run's settings; None when they were refused (``error`` says why).
    error : str or None
        Why the settings were refused.
    """

    key: str
    seed: int
    point: dict
    scenarios: tuple
    controllers: tuple
    settings: LatticeSettings | None = None
    error: str | None = None


@dataclass
class Sweep:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    table : list of dict
        The rows of ``sweep.csv`` as :func:`read_table` reads them.
    path : pathlib.Path
        The table's file.
    runs : list of SweepRun
        The planned runs.
    computed : int
        Runs computed now.
    reused : int
        Runs read back from earlier sweeps.
    failed : int
        Runs refused by the settings or failed while running.
    figure : pathlib.Path or None
        The per-seed paired differences drawn (:func:`~toolbox.studies.sweep_plot.plot_paired`,
        ``paired.png``); None when no two controllers ran on a seed.
    """

    table: list
    path: Path
    runs: list
    computed: int
    reused: int
    failed: int
    figure: Path | None = None


# -- planning ------------------------------------------------------------------------------
def parse_grid(items: Sequence[str] | None) -> dict[str, list[str]]:
    """A grid from ``NAME=V1,V2`` strings (the command line's ``--grid``).

    Parameters
    ----------
    items : sequence of str or None
        ``NAME=V1,V2,...`` with NAME a :class:`LatticeSettings` field.

    Returns
    -------
    dict
        Name -> list of the values (text), in the order given; checked by :func:`grid_points`.

    Raises
    ------
    ValueError
        For an item without ``=``, a name given twice, an empty list or an empty value.
    """
    grid: dict[str, list[str]] = {}
    for item in items or ():
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--grid {item!r}: expected NAME=V1,V2,...")
        if name in grid:
            raise ValueError(f"--grid {name} is given twice; list every value once: {name}=V1,V2,...")
        if not text.strip():
            raise ValueError(f"--grid {item!r}: empty list of values for {name}")
        values = [v.strip() for v in text.split(",")]
        if "" in values:
            raise ValueError(f"--grid {item!r}: empty value in the list of {name}")
        grid[name] = values
    grid_points(grid)  # names and values checked here, before any run
    return grid


FIELDS = tuple(f.name for f in dataclasses.fields(LatticeSettings))


def _check_name(name: str, where: str) -> None:
    if name not in FIELDS:
        raise ValueError(f"{where} {name}: unknown setting; choose from {', '.join(sorted(FIELDS))}")
    if name in RESERVED:
        raise ValueError(f"{where} {name}: {name} is set by {RESERVED[name]}, not by {where}")


def _typed(point: Mapping[str, Any], where: str = "grid") -> dict:
    """Typed settings of a point of text values (:func:`toolbox.studies.settings.parse_overrides`)."""
    for name in point:
        _check_name(name, where)
    return parse_overrides([f"{k}={v}" for k, v in point.items()])


def grid_points(grid: Mapping[str, Sequence] | Sequence[Mapping] | None) -> list[dict[str, str]]:
    """The points of a grid, each a dict setting name -> value (text).

    Parameters
    ----------
    grid : mapping, sequence of mappings, or None
        A mapping name -> values gives the product of the lists (the first name varies
        slowest); a sequence of mappings gives those points as they are (names may differ
        between them). Values may be text (``"20"``, ``"none"``) or typed (``20.0``,
        ``None``); each is typed as :func:`toolbox.studies.settings.parse_overrides` types
        ``NAME=VALUE``. None or an empty mapping: one point, the base settings.

    Returns
    -------
    list of dict
        The points, values as text.

    Raises
    ------
    ValueError
        For an unknown setting name, one the sweep sets itself (:data:`RESERVED`), an empty list,
        a value of the wrong type, or the same value twice in a list.
    """
    if grid is None:
        return [{}]
    if isinstance(grid, Mapping):
        lists = {}
        for name, values in grid.items():
            values = [values] if isinstance(values, str) else list(values)
            if not values:
                raise ValueError(f"grid {name}: empty list of values")
            text = [str(v) for v in values]
            typed = [_typed({name: v})[name] for v in text]
            for i, j in itertools.combinations(range(len(typed)), 2):
                if typed[i] == typed[j]:
                    raise ValueError(f"grid {name}: the same value twice ({text[i]} and {text[j]})")
            lists[name] = text
        return [dict(zip(lists, combo)) for combo in itertools.product(*lists.values())]
    points = [{k: str(v) for k, v in p.items()} for p in grid]
    for p in points:
        _typed(p)
    return points or [{}]


KEYED_IF_SET = STUDY_FIELDS + ADDED_FIELDS
"""Settings left out of a run's key at their defaults: a scenario city's, and those added after
sweeps were first keyed (:data:`~toolbox.studies.settings.ADDED_FIELDS`: the folders of earlier
sweeps and tunings still resume)."""


def run_key(settings: LatticeSettings, scenarios: Sequence[str], controllers: Sequence[str]) -> str:
    """Short hash of a run: its resolved settings (less ``jobs``, ``progress`` and ``data_cache``), scenarios and controllers.

    The settings that describe a scenario city (:data:`~toolbox.studies.settings.STUDY_FIELDS`)
    and those added since (:data:`KEYED_IF_SET`) are left out at their defaults, so the keys of
    earlier lattice sweeps stay what they were.

    The settings are hashed after :class:`LatticeSettings` has filled in its defaults and the
    values tuned for the plant, so re-tuning a plant (``toolbox/tuned.json``) gives new keys.

    Parameters
    ----------
    settings : LatticeSettings
        The run's settings.
    scenarios : sequence of str
        Its scenarios.
    controllers : sequence of str
        Its controllers (the order does not matter).

    Returns
    -------
    str
        12 hexadecimal digits.
    """
    fields = key_fields(settings, ("jobs", "progress", "data_cache"), KEYED_IF_SET)
    # the lattice's in their order (the keys of earlier sweeps), a city's scale_<S> sorted after them
    spec = {"settings": fields, "scenarios": [s for s in SCENARIOS if s in scenarios]
            + sorted(s for s in scenarios if s not in SCENARIOS),
            "controllers": sorted(controllers)}
    return _digest(spec)


def _digest(obj) -> str:
    text = json.dumps(obj, sort_keys=True, default=str, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _check_lists(seeds, scenarios, controllers) -> None:
    if not seeds:
        raise ValueError("no seeds: give at least one (--seeds S [S ...])")
    bad = [s for s in seeds if not (isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0)]
    if bad:
        raise ValueError(f"seeds must be non-negative integers, got {bad}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must differ, got {list(seeds)}")
    if scenarios is not None and (not scenarios or len(set(scenarios)) != len(scenarios)):
        raise ValueError(f"scenarios must be given once each (or None: the case study's), got {list(scenarios)}")
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if not controllers or unknown:
        raise ValueError(f"unknown controller(s) {unknown}; choose from {', '.join(CONTROLLERS)}")
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"controllers must differ, got {list(controllers)}")


def plan_sweep(plant: str, seeds: Sequence[int], scenarios: Sequence[str] | None = None,
               controllers: Sequence[str] = ("deepc", "mpc", "none"),
               grid: Mapping[str, Sequence] | Sequence[Mapping] | None = None,
               fixed: Mapping[str, Any] | None = None) -> list[SweepRun]:
    """The runs of a sweep, checked: one per grid point and seed (grid points vary slowest).

    Parameters
    ----------
    plant : {"sumo", "mfd", "city", "city-scale"}
        The plant.
    seeds : sequence of int
        Seeds (non-negative, distinct).
    scenarios : sequence of str, optional
        Scenarios of every run, among the case study's (``uncongested``, ``congested`` on the
        lattice, the MFD plant and the generated-demand cities; ``scale_<S>`` for a ``sumocfg``
        city); None: all of the case study's.
    controllers : sequence of str
        Controllers of every run (``toolbox.studies.pipeline.CONTROLLERS`` names).
    grid : mapping, sequence of mappings, or None
        See :func:`grid_points`.
    fixed : mapping, optional
        Typed overrides of every run (as :func:`toolbox.studies.settings.parse_overrides` gives them).

    Returns
    -------
    list of SweepRun
        A point whose settings :class:`LatticeSettings` refuses gives runs with ``settings``
        None and the message in ``error``.

    Raises
    ------
    ValueError
        Bad input, before anything runs: no seeds, an unknown scenario or controller, an
        unknown or reserved setting name in ``grid`` or ``fixed``, an empty list, a name both
        in ``grid`` and ``fixed``, or the oracle on another plant than ``"mfd"``.
    """
    seeds = [int(s) if isinstance(s, np.integer) else s for s in seeds]
    scenarios, controllers = None if scenarios is None else tuple(scenarios), tuple(controllers)
    _check_lists(seeds, scenarios, controllers)
    if "oracle" in controllers and plant != "mfd":
        raise ValueError(f"the oracle uses the plant's own equations: it needs plant='mfd', not {plant!r}")
    fixed = dict(fixed or {})
    for name in fixed:
        _check_name(name, "--set")
    points = grid_points(grid)
    both = sorted({n for p in points for n in p} & set(fixed))
    if both:
        raise ValueError(f"{', '.join(both)} both in the grid and in the fixed settings (--set); give it once")
    planned = []  # (seed, point, settings or None, the run's scenarios or the refusal)
    for point in points:
        typed = _typed(point)
        for seed in seeds:
            try:
                settings = LatticeSettings(**{**fixed, **typed, "plant": plant, "seed": seed, "jobs": 1,
                                              "progress": False})
            except (ValueError, TypeError) as exc:
                planned.append((seed, point, None, _one_line(exc)))
            else:
                planned.append((seed, point, settings, _study_scenarios(settings, scenarios)))
    # a refused point's rows name the scenarios given, else those of the sweep's other runs
    found = [scen for _, _, settings, scen in planned if settings is not None]
    default = scenarios if scenarios is not None else (found[0] if found else SCENARIOS)
    runs = []
    for seed, point, settings, scen in planned:
        if settings is None:
            key = _digest({"plant": plant, "seed": seed, "point": point, "fixed": fixed,
                           "scenarios": default, "controllers": sorted(controllers)})
            runs.append(SweepRun(key, seed, point, default, controllers, None, scen))
        else:
            runs.append(SweepRun(run_key(settings, scen, controllers), seed, point, scen, controllers, settings))
    return runs


def _study_scenarios(settings: LatticeSettings, scenarios: tuple | None) -> tuple:
    """The scenarios a run takes: ``scenarios`` checked against its case study's, or all of them."""
    known = tuple(case_study(settings).scenarios)
    if scenarios is None:
        return known
    unknown = [s for s in scenarios if s not in known]
    if unknown:
        raise ValueError(f"scenario(s) {unknown} are not the case study's; choose from {', '.join(known)}")
    return scenarios


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


# -- running -------------------------------------------------------------------------------
def _run_one(settings: LatticeSettings, out: str, scenarios: tuple, controllers: tuple,
             data_cache: str | None = None) -> dict:
    """One run on a Dask worker: :func:`run_lattice` (with the sweep's data cache unless the
    settings name one), then its ``scenarios`` as written."""
    if data_cache is not None and settings.data_cache is None:
        settings = dataclasses.replace(settings, data_cache=data_cache)
    run_lattice(settings, out, scenarios, controllers)
    done = finished_results(Path(out), scenarios, controllers)
    if done is None:
        raise RuntimeError(f"run_lattice finished but {out} holds no complete results.json")
    return done


def finished_results(folder: Path, scenarios: Sequence[str], controllers: Sequence[str]) -> dict | None:
    """The ``scenarios`` of a finished run's ``results.json``, or None if the run has not finished.

    Parameters
    ----------
    folder : pathlib.Path
        The run folder.
    scenarios, controllers : sequence of str
        What the run must hold.

    Returns
    -------
    dict or None
        ``{scenario: {controller key: metrics}}``; None without ``results.json`` and
        ``manifest.json``, or when they are unreadable or lack a scenario or controller.
    """
    res = folder / "results.json"
    if not (res.is_file() and (folder / "manifest.json").is_file()):
        return None
    try:
        scen = json.loads(res.read_text())["scenarios"]
        if all(CONTROLLER_KEYS[c] in scen[s] for s in scenarios for c in controllers):
            return {s: {CONTROLLER_KEYS[c]: scen[s][CONTROLLER_KEYS[c]] for c in controllers} for s in scenarios}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        log.warning("%s: unreadable results.json (%s); running it again", folder, exc)
    return None


@contextlib.contextmanager
def dask_client(scheduler: str | None = None, workers: int | None = None, timeout: float = 5.0) -> Iterator:
    """A Dask client: of a running scheduler, or of a new :class:`distributed.LocalCluster`.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``); None: a local cluster of
        processes with one thread each, embedded in this process and closed at the end.
    workers : int, optional
        Workers of the local cluster (default: the CPU cores).
    timeout : float
        Seconds to wait for the scheduler.

    Yields
    ------
    distributed.Client

    Raises
    ------
    ValueError
        If the scheduler cannot be reached within ``timeout`` or its address is malformed.
    """
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, ValueError, TimeoutError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {scheduler!r} ({_one_line(exc)})") from None
        with client:
            yield client
        return
    n = workers or usable_cores()
    quiet = logging.getLogger("distributed")  # the embedded scheduler logs every worker and client at INFO
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        # loopback only; the scheduler's HTTP server on a free port (None would still take 8787)
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=":0", silence_logs=logging.ERROR) as cluster, \
                Client(cluster, timeout=timeout) as client:
            yield client
    finally:
        quiet.setLevel(level)


@contextlib.contextmanager
def folder_lock(out: Path):
    """Hold a sweep folder for this process: refuse a second sweep in it, clear what a killed one left.

    The lock is an exclusive ``flock`` on ``out/.sweep.lock`` (released by the system when the
    process ends, however it ends). Once it is held, the run folders a killed run left half
    written (``runs/.<key>.partial-*``, ``runs/.<key>.old-*``, see
    :func:`toolbox.studies.pipeline.run_folder`) can belong to no live run and are removed.

    Parameters
    ----------
    out : pathlib.Path
        The sweep's folder (it exists).

    Raises
    ------
    ValueError
        If another process holds the folder (the message names its pid).
    """
    import fcntl

    with open(out / LOCK, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            who = f.read().strip() or "a process"
            raise ValueError(f"sweep folder {out} is in use by another sweep ({who}): wait for it to end, "
                             "or give another folder") from None
        f.seek(0)
        f.truncate()
        f.write(f"pid {os.getpid()}\n")
        f.flush()
        stale = sorted(p for pattern in (".*.partial-*", ".*.old-*") for p in (out / RUNS).glob(pattern))
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)
        if stale:
            log.info("sweep %s: removed %d run folder(s) a killed run left half written", out, len(stale))
        yield


def run_sweep(out, plant: str = "sumo", seeds: Sequence[int] = (0,), scenarios: Sequence[str] | None = None,
              controllers: Sequence[str] = ("deepc", "mpc", "none"),
              grid: Mapping[str, Sequence] | Sequence[Mapping] | None = None, fixed: Mapping[str, Any] | None = None,
              *, client=None, workers: int | None = None, progress: bool = True, table: str = TABLE) -> Sweep:
    """Run a sweep on Dask and write its table.

    Each run is one :func:`toolbox.studies.pipeline.run_study` into ``out/runs/<key>`` with
    ``jobs = 1`` and no progress bars; finished runs are read back, not recomputed. The table
    is rewritten (atomically) as runs finish.

    Parameters
    ----------
    out : str or os.PathLike
        The sweep's folder.
    plant, seeds, scenarios, controllers, grid, fixed
        See :func:`plan_sweep`.
    client : distributed.Client, optional
        Where to run; None: a :class:`distributed.LocalCluster` (:func:`dask_client`), started
        only when a run is left to compute.
    workers : int, optional
        Workers of that local cluster (default: the CPU cores; never more than the runs).
    progress : bool
        A progress bar over the finished runs.
    table : str
        File name of the table in ``out``.

    Returns
    -------
    Sweep

    Raises
    ------
    ValueError
        Bad input (:func:`plan_sweep`), an output folder that cannot be made, or one another
        sweep is running in (:func:`folder_lock`).
    """
    runs = plan_sweep(plant, seeds, scenarios, controllers, grid, fixed)
    out = Path(out)
    try:
        (out / RUNS).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"sweep folder {out}: {_one_line(exc)}") from None
    with folder_lock(out):
        return _sweep(out, runs, table, client, workers, progress)


def _sweep(out: Path, runs: list, table: str, client, workers, progress) -> Sweep:
    """:func:`run_sweep` with its folder held: read back what finished, compute the rest."""
    path = out / table
    results, errors = {}, {r.key: r.error for r in runs if r.settings is None}
    todo = []
    for r in runs:
        if r.settings is not None and r.key not in results:
            done = finished_results(out / RUNS / r.key, r.scenarios, r.controllers)
            if done is None:
                todo.append(r)
            else:
                results[r.key] = done
    todo = list({r.key: r for r in todo}.values())  # two grid points may resolve to the same settings
    reused = len({r.key for r in runs if r.key in results})
    log.info("sweep %s: %d runs, %d to compute, %d finished before, %d refused", out, len(runs), len(todo), reused,
             len(errors))
    write_table(_rows(runs, results, errors), path)
    if todo:
        with contextlib.ExitStack() as stack:
            if client is None:
                client = stack.enter_context(dask_client(workers=min(workers or usable_cores(), len(todo))))
            _compute(client, todo, out, results, errors, path, runs, progress)
    failed = len({r.key for r in runs if r.key in errors})
    done = read_table(path)
    return Sweep(done, path, runs, len(todo), reused, failed, paired_figure(done, out))


def run_folders(paths) -> list[Path]:
    """The study run folders among ``paths``: each one that has a ``results.json``, else the
    ``runs/*`` of a sweep folder, in order (ValueError naming a path that is neither)."""
    out = []
    for p in map(Path, paths):
        if (p / "results.json").is_file():
            out.append(p)
        else:
            found = sorted(d for d in (p / "runs").glob("*") if (d / "results.json").is_file())
            if not found:
                raise ValueError(f"{p}: neither a run folder (results.json) nor a sweep folder (runs/*/results.json)")
            out.extend(found)
    return out


def paired_figure(table: Sequence[Mapping], out) -> Path | None:
    """``out/paired.png`` (:func:`~toolbox.studies.sweep_plot.plot_paired`) of a table with finished runs.

    None when no run finished, or when the table cannot be drawn (a warning says why): a sweep
    whose runs are done is never lost to its figure.
    """
    if not any(row.get("status") == "ok" for row in table):
        return None
    try:
        return plot_paired(table, Path(out) / FIGURE)
    except ValueError as exc:
        log.warning("no %s: %s", FIGURE, exc)
        return None


def _compute(client, todo: list[SweepRun], out: Path, results: dict, errors: dict, path: Path,
             runs: list[SweepRun], progress: bool) -> None:
    """Submit the runs left to compute, collect results and errors as they finish, rewrite the table each time."""
    from distributed import as_completed
    from tqdm.auto import tqdm

    futures = {client.submit(_run_one, r.settings, str(out / RUNS / r.key), r.scenarios, r.controllers,
                             str(out / DATA), pure=False, key=f"lattice-run-{r.key}-{os.urandom(4).hex()}"): r for r in todo}
    try:
        bar = tqdm(as_completed(futures), total=len(futures), desc="sweep", unit="run", disable=not progress)
        for fut in bar:
            r = futures[fut]
            try:
                results[r.key] = fut.result()
            except Exception as exc:  # noqa: BLE001  (any failure of a run becomes its error rows)
                errors[r.key] = _one_line(exc)
                log.warning("run %s (seed %d, %s) failed: %s", r.key, r.seed, point_label(r.point) or "base settings",
                            errors[r.key])
            write_table(_rows(runs, results, errors), path)
    finally:
        client.cancel(list(futures))


def _rows(runs: Sequence[SweepRun], results: dict, errors: dict) -> list[dict]:
    """Table rows of the runs that have finished or failed, in the planned order."""
    names = list(dict.fromkeys(n for r in runs for n in r.point))
    rows = []
    for r in runs:
        if r.key not in results and r.key not in errors:
            continue
        for scen in r.scenarios:
            for c in r.controllers:
                row = {n: r.point.get(n, "") for n in names}
                row.update(seed=r.seed, scenario=scen, controller=CONTROLLER_KEYS[c])
                if r.key in results:
                    row.update(status="ok", error="", run=r.key, **results[r.key][scen][CONTROLLER_KEYS[c]])
                else:
                    row.update(status="error", error=errors[r.key], run=r.key)
                rows.append(row)
    return rows
