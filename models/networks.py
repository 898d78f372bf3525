"""Road networks for the SUMO plant: a validated container and the paper's lattice.

A :class:`Network` bundles a SUMO network file, a partition of (some of) its
edges into named regions and the ids of the traffic lights a controller acts
on. :func:`lattice` builds the 64-junction, 208-road lattice of the paper's
case study 1 (see ``docs/calibration.md`` and the shared ``lattice.md``) with
SUMO's ``netconvert`` from the ``eclipse-sumo`` wheel and caches it on disk.

Lattice conventions
-------------------
* Coordinates are metres, origin at the lower-left corner of the outer
  700 m x 700 m square; node ``n{i}_{j}`` sits at ``(100 i, 100 j)``.
* Every road is two-way with one single-lane SUMO edge per direction; the
  edge from ``n{a}`` to ``n{b}`` is called ``"n{a}-n{b}"``, e.g. ``"n2_3-n3_3"``.
* The 12 controlled junctions (the 4 interior core nodes and the 8 core
  boundary nodes where the connections enter) are ``traffic_light`` nodes
  whose ids are also their traffic-light ids, with netconvert's default
  static program (two green stages, each followed by a yellow phase) at the
  requested cycle length. Every other junction is a ``priority`` junction
  (netconvert decides the major road from the geometry; no right-before-left).
* Regions: ``"inner"`` holds the 48 directed core-grid edges, ``"outer"`` the
  other 160 (rings, spokes and connections), in this order.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Mapping, Sequence

__all__ = [
    "Network",
    "lattice",
    "lattice_layout",
    "netconvert_binary",
    "sumo_home",
    "check_sumo_versions",
    "SUMO_ENGINES",
    "run_tool",
    "LATTICE_LIGHTS",
    "LATTICE_CYCLE",
]

from identification.atomic import write_text_atomic

logger = logging.getLogger(__name__)

#: Grid positions (in units of 100 m) of the 12 controlled junctions of the lattice.
LATTICE_LIGHT_POSITIONS = (
    (3, 3), (4, 3), (3, 4), (4, 4),
    (2, 3), (2, 4), (5, 3), (5, 4), (3, 2), (4, 2), (3, 5), (4, 5),
)


def _node_id(i: int, j: int) -> str:
    return f"n{i}_{j}"


#: Traffic-light ids of the 12 controlled junctions of the lattice.
LATTICE_LIGHTS = tuple(_node_id(i, j) for i, j in LATTICE_LIGHT_POSITIONS)


SUMO_ENGINES = ("libsumo", "eclipse-sumo")
"""The packages that each hold a SUMO engine: the plants' in-process one, and the ``sumo`` binary
(probes, ``mode="traci"``, plain-SUMO runs). Of different versions they run differently."""


@functools.lru_cache(maxsize=1)
def check_sumo_versions() -> dict:
    """The installed versions of :data:`SUMO_ENGINES`; warns (once per process) when they differ.

    A plant run in-process (libsumo) and a ``sumo`` run of the same files agree only when both
    are one SUMO version: with libsumo 1.28.0 and eclipse-sumo 1.29.0, no control through the
    plant is no longer plain SUMO (the mesoscopic travel times differ). ``make`` installs
    matching ones (``constraints.txt``).

    Returns
    -------
    dict
        Package name -> version, for those installed.
    """
    from importlib import metadata

    found = {}
    for name in SUMO_ENGINES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    if len(set(found.values())) > 1:
        logger.warning("SUMO versions differ: %s. The plants' in-process runs (libsumo) and sumo's runs "
                       "(probes, mode='traci', plain SUMO) then run different engines and do not agree; "
                       "install one version of both (e.g. pip install -c constraints.txt, as make does)",
                       ", ".join(f"{k} {v}" for k, v in found.items()))
    return found


def sumo_home() -> Path:
    """Return the SUMO installation of the ``eclipse-sumo`` wheel (its version checked against libsumo's).

    Returns
    -------
    pathlib.Path
        ``sumo.SUMO_HOME``.

    Raises
    ------
    FileNotFoundError
        If the ``eclipse-sumo`` package is not installed.
    """
    try:
        import sumo  # the eclipse-sumo wheel
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise FileNotFoundError(
            "the eclipse-sumo package is not installed (pip install eclipse-sumo); "
            "it provides SUMO_HOME with the sumo and netconvert binaries") from exc
    check_sumo_versions()
    return Path(sumo.SUMO_HOME)


def run_tool(cmd, what: str, cwd=None, log=None, output=None) -> None:
    """Run a SUMO program or tool (``netconvert``, ``sumo``, ``randomTrips.py`` ...) to its end.

    Parameters
    ----------
    cmd : sequence
        The command line (items converted with ``str``).
    what : str
        What the command does, for the error message (e.g. ``"netconvert building net.xml"``).
    cwd : str or pathlib.Path, optional
        Folder to run it in.
    log : str or pathlib.Path, optional
        A log file the command writes (SUMO's ``--log``): its last lines go into the error.
    output : str or pathlib.Path, optional
        A file the command must have written: its absence is a failure too.

    Raises
    ------
    RuntimeError
        If the command exits with an error or does not write ``output``; the message holds
        its exit code and the tail of its output (or of ``log``).
    FileNotFoundError
        If the ``eclipse-sumo`` package is not installed (:func:`sumo_home`).
    """
    env = dict(os.environ, SUMO_HOME=str(sumo_home()))
    res = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, env=env, cwd=cwd)
    if res.returncode == 0 and (output is None or Path(output).is_file()):
        return
    tail = f"{res.stdout[-2000:]}\n{res.stderr[-2000:]}".strip()
    if log is not None and Path(log).is_file():  # the log's tail, and what was printed before it opened
        logged = "\n".join(Path(log).read_text(errors="replace").strip().splitlines()[-5:])
        tail = "\n".join(t for t in (logged, res.stdout.strip()[-500:], res.stderr.strip()[-500:]) if t)
    why = f"exit {res.returncode}" if res.returncode else f"no {Path(output).name} written"
    raise RuntimeError(f"{what} failed ({why}):\n{tail}")


def _sumo_tool(name: str) -> Path:
    path = sumo_home() / "bin" / name
    if not path.is_file() or not os.access(path, os.X_OK):
        raise FileNotFoundError(
            f"SUMO binary {name!r} not found (or not executable) at {path}; "
            "reinstall the eclipse-sumo package")
    return path


def netconvert_binary() -> Path:
    """Path of ``netconvert`` inside the ``eclipse-sumo`` wheel.

    Returns
    -------
    pathlib.Path
        The executable.

    Raises
    ------
    FileNotFoundError
        If the binary is missing.
    """
    return _sumo_tool("netconvert")


@dataclasses.dataclass
class Network:
    """A SUMO network with regions and controlled traffic lights.

    Parameters
    ----------
    net_file : str or pathlib.Path
        Path of the ``.net.xml`` (or ``.net.xml.gz``) file.
    regions : dict of str to list of str
        Region name -> ordered list of edge ids. The order of the regions
        defines the order of the plant outputs and of the demand matrix; the
        order of the edges defines the order of the per-road data.
    controlled_lights : list of str
        Traffic-light ids a controller sets (one input each, in this order).
    name : str, optional
        Label used in logs and file names.
    meta : dict, optional
        Free-form description of how the network was built.

    Notes
    -----
    Use :meth:`from_files` to build a validated instance; the constructor
    itself does not read the file.
    """

    net_file: Path
    regions: dict
    controlled_lights: list
    name: str = "network"
    meta: dict = dataclasses.field(default_factory=dict)
    _net: object = dataclasses.field(default=None, repr=False, compare=False)

    # -- construction ------------------------------------------------------
    @classmethod
    def from_files(cls, net_file, regions: Mapping[str, Sequence[str]],
                   controlled_lights: Sequence[str], name: str | None = None,
                   meta: dict | None = None) -> "Network":
        """Read and validate a network.

        Parameters
        ----------
        net_file : str or pathlib.Path
            Path of the SUMO ``.net.xml`` or ``.net.xml.gz`` file.
        regions : mapping of str to sequence of str
            Region name -> ordered edge ids; regions must be non-empty and
            disjoint.
        controlled_lights : sequence of str
            Ids of traffic lights (TLS ids) present in the network.
        name : str, optional
            Label; defaults to the file's stem.
        meta : dict, optional
            Free-form description.

        Returns
        -------
        Network
            The validated network, with the parsed sumolib net attached.

        Raises
        ------
        FileNotFoundError
            If ``net_file`` does not exist.
        ValueError
            If the file is not a readable SUMO network, a region is empty,
            regions overlap, a region names unknown edges, or a light id is
            unknown.
        """
        import sumolib

        path = Path(net_file)
        if not path.is_file():
            raise FileNotFoundError(f"SUMO network file not found: {path}")
        try:
            net = sumolib.net.readNet(str(path), withPrograms=True)
        except Exception as exc:  # sumolib raises plain exceptions / SAX errors
            raise ValueError(f"cannot read SUMO network file {path}: {exc}") from exc
        if not net.getEdges():
            raise ValueError(f"SUMO network file {path} holds no edges (not a .net.xml?)")

        regions = {str(k): [str(e) for e in v] for k, v in dict(regions).items()}
        if not regions:
            raise ValueError("at least one region is required")
        seen: dict = {}
        for rname, edges in regions.items():
            if not edges:
                raise ValueError(f"region {rname!r} has no edges")
            unknown = [e for e in edges if not net.hasEdge(e)]
            if unknown:
                shown = ", ".join(unknown[:20]) + (" ..." if len(unknown) > 20 else "")
                raise ValueError(
                    f"region {rname!r} names {len(unknown)} edge(s) not in {path.name}: {shown}")
            dup = sorted({e for e in edges if e in seen})
            if dup or len(set(edges)) != len(edges):
                raise ValueError(f"region {rname!r} repeats or shares edges: "
                                 f"{', '.join(dup) or 'duplicate within region'}")
            seen.update({e: rname for e in edges})

        lights = [str(t) for t in controlled_lights]
        tls_ids = {t.getID() for t in net.getTrafficLights()}
        unknown = [t for t in lights if t not in tls_ids]
        if unknown:
            raise ValueError(f"traffic light(s) not in {path.name}: {', '.join(unknown)}")
        if len(set(lights)) != len(lights):
            raise ValueError("controlled_lights contains duplicates")
        return cls(net_file=path, regions=regions, controlled_lights=lights,
                   name=name or path.name.split(".")[0], meta=dict(meta or {}), _net=net)

    # -- queries -------------------------------------------------------------
    @property
    def net(self):
        """The parsed ``sumolib.net.Net`` (read lazily)."""
        if self._net is None:
            import sumolib
            self._net = sumolib.net.readNet(str(self.net_file), withPrograms=True)
        return self._net

    @property
    def region_names(self) -> tuple:
        """Region names in output order."""
        return tuple(self.regions)

    @property
    def edges(self) -> list:
        """All region edges, region by region, in order (the per-road order)."""
        return [e for edges in self.regions.values() for e in edges]

    def region_of(self) -> dict:
        """Map each region edge to its region name.

        Returns
        -------
        dict of str to str
        """
        return {e: r for r, edges in self.regions.items() for e in edges}

    def edge_geometry(self) -> dict:
        """Length (m) and lane count of every region edge.

        Returns
        -------
        dict of str to tuple (float, int)
            Edge id -> ``(length_m, lanes)``.
        """
        out = {}
        for e in self.edges:
            edge = self.net.getEdge(e)
            out[e] = (float(edge.getLength()), int(edge.getLaneNumber()))
        return out

    def origin_edges(self, kind: str = "region", region: str = "outer") -> list:
        """Edges where trips start.

        Parameters
        ----------
        kind : {"region", "boundary"}
            ``"region"`` (the calibrated choice): every edge of ``region``.
            ``"boundary"``: the edges of ``region`` leaving a node of the outer
            boundary (for the lattice: 56 outer-ring edges and 24 inward spokes);
            only defined for networks built by :func:`lattice`.
        region : str
            Origin region name.

        Returns
        -------
        list of str

        Raises
        ------
        ValueError
            If the region or kind is unknown.
        """
        if region not in self.regions:
            raise ValueError(f"unknown region {region!r}; have {list(self.regions)}")
        edges = list(self.regions[region])
        if kind == "region":
            return edges
        if kind == "boundary":
            boundary = set(self.meta.get("boundary_nodes", ()))
            if not boundary:
                raise ValueError("kind='boundary' needs meta['boundary_nodes'] (lattice networks)")
            return [e for e in edges if self.net.getEdge(e).getFromNode().getID() in boundary]
        raise ValueError(f"unknown origin kind {kind!r}; use 'region' or 'boundary'")


# ---------------------------------------------------------------------------
# the lattice of case study 1
# ---------------------------------------------------------------------------

def lattice_layout() -> dict:
    """Nodes, two-way roads and regions of the paper's lattice (no SUMO needed).

    Returns
    -------
    dict
        ``nodes``: dict node id -> (x, y) in metres; ``roads``: list of
        undirected ``(node_a, node_b)`` pairs; ``inner_roads``: the subset in
        the core grid; ``lights``: the 12 controlled node ids;
        ``boundary_nodes``: the 28 nodes of the outer ring.
    """
    nodes = {}
    outer = [(i, j) for i in range(8) for j in range(8) if i in (0, 7) or j in (0, 7)]
    second = [(i, j) for i in range(1, 7) for j in range(1, 7) if i in (1, 6) or j in (1, 6)]
    core = [(i, j) for i in range(2, 6) for j in range(2, 6)]
    for i, j in outer + second + core:
        nodes[_node_id(i, j)] = (100.0 * i, 100.0 * j)

    def ring(lo, hi):
        segs = []
        for k in range(lo, hi):
            segs += [((k, lo), (k + 1, lo)), ((k, hi), (k + 1, hi)),
                     ((lo, k), (lo, k + 1)), ((hi, k), (hi, k + 1))]
        return segs

    roads = ring(0, 7) + ring(1, 6)
    for k in range(1, 7):  # spokes between the rings
        roads += [((k, 0), (k, 1)), ((k, 6), (k, 7)), ((0, k), (1, k)), ((6, k), (7, k))]
    roads += [((3, 5), (3, 6)), ((4, 5), (4, 6)), ((3, 2), (3, 1)), ((4, 2), (4, 1)),
              ((2, 3), (1, 3)), ((2, 4), (1, 4)), ((5, 3), (6, 3)), ((5, 4), (6, 4))]
    inner = []
    for a in range(2, 6):
        for b in range(2, 5):
            inner += [((b, a), (b + 1, a)), ((a, b), (a, b + 1))]
    roads += inner
    to_ids = lambda segs: [(_node_id(*p), _node_id(*q)) for p, q in segs]  # noqa: E731
    return {
        "nodes": nodes,
        "roads": to_ids(roads),
        "inner_roads": to_ids(inner),
        "lights": list(LATTICE_LIGHTS),
        "boundary_nodes": [_node_id(i, j) for i, j in outer],
    }


def _atomic_write_text(path: Path, text: str) -> None:
    write_text_atomic(path, text)


def _default_cache_dir() -> Path:
    env = os.environ.get("DEEPC_TRAFFIC_CACHE")
    if env:
        return Path(env) / "networks"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "deepc-traffic" / "networks"


def cached_net_file(prefix: str, params: dict, out_dir=None) -> Path:
    """Where a generated network of these parameters is cached: ``<folder>/<prefix>-<hash>.net.xml``.

    The hash covers ``params`` and the SUMO version (added to ``params``), so a cached file is
    reused only when everything matches. The folder (``out_dir``, default
    ``$DEEPC_TRAFFIC_CACHE/networks`` or ``~/.cache/deepc-traffic/networks``) is created.
    """
    try:
        import sumo
        params["sumo"] = getattr(sumo, "__version__", "") or sumo_home().name
    except ImportError:  # pragma: no cover
        pass
    key = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:10]
    folder = Path(out_dir) if out_dir is not None else _default_cache_dir()
    folder.mkdir(parents=True, exist_ok=True)
    return folder / f"{prefix}-{key}.net.xml"


#: Calibrated cycle (s) of the lattice's lights (``docs/calibration.md``).
LATTICE_CYCLE = 65.0


def lattice(out_dir=None, cycle: float = LATTICE_CYCLE, speed: float = 13.89, lanes: int = 1,
            yellow: float = 3.0, rebuild: bool = False) -> Network:
    """Build (or load from the cache) the lattice network of case study 1.

    Parameters
    ----------
    out_dir : str or pathlib.Path, optional
        Folder for the generated files. Defaults to a cache folder
        (``$DEEPC_TRAFFIC_CACHE/networks`` or ``~/.cache/deepc-traffic/networks``).
        Files are named by a hash of the parameters and the SUMO version, so
        a cached net is reused only when everything matches.
    cycle : float
        Cycle length (s) of the 12 traffic-light programs (netconvert's
        ``--tls.cycle.time``; netconvert's own default is 90 s; the default,
        :data:`LATTICE_CYCLE` = 65 s, is the calibrated value of ``docs/calibration.md``).
    speed : float
        Speed limit of every edge (m/s); 13.89 m/s = 50 km/h.
    lanes : int
        Lanes per direction (1 as in the calibration).
    yellow : float
        Yellow time (s) of each stage change (``--tls.yellow.time``).
    rebuild : bool
        Rebuild even when a cached file exists.

    Returns
    -------
    Network
        With regions ``"inner"`` (48 edges) and ``"outer"`` (160 edges) and
        the 12 controlled lights; ``meta`` records the parameters.

    Raises
    ------
    ValueError
        If a parameter is out of range.
    FileNotFoundError
        If netconvert is missing.
    RuntimeError
        If netconvert fails (its output is included).
    """
    if not cycle > 4 * yellow:
        raise ValueError(f"cycle={cycle} s must exceed 4 * yellow ({4 * yellow} s)")
    if speed <= 0 or lanes < 1 or yellow <= 0:
        raise ValueError(f"need speed > 0, lanes >= 1 and yellow > 0 (got {speed}, {lanes}, {yellow})")
    layout = lattice_layout()
    params = {"cycle": float(cycle), "speed": float(speed), "lanes": int(lanes),
              "yellow": float(yellow), "version": 2}
    net_file = cached_net_file("lattice", params, out_dir)

    if rebuild or not net_file.is_file():
        _build_lattice(layout, net_file, params)
    else:
        logger.debug("using cached lattice %s", net_file)

    lights = set(layout["lights"])
    inner_pairs = set(layout["inner_roads"])
    inner, outer = [], []
    for a, b in layout["roads"]:
        for u, v in ((a, b), (b, a)):
            ((inner if (a, b) in inner_pairs else outer)).append(f"{u}-{v}")
    meta = dict(params, builder="models.networks.lattice",
                boundary_nodes=layout["boundary_nodes"], lights_other="priority")
    net = Network.from_files(net_file, {"inner": inner, "outer": outer},
                             [t for t in LATTICE_LIGHTS if t in lights],
                             name="lattice", meta=meta)
    return net


def _build_lattice(layout: dict, net_file: Path, params: dict) -> None:
    netconvert = netconvert_binary()
    lights = set(layout["lights"])
    nodes_xml = ["<nodes>"]
    for nid, (x, y) in layout["nodes"].items():
        ntype = "traffic_light" if nid in lights else "priority"
        nodes_xml.append(f'    <node id="{nid}" x="{x:.2f}" y="{y:.2f}" type="{ntype}"/>')
    nodes_xml.append("</nodes>\n")
    edges_xml = ["<edges>"]
    for a, b in layout["roads"]:
        for u, v in ((a, b), (b, a)):
            edges_xml.append(
                f'    <edge id="{u}-{v}" from="{u}" to="{v}" numLanes="{params["lanes"]}" '
                f'speed="{params["speed"]:.4f}" priority="1"/>')
    edges_xml.append("</edges>\n")

    with tempfile.TemporaryDirectory(prefix="lattice-build-", dir=str(net_file.parent)) as tmp:
        nod = Path(tmp) / "lattice.nod.xml"
        edg = Path(tmp) / "lattice.edg.xml"
        out = Path(tmp) / "lattice.net.xml"
        nod.write_text("\n".join(nodes_xml), encoding="utf-8")
        edg.write_text("\n".join(edges_xml), encoding="utf-8")
        cmd = [str(netconvert), "--node-files", str(nod), "--edge-files", str(edg),
               "--output-file", str(out), "--tls.cycle.time", f"{params['cycle']:g}",
               "--tls.yellow.time", f"{params['yellow']:g}", "--no-warnings", "true",
               "--offset.disable-normalization", "true"]
        logger.info("building lattice network: %s", " ".join(cmd))
        run_tool(cmd, f"netconvert building {net_file}", output=out)
        os.replace(out, net_file)
