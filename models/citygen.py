"""A generated city of Zurich's size, for the city-scale benchmark (issue 11).

The paper's second case study is all of Zurich (14,566 roads, 6,917 intersections), a
network this repository cannot ship. :func:`synthetic_city` generates one of that size
with SUMO's ``netgenerate`` (a random planar network on a 100 m grid, every road two-way,
dead ends allowed) and puts traffic lights (netconvert's default static programs, two
green stages or more) at the ``lights`` junctions with three approaches or more nearest to
the network's centre. With the defaults: 6,000 junctions, about 14,700 edges (SUMO edges:
one per direction of a road), 120 lights, a 15 km x 16 km area; built in about 20 s and
cached by its parameters (as :func:`models.networks.lattice`).

:func:`synthetic_city_network` partitions it automatically
(:func:`models.city.city_network`): the ``inner`` region is the area the lights enclose
(their convex hull), ``outer`` the ring of roads up to ``ring`` times the lights' radius
from the centre, ``periphery`` the rest. The demand (:func:`models.city.city_demand`) runs
from the ring into the centre; the periphery carries what passes through it.

Two user-style scenarios (net, routes, configuration, read by the plant as any user's) serve the
tests and the docs' "any city" figures: :func:`grid_scenario`, a regular grid of lights, and
:func:`random_scenario`, an irregular network whose lights run programs of their own from an
additional file.
"""
from __future__ import annotations

import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from .networks import Network, _sumo_tool, cached_net_file, netconvert_binary, run_tool, sumo_home

__all__ = ["synthetic_city", "synthetic_city_network", "CITY_SCALE", "grid_scenario", "GRID_CITY", "random_scenario",
           "RANDOM_CITY"]

logger = logging.getLogger(__name__)

CITY_SCALE = {"junctions": 6000, "lights": 120, "seed": 1, "cycle": 90.0, "ring": 2.5}
"""The defaults of the generated Zurich-sized city (:func:`synthetic_city`)."""


def synthetic_city(out_dir=None, junctions: int = CITY_SCALE["junctions"], lights: int = CITY_SCALE["lights"],
                   seed: int = CITY_SCALE["seed"], cycle: float = CITY_SCALE["cycle"], rebuild: bool = False) -> Path:
    """Generate (or load from the cache) a random city network with lights at its centre.

    Parameters
    ----------
    out_dir : str or pathlib.Path, optional
        Folder of the generated file; default the network cache of :func:`models.networks.lattice`.
        The file is named by a hash of the parameters and the SUMO version.
    junctions : int
        Junctions of the random network (``netgenerate --rand.iterations``), at least 100.
    lights : int
        Traffic lights, at the junctions with three approaches or more nearest to the median
        position of all junctions; at least 1.
    seed : int
        ``netgenerate``'s random seed.
    cycle : float
        Cycle (s) of the lights' programs (``--tls.cycle.time``).
    rebuild : bool
        Build even when a cached file exists.

    Returns
    -------
    pathlib.Path
        The ``.net.xml`` file.

    Raises
    ------
    ValueError
        For too few junctions or lights, a cycle of 20 s or less, or too few junctions with
        three approaches for the lights asked for.
    FileNotFoundError
        If SUMO's ``netgenerate`` or ``netconvert`` is missing.
    RuntimeError
        If one of them fails (its output is included).
    """
    if int(junctions) < 100:
        raise ValueError(f"junctions must be at least 100, got {junctions!r}")
    if int(lights) < 1:
        raise ValueError(f"lights must be at least 1, got {lights!r}")
    if not (np.isfinite(cycle) and cycle > 20):
        raise ValueError(f"cycle must be more than 20 s, got {cycle!r}")
    params = {"junctions": int(junctions), "lights": int(lights), "seed": int(seed), "cycle": float(cycle),
              "version": 1}
    net_file = cached_net_file("city", params, out_dir)
    folder = net_file.parent
    if net_file.is_file() and not rebuild:
        logger.debug("using cached city %s", net_file)
        return net_file
    netgenerate = _sumo_tool("netgenerate")
    netconvert = netconvert_binary()
    with tempfile.TemporaryDirectory(prefix="city-build-", dir=str(folder)) as tmp:
        raw, out = Path(tmp) / "raw.net.xml", Path(tmp) / "city.net.xml"
        logger.info("generating a random city of %d junctions (seed %d)", junctions, seed)
        run_tool([netgenerate, "--rand", "--rand.grid", "--rand.iterations", int(junctions),
              "--rand.min-distance", 100, "--rand.max-distance", 250, "--rand.connectivity", 0.95,
              "--rand.neighbor-dist1", 0, "--rand.neighbor-dist2", 10, "--rand.neighbor-dist3", 3,
              "--rand.neighbor-dist4", 0.5, "--seed", int(seed), "--no-warnings", "true", "-o", raw], "netgenerate")
        ids = _central_junctions(raw, int(lights))
        run_tool([netconvert, "-s", raw, "--tls.set", ",".join(ids), "--tls.cycle.time", f"{cycle:g}",
              "--no-warnings", "true", "-o", out], "netconvert")
        os.replace(out, net_file)
    return net_file


