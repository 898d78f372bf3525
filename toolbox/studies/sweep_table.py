"""The table of a sweep (``sweep.csv``) and the paired comparisons made from it.

:func:`write_table` / :func:`read_table` write and read the table (one row per run, scenario
and controller; :data:`FIXED_COLUMNS` between the grid columns and the metrics);
:func:`paired_differences` compares two controllers over the seeds of a table (per scenario
and grid point) with a t-based confidence interval of the mean difference;
:func:`summarize`, :func:`format_summary` and :func:`format_paired` print them. Everything
here works on a finished table alone: nothing runs.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from identification.atomic import write_text_atomic

from .controllers import CONTROLLER_KEYS
from .report import TABLE_ORDER

__all__ = ["read_table", "write_table", "grid_columns", "point_label", "paired_differences", "comparisons",
           "t_interval", "signed_rank_p", "seeds_for_power", "summarize", "format_summary", "format_paired",
           "jam_days", "format_jams", "JAM_UNFINISHED", "FIXED_COLUMNS"]

FIXED_COLUMNS = ("seed", "scenario", "controller", "status", "error", "run")
"""The columns of a sweep table between the grid columns (before) and the metrics (after)."""


# -- the table ----------------------------------------------------------------------------
def write_table(rows: Sequence[Mapping], path) -> Path:
    """Write sweep rows as CSV, atomically.

    The columns are those of the first row up to ``run`` (the grid columns and
    :data:`FIXED_COLUMNS`), then every other key of any row, in order of appearance. Missing
    values are empty; lists and dicts are written as JSON.

    Parameters
    ----------
    rows : sequence of mapping
        The rows.
    path : str or os.PathLike
        The file.

    Returns
    -------
    pathlib.Path
    """
    columns = list(dict.fromkeys(k for row in rows for k in row)) if rows else list(FIXED_COLUMNS)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _cell(row.get(k)) for k in columns})
    return write_text_atomic(path, buf.getvalue())


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (list, dict, tuple)):
        return json.dumps(v, default=str)
    return str(v)


def read_table(path) -> list[dict]:
    """Read a sweep table (``sweep.csv``).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    list of dict
        One dict per row: grid columns as text, ``seed`` an int, the metrics as floats (None
        where empty; text that is not a number stays text).

    Raises
    ------
    ValueError
        If the file is missing or lacks the sweep's columns.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"no sweep table at {path}")
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        header = reader.fieldnames or []
        missing = [c for c in FIXED_COLUMNS if c not in header]
        if missing:
            raise ValueError(f"{path} is not a sweep table: no column {', '.join(missing)}")
        metrics = header[header.index("run") + 1:]
        rows = []
        for row in reader:
            row["seed"] = int(row["seed"])
            for m in metrics:
                row[m] = _number(row[m])
            rows.append(row)
    return rows


def _number(text: str):
    if text == "":
        return None
    try:
        return float(text)
    except ValueError:
        return text


def grid_columns(table: Sequence[Mapping]) -> list[str]:
    """The grid columns of a sweep table: those before ``seed``."""
    if not table:
        return []
    keys = list(table[0])
    return keys[:keys.index("seed")]


def point_label(point: Mapping) -> str:
    """A grid point as text, ``"R=20 T_ini=6"`` (settings left empty are left out)."""
    return " ".join(f"{k}={v}" for k, v in point.items() if v != "")


def _groups(table: Sequence[Mapping]) -> dict:
    """Rows by (grid point, scenario), in order of appearance."""
    names = grid_columns(table)
    groups: dict = {}
    for row in table:
        groups.setdefault((tuple(row[n] for n in names), row["scenario"]), []).append(row)
    return groups


