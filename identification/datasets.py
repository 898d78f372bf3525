"""Input/output data sets stored in HDF5 files (h5py).

A :class:`Dataset` holds several :class:`Trajectory` objects (time-major
``u (T, m)``, ``y (T, p)``, optional extra ``(T, ...)`` arrays such as per-road
densities) plus file-level metadata. File layout::

    /                       attrs: format, format_version, n_trajectories, metadata (JSON), sha256
    /traj_000/u             (T, m) dataset, dtype kept; attrs: sha256
    /traj_000/y             (T, p) dataset; attrs: sha256
    /traj_000/extra/<name>  (T, ...) datasets; attrs: sha256
    /traj_000               attrs: dt, input_names, output_names, input_units,
                            output_units, extra_names, metadata (all JSON), sha256

Arrays round-trip bit-exactly (dtype and NaN payloads included). Metadata must
be JSON-serialisable; it comes back as JSON gives it (tuples become lists,
non-string dict keys are rejected). Writes are atomic: the file is written to
a temporary file in the same directory, flushed and fsynced, then moved over
the target with :func:`os.replace`; on failure the target is untouched and the
temporary file is removed. The file gets the mode the umask gives
(:func:`identification.atomic.atomic_path`).

Integrity (format version 2). Every array is checked twice on loading:

* by HDF5 itself: each non-empty array is stored chunked with the Fletcher-32
  filter, so a damaged chunk fails to read (empty arrays have no chunks to
  filter; HDF5 cannot chunk them in every version);
* end to end: its ``sha256`` attribute is the SHA-256 of its name, dtype,
  shape and bytes, recomputed from the array read back (this covers empty
  arrays, and chunk indices that point at the wrong, intact, chunk).

Each group's ``sha256`` attribute is the SHA-256 of its other attributes
(``dt``, names, units, metadata, ``n_trajectories``...), which the HDF5 object
headers of the default file format do not checksum. :func:`load_dataset`
raises :class:`CorruptDatasetError` (a :class:`ValueError`) naming the file
and the dataset, group or attribute for a truncated file, a checksum that
fails, or a missing group, array or attribute.

Files of format version 1 (written before checksums existed) still load, but
unverified: a warning is logged, and ``load_dataset(path,
require_checksums=True)`` refuses them.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from .atomic import atomic_path

__all__ = ["Trajectory", "Dataset", "save_dataset", "load_dataset", "CorruptDatasetError",
           "FORMAT_NAME", "FORMAT_VERSION"]

logger = logging.getLogger(__name__)

FORMAT_NAME = "deepc-traffic-dataset"
FORMAT_VERSION = 2
CHECKSUM_VERSION = 2
"""First format version whose files carry checksums (earlier ones load unverified)."""
CHECKSUM_ATTR = "sha256"
_TRAJ_ATTRS = ("dt", "input_names", "output_names", "input_units", "output_units", "extra_names", "metadata")
_ROOT_ATTRS = ("n_trajectories", "metadata")


class CorruptDatasetError(ValueError):
    """A data set file is truncated, damaged or incomplete (the message names the file and the part)."""


def _to_json(value, what: str) -> str:
    try:
        return json.dumps(value, allow_nan=True, sort_keys=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-serialisable (str/int/float/bool/None, lists, dicts "
                         f"with string keys): {exc}") from None


def _check_json_keys(value, what: str) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise ValueError(f"{what} has a non-string key {k!r}; JSON would turn it into a string")
            _check_json_keys(v, f"{what}[{k!r}]")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_json_keys(v, f"{what}[{i}]")


def _names(values, count: int, what: str, default_prefix: str | None) -> list:
    if values is None:
        return [f"{default_prefix}{i}" for i in range(count)] if default_prefix else [""] * count
    if isinstance(values, str):
        values = [values]
    values = list(values)
    if len(values) != count:
        raise ValueError(f"{what} has {len(values)} entries but the array has {count} columns")
    if not all(isinstance(v, str) for v in values):
        raise ValueError(f"{what} must all be strings, got {values!r}")
    return values


def _as_array(a, name: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool):
        raise ValueError(f"{name} must be a numeric array, got dtype {arr.dtype}")
    return arr


@dataclass
class Trajectory:
    """One experiment: time-aligned inputs, outputs and optional extra signals.

    Parameters
    ----------
    u : array_like
        Inputs ``(T, m)`` (a 1-D array is taken as one input). The dtype is kept.
    y : array_like
        Outputs ``(T, p)``, same ``T`` as ``u``.
    dt : float
        Sampling time (seconds, by convention).
    input_names, output_names : list of str, optional
        One name per column; default ``u0, u1, ...`` / ``y0, y1, ...``.
    input_units, output_units : list of str, optional
        One unit string per column; default empty strings.
    extra : dict of str to array_like
        Further signals with first dimension ``T`` (e.g. per-road densities
        ``(T, s)``). Keys must not contain ``/``.
    metadata : dict
        Free JSON-serialisable values (nested dicts/lists allowed).

    Raises
    ------
    ValueError
        On shape mismatches, name/unit counts that do not match the columns,
        non-numeric arrays, or metadata that JSON cannot represent.
    """

    u: np.ndarray
    y: np.ndarray
    dt: float = 1.0
    input_names: list | None = None
    output_names: list | None = None
    input_units: list | None = None
    output_units: list | None = None
    extra: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.u = _as_array(self.u, "u")
        self.y = _as_array(self.y, "y")
        if self.u.ndim == 1:
            self.u = self.u[:, None]
        if self.y.ndim == 1:
            self.y = self.y[:, None]
        if self.u.ndim != 2 or self.y.ndim != 2:
            raise ValueError(f"u and y must be time-major 2-D arrays (T, m) and (T, p); got shapes "
                             f"{self.u.shape} and {self.y.shape}")
        T = self.u.shape[0]
        if self.y.shape[0] != T:
            raise ValueError(f"u has {T} samples but y has {self.y.shape[0]}; they must be time-aligned")
        dt = float(self.dt)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive finite number, got {self.dt!r}")
        self.dt = dt
        self.input_names = _names(self.input_names, self.u.shape[1], "input_names", "u")
        self.output_names = _names(self.output_names, self.y.shape[1], "output_names", "y")
        self.input_units = _names(self.input_units, self.u.shape[1], "input_units", None)
        self.output_units = _names(self.output_units, self.y.shape[1], "output_units", None)
        if not isinstance(self.extra, dict):
            raise ValueError(f"extra must be a dict of arrays, got {type(self.extra).__name__}")
        extra = {}
        for key, arr in self.extra.items():
            if not isinstance(key, str) or not key or "/" in key or key == ".":
                raise ValueError(f"extra key {key!r} must be a non-empty string without '/'")
            arr = _as_array(arr, f"extra[{key!r}]")
            if arr.ndim == 0 or arr.shape[0] != T:
                raise ValueError(f"extra[{key!r}] must have first dimension T={T}, got shape {arr.shape}")
            extra[key] = arr
        self.extra = extra
        if not isinstance(self.metadata, dict):
            raise ValueError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        _check_json_keys(self.metadata, "metadata")
        _to_json(self.metadata, "metadata")

    @property
    def length(self) -> int:
        """Number of samples ``T``."""
        return int(self.u.shape[0])

    @property
    def w(self) -> np.ndarray:
        """Stacked signal ``[u, y]`` of shape ``(T, m + p)`` (float)."""
        return np.hstack([self.u.astype(float), self.y.astype(float)])


@dataclass
class Dataset:
    """Several trajectories plus file-level metadata.

    Parameters
    ----------
    trajectories : list of Trajectory
        The experiments (may differ in length; signal counts may differ too,
        though identification routines expect them equal).
    metadata : dict
        Free JSON-serialisable file-level values.
    """

    trajectories: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.trajectories, Trajectory):
            self.trajectories = [self.trajectories]
        self.trajectories = list(self.trajectories)
        for i, t in enumerate(self.trajectories):
            if not isinstance(t, Trajectory):
                raise ValueError(f"trajectories[{i}] is a {type(t).__name__}, not a Trajectory")
        if not isinstance(self.metadata, dict):
            raise ValueError(f"metadata must be a dict, got {type(self.metadata).__name__}")
        _check_json_keys(self.metadata, "metadata")
        _to_json(self.metadata, "metadata")

    def __len__(self) -> int:
        return len(self.trajectories)

    def __iter__(self):
        return iter(self.trajectories)

    def __getitem__(self, index) -> Trajectory:
        return self.trajectories[index]

    @property
    def us(self) -> list:
        """Input arrays of all trajectories (for :mod:`identification.sysid`)."""
        return [t.u for t in self.trajectories]

    @property
    def ys(self) -> list:
        """Output arrays of all trajectories."""
        return [t.y for t in self.trajectories]

    def save(self, path, compression: str | None = None) -> Path:
        """Write atomically to ``path``; see :func:`save_dataset`."""
        return save_dataset(path, self, compression=compression)

    @classmethod
    def load(cls, path, require_checksums: bool = False) -> "Dataset":
        """Read from ``path``; see :func:`load_dataset`."""
        return load_dataset(path, require_checksums=require_checksums)


def _digest(parts: Iterable[bytes]) -> str:
    """SHA-256 (hex) of length-prefixed byte strings (no two sequences collide by concatenation)."""
    h = hashlib.sha256()
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()


def _array_digest(name: str, arr: np.ndarray) -> str:
    """Checksum of an array's name, dtype, shape and bytes."""
    return _digest([name.encode(), arr.dtype.str.encode(), repr(tuple(arr.shape)).encode(),
                    np.ascontiguousarray(arr).tobytes()])


