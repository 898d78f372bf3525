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
* **Cycle**: the plant's duty cycle (``meta["cycle"]``, 90 s: the cycle of every program in
  the Bad Hersfeld file): the plant samples once per cycle. A light whose program runs
  another cycle keeps its own and is re-timed in phase.
* **Demand**: as on the lattice, from every outer road to a random inner road, with a
  triangular profile (:class:`models.demand.TriangularDemand`).

**Any city as its user has it** (:func:`scenario_network`, :func:`scenario_plant`): a SUMO
scenario (:class:`models.scenario.SumoScenario`, e.g. from its ``.sumocfg``) run with its own
routes and light programs:

* **Roads**: every edge open to passenger cars, and every edge a route of the scenario uses
  (so the roads where its trips start and end are kept, in a region).
* **Inner region**, automatic (``inner=None``): the loaded centre. A short no-control run of
  the scenario (``probe`` seconds from its begin, a ``sumo`` subprocess, its traffic model) gives each
  road's vehicle-km; the densest area is the road whose surroundings (midpoints within
  ``kernel`` times the network's diagonal) carry the most vehicle-km; the inner region is the
  disc around it, as small as possible, holding ``share`` of the network's vehicle-km (every
  road whose midpoint is in the disc). It adapts to the network's size and to its load.
  Override with ``inner=``: a list of edge ids, a file of edge ids (one per line, ``#``
  comments), or a polygon in network coordinates (a ``.poly.xml`` / ``.xml`` file's first
  ``<poly shape>``, a text file of ``x,y`` pairs, or an ``(n, 2)`` array): the roads whose
  midpoint lies inside.