def _central_junctions(net_file: Path, n: int) -> list:
    """The ``n`` junctions with three approaches or more nearest to the median of all junctions."""
    import sumolib

    net = sumolib.net.readNet(str(net_file))
    nodes = [nd for nd in net.getNodes() if len(nd.getIncoming()) >= 3]
    if len(nodes) < n:
        raise ValueError(f"the generated network has {len(nodes)} junctions with three approaches, fewer than the "
                         f"{n} lights asked for: lower lights or raise junctions")
    centre = np.median([nd.getCoord() for nd in net.getNodes()], axis=0)
    dist = np.array([np.hypot(*(np.asarray(nd.getCoord()) - centre)) for nd in nodes])
    return [nodes[i].getID() for i in np.argsort(dist, kind="stable")[:n]]


def synthetic_city_network(net_file=None, ring: float = CITY_SCALE["ring"], **kwargs) -> Network:
    """The generated city partitioned into ``inner``, ``outer`` (the ring) and ``periphery``.

    Parameters
    ----------
    net_file : str or pathlib.Path, optional
        A network from :func:`synthetic_city`; default that function with ``kwargs``.
    ring : float
        The ``outer`` region holds the roads outside the inner region whose midpoint is within
        ``ring`` times the lights' radius (the farthest light from the centre) of the centre.
    **kwargs
        Passed to :func:`synthetic_city` when ``net_file`` is None.

    Returns
    -------
    Network
        Every light controlled (the hull's), regions ``inner``, ``outer``, ``periphery``.
    """
    import sumolib

    from .city import _light_position, city_network

    path = synthetic_city(**kwargs) if net_file is None else Path(net_file)
    net = sumolib.net.readNet(str(path))
    pos = np.array([p for p in (_light_position(t) for t in net.getTrafficLights()) if p is not None])
    if not len(pos):
        raise ValueError(f"{path.name} has no traffic lights")
    centre = np.median(pos, axis=0)
    radius = float(np.max(np.hypot(*(pos - centre).T)))
    return city_network(path, radius=radius, centre=centre, light_margin=1.0, outer_radius=ring * radius,
                        name="city-scale")


GRID_CITY = {"n": 7, "block": 200.0, "trips": 4000, "depart_end": 3600.0, "end": 7200.0,
             "fringe_factor": 5.0, "seed": 1}
"""The defaults of :func:`grid_scenario`: the 7 x 7 test city of ``docs/city.rst``."""

def _scenario_config(net: str, end: float, additional=()) -> str:
    """A ``.sumocfg`` naming ``net``, ``routes.rou.xml`` and the ``additional`` files, window 0 to ``end`` s."""
    adds = f'\n        <additional-files value="{",".join(additional)}"/>' if additional else ""
    return f"""<configuration>
    <input>
        <net-file value="{net}"/>
        <route-files value="routes.rou.xml"/>{adds}
    </input>
    <time>
        <begin value="0"/>
        <end value="{end:g}"/>
    </time>
</configuration>
"""


def _check_routes(seed, trips, depart_end, end) -> None:
    """The route parameters every generated scenario shares, checked (ValueError naming the bad one)."""
    if isinstance(seed, bool) or int(seed) != seed:
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if int(trips) != trips or trips < 1:
        raise ValueError(f"trips must be a positive integer, got {trips!r}")
    if not np.isfinite(depart_end) or depart_end <= 0:
        raise ValueError(f"depart_end must be a positive number, got {depart_end!r}")
    if not np.isfinite(end) or end < depart_end:
        raise ValueError(f"end ({end!r}) must be at least depart_end ({depart_end!r})")


