"""The figure of a sweep: every seed's paired difference, beside its mean, interval and median.

Chaotic congested runs spread so wide that a mean and its interval hide what happened: one seed
that jams can carry the mean. :func:`plot_paired` draws the per-seed differences of the standard
comparisons (:func:`~toolbox.studies.sweep_table.comparisons`) as points, one panel per scenario
and grid point, so that a reader sees the spread and the outliers before the summary.
``deepc-traffic sweep`` writes it as ``DIR/paired.png``.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .report import _atomic_save
from .sweep_table import _PAIRED_KEYS, comparisons, paired_differences, point_label

__all__ = ["plot_paired", "FIGURE"]

FIGURE = "paired.png"
"""File name of the figure in a sweep's folder."""


def plot_paired(table: Sequence[Mapping], path, metric: str = "time_in_system_min", level: float = 0.95):
    """Draw the per-seed paired differences of a sweep table (PNG, written atomically).

    Parameters
    ----------
    table : sequence of dict
        A sweep table (:func:`~toolbox.studies.sweep_table.read_table`).
    path : str or os.PathLike
        The PNG file.
    metric : str
        The metric compared.
    level : float
        Confidence level of the intervals drawn.

    Returns
    -------
    pathlib.Path or None
        The file written; None when the table has no pair of controllers to compare (nothing is
        written then).

    Raises
    ------
    ValueError
        If the table lacks the metric (:func:`~toolbox.studies.sweep_table.paired_differences`).
    """
    pairs = comparisons({row["controller"] for row in table})
    panels: dict = {}
    for a, b in pairs:
        for p in paired_differences(table, a, b, metric, level):
            point = point_label({k: v for k, v in p.items() if k not in _PAIRED_KEYS})
            panels.setdefault((point, p["scenario"]), []).append(p)
    if not any(p["n"] for ps in panels.values() for p in ps):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(panels)
    cols = min(len(keys), 3)
    rows = math.ceil(len(keys) / cols)
    width = max(len(ps) for ps in panels.values())
    fig, axes = plt.subplots(rows, cols, figsize=(max(4.0, 1.4 * width + 1.5) * cols, 3.8 * rows), squeeze=False)
    rng = np.random.default_rng(0)  # the points' horizontal jitter only
    for ax, key in zip(axes.flat, keys):
        ps = panels[key]
        for x, p in enumerate(ps):
            d = np.asarray(p["differences"], float)
            if d.size:
                ax.scatter(x + rng.uniform(-0.12, 0.12, d.size), d, s=14, color="tab:blue", alpha=0.6, zorder=2)
                ax.plot([x - 0.25, x + 0.25], [p["median"]] * 2, color="tab:orange", lw=2, zorder=3,
                        label="median" if x == 0 else None)
            if math.isfinite(p["ci_low"]):
                ax.errorbar(x + 0.3, p["mean"], yerr=[[p["mean"] - p["ci_low"]], [p["ci_high"] - p["mean"]]],
                            fmt="o", color="k", capsize=3, zorder=3,
                            label=f"mean, {100 * level:.0f}% CI" if x == 0 else None)
        ax.axhline(0.0, color="grey", lw=1, ls="--", zorder=1)
        ax.set_xticks(range(len(ps)))
        ax.set_xticklabels([f"{p['a']} - {p['b']}\n(n = {p['n']})" for p in ps], fontsize=8)
        ax.set_title(f"{key[1]} {key[0]}".strip(), fontsize=10)
        ax.set_ylabel(f"{metric}, a - b")
        ax.grid(alpha=0.3, axis="y")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    # two lines: one panel's width holds neither half of the title alone on one line
    fig.suptitle("paired by seed, each point one seed\n(below zero: a better)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    _atomic_save(fig, path)
    plt.close(fig)
    return path