* **Controlled lights**: the lights touching the inner region (a controlled link into or out
  of one of its roads) whose program as loaded (the additional files' last ``tlLogic``, else
  the net's) has two green stages or more; lights sumolib reads no program for are kept and
  classified from SUMO's running program at reset. Lights further out run as they are.
  **Gates** are those with a link from a road outside the inner region onto one inside it
  (:func:`gate_lights` with ``inner="inner"``); the others are **interior**. An inner region
  without gates is an error.
* **Cycles**: each light keeps its own (the plant re-times it on its own cycle; its sampling
  time is the longest one by default, see :mod:`models.sumo`).
* **Demand**: the scenario's routes; the plant's exogenous input is the flow into each
  region, ``d_into_inner`` for the centre.

Not done yet (the next steps of the case study): a calibration of the demand against measured
counts, and the DeePC / MPC comparison on this network.
"""
from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Sequence

import numpy as np

from .demand import TriangularDemand
from .networks import Network
from .sumo_tls import classify_phases

__all__ = ["city_network", "bad_hersfeld", "city_demand", "city_plant", "gate_lights", "gate_roads",
           "scenario_network", "scenario_plant", "read_inner", "road_load", "BAD_HERSFELD_NET", "CITY_PEAK"]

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
                 cycle: float = 90.0, inner_region: str = "hull", name: str | None = None,
                 outer_radius: float | None = None) -> Network:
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
        The plant's duty cycle (s): it samples and holds the green ratios once per cycle. A
        light whose program runs another cycle keeps its own (:class:`models.sumo.SumoPlant`).
    inner_region : {"hull", "circle"}
        The inner region: the convex hull of the controlled lights, or the circle of ``radius``.
    name : str, optional
        Label; default the file's stem.
    outer_radius : float, optional
        A third region: the roads outside the inner region whose midpoint is farther than
        ``outer_radius`` (m) from the centre form the region ``periphery``, the nearer ones
        ``outer`` (the ring where the demand starts, :func:`city_demand`). None: no periphery.

    Returns
    -------
    Network
        Regions ``inner`` and ``outer`` (and ``periphery``), in that order, and the controlled
        lights; ``meta`` records the centre, radius, cycle and counts.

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
    if outer_radius is not None and not (np.isfinite(outer_radius) and outer_radius > 0):
        raise ValueError(f"outer_radius must be a positive number of metres or None, got {outer_radius!r}")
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
    regions = {"inner": inner, "outer": outer}
    if outer_radius is not None:
        far = {e for e in outer if np.linalg.norm(mid[e] - centre) > outer_radius}
        regions = {"inner": inner, "outer": [e for e in outer if e not in far],
                   "periphery": [e for e in outer if e in far]}
        empty = [r for r, edges in regions.items() if not edges]
        if empty:
            raise ValueError(f"outer_radius={outer_radius} m leaves the region {empty[0]} empty")
    meta = {"centre": centre.tolist(), "radius": float(radius), "cycle": float(cycle), "light_margin": float(light_margin),
            "inner_region": inner_region, "outer_radius": None if outer_radius is None else float(outer_radius),
            "car_edges": len(cars), "connected_edges": len(ids), "source": str(path)}
    logger.info("%s: %d of %d car edges connected, %s, %d controlled lights", path.name, len(ids), len(cars),
                ", ".join(f"{len(v)} {k}" for k, v in regions.items()), len(controlled))
    return Network.from_files(path, regions, controlled,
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
        A network from :func:`city_network` (regions ``inner``, ``outer``, and possibly
        ``periphery``, where no trip starts).
    peak_total : float
        Network-wide peak flow (veh/h), spread evenly over the outer roads.
    base, peak_time, duration : float
        Triangle base (s), time of the peak (s) and demand horizon (s).

    Returns
    -------
    TriangularDemand
    """
    if list(network.regions)[:2] != ["inner", "outer"] or list(network.regions)[2:] not in ([], ["periphery"]):
        raise ValueError(f"expected regions ['inner', 'outer'] (and 'periphery'), got {list(network.regions)}")
    if not (np.isfinite(peak_total) and peak_total > 0):
        raise ValueError(f"peak_total must be a positive flow (veh/h), got {peak_total!r}")
    n = len(network.regions["outer"])
    return TriangularDemand(peak_total / n, base=base, peak_time=peak_time, duration=duration, n_origins=n,
                            origin=1, destination=0, n_regions=len(network.regions), name=f"{network.name} inbound")


def city_plant(scenario: str = "uncongested", seed: int = 0, network: Network | None = None,
               peak_total: float | None = None, lambda_min: float = 0.05, lambda_max: float = 0.95,
               demand_base: float = 800.0, **kwargs):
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
    demand_base : float
        Base (s) of the demand's triangle (:func:`city_demand`).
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
    return SumoPlant(network, city_demand(network, peak_total, base=demand_base), seed=seed, lambda_min=lambda_min,
                     lambda_max=lambda_max, **kwargs)


def gate_lights(network: Network, inner: str | None = None) -> tuple:
    """Split the controlled lights into gates and the others.

    Parameters
    ----------
    network : Network
        A network with regions (e.g. from :func:`city_network`).
    inner : str, optional
        None (the generated-demand city): a gate has approaches from two regions or more.
        A region name (the scenario networks: ``"inner"``): a gate has a controlled link from
        a road outside that region (in another region or in none) onto a road of it.

    Returns
    -------
    tuple of (list of str, list of str)
        ``(gates, others)``, each in the order of ``network.controlled_lights``. At a gate,
        the plant's ratio is the share of the stage letting the most into the inner region, net
        of what it lets out (``lambda_stage="inflow"`` of :class:`models.sumo.SumoPlant`,
        :func:`models.sumo_tls.read_plan`).
    """
    region_of = network.region_of()
    tls = {t.getID(): t for t in network.net.getTrafficLights()}
    gates, others = [], []
    for lid in network.controlled_lights:
        conns = tls[lid].getConnections()
        if inner is None:
            regions = {region_of.get(conn[0].getEdge().getID()) for conn in conns} - {None}
            is_gate = len(regions) > 1
        else:
            is_gate = any(region_of.get(c[1].getEdge().getID()) == inner and
                          region_of.get(c[0].getEdge().getID()) != inner for c in conns)
        (gates if is_gate else others).append(lid)
    return gates, others


def gate_roads(network: Network, gates, inner: str = "inner") -> dict:
    """The roads of the ``inner`` region on each gate's controlled links, for its net inflow.

    The net flow into the region over a gate is what enters the region's roads its links lead
    onto minus what leaves the region's roads its links come from (SUMO's ``entered`` and
    ``left`` of ``edgeData``: :meth:`models.sumo.SumoPlant.road_data`); movements from the region
    back into it cancel.

    Parameters
    ----------
    network : Network
        A network with regions.
    gates : sequence of str
        Light ids (e.g. the first list of :func:`gate_lights`).
    inner : str
        The protected region.

    Returns
    -------
    dict
        Light id -> ``(onto, off)``: the region's roads its links lead onto and those they leave,
        each a sorted list of road ids.

    Raises
    ------
    ValueError
        If ``inner`` is not a region of the network or a light is not one of its lights.
    """
    if inner not in network.region_names:
        raise ValueError(f"{inner!r} is not a region of the network (regions: {list(network.region_names)})")
    region_of = network.region_of()
    tls = {t.getID(): t for t in network.net.getTrafficLights()}
    out = {}
    for lid in gates:
        if lid not in tls:
            raise ValueError(f"{lid!r} is not a traffic light of the network")
        onto, off = set(), set()
        for conn in tls[lid].getConnections():
            src, dst = conn[0].getEdge().getID(), conn[1].getEdge().getID()
            if region_of.get(dst) == inner:
                onto.add(dst)
            if region_of.get(src) == inner:
                off.add(src)
        out[lid] = (sorted(onto), sorted(off))
    return out


def _loaded_stages(programs: dict, lid: str) -> int | None:
    """Green stages of a light's program as loaded (None when no program is read for it)."""
    entry = programs.get(lid)
    if not entry or entry["loaded"] is None:
        return None
    fixed, stage = classify_phases(entry["programs"][entry["loaded"]]["states"])
    return len(set(stage[~fixed].tolist()))


def read_inner(inner, net, roads: Sequence[str]) -> tuple:
    """The roads of an inner-region override: edge ids, or the roads inside a polygon.

    Parameters
    ----------
    inner : str, pathlib.Path, sequence of str or array_like
        A file of edge ids (one per line; blank lines and ``#`` comments skipped), a polygon
        file (``.xml``: the first ``<poly shape="x,y x,y ...">``; text: one ``x,y`` or
        ``x y`` pair per line), a sequence of edge ids, or an ``(n, 2)`` array of polygon
        vertices (network coordinates, m).
    net : sumolib.net.Net
        The network.
    roads : sequence of str
        The region roads (the polygon selects among them by midpoint).

    Returns
    -------
    tuple of (list of str, numpy.ndarray or None)
        The inner roads and the polygon (None for edge ids).

    Raises
    ------
    FileNotFoundError
        If the file is missing.
    ValueError
        If edge ids are not in the network, the polygon has fewer than 3 vertices, or the
        file cannot be read.
    """
    poly, ids = None, None
    if isinstance(inner, (str, Path)):
        path = Path(inner)
        if not path.is_file():
            raise FileNotFoundError(f"inner-region file not found: {path}")
        if path.suffix == ".xml" or path.name.endswith(".poly.xml"):
            import xml.etree.ElementTree as ET

            try:
                el = next(ET.parse(str(path)).getroot().iter("poly"), None)
            except ET.ParseError as exc:
                raise ValueError(f"cannot read polygon file {path}: {exc}") from exc
            if el is None or not el.get("shape"):
                raise ValueError(f"polygon file {path} holds no <poly shape=...>")
            poly = np.array([[float(v) for v in pt.split(",")[:2]] for pt in el.get("shape").split()])
        else:
            lines = [ln.split("#", 1)[0].strip() for ln in path.read_text(encoding="utf-8").splitlines()]
            lines = [ln for ln in lines if ln]
            pairs = []
            for ln in lines:
                parts = ln.replace(",", " ").split()
                try:
                    pairs.append([float(parts[0]), float(parts[1])] if len(parts) == 2 else None)
                except ValueError:
                    pairs.append(None)
            if lines and all(p is not None for p in pairs):
                poly = np.array(pairs)
            else:
                ids = lines
    else:
        arr = np.asarray(inner, dtype=object)
        if arr.ndim == 2 and arr.shape[1] == 2 and not isinstance(arr.flat[0], str):
            poly = np.asarray(inner, dtype=float)
        else:
            ids = [str(e) for e in inner]
    if poly is not None:
        from matplotlib.path import Path as MplPath

        if len(poly) < 3:
            raise ValueError(f"an inner-region polygon needs 3 vertices or more, got {len(poly)}")
        mids = np.array([_midpoint(net.getEdge(e)) for e in roads])
        inside = MplPath(poly).contains_points(mids)
        return [e for e, i in zip(roads, inside) if i], poly
    unknown = [e for e in ids if not net.hasEdge(e)]
    if unknown:
        raise ValueError(f"the inner region names {len(unknown)} edge(s) not in the network: "
                         f"{', '.join(unknown[:10])}{' ...' if len(unknown) > 10 else ''}")
    return list(dict.fromkeys(ids)), None


def road_load(scenario, duration: float = 1800.0, seed: int = 0) -> dict:
    """Vehicle-km of every road in a short no-control run of a scenario (a ``sumo`` subprocess, its traffic model).

    Parameters
    ----------
    scenario : models.scenario.SumoScenario
        The scenario, run as the plant runs it (:func:`models.sumo_run.scenario_command`).
    duration : float
        Seconds simulated from the scenario's begin (at most to its end).
    seed : int
        SUMO ``--seed``.

    Returns
    -------
    dict
        Edge id -> vehicle-km (the ``edgeData`` ``distance``, km) over the run.

    Raises
    ------
    RuntimeError
        If SUMO fails (its log tail is included).
    """
    import xml.etree.ElementTree as ET

    from .networks import run_tool
    from .sumo_run import make_temp_run_dir, remove_temp_run_dir, scenario_command

    end = scenario.begin + float(duration)
    if scenario.end is not None:
        end = min(end, scenario.end)
    run_dir = make_temp_run_dir("roadload-")
    try:
        cmd, out = scenario_command(scenario, run_dir, period=end - scenario.begin, seed=seed,
                                    step_length=scenario.step_length or 1.0, time_to_teleport=300.0, mode="traci")
        if "--end" in cmd:
            cmd[cmd.index("--end") + 1] = f"{end:g}"
        else:
            cmd += ["--end", f"{end:g}"]
        run_tool(cmd, f"SUMO in the no-control run of {scenario.name}", log=run_dir / "sumo.log", output=out)
        load = {}
        for _, el in ET.iterparse(str(out), events=("end",)):
            if el.tag == "edge":
                load[el.get("id")] = load.get(el.get("id"), 0.0) + float(el.get("distance", 0.0)) / 1000.0
        return load
    finally:
        remove_temp_run_dir(run_dir)


def _densest_disc(mids: np.ndarray, load: np.ndarray, share: float, kernel: float) -> tuple:
    """Centre and radius of the smallest disc around the densest area holding ``share`` of the load."""
    diag = float(np.linalg.norm(mids.max(axis=0) - mids.min(axis=0))) or 1.0
    r0 = kernel * diag
    score = np.zeros(len(mids))
    for a in range(0, len(mids), 512):  # chunked: vehicle-km within r0 of each road
        d = np.linalg.norm(mids[a:a + 512, None, :] - mids[None, :, :], axis=2)
        score[a:a + 512] = (d <= r0).astype(float) @ load
    centre = mids[int(np.argmax(score))]
    dist = np.linalg.norm(mids - centre, axis=1)
    order = np.argsort(dist, kind="stable")
    cum = np.cumsum(load[order])
    k = int(np.searchsorted(cum, share * cum[-1] - 1e-12))
    return centre, float(dist[order[min(k, len(order) - 1)]])


def scenario_network(scenario, inner=None, share: float = 0.4, probe: float = 1800.0, kernel: float = 0.1,
                     seed: int = 0, name: str | None = None, load: dict | None = None) -> Network:
    """The two-region network (``inner``, ``outer``) of a user's scenario (see the module docstring).

    Parameters
    ----------
    scenario : models.scenario.SumoScenario or str or pathlib.Path
        The scenario, or its ``.sumocfg``.
    inner : optional
        Override of the automatic inner region: edge ids, a file of them, or a polygon
        (:func:`read_inner`).
    share : float
        Automatic region: the share of the network's vehicle-km the inner disc holds, in (0, 1).
    probe : float
        Automatic region: seconds of the no-control run (:func:`road_load`).
    kernel : float
        Automatic region: radius of the neighbourhood that finds the densest area, as a share
        of the network's diagonal.
    seed : int
        Seed of the no-control run.
    name : str, optional
        Label; default the scenario's name.
    load : dict, optional
        Vehicle-km per road to use instead of a run (e.g. measured counts).

    Returns
    -------
    Network
        ``meta`` holds ``inner_region`` (``"density"``, ``"edges"`` or ``"polygon"``),
        ``centre`` / ``radius`` / ``share`` (automatic) or ``polygon``, ``gates``,
        ``interior``, ``cycles`` (each light's program cycle as loaded, None when unknown),
        ``uncertain_lights`` (no program read statically), ``scenario`` (its file).

    Raises
    ------
    ScenarioError
        If the network has no traffic lights.
    ValueError
        For a bad ``share`` / ``probe`` / ``kernel``, an empty region, a road-less load, no
        controlled light, or an inner region without gates.
    """
    from .scenario import SumoScenario

    if not isinstance(scenario, SumoScenario):
        scenario = SumoScenario.from_sumocfg(scenario)
    if not 0.0 < share < 1.0:
        raise ValueError(f"share must be in (0, 1), got {share!r}")
    if not (np.isfinite(probe) and probe > 0) or not (np.isfinite(kernel) and kernel > 0):
        raise ValueError(f"probe and kernel must be positive, got {probe!r}, {kernel!r}")
    net = scenario.read_net()
    scenario.check_lights(net)
    used = {e for _, _, edges in scenario.departures(net) for e in edges if net.hasEdge(e)}
    roads = sorted({e.getID() for e in net.getEdges() if e.getFunction() != "internal" and e.allows("passenger")}
                   | used)
    if not roads:
        raise ValueError(f"{scenario.net_file.name} has no road open to passenger cars and no routed road")
    meta = {"scenario": str(scenario.config_file or scenario.net_file), "roads": len(roads),
            "routed_roads": len(used)}
    if inner is None:
        load = road_load(scenario, probe, seed) if load is None else dict(load)
        vkm = np.array([float(load.get(e, 0.0)) for e in roads])
        if not vkm.sum() > 0:
            raise ValueError(f"the no-control run of {scenario.name} carries no vehicle-km: no load to find "
                             "the centre by (give inner=)")
        mids = np.array([_midpoint(net.getEdge(e)) for e in roads])
        centre, radius = _densest_disc(mids, vkm, share, kernel)
        inside = np.linalg.norm(mids - centre, axis=1) <= radius
        inner_roads = [e for e, i in zip(roads, inside) if i]
        meta.update(inner_region="density", centre=centre.tolist(), radius=radius, share=float(share),
                    probe_s=float(probe), vehicle_km=float(vkm.sum()),
                    inner_vehicle_km=float(vkm[inside].sum()))
    else:
        inner_roads, poly = read_inner(inner, net, roads)
        if poly is None:
            roads = sorted(set(roads) | set(inner_roads))
            meta.update(inner_region="edges")
        else:
            meta.update(inner_region="polygon", polygon=poly.tolist())
    inner_set = set(inner_roads)
    outer_roads = [e for e in roads if e not in inner_set]
    if not inner_roads or not outer_roads:
        raise ValueError(f"the {'inner' if not inner_roads else 'outer'} region of {scenario.name} is empty")
    programs = scenario.light_programs(net)
    controlled, uncertain = [], []
    for tls in net.getTrafficLights():
        conns = tls.getConnections()
        touches = any(c[0].getEdge().getID() in inner_set or c[1].getEdge().getID() in inner_set for c in conns)
        stages = _loaded_stages(programs, tls.getID())
        if touches and (stages is None or stages >= 2):
            controlled.append(tls.getID())
            if stages is None:
                uncertain.append(tls.getID())
    if not controlled:
        raise ValueError(f"no traffic light with two green stages touches the inner region of {scenario.name} "
                         f"({len(inner_roads)} roads)")
    cycles = {}
    for lid in controlled:
        entry = programs.get(lid)
        prog = entry["programs"].get(entry["loaded"]) if entry and entry["loaded"] is not None else None
        cycles[lid] = float(sum(prog["durations"])) if prog else None
    meta.update(cycles=cycles, uncertain_lights=uncertain, waut_lights=sorted(programs.get("waut", ())))
    network = Network.from_files(scenario.net_file, {"inner": inner_roads, "outer": outer_roads}, controlled,
                                 name=name or scenario.name, meta=meta)
    network._net = net if network._net is None else network._net
    gates, others = gate_lights(network, inner="inner")
    if not gates:
        raise ValueError(f"the inner region of {scenario.name} ({len(inner_roads)} roads) has no gates: no "
                         "controlled light has a link from outside onto it")
    network.meta.update(gates=gates, interior=others)
    logger.info("%s: %d roads (%d routed), inner %d (%s), outer %d, %d controlled lights (%d gates)",
                scenario.name, len(roads), len(used), len(inner_roads), meta["inner_region"], len(outer_roads),
                len(controlled), len(gates))
    return network


def scenario_plant(scenario, inner=None, network: Network | None = None, demand_scale: float = 1.0,
                   lambda_min: float = 0.05, lambda_max: float = 0.95, share: float = 0.4,
                   probe: float = 1800.0, **kwargs):
    """A SUMO plant running a user's scenario as given, on its two regions.

    Parameters
    ----------
    scenario : models.scenario.SumoScenario or str or pathlib.Path
        The scenario, or its ``.sumocfg``.
    inner : optional
        Inner-region override (:func:`scenario_network`).
    network : Network, optional
        A network from :func:`scenario_network` (then ``inner``, ``share``, ``probe`` are
        not used).
    demand_scale : float
        SUMO's ``--scale`` on top of the scenario's own (> 0).
    lambda_min, lambda_max : float
        Bounds of the green ratios.
    share, probe : float
        Automatic inner region (:func:`scenario_network`).
    **kwargs
        Passed to :class:`models.sumo.SumoPlant` (``dt``, ``seed``, ``cap``, ``exogenous_mode``...).

    Returns
    -------
    models.sumo.SumoPlant
        Inputs: one ratio per controlled light; exogenous inputs ``d_into_inner``,
        ``d_into_outer``; outputs ``density_inner``, ``density_outer``; ``dt`` the longest
        cycle unless given.

    Raises
    ------
    ScenarioError
        If ``demand_scale`` is not positive or the network has no lights.
    """
    from .scenario import ScenarioError, SumoScenario
    from .sumo import SumoPlant

    if not (np.isfinite(demand_scale) and demand_scale > 0):
        raise ScenarioError(f"demand scale must be a positive number (SUMO's --scale), got {demand_scale!r}")
    if not isinstance(scenario, SumoScenario):
        scenario = SumoScenario.from_sumocfg(scenario)
    if network is None:
        network = scenario_network(scenario, inner=inner, share=share, probe=probe,
                                   seed=int(kwargs.get("seed", 0)))
    return SumoPlant(network, scenario=scenario, demand_scale=demand_scale, lambda_min=lambda_min,
                     lambda_max=lambda_max, **kwargs)


def __getattr__(name):
    """The region map's functions, moved to :mod:`models.city_plots`, still found here, with a
    :class:`DeprecationWarning` (this path goes in a later release)."""
    if name in ("plot_regions", "region_map_lights"):
        import warnings

        from . import city_plots

        warnings.warn(f"models.city.{name} has moved to models.city_plots.{name}; import it from there",
                      DeprecationWarning, stacklevel=2)
        return getattr(city_plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