def grid_scenario(out_dir, n: int = GRID_CITY["n"], block: float = GRID_CITY["block"],
                  trips: int = GRID_CITY["trips"], depart_end: float = GRID_CITY["depart_end"],
                  end: float = GRID_CITY["end"], fringe_factor: float = GRID_CITY["fringe_factor"],
                  seed: int = GRID_CITY["seed"]) -> Path:
    """Write a user-style SUMO scenario: a grid of lights, random routes and a ``.sumocfg``.

    The city of ``deepc-traffic city --sumocfg`` tests and docs: an ``n`` x ``n`` ``netgenerate``
    grid (``block`` m blocks, one lane, a static light at every junction, netconvert's own
    programs: the dead ends of the fringe get single-stage lights, which the plant leaves
    uncontrolled and lists), ``trips`` routes from SUMO's ``randomTrips.py`` departing uniformly over
    ``[0, depart_end)`` s, starting and ending mostly at the fringe (``--fringe-factor``), and a
    configuration whose window ends at ``end`` s. Nothing here is known to the plant: it reads
    the files as any user's scenario (:class:`models.scenario.SumoScenario`).

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Folder written (created if needed): ``grid.net.xml``, ``routes.rou.xml``,
        ``city.sumocfg``.
    n : int
        Junctions per side, at least 2.
    block : float
        Block length (m), positive.
    trips : int
        Number of routes, at least 1.
    depart_end : float
        Departures run uniformly from 0 to this (s), positive.
    end : float
        End of the scenario's window (s), at least ``depart_end``.
    fringe_factor : float
        ``randomTrips.py --fringe-factor`` (1: trips start and end anywhere).
    seed : int
        Seed of ``randomTrips.py``.

    Returns
    -------
    pathlib.Path
        The ``city.sumocfg`` written.

    Raises
    ------
    ValueError
        For a parameter out of range.
    RuntimeError
        If a SUMO tool fails (its output is in the message).
    FileNotFoundError
        If SUMO's ``netgenerate`` is missing.
    """
    if int(n) != n or n < 2:
        raise ValueError(f"n must be an integer of at least 2, got {n!r}")
    for name, v in (("block", block), ("fringe_factor", fringe_factor)):
        if not np.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    _check_routes(seed, trips, depart_end, end)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # written in a temporary folder, then moved in with the configuration last: a failed build
    # leaves no new file, and a configuration only names files already in place
    with tempfile.TemporaryDirectory(dir=out, prefix=".grid-") as tmp:
        t = Path(tmp)
        # relative names, run in the folder: the files' headers name no temporary path
        run_tool([_sumo_tool("netgenerate"), "--grid", "--grid.number", int(n), "--grid.length", float(block),
              "--grid.attach-length", float(block) / 2, "--default-junction-type", "traffic_light",
              "--default.lanenumber", 1, "--no-warnings", "-o", "grid.net.xml"], "netgenerate", cwd=t)
        run_tool([sys.executable, sumo_home() / "tools" / "randomTrips.py", "-n", "grid.net.xml", "-b", 0,
              "-e", float(depart_end), "-p", float(depart_end) / int(trips), "--fringe-factor", float(fringe_factor),
              "--seed", int(seed), "-o", "trips.xml", "-r", "routes.rou.xml"], "randomTrips.py", cwd=t)
        (t / "city.sumocfg").write_text(_scenario_config("grid.net.xml", float(end)))
        for name in ("grid.net.xml", "routes.rou.xml", "city.sumocfg"):
            os.replace(t / name, out / name)
    return out / "city.sumocfg"


RANDOM_CITY = {"junctions": 400, "trips": 4000, "depart_end": 3600.0, "end": 4500.0, "seed": 7}
"""The defaults of :func:`random_scenario`: the irregular test city of ``docs/city.rst``."""


_VTYPES = ('<additional>\n    <vType id="DEFAULT_VEHTYPE" accel="2.6" decel="4.5" sigma="0.5" length="4.5" '
           'maxSpeed="36"/>\n</additional>\n')


