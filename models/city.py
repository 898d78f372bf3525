"""A real city as a two-region plant: a centre and its surroundings, for the city-scale case study.

The paper's second case study is a city (Zurich). Its set-up, made generic here for any
SUMO network (:func:`city_network`) and given for the Bad Hersfeld network shipped in
``../shared/networks/bad-hersfeld`` (:func:`bad_hersfeld`):

* **Roads**: the edges open to passenger cars, restricted to the largest set in which every
  edge can reach every other (the strongly connected component of the centre), so that
  every trip can be routed.
* **Regions**: ``inner`` and ``outer``. With ``inner_region="hull"`` (the default), the inner
  region is the area enclosed by the controlled lights (the roads whose midpoint lies in
  their convex hull), so the lights on the hull become gates with approaches from both
  regions, as the lattice's 8 boundary lights are. With ``"circle"`` it is the roads within
  ``radius`` of the centre. The centre defaults to the median position of the network's
  signalised junctions (the city centre, where most lights are).
* **Controlled lights**: the traffic lights within ``radius + light_margin`` of the centre
  whose program in the network file has at least two green stages (a light with one stage,
  e.g. a pedestrian crossing, has no split to set; sumolib reads no program for some
  lights, which are left out too).
* **Cycle**: one duty cycle for every controlled light (``meta["cycle"]``, 90 s: the cycle
  of every program in the Bad Hersfeld file): the plant samples once per cycle.
* **Demand**: as on the lattice, from every outer road to a random inner road, with a
  triangular profile (:class:`models.demand.TriangularDemand`).

Not done yet (the next steps of the case study): a calibration of the demand against measured
counts, and the DeePC / MPC comparison on this network.
"""
from __future__ import annotations

import logging
from collections import deque
from pathlib import Path

import numpy as np

from .demand import TriangularDemand
from .networks import Network
from .sumo_tls import classify_phases

__all__ = ["city_network", "bad_hersfeld", "city_demand", "city_plant", "gate_lights", "plot_regions",
           "BAD_HERSFELD_NET", "CITY_PEAK"]

logger = logging.getLogger(__name__)

BAD_HERSFELD_NET = Path(__file__).resolve().parents[1].parent / "shared" / "networks" / "bad-hersfeld" / \
    "osm_edited.net.xml.gz"
"""Where the Bad Hersfeld network is read in place (``../shared/networks/bad-hersfeld``)."""

CITY_PEAK = {"uncongested": 10000.0, "congested": 40000.0}
"""Network-wide peak demand (veh/h) of the two Bad Hersfeld scenarios (not calibrated: measured,
no control, seed 0: about 1,100 trips at 5.8 min, and 4,500 trips at 15.1 min with 38 teleports)."""


