"""Travel demand: the paper's triangular outer -> inner morning peak, and a scenario's own routes.

:class:`RouteDemand` is the demand of a SUMO scenario's route files (:mod:`models.scenario`):
the flow entering each region, scheduled at free-flow travel times (see its docstring).

The paper (case study 1) gives a triangular demand peaking at minute 30 with
a base of 800 s and a peak flow of 180 veh/h (uncongested) or 1080 veh/h
(congested). It does not say what the peak flow refers to; the calibration
(``docs/calibration.md``) found that reading it **per origin edge**, with
every one of the 160 outer-region edges an origin, reproduces the paper's
no-control figures. So the network-wide rate from region ``origin`` to
region ``destination`` is ``n_origins * peak_flow * tri(t)``.
"""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["TriangularDemand", "RouteDemand", "SCENARIOS", "LATTICE_DEMAND_SCALE", "triangle"]

from identification.atomic import write_text_atomic

logger = logging.getLogger(__name__)

#: Peak flow per origin edge (veh/h) of the paper's two scenarios.
SCENARIOS = {"uncongested": 180.0, "congested": 1080.0}

#: Calibrated share of the paper's peak flow on each of the lattice's 160 origin roads.
#: The paper's tables imply about 2,600 completed trips in the uncongested hour, where
#: 180 veh/h per origin road gives 3,200 (every trip completes there); 0.8125 = 2,600 / 3,200,
#: i.e. peaks of 146.25 and 877.5 veh/h per origin road (``docs/calibration.md``).
LATTICE_DEMAND_SCALE = 0.8125


def triangle(t, peak_time: float, base: float):
    """The unit triangle: 1 at ``peak_time``, 0 from ``base / 2`` either side of it.

    Parameters
    ----------
    t : float or array_like
        Time(s) (s).
    peak_time : float
        Time of the peak (s).
    base : float
        Width of the base (s).

    Returns
    -------
    numpy.ndarray
        Same shape as ``t``, in ``[0, 1]``.
    """
    if not (np.isfinite(base) and base > 0):
        raise ValueError(f"base must be a positive number of seconds, got {base!r}")
    t = np.asarray(t, dtype=float)
    return np.clip(1.0 - np.abs(t - peak_time) / (0.5 * float(base)), 0.0, None)