def _attrs_digest(node: h5py.Group) -> str:
    """Checksum of a group's attributes (all but the checksum itself), as h5py reads them back."""
    parts = []
    for key in sorted(k for k in node.attrs if k != CHECKSUM_ATTR):
        value = node.attrs[key]
        parts.append(key.encode())
        if isinstance(value, str):
            parts += [b"str", value.encode("utf-8", "surrogatepass")]
        elif isinstance(value, bytes):
            parts += [b"bytes", value]
        else:
            arr = np.asarray(value)
            parts += [arr.dtype.str.encode(), repr(arr.shape).encode(), arr.tobytes()]
    return _digest(parts)


def _write_array(group: h5py.Group, name: str, arr: np.ndarray, compression: str | None) -> None:
    """Write one array: chunked with Fletcher-32 (and ``compression``) when non-empty, plus its SHA-256."""
    if arr.size and arr.ndim:
        kwargs = {"chunks": True, "fletcher32": True}
        if compression:
            kwargs["compression"] = compression
    else:  # HDF5 cannot chunk a scalar, nor (in every version) an empty array: the SHA-256 alone checks it
        kwargs = {}
    ds = group.create_dataset(name, data=arr, **kwargs)
    ds.attrs[CHECKSUM_ATTR] = _array_digest(name, arr)


