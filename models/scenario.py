"""A SUMO scenario as its user has it: a ``.sumocfg`` (or a net, route and additional files).

A city comes as a SUMO scenario: a network, route files (e.g. derived from counts), the
light programs it runs (``tlLogic`` in additional files), vehicle types, all named in a
``.sumocfg``. :class:`SumoScenario` reads such a configuration
(:meth:`SumoScenario.from_sumocfg`) or is given the files directly, checks them before
any run (every file named exists; demand scale positive), and gives what the plant needs:

* :func:`models.sumo_run.scenario_command` gives the command line that runs the scenario
  *as given* (``-c`` the config, so every option of it holds; SUMO resolves its relative
  paths), the plant's own options added on top without clashing: the configuration's
  additional files are merged with the plant's (one ``-a``), ``--scale`` multiplies the
  config's own scale, and options the config sets that the plant would only default (e.g.
  ``time-to-teleport``) keep the config's value.
* :meth:`SumoScenario.light_programs`: the light programs of the net and of the
  additional files as SUMO loads them (the last program loaded for a light is the one it
  starts with); the running program is read back from SUMO at run time.
* :meth:`SumoScenario.departures`: every vehicle of the route files (``vehicle``,
  ``trip`` routed at free-flow speed, ``flow`` expanded) with its departure time and
  route, for the demand forecast (:class:`models.demand.RouteDemand`).

Paths in a configuration are relative to the configuration's folder; file lists are
separated by commas or spaces, as SUMO reads them.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterable, Sequence

__all__ = ["SumoScenario", "ScenarioError", "parse_time", "split_files", "TRAFFIC_MODELS"]

logger = logging.getLogger(__name__)

TRAFFIC_MODELS = ("scenario", "meso", "micro")
"""SUMO traffic models a scenario can be run with (:attr:`SumoScenario.traffic_model`)."""
_TRUE, _FALSE = ("1", "yes", "true", "on", "x", "t"), ("0", "no", "false", "off", "-", "f")
"""SUMO's spellings of a boolean option (case-insensitive)."""
#: Option names (and their short forms) of the files the scenario is made of.
FILE_OPTIONS = {"net-file": ("net-file", "n"), "route-files": ("route-files", "r"),
                "additional-files": ("additional-files", "a")}
#: Option names of the time window.
TIME_OPTIONS = {"begin": ("begin", "b"), "end": ("end", "e"), "step-length": ("step-length",)}


class ScenarioError(ValueError):
    """A scenario that cannot be run as given (bad config, no lights, bad scale...)."""


def split_files(value: str) -> list:
    """Split a SUMO file list (comma or space separated) into its entries.

    Parameters
    ----------
    value : str
        The option value, e.g. ``"a.rou.xml, b.rou.xml"``.

    Returns
    -------
    list of str
        Non-empty entries, in order.
    """
    return [v for v in re.split(r"[,\s]+", str(value).strip()) if v]


def parse_time(value, what: str = "time") -> float:
    """A SUMO time value in seconds: ``"3600"``, ``"3600.5"`` or ``"[D:]HH:MM:SS"``.

    Parameters
    ----------
    value : str or float
        The value.
    what : str
        Name used in the error message.

    Returns
    -------
    float
        Seconds.

    Raises
    ------
    ScenarioError
        If the value is not a time.
    """
    text = str(value).strip()
    try:
        if ":" in text:
            parts = [float(p) for p in text.split(":")]
            secs = 0.0
            for p, f in zip(reversed(parts), (1.0, 60.0, 3600.0, 86400.0)):
                secs += p * f
            return secs
        return float(text)
    except ValueError:
        raise ScenarioError(f"{what} is not a time in seconds or [D:]HH:MM:SS: {value!r}") from None