class TriangularDemand:
    """Triangular demand from one region to another.

    Parameters
    ----------
    peak_flow : float
        Peak flow per origin edge (veh/h) at ``peak_time``.
    base : float
        Width of the triangle's base (s); the flow is positive on
        ``(peak_time - base/2, peak_time + base/2)``.
    peak_time : float
        Time of the peak (s from the start of the simulation).
    duration : float
        Demand horizon (s); no trips depart after it.
    n_origins : int
        Number of origin edges (160 outer edges for the lattice). The
        network-wide rate is ``n_origins`` times the per-origin rate.
    origin : int
        Index of the origin region (in the network's region order); 1 =
        ``"outer"`` for the lattice.
    destination : int
        Index of the destination region; 0 = ``"inner"`` for the lattice.
    n_regions : int
        Number of regions ``p`` (size of the demand matrix).
    scale : float
        Multiplier of the flow (e.g. 1.1 for a 10 % heavier real demand in
        forecast-error studies); the effective peak is ``scale * peak_flow``.
    name : str, optional
        Label.

    Raises
    ------
    ValueError
        On non-positive sizes, negative flows or bad region indices.
    """

    def __init__(self, peak_flow: float, base: float = 800.0, peak_time: float = 1800.0,
                 duration: float = 3600.0, n_origins: int = 160, origin: int = 1,
                 destination: int = 0, n_regions: int = 2, scale: float = 1.0,
                 name: str | None = None):
        if not (np.isfinite(peak_flow) and peak_flow >= 0):
            raise ValueError(f"peak_flow must be >= 0, got {peak_flow}")
        if not base > 0 or not duration > 0:
            raise ValueError(f"base and duration must be > 0 (got {base}, {duration})")
        if not (np.isfinite(scale) and scale >= 0):
            raise ValueError(f"scale must be >= 0, got {scale}")
        if n_origins < 1 or n_regions < 1:
            raise ValueError("n_origins and n_regions must be >= 1")
        for k, v in (("origin", origin), ("destination", destination)):
            if not 0 <= v < n_regions:
                raise ValueError(f"{k}={v} outside 0..{n_regions - 1}")
        self.peak_flow = float(peak_flow)
        self.base = float(base)
        self.peak_time = float(peak_time)
        self.duration = float(duration)
        self.n_origins = int(n_origins)
        self.origin = int(origin)
        self.destination = int(destination)
        self.n_regions = int(n_regions)
        self.scale = float(scale)
        self.name = name or f"triangular-{peak_flow:g}"

    # -- presets ---------------------------------------------------------
    @classmethod
    def scenario(cls, name: str, **kw) -> "TriangularDemand":
        """The paper's scenarios.

        Parameters
        ----------
        name : {"uncongested", "congested"}
            180 veh/h or 1080 veh/h peak per origin edge.
        **kw
            Overrides of the constructor's other arguments.

        Returns
        -------
        TriangularDemand

        Raises
        ------
        ValueError
            If the name is unknown.
        """
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r}; choose from {sorted(SCENARIOS)}")
        kw.setdefault("name", name)
        return cls(SCENARIOS[name], **kw)

    def scaled(self, factor: float) -> "TriangularDemand":
        """Copy with the flow multiplied by ``factor`` (on top of ``scale``).

        Parameters
        ----------
        factor : float
            Multiplier.

        Returns
        -------
        TriangularDemand
        """
        return TriangularDemand(self.peak_flow, self.base, self.peak_time, self.duration,
                                self.n_origins, self.origin, self.destination,
                                self.n_regions, self.scale * factor, self.name)

    def __repr__(self) -> str:
        return (f"TriangularDemand(peak_flow={self.peak_flow:g}, base={self.base:g}, "
                f"peak_time={self.peak_time:g}, duration={self.duration:g}, "
                f"n_origins={self.n_origins}, scale={self.scale:g})")

    # -- profile ---------------------------------------------------------
    def origin_rate(self, t) -> np.ndarray:
        """Flow per origin edge (veh/h) at time(s) ``t``.

        Parameters
        ----------
        t : float or array_like
            Time(s) in s.

        Returns
        -------
        numpy.ndarray
            Same shape as ``t``; zero outside ``[0, duration]``.
        """
        t = np.asarray(t, dtype=float)
        tri = np.where((t >= 0) & (t <= self.duration), triangle(t, self.peak_time, self.base), 0.0)
        return self.scale * self.peak_flow * tri

    def rate(self, t: float) -> np.ndarray:
        """Network-wide demand matrix (veh/h) at time ``t``.

        Parameters
        ----------
        t : float
            Time in s.

        Returns
        -------
        numpy.ndarray
            Shape ``(p, p)``; entry ``[i, j]`` is the flow from region ``i``
            to region ``j`` (only ``[origin, destination]`` is nonzero).
        """
        d = np.zeros((self.n_regions, self.n_regions))
        d[self.origin, self.destination] = self.n_origins * float(self.origin_rate(float(t)))
        return d

    def _cum_origin(self, t) -> np.ndarray:
        """Vehicles per origin departed in ``[0, t]`` (exact integral of the triangle)."""
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        half = self.base / 2.0
        a, m = self.peak_time - half, self.peak_time

        def prim(x):  # integral of tri from -inf to x (in units of s)
            x = np.asarray(x, dtype=float)
            left = np.clip(x, a, m)
            right = np.clip(x, m, m + half)
            up = (left - a) ** 2 / (2 * half)
            down = (right - m) - (right - m) ** 2 / (2 * half)
            return up + down

        return self.scale * self.peak_flow / 3600.0 * (prim(t) - prim(0.0))

    def vehicles_between(self, t0: float, t1: float) -> np.ndarray:
        """Vehicles demanded in ``[t0, t1]`` (exact integral of :meth:`rate`).

        Parameters
        ----------
        t0, t1 : float
            Interval bounds in s (``t0 <= t1``).

        Returns
        -------
        numpy.ndarray
            Shape ``(p, p)``, vehicles.
        """
        if t1 < t0:
            raise ValueError(f"t1={t1} < t0={t0}")
        d = np.zeros((self.n_regions, self.n_regions))
        d[self.origin, self.destination] = self.n_origins * float(
            self._cum_origin(t1) - self._cum_origin(t0))
        return d

    def mean_rate(self, t0: float, t1: float) -> np.ndarray:
        """Mean demand matrix (veh/h) over ``[t0, t1]``.

        Parameters
        ----------
        t0, t1 : float
            Interval bounds in s, ``t0 < t1``.

        Returns
        -------
        numpy.ndarray
            Shape ``(p, p)``.
        """
        if not t1 > t0:
            raise ValueError(f"need t1 > t0, got {t0}, {t1}")
        return self.vehicles_between(t0, t1) * 3600.0 / (t1 - t0)

    def total(self) -> float:
        """Total vehicles demanded over ``[0, duration]`` (all origins).

        Returns
        -------
        float
            ``n_origins * scale * peak_flow/3600 * base/2`` when the triangle
            lies inside the horizon.
        """
        return float(self.vehicles_between(0.0, self.duration).sum())

    # -- sampling and SUMO trips ---------------------------------------------
    def sample_departures(self, rng: np.random.Generator, n_origins: int | None = None,
                          poisson: bool = False) -> list:
        """Draw departure times for every origin.

        Parameters
        ----------
        rng : numpy.random.Generator
            Random source.
        n_origins : int, optional
            Number of origins (default ``self.n_origins``).
        poisson : bool
            If False (default) each origin gets the expected count (its
            fractional part drawn as a Bernoulli); if True a Poisson count.

        Returns
        -------
        list of numpy.ndarray
            Sorted departure times (s) per origin, drawn by inverse-CDF
            sampling of the triangular profile.
        """
        n_origins = self.n_origins if n_origins is None else int(n_origins)
        mean = float(self._cum_origin(self.duration))
        grid = np.linspace(0.0, self.duration, 4001)
        cum = self._cum_origin(grid)
        out = []
        for _ in range(n_origins):
            if poisson:
                n = int(rng.poisson(mean))
            else:
                n = int(np.floor(mean)) + int(rng.random() < mean - np.floor(mean))
            if n == 0 or cum[-1] <= 0:
                out.append(np.zeros(0))
                continue
            u = rng.random(n) * cum[-1]
            # cum is non-decreasing; flat parts map to their left end in interp, fine
            keep = np.concatenate([[True], np.diff(cum) > 0])
            out.append(np.sort(np.interp(u, cum[keep], grid[keep])))
        return out

    def sample_trips(self, network, seed: int = 0, origins: Sequence[str] | None = None,
                     destinations: Sequence[str] | None = None, poisson: bool = False) -> list:
        """Draw the trips of one run.

        Parameters
        ----------
        network : models.networks.Network
            The network; origins default to every edge of region ``origin``
            and destinations to every edge of region ``destination``.
        seed : int
            Seed; the same seed gives the same trips.
        origins, destinations : sequence of str, optional
            Explicit origin / destination edges; there must be ``n_origins``
            origins.
        poisson : bool
            Passed to :meth:`sample_departures`.

        Returns
        -------
        list of tuple (float, str, str)
            ``(depart_s, from_edge, to_edge)`` sorted by departure. Each trip
            departs from its origin edge at a time sampled from the profile and
            goes to a destination edge drawn uniformly at random.

        Raises
        ------
        ValueError
            If the region count or origin count does not match, or there are
            no destinations.
        """
        names = list(network.regions)
        if len(names) != self.n_regions:
            raise ValueError(f"demand has {self.n_regions} regions, network has {len(names)}")
        origins = list(network.regions[names[self.origin]] if origins is None else origins)
        destinations = list(network.regions[names[self.destination]]
                            if destinations is None else destinations)
        if len(origins) != self.n_origins:
            raise ValueError(f"demand expects {self.n_origins} origin edges, got {len(origins)}")
        if not destinations:
            raise ValueError("no destination edges")
        rng = np.random.default_rng(seed)
        times = self.sample_departures(rng, len(origins), poisson=poisson)
        trips = []
        for k, (edge, ts) in enumerate(zip(origins, times)):
            dest = rng.integers(0, len(destinations), size=len(ts))
            trips += [(float(t), k, edge, destinations[j]) for t, j in zip(ts, dest)]
        trips.sort(key=lambda r: (r[0], r[1]))
        return [(t, o, d) for t, _, o, d in trips]

    def write_trips(self, network, path, seed: int = 0, origins: Sequence[str] | None = None,
                    destinations: Sequence[str] | None = None, vtype: str = "car",
                    vtype_attrs: dict | None = None, poisson: bool = False,
                    trips: list | None = None) -> int:
        """Write a SUMO route file of trips drawn from this demand.

        Parameters
        ----------
        network : models.networks.Network
            The network (see :meth:`sample_trips`).
        path : str or pathlib.Path
            Output ``.rou.xml`` file (written atomically).
        seed : int
            Seed; the same seed gives the same file.
        origins, destinations : sequence of str, optional
            Explicit origin / destination edges (see :meth:`sample_trips`).
        vtype : str
            Id of the vehicle type written into the file.
        vtype_attrs : dict, optional
            Extra ``vType`` attributes (e.g. ``{"emissionClass": "HBEFA3/PC_G_EU4"}``).
        poisson : bool
            Passed to :meth:`sample_departures`.
        trips : list, optional
            Trips from :meth:`sample_trips` to write instead of drawing new ones.

        Returns
        -------
        int
            Number of trips written; SUMO routes each trip (fastest path) at departure.
        """
        if trips is None:
            trips = self.sample_trips(network, seed, origins, destinations, poisson)
        attrs = "".join(f" {k}={quoteattr(str(v))}" for k, v in (vtype_attrs or {}).items())
        lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>",
                 f'    <vType id={quoteattr(vtype)}{attrs}/>']
        for i, (t, o, d) in enumerate(trips):
            lines.append(f'    <trip id="t{i}" type={quoteattr(vtype)} depart="{t:.2f}" '
                         f'from={quoteattr(o)} to={quoteattr(d)}/>')
        lines.append("</routes>\n")
        path = Path(path)
        write_text_atomic(path, "\n".join(lines))
        logger.debug("wrote %d trips to %s (seed %s)", len(trips), path, seed)
        return len(trips)


