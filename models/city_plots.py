"""The region map of a city (PNG): its roads coloured by region, and its lights by kind.

:func:`plot_regions` draws what :func:`region_map_lights` lists: the gates, the interior lights
and the lights the plant leaves on their own programs, over the roads of each region of a
network from :func:`models.city.city_network` or :func:`models.city.scenario_network`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .city import _light_position
from .networks import Network

__all__ = ["plot_regions", "region_map_lights"]


def region_map_lights(network: Network) -> dict:
    """The lights of a region map, by kind: what :func:`plot_regions` draws.

    Parameters
    ----------
    network : Network
        A network from :func:`city_network` or :func:`scenario_network`.

    Returns
    -------
    dict
        ``{label: (k, 2) positions}``, in drawing order: ``"gates"`` and ``"interior lights"``
        (or ``"controlled lights"`` when the network names no gates), and ``"other lights"``:
        the network's lights the plant does not control, which run their own programs. Empty
        kinds are left out.
    """
    tls = {t.getID(): t for t in network.net.getTrafficLights()}
    gates = set(network.meta.get("gates", ()))
    groups = {"gates": [], "interior lights": []} if gates else {"controlled lights": []}
    controlled = set(network.controlled_lights)
    for lid in network.controlled_lights:
        groups["gates" if lid in gates else "interior lights" if gates else "controlled lights"].append(lid)
    groups["other lights"] = sorted(lid for lid in tls if lid not in controlled)
    out = {}
    for label, ids in groups.items():
        pts = [p for p in (_light_position(tls[lid]) for lid in ids if lid in tls) if p is not None]
        if pts:
            out[label] = np.array(pts, dtype=float).reshape(-1, 2)
    return out


def plot_regions(network: Network, path) -> Path:
    """Draw the roads coloured by region, the lights (gates, interior, not controlled) and the inner region's edge (PNG).

    Parameters
    ----------
    network : Network
        A network from :func:`city_network` or :func:`scenario_network`.
    path : str or pathlib.Path
        Output PNG (written atomically).

    Returns
    -------
    pathlib.Path
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from identification.atomic import atomic_path

    net = network.net
    fig, ax = plt.subplots(figsize=(8, 6))
    for region, colour in zip(network.regions, ("tab:green", "tab:purple", "tab:orange", "tab:blue")):
        segs = [net.getEdge(e).getShape() for e in network.regions[region]]
        ax.add_collection(LineCollection(segs, colors=colour, linewidths=0.6, label=f"{region} ({len(segs)} roads)"))
    lights = region_map_lights(network)
    styles = {"gates": dict(marker="s", color="r", ms=5), "interior lights": dict(marker="o", color="k", ms=4),
              "controlled lights": dict(marker="o", color="k", ms=4),
              "other lights": dict(marker="x", color="0.5", ms=4)}
    for label, xy in lights.items():
        text = f"{label} ({len(xy)}{', own programs' if label == 'other lights' else ''})"
        ax.plot(xy[:, 0], xy[:, 1], ls="none", label=text, **styles[label])
    pts = np.concatenate([xy for label, xy in lights.items() if label != "other lights"] or [np.zeros((0, 2))])
    kind = network.meta.get("inner_region")
    if kind in ("circle", "density"):
        ax.add_patch(plt.Circle(network.meta["centre"], network.meta["radius"], fill=False, ls="--", color="k", lw=0.8))
    elif kind == "polygon":
        ax.add_patch(plt.Polygon(np.asarray(network.meta["polygon"]), closed=True, fill=False, ls="--", color="k",
                                 lw=0.8))
    elif kind == "edges":
        pass  # an edge list has no outline: the colours show it
    elif len(pts) >= 3:
        from scipy.spatial import ConvexHull

        ring = pts[ConvexHull(pts).vertices]
        ax.add_patch(plt.Polygon(ring, closed=True, fill=False, ls="--", color="k", lw=0.8))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{network.name}: regions and lights (dashed: the inner region's edge)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