def _write_trajectory(group: h5py.Group, traj: Trajectory, compression: str | None = None) -> None:
    """Write one trajectory into an (empty) HDF5 group."""
    _write_array(group, "u", traj.u, compression)
    _write_array(group, "y", traj.y, compression)
    ex = group.create_group("extra")
    for key, arr in traj.extra.items():
        _write_array(ex, key, arr, compression)
    group.attrs["dt"] = np.float64(traj.dt)
    for attr in ("input_names", "output_names", "input_units", "output_units"):
        group.attrs[attr] = json.dumps(getattr(traj, attr))
    group.attrs["extra_names"] = json.dumps(list(traj.extra))
    group.attrs["metadata"] = _to_json(traj.metadata, "trajectory metadata")
    group.attrs[CHECKSUM_ATTR] = _attrs_digest(group)


def save_dataset(path, dataset: Dataset, compression: str | None = None) -> Path:
    """Write a data set to an HDF5 file atomically, with checksums.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its directory must exist. An existing file is replaced
        only once the new one is completely written and synced.
    dataset : Dataset or Trajectory or list of Trajectory
        What to store.
    compression : str, optional
        h5py lossless filter for the arrays (e.g. ``"gzip"``); none by default.
        The Fletcher-32 checksum filter is always applied (see the module notes).

    Returns
    -------
    pathlib.Path
        The written path.

    Raises
    ------
    FileNotFoundError
        If the target directory does not exist.
    ValueError
        If ``dataset`` is not a data set.
    """
    if isinstance(dataset, (Trajectory, list, tuple)):
        dataset = Dataset(dataset)
    if not isinstance(dataset, Dataset):
        raise ValueError(f"dataset must be a Dataset, got {type(dataset).__name__}")
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT_NAME
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["n_trajectories"] = len(dataset)
            f.attrs["metadata"] = _to_json(dataset.metadata, "dataset metadata")
            for i, traj in enumerate(dataset):
                _write_trajectory(f.create_group(f"traj_{i:03d}"), traj, compression)
            f.attrs[CHECKSUM_ATTR] = _attrs_digest(f)
    logger.info("wrote data set with %d trajectories to %s", len(dataset), path)
    return path