def _light_programs(net_file: Path, rng) -> str:
    """An additional file of the lights' own programs: each light netconvert's phases re-timed to a
    cycle of 60, 75, 100 or 120 s, static or actuated (a green's ``minDur`` half and ``maxDur`` twice
    its duration), a random offset; about one light in seven also gets a second program
    (``night``), loaded before the one that runs (``city``)."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withPrograms=True)
    lines = ["<additional>"]
    for tls in sorted(net.getTrafficLights(), key=lambda t: t.getID()):
        phases = list(tls.getPrograms().values())[0].getPhases()
        cycle = rng.choice([60, 75, 100, 120])
        base = sum(p.duration for p in phases)
        kind = rng.choice(["static", "actuated", "actuated"])

        def logic(pid, kind, skew=1.0):
            out = [f'    <tlLogic id="{tls.getID()}" type="{kind}" programID="{pid}" offset="{rng.randint(0, cycle - 1)}">']
            for i, p in enumerate(phases):
                green = "G" in p.state or "g" in p.state
                d = p.duration if not green else max(5, round(p.duration * cycle / base * (skew if i == 0 else 1)))
                extra = f' minDur="{max(4, int(d) // 2)}" maxDur="{int(d) * 2}"' if kind == "actuated" and green else ""
                out.append(f'        <phase duration="{d:g}" state="{p.state}"{extra}/>')
            return out + ["    </tlLogic>"]

        if rng.random() < 0.15:
            lines += logic("night", "static", 0.7)
        lines += logic("city", kind)
    return "\n".join(lines + ["</additional>"]) + "\n"


def random_scenario(out_dir, junctions: int = RANDOM_CITY["junctions"], trips: int = RANDOM_CITY["trips"],
                    depart_end: float = RANDOM_CITY["depart_end"], end: float = RANDOM_CITY["end"],
                    seed: int = RANDOM_CITY["seed"]) -> Path:
    """Write an irregular user-style SUMO scenario: lights at some junctions, their own programs, routes.

    Unlike :func:`grid_scenario`'s regular grid, its network is ``netgenerate``'s random planar
    one (``junctions`` iterations on a grid, roads of about 100-260 m, one lane, priority junctions), with
    traffic lights at about half of the 60 junctions of three approaches or more nearest the
    centre and at one in twelve of those further out. The lights run programs of their own from an
    additional file (:func:`_light_programs`: cycles of 60-120 s, static and actuated, a few lights
    with two programs), the vehicles a vType file, the ``trips`` routes SUMO's ``randomTrips.py``
    (departures uniform over ``[0, depart_end)`` s, at least 800 m long, mostly from and to the
    fringe). Nothing here is known to the plant: it reads the files as any user's scenario.

    Parameters
    ----------
    out_dir : str or pathlib.Path
        Folder written (created if needed): ``city.net.xml``, ``tls.add.xml``, ``vtypes.add.xml``,
        ``routes.rou.xml``, ``city.sumocfg``.
    junctions : int
        ``netgenerate --rand.iterations``, at least 20.
    trips : int
        Number of routes asked of ``randomTrips.py``, at least 1 (those it cannot route are dropped).
    depart_end : float
        Departures run uniformly from 0 to this (s), positive.
    end : float
        End of the scenario's window (s), at least ``depart_end``.
    seed : int
        Seed of the network, the choice of lights, their programs and the routes.

    Returns
    -------
    pathlib.Path
        The ``city.sumocfg`` written.

    Raises
    ------
    ValueError
        For a parameter out of range, or a network with no junction to signalise.
    RuntimeError
        If a SUMO tool fails (its output is in the message).
    FileNotFoundError
        If SUMO's ``netgenerate`` is missing.
    """
    import random

    import sumolib

    if int(junctions) != junctions or junctions < 20:
        raise ValueError(f"junctions must be an integer of at least 20, got {junctions!r}")
    _check_routes(seed, trips, depart_end, end)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = random.Random(int(seed))
    with tempfile.TemporaryDirectory(dir=out, prefix=".random-") as tmp:
        t = Path(tmp)
        run_tool([_sumo_tool("netgenerate"), "--rand", "--rand.iterations", int(junctions), "--seed", int(seed),
                  "--rand.min-distance", 120, "--rand.max-distance", 300, "--rand.grid", "--default.lanenumber", 1,
                  "--default-junction-type", "priority", "--no-warnings", "-o", "plain.net.xml"], "netgenerate", cwd=t)
        net = sumolib.net.readNet(str(t / "plain.net.xml"))
        nodes = [nd for nd in net.getNodes() if len(nd.getIncoming()) >= 3]
        centre = np.mean([nd.getCoord() for nd in net.getNodes()], axis=0)
        nodes.sort(key=lambda nd: (float(np.hypot(*(np.array(nd.getCoord()) - centre))), nd.getID()))
        picks = [nd.getID() for k, nd in enumerate(nodes) if rng.random() < (0.55 if k < 60 else 0.08)]
        if not picks:
            raise ValueError(f"the random network of {junctions} junctions has no junction to signalise: raise junctions")
        run_tool([netconvert_binary(), "-s", "plain.net.xml", "--tls.set", ",".join(picks), "--tls.cycle.time", 90,
                  "--no-warnings", "-o", "city.net.xml"], "netconvert", cwd=t)
        (t / "tls.add.xml").write_text(_light_programs(t / "city.net.xml", rng))
        (t / "vtypes.add.xml").write_text(_VTYPES)
        run_tool([sys.executable, sumo_home() / "tools" / "randomTrips.py", "-n", "city.net.xml", "-b", 0,
                  "-e", float(depart_end), "-p", float(depart_end) / int(trips), "--fringe-factor", 5,
                  "--min-distance", 800, "--validate", "--vehicle-class", "passenger", "--prefix", "v",
                  "--seed", int(seed), "-o", "trips.xml", "-r", "routes.rou.xml"], "randomTrips.py", cwd=t)
        (t / "city.sumocfg").write_text(_scenario_config("city.net.xml", float(end), ("vtypes.add.xml", "tls.add.xml")))
        for name in ("city.net.xml", "tls.add.xml", "vtypes.add.xml", "routes.rou.xml", "city.sumocfg"):
            os.replace(t / name, out / name)
    return out / "city.sumocfg"