class RouteDemand:
    """The demand of a scenario's route files as flows entering each region, at free flow.

    Each vehicle of the route files (:meth:`models.scenario.SumoScenario.departures`)
    enters a region when it departs on one of its roads, and each time its route moves
    from a road outside the region onto one inside (through traffic included). The time
    of each entry is the departure time plus the free-flow travel time (length / speed
    limit of each road, junction delays ignored) of the roads before it on the route.
    Roads in no region are outside every region. The scheduled inflow of region ``r``
    over ``[t0, t1]`` is the number of such entries, times ``scale`` (SUMO's
    ``--scale``: the expected number of vehicles per route-file vehicle).

    This is a schedule, not a prediction of congestion: a vehicle delayed on the way
    enters later than scheduled (:meth:`models.sumo.SumoPlant.backlog` counts the
    difference, and the ``"inflow"`` forecast raises the schedule where it is positive).

    Parameters
    ----------
    departures : sequence of tuple (str, float, sequence of str)
        ``(vehicle id, depart_s, route edges)``.
    region_of : dict
        Region name of each road (``Network.region_of()``).
    region_names : sequence of str
        Regions in output order.
    free_flow : dict
        Free-flow travel time (s) of each road of the routes (roads missing count 0).
    scale : float
        Demand scale (> 0).
    name : str, optional
        Label.

    Raises
    ------
    ValueError
        If ``scale`` is not positive.
    """

    def __init__(self, departures, region_of: dict, region_names: Sequence[str], free_flow: dict,
                 scale: float = 1.0, name: str = "routes"):
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"demand scale must be a positive number, got {scale!r}")
        self.region_names = tuple(region_names)
        self.n_regions = len(self.region_names)
        self.scale = float(scale)
        self.name = name
        index = {r: i for i, r in enumerate(self.region_names)}
        times, regions = [], []
        departs = []
        for _, t0, edges in departures:
            departs.append(float(t0))
            t, prev = float(t0), None
            for e in edges:
                r = index.get(region_of.get(e), -1)
                if r >= 0 and r != prev:
                    times.append(t)
                    regions.append(r)
                prev = r
                t += float(free_flow.get(e, 0.0))
        order = np.argsort(times, kind="stable")
        self.entry_times = np.asarray(times, dtype=float)[order]
        self.entry_regions = np.asarray(regions, dtype=int)[order]
        self.departs = np.sort(np.asarray(departs, dtype=float))
        #: Last departure (s): no vehicle departs after it.
        self.duration = float(self.departs[-1]) if len(self.departs) else 0.0

    @classmethod
    def from_scenario(cls, scenario, network, scale: float = 1.0) -> "RouteDemand":
        """The demand of a scenario's route files on a network's regions.

        Parameters
        ----------
        scenario : models.scenario.SumoScenario
            The scenario (its route files; trips are routed at free flow).
        network : models.networks.Network
            Regions of the roads; its parsed net gives the roads' free-flow times.
        scale : float
            Demand scale on top of the scenario's own (``scenario.scale``).

        Returns
        -------
        RouteDemand
        """
        net = network.net
        deps = scenario.departures(net)
        used = {e for _, _, edges in deps for e in edges}
        free = {}
        for e in used:
            if net.hasEdge(e):
                edge = net.getEdge(e)
                free[e] = float(edge.getLength()) / max(float(edge.getSpeed()), 0.1)
        return cls(deps, network.region_of(), network.region_names, free,
                   scale=scale * scenario.scale, name=f"{scenario.name} routes")

    def __repr__(self) -> str:
        return (f"RouteDemand({self.name!r}, vehicles={len(self.departs)}, entries={len(self.entry_times)}, "
                f"scale={self.scale:g})")

    def entries_between(self, t0: float, t1: float) -> np.ndarray:
        """Scheduled entries into each region with a time in ``[t0, t1)``, times ``scale``.

        Parameters
        ----------
        t0, t1 : float
            Interval bounds (s).

        Returns
        -------
        numpy.ndarray
            ``(p,)`` vehicles.
        """
        lo, hi = np.searchsorted(self.entry_times, [t0, t1], side="left")
        return self.scale * np.bincount(self.entry_regions[lo:hi], minlength=self.n_regions).astype(float)

    def entries_until(self, t: float) -> np.ndarray:
        """Scheduled entries into each region up to and including ``t``, times ``scale``.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        numpy.ndarray
            ``(p,)`` vehicles.
        """
        hi = np.searchsorted(self.entry_times, t, side="right")
        return self.scale * np.bincount(self.entry_regions[:hi], minlength=self.n_regions).astype(float)

    def mean_rate(self, t0: float, t1: float) -> np.ndarray:
        """Mean scheduled inflow (veh/h) into each region over ``[t0, t1)``.

        Parameters
        ----------
        t0, t1 : float
            Interval bounds (s), ``t0 < t1``.

        Returns
        -------
        numpy.ndarray
            ``(p,)``.
        """
        if not t1 > t0:
            raise ValueError(f"need t1 > t0, got {t0}, {t1}")
        return self.entries_between(t0, t1) * 3600.0 / (t1 - t0)

    def total(self) -> float:
        """Expected number of vehicles (route-file vehicles times ``scale``).

        Returns
        -------
        float
        """
        return self.scale * len(self.departs)