class _Reader:
    """Reads one open data set file; every failure becomes a :class:`CorruptDatasetError` naming the part."""

    def __init__(self, path: Path, f: h5py.File, verify: bool):
        self.path, self.f, self.verify = path, f, verify

    def error(self, where: str, problem: str) -> CorruptDatasetError:
        """The error for ``problem`` of the part ``where`` of this file."""
        return CorruptDatasetError(f"{self.path}: {where} {problem}")

    @contextlib.contextmanager
    def reading(self, where: str) -> Iterator[None]:
        """Turn what h5py, JSON or the data classes raise while reading ``where`` into a named error."""
        try:
            yield
        except CorruptDatasetError:
            raise
        except (OSError, KeyError, RuntimeError, TypeError, ValueError) as exc:
            raise self.error(where, f"cannot be read, the file is corrupt or incomplete "
                                    f"({type(exc).__name__}: {exc})") from exc

    def group(self, name: str, attrs: tuple) -> h5py.Group:
        """The group ``name`` with its required attributes present and (if verifying) its checksum checked."""
        where = "the root group" if name == "/" else f"group /{name}"
        with self.reading(where):
            if name != "/" and name not in self.f:
                raise self.error(where, "is missing")
            g = self.f[name]
            if not isinstance(g, h5py.Group):
                raise self.error(where, f"is a {type(g).__name__}, not a group")
            missing = [a for a in attrs if a not in g.attrs]
            if missing:
                raise self.error(where, f"lacks the attribute(s) {', '.join(map(repr, missing))}; "
                                        f"the file is incomplete or corrupt")
            if self.verify:
                if CHECKSUM_ATTR not in g.attrs:
                    raise self.error(where, f"lacks its {CHECKSUM_ATTR!r} checksum attribute")
                if self.text(g.attrs[CHECKSUM_ATTR]) != _attrs_digest(g):
                    raise self.error(where, "fails its checksum: its attributes "
                                            f"({', '.join(sorted(k for k in g.attrs if k != CHECKSUM_ATTR))}) "
                                            "are damaged")
        return g

    @staticmethod
    def text(value: object) -> str:
        """An attribute read as text (h5py gives ``str`` or, for fixed-length strings, ``bytes``)."""
        return value.decode() if isinstance(value, bytes) else str(value)

    def json_attr(self, g: h5py.Group, name: str, where: str) -> object:
        """The JSON value of the attribute ``name`` of ``g``."""
        with self.reading(f"attribute {name!r} of {where}"):
            return json.loads(self.text(g.attrs[name]))

    def array(self, g: h5py.Group, name: str) -> np.ndarray:
        """Read ``g[name]`` and check its checksums (Fletcher-32 by HDF5 while reading, then SHA-256)."""
        where = f"dataset {g.name.rstrip('/')}/{name}"
        with self.reading(where):
            if name not in g:
                raise self.error(where, "is missing")
            ds = g[name]
            if not isinstance(ds, h5py.Dataset):
                raise self.error(where, f"is a {type(ds).__name__}, not a dataset")
            try:
                arr = ds[()]
            except OSError as exc:
                raise self.error(where, f"cannot be read: its data are damaged (a Fletcher-32 checksum "
                                        f"failed or the storage is unreadable; {exc})") from exc
            arr = np.asarray(arr)
            if self.verify:
                if CHECKSUM_ATTR not in ds.attrs:
                    raise self.error(where, f"lacks its {CHECKSUM_ATTR!r} checksum attribute")
                if self.text(ds.attrs[CHECKSUM_ATTR]) != _array_digest(name, arr):
                    raise self.error(where, f"fails its SHA-256 checksum: its data (dtype {arr.dtype}, "
                                            f"shape {arr.shape}) are not those written")
        return arr

    def trajectory(self, index: int) -> Trajectory:
        """Read and check the trajectory group ``traj_<index>``."""
        name = f"traj_{index:03d}"
        where = f"group /{name}"
        g = self.group(name, _TRAJ_ATTRS)
        extra_names = self.json_attr(g, "extra_names", where)
        with self.reading(f"group /{name}/extra"):
            if "extra" not in g:
                raise self.error(f"group /{name}/extra", "is missing")
            ex = g["extra"]
            unexpected = sorted(set(ex) - set(extra_names))
            if unexpected:
                raise self.error(f"group /{name}/extra", f"holds {unexpected} beyond the declared "
                                                          f"extra_names {extra_names}")
        u, y = self.array(g, "u"), self.array(g, "y")
        extra = {k: self.array(ex, k) for k in extra_names}
        with self.reading(where):
            return Trajectory(
                u=u, y=y, dt=float(g.attrs["dt"]),
                input_names=self.json_attr(g, "input_names", where),
                output_names=self.json_attr(g, "output_names", where),
                input_units=self.json_attr(g, "input_units", where),
                output_units=self.json_attr(g, "output_units", where),
                extra=extra, metadata=self.json_attr(g, "metadata", where))

    def dataset(self) -> Dataset:
        """Read and check the whole file."""
        root = self.group("/", _ROOT_ATTRS)
        with self.reading("attribute 'n_trajectories' of the root group"):
            n = int(root.attrs["n_trajectories"])
            if n < 0:
                raise ValueError(f"negative count {n}")
        with self.reading("the root group"):
            declared = {f"traj_{i:03d}" for i in range(n)}
            unexpected = sorted(set(self.f) - declared)
        if unexpected:
            raise self.error("the root group", f"holds {unexpected} beyond the {n} declared trajectories")
        trajs = [self.trajectory(i) for i in range(n)]
        with self.reading("the root group"):
            return Dataset(trajs, self.json_attr(root, "metadata", "the root group"))