def _parse_config(path: Path) -> dict:
    """Option name -> value of a SUMO configuration file (sections flattened)."""
    try:
        root = ET.parse(str(path)).getroot()
    except ET.ParseError as exc:
        raise ScenarioError(f"cannot read SUMO configuration {path}: {exc}") from exc
    except OSError as exc:
        raise ScenarioError(f"cannot read SUMO configuration {path}: {exc}") from exc
    if root.tag not in ("configuration", "sumoConfiguration"):
        raise ScenarioError(f"{path} is not a SUMO configuration (root <{root.tag}>, expected <configuration>)")
    opts = {}
    for el in root.iter():
        if el is root or "value" not in el.attrib:
            continue
        opts[el.tag] = el.attrib["value"]
    return opts


def _option(opts: dict, names: Sequence[str]):
    for n in names:
        if n in opts:
            return opts[n]
    return None


@dataclasses.dataclass(frozen=True)
class SumoScenario:
    """A SUMO scenario: its network, route and additional files, time window and options.

    Parameters
    ----------
    net_file : str or pathlib.Path
        The network (``.net.xml`` or ``.net.xml.gz``).
    route_files : sequence of str or pathlib.Path
        Route files (vehicles, trips, flows, vehicle types), in load order; none for a
        network whose demand the plant generates.
    additional_files : sequence of str or pathlib.Path
        Additional files (light programs, detectors, vehicle types...), in load order.
    begin : float
        Start of the simulation (s).
    end : float, optional
        End of the simulation (s); None: no end (the plant's ``cap`` ends the run).
    step_length : float, optional
        SUMO step length (s) the scenario asks for; None: SUMO's default (1 s).
    options : dict, optional
        Every other option of the configuration (name -> value as written), kept as the
        configuration sets them when it is run.
    config_file : str or pathlib.Path, optional
        The configuration the scenario was read from (then it is run with ``-c``).
    name : str, optional
        Label; default the configuration's or the network's stem.
    traffic_model : {"scenario", "meso", "micro"}
        SUMO's traffic model the plant runs the scenario with. ``"scenario"`` (default): the
        configuration's own, mesoscopic when it sets ``mesosim`` (then always with
        ``--meso-junction-control``: without it meso ignores the lights), microscopic
        otherwise, so that no control is plain SUMO on the configuration. ``"meso"``: the
        mesoscopic model with junction control (the paper's; several times faster).
        ``"micro"``: the microscopic model.

    Raises
    ------
    FileNotFoundError
        If a file is missing (the message names the file and its option).
    ScenarioError
        If ``end <= begin``, the step length is not positive or the traffic model unknown.
    """

    net_file: Path
    route_files: tuple = ()
    additional_files: tuple = ()
    begin: float = 0.0
    end: float | None = None
    step_length: float | None = None
    options: dict = dataclasses.field(default_factory=dict)
    config_file: Path | None = None
    name: str = ""
    traffic_model: str = "scenario"

    def __post_init__(self):
        set_ = object.__setattr__
        if self.traffic_model not in TRAFFIC_MODELS:
            raise ScenarioError(f"traffic_model must be one of {', '.join(map(repr, TRAFFIC_MODELS))}, "
                                f"got {self.traffic_model!r}")
        set_(self, "net_file", Path(self.net_file))
        set_(self, "route_files", tuple(Path(p) for p in _as_list(self.route_files)))
        set_(self, "additional_files", tuple(Path(p) for p in _as_list(self.additional_files)))
        set_(self, "config_file", None if self.config_file is None else Path(self.config_file))
        set_(self, "options", dict(self.options))
        set_(self, "begin", float(self.begin))
        if self.end is not None:
            set_(self, "end", float(self.end))
            if not self.end > self.begin:
                raise ScenarioError(f"scenario end ({self.end:g} s) must come after its begin ({self.begin:g} s)")
        if self.step_length is not None:
            set_(self, "step_length", float(self.step_length))
            if not (math.isfinite(self.step_length) and self.step_length > 0):
                raise ScenarioError(f"step-length must be a positive number of seconds, got {self.step_length!r}")
        if not self.name:
            src = self.config_file or self.net_file
            set_(self, "name", src.name.split(".")[0])
        where = f"{self.config_file}: " if self.config_file is not None else ""
        for option, files in (("net-file", (self.net_file,)), ("route-files", self.route_files),
                               ("additional-files", self.additional_files)):
            for f in files:
                if not f.is_file():
                    raise FileNotFoundError(f"{where}option '{option}' names a missing file: {f}")

    # -- construction --------------------------------------------------------
    @classmethod
    def from_sumocfg(cls, path, traffic_model: str = "scenario") -> "SumoScenario":
        """Read a SUMO configuration (``.sumocfg``).

        Parameters
        ----------
        path : str or pathlib.Path
            The configuration file. Its ``net-file``, ``route-files`` and
            ``additional-files`` are resolved relative to its folder; ``begin``,
            ``end`` and ``step-length`` give the time window; every other option is
            kept in :attr:`options`.
        traffic_model : {"scenario", "meso", "micro"}
            SUMO's traffic model the plant runs it with (:class:`SumoScenario`).

        Returns
        -------
        SumoScenario

        Raises
        ------
        FileNotFoundError
            If the configuration, or a file it names, is missing (the message names the
            file and the option).
        ScenarioError
            If the configuration is not readable XML, names no network, or holds a bad
            time.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"SUMO configuration not found: {path}")
        opts = _parse_config(path)
        base = path.resolve().parent
        files = {}
        for key, names in FILE_OPTIONS.items():
            value = _option(opts, names)
            files[key] = [Path(f) if Path(f).is_absolute() else base / f for f in split_files(value or "")]
        if not files["net-file"]:
            raise ScenarioError(f"{path}: the configuration names no network (option 'net-file')")
        if len(files["net-file"]) > 1:
            raise ScenarioError(f"{path}: option 'net-file' names {len(files['net-file'])} files; SUMO takes one")
        times = {k: _option(opts, names) for k, names in TIME_OPTIONS.items()}
        begin = parse_time(times["begin"], f"{path}: option 'begin'") if times["begin"] is not None else 0.0
        end = parse_time(times["end"], f"{path}: option 'end'") if times["end"] is not None else None
        if end is not None and end < 0:  # SUMO's -1: no end
            end = None
        step = parse_time(times["step-length"], f"{path}: option 'step-length'") \
            if times["step-length"] is not None else None
        used = {n for names in list(FILE_OPTIONS.values()) + list(TIME_OPTIONS.values()) for n in names}
        rest = {k: v for k, v in opts.items() if k not in used}
        if str(rest.get("random", "false")).strip().lower() in ("true", "1", "yes", "on", "x"):
            logger.warning("%s sets random=true (a new seed from the clock each run); the plant runs it with "
                           "--random false and its own --seed, so that runs repeat and pair by seed", path)
        return cls(files["net-file"][0], tuple(files["route-files"]), tuple(files["additional-files"]),
                   begin=begin, end=end, step_length=step, options=rest, config_file=path.resolve(),
                   traffic_model=traffic_model)

    # -- queries ---------------------------------------------------------------
    def option(self, name: str, default=None):
        """The configuration's value of an option (as written), or ``default``.

        Parameters
        ----------
        name : str
            Long option name (e.g. ``"time-to-teleport"``).
        default : object
            Returned when the configuration does not set it.

        Returns
        -------
        str or object
        """
        return self.options.get(name, default)

    @property
    def mesoscopic(self) -> bool:
        """Whether the plant runs the scenario mesoscopically (:attr:`traffic_model`)."""
        if self.traffic_model != "scenario":
            return self.traffic_model == "meso"
        value = str(self.options.get("mesosim", "false")).strip().lower()
        if value not in _TRUE + _FALSE:
            raise ScenarioError(f"{self.config_file or self.name}: option 'mesosim' is {value!r}, not a boolean SUMO "
                                "reads (true/false, on/off, yes/no, 1/0, x/-, t/f)")
        return value in _TRUE

    @property
    def scale(self) -> float:
        """The configuration's own demand scale (``scale`` option; 1 when unset)."""
        return float(self.options.get("scale", 1.0))

    def read_net(self):
        """The network, parsed by sumolib with its programs (``readNet(withPrograms=True)``).

        Returns
        -------
        sumolib.net.Net

        Raises
        ------
        ScenarioError
            If the file is not a readable SUMO network.
        """
        import sumolib

        try:
            return sumolib.net.readNet(str(self.net_file), withPrograms=True)
        except Exception as exc:  # noqa: BLE001 - sumolib raises plain exceptions / SAX errors
            raise ScenarioError(f"cannot read SUMO network {self.net_file}: {exc}") from exc

    def check_lights(self, net=None) -> list:
        """The traffic-light ids of the network; raise if it has none.

        Parameters
        ----------
        net : sumolib.net.Net, optional
            The parsed network (default :meth:`read_net`).

        Returns
        -------
        list of str

        Raises
        ------
        ScenarioError
            If the network has no traffic light.
        """
        net = self.read_net() if net is None else net
        ids = [t.getID() for t in net.getTrafficLights()]
        if not ids:
            raise ScenarioError(f"network {self.net_file.name} has no traffic lights: nothing to control")
        return ids

    def light_programs(self, net=None) -> dict:
        """Light programs as SUMO loads them: the net's, then each additional file's.

        Parameters
        ----------
        net : sumolib.net.Net, optional
            The parsed network (default :meth:`read_net`).

        Returns
        -------
        dict
            Light id -> ``{"programs": {programID: {"type", "offset", "durations",
            "states"}}, "loaded": programID}``, where ``loaded`` is the program loaded last
            (the one SUMO starts with, unless a WAUT switches it); ``"waut"`` -> set of
            light ids that a WAUT of an additional file may switch. Lights sumolib reads no
            program for have an empty ``programs`` (their running program is read from
            SUMO at run time).
        """
        net = self.read_net() if net is None else net
        out = {}
        for tls in net.getTrafficLights():
            progs = {}
            for pid, prog in tls.getPrograms().items():
                phases = prog.getPhases()
                progs[str(pid)] = {"type": str(getattr(prog, "_type", "static")),
                                   "offset": float(getattr(prog, "_offset", 0) or 0),
                                   "durations": [float(p.duration) for p in phases],
                                   "states": [p.state for p in phases]}
            last = next(reversed(progs)) if progs else None
            out[tls.getID()] = {"programs": progs, "loaded": last}
        waut = set()
        for add in self.additional_files:
            try:
                root = ET.parse(str(add)).getroot()
            except (ET.ParseError, OSError) as exc:
                raise ScenarioError(f"cannot read additional file {add}: {exc}") from exc
            for el in root.iter("tlLogic"):
                lid, pid = el.get("id"), el.get("programID", "0")
                phases = el.findall("phase")
                entry = out.setdefault(lid, {"programs": {}, "loaded": None})
                entry["programs"][pid] = {"type": el.get("type", "static"),
                                          "offset": parse_time(el.get("offset", "0"), "tlLogic offset"),
                                          "durations": [parse_time(p.get("duration"), "phase duration")
                                                        for p in phases],
                                          "states": [p.get("state", "") for p in phases]}
                entry["loaded"] = pid
            for el in root.iter("wautJunction"):
                waut.add(el.get("junctionID"))
        out["waut"] = waut
        return out

    def departures(self, net=None) -> list:
        """Every vehicle of the route files: id, departure time and route.

        ``vehicle`` elements give their route (nested, or a ``route`` id; a route
        distribution gives its most probable route); ``trip`` elements are routed on the
        fastest path at free-flow speed (sumolib); ``flow`` elements are expanded into
        vehicles evenly spaced over ``[begin, end]`` (``number``, ``period``,
        ``vehsPerHour``; ``probability`` as its expected rate). Persons, containers and
        vehicles with a non-numeric departure (``triggered``...) are left out (logged).

        Parameters
        ----------
        net : sumolib.net.Net, optional
            The parsed network (default :meth:`read_net`), for routing trips.

        Returns
        -------
        list of tuple (str, float, tuple of str)
            ``(vehicle id, depart_s, route edges)`` sorted by departure; computed once
            per scenario object (trips are routed in Python, one shortest path each).
        """
        cached = self.__dict__.get("_departures")
        if cached is not None:
            return list(cached)
        net = self.read_net() if net is None else net
        routes, dists = {}, {}
        out, skipped = [], 0
        end_default = self.end if self.end is not None else self.begin + 3600.0
        for rf in self.route_files:
            try:
                root = ET.parse(str(rf)).getroot()
            except (ET.ParseError, OSError) as exc:
                raise ScenarioError(f"cannot read route file {rf}: {exc}") from exc
            for el in root:  # named routes first (they may be used before they appear)
                if el.tag == "route" and el.get("id"):
                    routes[el.get("id")] = tuple(el.get("edges", "").split())
                elif el.tag == "routeDistribution" and el.get("id"):
                    dists[el.get("id")] = _best_route(el, routes)
            for el in root:
                if el.tag not in ("vehicle", "trip", "flow"):
                    if el.tag in ("person", "personFlow", "container", "containerFlow"):
                        skipped += 1
                    continue
                edges = self._route_of(el, routes, dists, net)
                if not edges:
                    skipped += 1
                    continue
                if el.tag == "flow":
                    for k, t in enumerate(_flow_times(el, self.begin, end_default)):
                        out.append((f"{el.get('id')}.{k}", t, edges))
                    continue
                try:
                    t = parse_time(el.get("depart", "0"), "depart")
                except ScenarioError:
                    skipped += 1
                    continue
                out.append((el.get("id"), t, edges))
        if skipped:
            logger.info("%s: %d route element(s) without a usable route or departure left out of the "
                        "forecast", self.name, skipped)
        out.sort(key=lambda r: r[1])
        object.__setattr__(self, "_departures", tuple(out))  # routing trips is slow: once per scenario
        return out

    @staticmethod
    def _route_of(el, routes: dict, dists: dict, net) -> tuple:
        """Route edges of a vehicle / trip / flow element (routing trips at free flow)."""
        nested = el.find("route")
        if nested is not None and nested.get("edges"):
            return tuple(nested.get("edges").split())
        nested = el.find("routeDistribution")
        if nested is not None and _best_route(nested, routes):
            return _best_route(nested, routes)
        ref = el.get("route")
        if ref:
            return routes.get(ref) or dists.get(ref) or ()
        src, dst = el.get("from"), el.get("to")
        if src and dst and net.hasEdge(src) and net.hasEdge(dst):
            via = el.get("via", "").split()
            legs = [src] + via + [dst]
            path = [src]
            for a, b in zip(legs[:-1], legs[1:]):
                found, _ = net.getFastestPath(net.getEdge(a), net.getEdge(b))
                if not found:
                    return ()
                path += [e.getID() for e in found[1:]]
            return tuple(path)
        return ()