# -- statistics ----------------------------------------------------------------------------
def t_interval(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``values`` and its t-based confidence interval.

    Parameters
    ----------
    values : sequence of float
        The sample (e.g. per-seed differences).
    level : float
        Confidence level.

    Returns
    -------
    tuple of float
        ``(mean, low, high)``; the bounds are NaN with fewer than two values, all three with none.
    """
    from scipy import stats

    x = np.asarray(values, float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    mean = float(x.mean())
    if x.size < 2:
        return mean, math.nan, math.nan
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return mean, mean - half, mean + half


def signed_rank_p(values: Sequence[float]) -> float:
    """Two-sided p-value of Wilcoxon's signed-rank test that ``values`` are centred on zero.

    The test of the per-seed differences that heavy tails do not sway: a seed that jams counts by
    its rank, not by its size (:func:`scipy.stats.wilcoxon`; zeros dropped, exact for up to 50
    seeds without ties).

    Parameters
    ----------
    values : sequence of float
        The sample (e.g. per-seed differences).

    Returns
    -------
    float
        The p-value; NaN when no value is non-zero.
    """
    from scipy import stats

    x = np.asarray(values, float)
    x = x[x != 0]
    if x.size == 0:
        return math.nan
    return float(stats.wilcoxon(x).pvalue)


def seeds_for_power(values: Sequence[float], effect: float | None = None, level: float = 0.95,
                    power: float = 0.8, most: int = 10_000) -> float:
    """Seeds a paired t-test needs to find a difference of ``effect`` with the given power.

    The per-seed spread is the sample's (``values``, e.g. per-seed differences); the test is the
    two-sided one of :func:`t_interval` at ``level``, its power from the noncentral t distribution.
    It tells how many seeds a comparison needs before its interval can exclude zero at that size:
    chaotic congested runs spread so wide that a gain of a few percent needs tens of seeds.

    Parameters
    ----------
    values : sequence of float
        The sample (at least two values).
    effect : float, optional
        The difference to find (in the values' unit); default: the sample's mean.
    level : float
        Confidence level of the test.
    power : float
        Probability of finding a difference of that size, in (0, 1).
    most : int
        The largest count tried.

    Returns
    -------
    float
        The smallest number of seeds (at least 2), ``inf`` if more than ``most`` or the effect is
        zero, NaN with fewer than two values or no spread.
    """
    from scipy import stats

    if not 0 < power < 1 or not 0 < level < 1:
        raise ValueError(f"power and level must lie in (0, 1), got power={power!r}, level={level!r}")
    x = np.asarray(values, float)
    if x.size < 2:
        return math.nan
    sd = float(x.std(ddof=1))
    delta = abs(float(x.mean()) if effect is None else float(effect))
    if not sd > 0 or not math.isfinite(delta):
        return math.nan
    if delta == 0:
        return math.inf

    def power_at(n):
        crit = stats.t.ppf(0.5 + level / 2, n - 1)
        nc = delta * math.sqrt(n) / sd
        got = stats.nct.sf(crit, n - 1, nc) + stats.nct.cdf(-crit, n - 1, nc)
        # far out (a large nc on few degrees of freedom) scipy's nct gives NaN: the normal approximation
        return float(got) if math.isfinite(got) else float(stats.norm.sf(crit - nc) + stats.norm.cdf(-crit - nc))

    lo, hi = 2, 2
    while power_at(hi) < power:  # double up, then bisect: the power grows with n
        lo, hi = hi, 2 * hi
        if hi > most:
            return math.inf if power_at(most) < power else float(_bisect(power_at, lo, most, power))
    return float(_bisect(power_at, lo, hi, power))


def _bisect(power_at, lo: int, hi: int, power: float) -> int:
    """The smallest n in [lo, hi] with ``power_at(n) >= power`` (``power_at(hi)`` reaches it)."""
    if power_at(lo) >= power:
        return lo
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if power_at(mid) >= power else (mid, hi)
    return hi


def _key(controller: str) -> str:
    return CONTROLLER_KEYS.get(controller, controller)


def _value(row: Mapping, metric: str) -> float | None:
    v = row.get(metric)
    if row.get("status") != "ok" or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


_PAIRED_KEYS = ("scenario", "a", "b", "metric", "n", "seeds", "mean", "ci_low", "ci_high", "a_at_or_below", "median",
                "p_signed_rank", "seeds_for_power", "differences")


def paired_differences(table: Sequence[Mapping] | str | os.PathLike, a: str, b: str,
                       metric: str = "time_in_system_min", level: float = 0.95) -> list[dict]:
    """Paired comparison of two controllers, by seed, per scenario and grid point.

    Parameters
    ----------
    table : sequence of dict, or path
        A sweep table (:func:`read_table`, :attr:`Sweep.table`) or the path of ``sweep.csv``.
    a, b : str
        Controllers as in the table (``"deepc"``, ``"no_control"``; ``"none"`` is taken for
        ``"no_control"``).
    metric : str
        The metric compared.
    level : float
        Confidence level of the interval.

    Returns
    -------
    list of dict
        Per grid point and scenario: the grid columns, ``scenario``, ``a``, ``b``, ``metric``,
        ``n`` (seeds where both ran and the metric is finite), ``seeds``, ``mean`` (of
        ``a - b``), ``ci_low``, ``ci_high`` (t-based; NaN with fewer than two seeds),
        ``a_at_or_below`` (seeds where ``a <= b``), ``median`` (of ``a - b``) and
        ``p_signed_rank`` (:func:`signed_rank_p`: a seed that jams weighs by its rank, not its size)
        and ``seeds_for_power`` (:func:`seeds_for_power`: the seeds that would find a mean
        difference of this size with 80% power) and ``differences`` (``a - b`` per seed, in the
        order of ``seeds``).

    Raises
    ------
    ValueError
        If the table lacks the metric or either controller.
    """
    if isinstance(table, (str, os.PathLike)):
        table = read_table(table)
    a, b = _key(a), _key(b)
    present = {row["controller"] for row in table}
    for c in (a, b):
        if c not in present:
            raise ValueError(f"no controller {c!r} in the table (it has {', '.join(sorted(present)) or 'no rows'})")
    if table and metric not in table[0]:
        raise ValueError(f"no metric {metric!r} in the table")
    names = grid_columns(table)
    out = []
    for (point, scen), rows in _groups(table).items():
        va = {r["seed"]: _value(r, metric) for r in rows if r["controller"] == a}
        vb = {r["seed"]: _value(r, metric) for r in rows if r["controller"] == b}
        seeds = [s for s in va if s in vb and va[s] is not None and vb[s] is not None]
        diff = [va[s] - vb[s] for s in seeds]
        mean, lo, hi = t_interval(diff, level)
        out.append({**dict(zip(names, point)), "scenario": scen, "a": a, "b": b, "metric": metric, "n": len(seeds),
                    "seeds": seeds, "mean": mean, "ci_low": lo, "ci_high": hi,
                    "a_at_or_below": sum(d <= 0 for d in diff),
                    "median": float(np.median(diff)) if diff else math.nan, "p_signed_rank": signed_rank_p(diff),
                    "seeds_for_power": seeds_for_power(diff, level=level), "differences": diff})
    return out


JAM_UNFINISHED = 50
"""A run *jams* (:func:`jam_days`) when more than this many vehicles are unfinished at its end."""


def jam_days(table: Sequence[Mapping] | str | os.PathLike, a: str, b: str = "no_control",
             unfinished: int = JAM_UNFINISHED) -> list[dict]:
    """The days (seeds) that jam under one controller and not the other, per scenario and grid point.

    On a congested network a few days that jam (vehicles left in the network at the run's end)
    carry a mean over the seeds: which days a controller clears and which it jams itself says more
    than the mean. A run jams when more than ``unfinished`` vehicles are unfinished.

    Parameters
    ----------
    table : sequence of dict, or path
        A sweep table or the path of ``sweep.csv``.
    a, b : str
        Controllers as in the table (``"none"`` is taken for ``"no_control"``).
    unfinished : int
        Vehicles unfinished above which a run jams.

    Returns
    -------
    list of dict
        Per grid point and scenario: the grid columns, ``scenario``, ``a``, ``b``, ``unfinished``
        (the threshold), ``n`` (seeds where both ran), ``seeds``, ``a_jams`` and ``b_jams`` (the seeds each jams), ``cleared``
        (``b`` jams, ``a`` does not), ``made`` (``a`` jams, ``b`` does not) and ``kept`` (both jam).

    Raises
    ------
    ValueError
        If the table lacks either controller or the ``unfinished`` metric, or ``unfinished`` is
        negative.
    """
    if not unfinished >= 0:
        raise ValueError(f"unfinished must be >= 0, got {unfinished!r}")
    if isinstance(table, (str, os.PathLike)):
        table = read_table(table)
    out, names = [], grid_columns(table)
    for p in paired_differences(table, a, b, metric="unfinished"):  # checks the controllers and the metric
        rows = {(r["seed"], r["controller"]): r for r in table if r["scenario"] == p["scenario"]
                and all(r[n] == p[n] for n in names)}
        ja, jb = ([s for s in p["seeds"] if _value(rows[s, c], "unfinished") > unfinished] for c in (p["a"], p["b"]))
        out.append({**{k: v for k, v in p.items() if k not in _PAIRED_KEYS}, "scenario": p["scenario"], "a": p["a"],
                    "b": p["b"], "unfinished": unfinished, "n": p["n"], "seeds": p["seeds"], "a_jams": ja, "b_jams": jb,
                    "cleared": [s for s in jb if s not in ja], "made": [s for s in ja if s not in jb],
                    "kept": [s for s in ja if s in jb]})
    return out


def _where(result: Mapping, keys: Sequence[str]) -> str:
    """``scenario`` and the grid point of a comparison's result (its keys not in ``keys``), as text."""
    point = point_label({k: v for k, v in result.items() if k not in keys})
    return f"{result['scenario']} {point}" if point else result["scenario"]


_JAM_KEYS = ("scenario", "a", "b", "unfinished", "n", "seeds", "a_jams", "b_jams", "cleared", "made", "kept")


def format_jams(results: Sequence[Mapping]) -> str:
    """Lines of :func:`jam_days` results, as text."""
    lines = []
    for j in results:
        where = _where(j, _JAM_KEYS)
        if not j["n"]:
            lines.append(f"  {where}: {j['a']} - {j['b']}: no seed where both ran")
            continue
        if not j["a_jams"] and not j["b_jams"]:
            lines.append(f"  {where}: neither {j['a']} nor {j['b']} jams on {j['n']} seeds")
            continue
        lines.append(f"  {where}: {j['b']} jams {len(j['b_jams'])}/{j['n']} seeds {j['b_jams']}; {j['a']} clears "
                     f"{j['cleared']}, keeps {j['kept']}, makes {j['made']} (more than {j['unfinished']} unfinished)")
    return "\n".join(lines)


def comparisons(controllers: Sequence[str]) -> list[tuple[str, str]]:
    """The standard pairs: every controller against no control, DeePC against every other controller
    (but no control's twin, whose floor is read against no control).

    Parameters
    ----------
    controllers : sequence of str
        Controllers (``CONTROLLERS`` names or table keys).

    Returns
    -------
    list of tuple
        ``(a, b)`` table keys, in the table's column order.
    """
    keys = [k for k in TABLE_ORDER if k in {_key(c) for c in controllers}]
    pairs = [(k, "no_control") for k in keys if k != "no_control"] if "no_control" in keys else []
    if "deepc" in keys:
        pairs += [("deepc", k) for k in keys if k not in ("deepc", "no_control", "no_control_twin")]
    return pairs


def summarize(table: Sequence[Mapping], metrics: Sequence[str] = ("travel_time_min", "time_in_system_min"),
              ) -> list[dict]:
    """Mean, min and max over the seeds, per grid point, scenario, controller and metric.

    Parameters
    ----------
    table : sequence of dict
        A sweep table.
    metrics : sequence of str
        The metrics.

    Returns
    -------
    list of dict
        The grid columns, ``scenario``, ``controller``, ``metric``, ``n``, ``mean``, ``min``,
        ``max``, ``values`` and ``seeds`` (of the ``ok`` rows with a finite value), and
        ``errors`` (rows with status ``error``).
    """
    names = grid_columns(table)
    out = []
    for (point, scen), rows in _groups(table).items():
        for ctrl in [k for k in TABLE_ORDER if k in {r["controller"] for r in rows}]:
            mine = [r for r in rows if r["controller"] == ctrl]
            for m in metrics:
                pairs = [(r["seed"], _value(r, m)) for r in mine if _value(r, m) is not None]
                v = np.array([x for _, x in pairs], float)
                out.append({**dict(zip(names, point)), "scenario": scen, "controller": ctrl, "metric": m,
                            "n": len(v), "mean": float(v.mean()) if v.size else math.nan,
                            "min": float(v.min()) if v.size else math.nan,
                            "max": float(v.max()) if v.size else math.nan, "values": v.tolist(),
                            "seeds": [s for s, _ in pairs], "errors": sum(r["status"] == "error" for r in mine)})
    return out


def format_summary(table: Sequence[Mapping], metrics: Sequence[str] = ("travel_time_min",
                                                                       "time_in_system_min")) -> str:
    """Mean [min..max] over the seeds per controller, per scenario and grid point, as text."""
    names = grid_columns(table)
    lines, head = [], None
    for s in summarize(table, metrics):
        h = (point_label({n: s[n] for n in names}), s["scenario"])
        if h != head:
            head = h
            seeds = sorted({r["seed"] for r in table})
            lines.append(f"{s['scenario']}{' ' + h[0] if h[0] else ''}: mean [min..max] over seeds {seeds}")
        if s["metric"] == metrics[0]:
            lines.append(f"  {s['controller']:11s}")
        cell = f"{s['metric']}={s['mean']:.2f} [{s['min']:.2f}..{s['max']:.2f}]" if s["n"] else f"{s['metric']}=-"
        lines[-1] += f"  {cell}"
        if s["errors"] and s["metric"] == metrics[-1]:
            lines[-1] += f"  ({s['errors']} failed)"
    return "\n".join(lines)


def format_paired(results: Sequence[Mapping], level: float = 0.95) -> str:
    """Lines of :func:`paired_differences` results, as text."""
    lines = []
    for p in results:
        where = _where(p, _PAIRED_KEYS)
        if not p["n"]:
            lines.append(f"  {where}: {p['a']} - {p['b']}: no seed where both ran")
            continue
        ci = (f"{100 * level:.0f}% CI {p['ci_low']:+.2f}..{p['ci_high']:+.2f}" if math.isfinite(p["ci_low"])
              else "no CI with fewer than 2 seeds")
        rank = (f"; median {p['median']:+.2f}, signed-rank p = {p['p_signed_rank']:.3g}"
                if math.isfinite(p.get("p_signed_rank", math.nan)) else "")
        need = p.get("seeds_for_power", math.nan)
        if not math.isnan(need):
            rank += (f"; 80% power at this size: {need:.0f} seeds" if math.isfinite(need)
                     else "; no count of seeds finds a difference this small")
        lines.append(f"  {where}: {p['a']} - {p['b']}: {p['metric']} {p['mean']:+.2f} ({ci}); "
                     f"{p['a']} <= {p['b']} in {p['a_at_or_below']}/{p['n']} seeds{rank}")
    return "\n".join(lines)