def _reach(start, step) -> set:
    """Edges reachable from ``start`` by following ``step(edge) -> iterable of edges``."""
    seen, todo = {start}, deque([start])
    while todo:
        for nxt in step(todo.popleft()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def _midpoint(edge) -> np.ndarray:
    return 0.5 * (np.asarray(edge.getFromNode().getCoord()) + np.asarray(edge.getToNode().getCoord()))


def _light_position(tls) -> np.ndarray | None:
    pts = [conn[0].getEdge().getToNode().getCoord() for conn in tls.getConnections()]
    return np.mean(pts, axis=0) if pts else None


def _green_stages(tls) -> int | None:
    """Green stages of a light's first program in the file (None when the file has none)."""
    progs = list(tls.getPrograms().values())
    if not progs:
        return None
    fixed, stage = classify_phases([ph.state for ph in progs[0].getPhases()])
    return len(set(stage[~fixed].tolist()))


def city_network(net_file, radius: float = 1000.0, centre=None, light_margin: float = 100.0,
                 cycle: float = 90.0, inner_region: str = "hull", name: str | None = None) -> Network:
    """A two-region :class:`~models.networks.Network` of a real city (see the module docstring).

    Parameters
    ----------
    net_file : str or pathlib.Path
        SUMO ``.net.xml`` or ``.net.xml.gz`` file.
    radius : float
        Lights within ``radius + light_margin`` of the centre are controlled; with
        ``inner_region="circle"``, also the radius (m) of the inner region.
    centre : array_like, optional
        ``(x, y)`` of the centre in network coordinates (m); default the median position of
        the signalised junctions.
    light_margin : float
        Lights up to ``radius + light_margin`` from the centre are controlled.
    cycle : float
        Duty cycle (s) every controlled light is re-timed to.
    inner_region : {"hull", "circle"}
        The inner region: the convex hull of the controlled lights, or the circle of ``radius``.
    name : str, optional
        Label; default the file's stem.

    Returns
    -------
    Network
        Regions ``inner`` and ``outer`` (in that order) and the controlled lights; ``meta``
        records the centre, radius, cycle and counts.

    Raises
    ------
    FileNotFoundError
        If the network file is missing.
    ValueError
        For a non-positive radius or cycle, an unknown ``inner_region``, or when a region or
        the set of controlled lights would be empty (the hull needs three lights not on a line).
    """
    import sumolib

    path = Path(net_file)
    if not path.is_file():
        raise FileNotFoundError(f"SUMO network file not found: {path}")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
    if not (np.isfinite(cycle) and cycle > 0):
        raise ValueError(f"cycle must be a positive number of seconds, got {cycle!r}")
    if not (np.isfinite(light_margin) and light_margin >= 0):
        raise ValueError(f"light_margin must be a non-negative number of metres, got {light_margin!r}")
    if inner_region not in ("hull", "circle"):
        raise ValueError(f"inner_region must be 'hull' or 'circle', got {inner_region!r}")
    net = sumolib.net.readNet(str(path), withPrograms=True)
    lights = [(t, _light_position(t)) for t in net.getTrafficLights()]
    lights = [(t, pos) for t, pos in lights if pos is not None]
    if centre is None:
        if not lights:
            raise ValueError(f"{path.name} has no traffic lights: give the centre explicitly")
        centre = np.median([pos for _, pos in lights], axis=0)
    centre = np.asarray(centre, dtype=float).reshape(2)
    cars = {e.getID(): e for e in net.getEdges() if e.getFunction() != "internal" and e.allows("passenger")}
    if not cars:
        raise ValueError(f"{path.name} has no edges open to passenger cars")

    def forward(e):
        return (o for o in e.getOutgoing() if o.getID() in cars)

    def backward(e):
        return (i for i in e.getIncoming() if i.getID() in cars)

    # the strongly connected component of the edge nearest the centre (forward and backward reachable)
    mid = {i: _midpoint(e) for i, e in cars.items()}
    by_distance = sorted(cars.values(), key=lambda e: float(np.linalg.norm(mid[e.getID()] - centre)))
    component = set()
    for seed in by_distance[:50]:
        component = _reach(seed, forward) & _reach(seed, backward)
        if len(component) > 0.5 * len(cars):
            break
    ids = sorted(e.getID() for e in component)
    controlled = sorted(t.getID() for t, pos in lights
                        if np.linalg.norm(pos - centre) <= radius + light_margin and (_green_stages(t) or 0) >= 2)
    if not controlled:
        raise ValueError(f"no traffic light within {radius + light_margin} m of the centre {centre.tolist()}")
    mids = np.array([mid[e] for e in ids])
    if inner_region == "circle":
        inside = np.linalg.norm(mids - centre, axis=1) <= radius
    else:
        from scipy.spatial import ConvexHull, Delaunay, QhullError

        pts = np.array([pos for t, pos in lights if t.getID() in controlled])
        try:
            if len(pts) < 3:
                raise ValueError
            inside = Delaunay(pts[ConvexHull(pts).vertices]).find_simplex(mids) >= 0
        except (QhullError, ValueError):
            raise ValueError(f"the {len(pts)} controlled light(s) enclose no area (the hull needs three not on a "
                             f"line): raise radius or use inner_region='circle'") from None
    inner = [e for e, i in zip(ids, inside) if i]
    outer = [e for e, i in zip(ids, inside) if not i]
    if not inner or not outer:
        what = f"radius {radius} m" if inner_region == "circle" else "the lights' hull"
        raise ValueError(f"{what} leaves the {'inner' if not inner else 'outer'} region empty")
    meta = {"centre": centre.tolist(), "radius": float(radius), "cycle": float(cycle), "light_margin": float(light_margin),
            "inner_region": inner_region,
            "car_edges": len(cars), "connected_edges": len(ids), "source": str(path)}
    logger.info("%s: %d of %d car edges connected, %d inner, %d outer, %d controlled lights", path.name, len(ids),
                len(cars), len(inner), len(outer), len(controlled))
    return Network.from_files(path, {"inner": inner, "outer": outer}, controlled,
                              name=name or path.name.split(".")[0], meta=meta)


def bad_hersfeld(net_file=None, radius: float = 1000.0, **kwargs) -> Network:
    """The Bad Hersfeld network (read in place) as a centre and its surroundings.

    Parameters
    ----------
    net_file : str or pathlib.Path, optional
        Default :data:`BAD_HERSFELD_NET`.
    radius : float
        Radius (m) of the inner region.
    **kwargs
        Passed to :func:`city_network` (``centre``, ``light_margin``, ``cycle``, ``name``).

    Returns
    -------
    Network
    """
    return city_network(BAD_HERSFELD_NET if net_file is None else net_file, radius=radius,
                        name=kwargs.pop("name", "bad-hersfeld"), **kwargs)


def city_demand(network: Network, peak_total: float, base: float = 800.0, peak_time: float = 1800.0,
                duration: float = 3600.0) -> TriangularDemand:
    """Triangular inbound demand (outer roads to inner roads) with a network-wide peak.

    Parameters
    ----------
    network : Network
        A network from :func:`city_network` (regions ``inner``, ``outer``).
    peak_total : float
        Network-wide peak flow (veh/h), spread evenly over the outer roads.
    base, peak_time, duration : float
        Triangle base (s), time of the peak (s) and demand horizon (s).

    Returns
    -------
    TriangularDemand
    """
    if list(network.regions) != ["inner", "outer"]:
        raise ValueError(f"expected regions ['inner', 'outer'], got {list(network.regions)}")
    if not (np.isfinite(peak_total) and peak_total > 0):
        raise ValueError(f"peak_total must be a positive flow (veh/h), got {peak_total!r}")
    n = len(network.regions["outer"])
    return TriangularDemand(peak_total / n, base=base, peak_time=peak_time, duration=duration, n_origins=n,
                            origin=1, destination=0, n_regions=2, name=f"{network.name} inbound")


def city_plant(scenario: str = "uncongested", seed: int = 0, network: Network | None = None,
               peak_total: float | None = None, lambda_min: float = 0.05, lambda_max: float = 0.95, **kwargs):
    """A SUMO plant of the city (default Bad Hersfeld) with the inbound demand of a scenario.

    Parameters
    ----------
    scenario : {"uncongested", "congested"}
        Demand preset (:data:`CITY_PEAK`), unless ``peak_total`` is given.
    seed : int
        Seed of the trips and of SUMO.
    network : Network, optional
        Default :func:`bad_hersfeld` with its defaults.
    peak_total : float, optional
        Network-wide peak flow (veh/h), overriding the preset.
    lambda_min, lambda_max : float
        Bounds of the green ratios; wider than the lattice's 0.1-0.9 because some programs of
        the real network give one stage 94% of the green.
    **kwargs
        Passed to :class:`models.sumo.SumoPlant` (``cap``, ``sensor_failures``, ``out_dir``...).

    Returns
    -------
    models.sumo.SumoPlant
    """
    from .sumo import SumoPlant

    if peak_total is None:
        if scenario not in CITY_PEAK:
            raise ValueError(f"scenario must be one of {sorted(CITY_PEAK)}, got {scenario!r}")
        peak_total = CITY_PEAK[scenario]
    network = bad_hersfeld() if network is None else network
    return SumoPlant(network, city_demand(network, peak_total), seed=seed, lambda_min=lambda_min,
                     lambda_max=lambda_max, **kwargs)


def gate_lights(network: Network) -> tuple:
    """Split the controlled lights into gates (approaches from both regions) and the others.

    Parameters
    ----------
    network : Network
        A network with regions (e.g. from :func:`city_network`).

    Returns
    -------
    tuple of (list of str, list of str)
        ``(gates, others)``, each in the order of ``network.controlled_lights``. At a gate,
        the plant's ratio is the share of the stage serving the approach from the other
        region (``lambda_stage="inflow"`` of :class:`models.sumo.SumoPlant`).
    """
    region_of = network.region_of()
    tls = {t.getID(): t for t in network.net.getTrafficLights()}
    gates, others = [], []
    for lid in network.controlled_lights:
        regions = {region_of.get(conn[0].getEdge().getID()) for conn in tls[lid].getConnections()} - {None}
        (gates if len(regions) > 1 else others).append(lid)
    return gates, others


def plot_regions(network: Network, path) -> Path:
    """Draw the roads coloured by region, the controlled lights and the inner radius (PNG).

    Parameters
    ----------
    network : Network
        A network from :func:`city_network`.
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
    tls = {t.getID(): t for t in net.getTrafficLights()}
    pts = np.array([_light_position(tls[t]) for t in network.controlled_lights])
    ax.plot(pts[:, 0], pts[:, 1], "ko", ms=4, label=f"controlled lights ({len(pts)})")
    if network.meta.get("inner_region") == "circle":
        ax.add_patch(plt.Circle(network.meta["centre"], network.meta["radius"], fill=False, ls="--", color="k", lw=0.8))
    elif len(pts) >= 3:
        from scipy.spatial import ConvexHull

        ring = pts[ConvexHull(pts).vertices]
        ax.add_patch(plt.Polygon(ring, closed=True, fill=False, ls="--", color="k", lw=0.8))
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{network.name}: regions and controlled lights (dashed: the inner region's edge)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)
    return path