def _best_route(dist, routes: dict) -> tuple:
    """Edges of the most probable route of a ``routeDistribution`` element (``()`` if none)."""
    best = max(dist.findall("route"), key=lambda r: float(r.get("probability", 1.0)), default=None)
    if best is None:
        return ()
    return tuple(best.get("edges", "").split()) if best.get("edges") else routes.get(best.get("refId"), ())


def _as_list(files) -> list:
    if files is None:
        return []
    if isinstance(files, (str, Path)):
        return split_files(str(files)) if isinstance(files, str) else [files]
    return list(files)


def _flow_times(el, begin: float, end: float) -> Iterable[float]:
    """Departure times of a ``flow`` element, evenly spaced."""
    b = parse_time(el.get("begin", begin), "flow begin")
    e = parse_time(el.get("end", end), "flow end")
    if el.get("number") is not None:
        n = int(float(el.get("number")))
        return [b + (e - b) * k / max(n, 1) for k in range(n)]
    if el.get("period") is not None:
        text = el.get("period")
        if text.startswith("exp("):  # Poisson: its expected rate
            period = 1.0 / float(text[4:-1])
        else:
            period = parse_time(text, "flow period")
    elif el.get("vehsPerHour") is not None:
        period = 3600.0 / float(el.get("vehsPerHour"))
    elif el.get("perHour") is not None:
        period = 3600.0 / float(el.get("perHour"))
    elif el.get("probability") is not None:
        period = 1.0 / float(el.get("probability"))
    else:
        return []
    if not period > 0:
        return []
    n = int(math.floor((e - b) / period + 1e-9))
    return [b + k * period for k in range(n)]