def load_dataset(path, require_checksums: bool = False) -> Dataset:
    """Read a data set written by :func:`save_dataset`, verifying its checksums.

    Parameters
    ----------
    path : str or os.PathLike
        HDF5 file.
    require_checksums : bool
        Refuse files of format version 1, which carry no checksums. By default
        they load unverified, with a logged warning.

    Returns
    -------
    Dataset

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    CorruptDatasetError
        A :class:`ValueError`: if the file is truncated, a checksum fails, or
        a group, array or attribute is missing; the message names the file and
        the part.
    ValueError
        If the file is not HDF5, not a data set of this format, of a newer
        format version, or (with ``require_checksums``) of version 1.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data set file {path} does not exist")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path} is not an HDF5 file")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CorruptDatasetError(f"{path} cannot be opened: the file is truncated or corrupt ({exc})") from exc
    with f:
        try:
            fmt = f.attrs.get("format")
            version = int(f.attrs.get("format_version", -1))
        except (OSError, TypeError, ValueError) as exc:
            raise CorruptDatasetError(f"{path}: the root group's attributes format/format_version cannot be "
                                      f"read, the file is corrupt ({type(exc).__name__}: {exc})") from exc
        if isinstance(fmt, bytes):
            fmt = fmt.decode(errors="replace")
        if fmt != FORMAT_NAME:
            raise ValueError(f"{path} is not a {FORMAT_NAME} file (format attribute is {fmt!r})")
        if version > FORMAT_VERSION:
            raise ValueError(f"{path} has format version {version}; this code reads up to {FORMAT_VERSION}")
        # a damaged version number must not switch verification off: checksums present are checked
        verify = version >= CHECKSUM_VERSION or CHECKSUM_ATTR in f.attrs
        if not verify:
            if require_checksums:
                raise ValueError(f"{path} has format version {version}, written without checksums; "
                                 f"refused (require_checksums=True). Re-save it with this version to add them")
            logger.warning("%s has format version %d, written without checksums: loaded unverified", path, version)
        return _Reader(path, f, verify).dataset()
