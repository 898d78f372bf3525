"""Input/output data sets stored in HDF5 files (h5py).

A :class:`Dataset` holds several :class:`Trajectory` objects (time-major
``u (T, m)``, ``y (T, p)``, optional extra ``(T, ...)`` arrays such as per-road
densities) plus file-level metadata. File layout::

    /                       attrs: format, format_version, n_trajectories, metadata (JSON)
    /traj_000/u             (T, m) dataset, dtype kept
    /traj_000/y             (T, p) dataset
    /traj_000/extra/<name>  (T, ...) datasets
    /traj_000               attrs: dt, input_names, output_names, input_units,
                            output_units, extra_names, metadata (all JSON)

Arrays round-trip bit-exactly (dtype and NaN payloads included). Metadata must
be JSON-serialisable; it comes back as JSON gives it (tuples become lists,
non-string dict keys are rejected). Writes are atomic: the file is written to
a temporary file in the same directory, flushed and fsynced, then moved over
the target with :func:`os.replace`; on failure the target is untouched and the
temporary file is removed.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from .atomic import atomic_path

__all__ = ["Trajectory", "Dataset", "save_dataset", "load_dataset", "FORMAT_NAME", "FORMAT_VERSION"]

logger = logging.getLogger(__name__)

FORMAT_NAME = "deepc-traffic-dataset"
FORMAT_VERSION = 1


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
    def load(cls, path) -> "Dataset":
        """Read from ``path``; see :func:`load_dataset`."""
        return load_dataset(path)


def _write_array(group, name, arr, compression):
    kwargs = {"compression": compression} if compression and arr.size else {}
    group.create_dataset(name, data=arr, **kwargs)


def _write_trajectory(group, traj: Trajectory, compression=None) -> None:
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


def save_dataset(path, dataset: Dataset, compression: str | None = None) -> Path:
    """Write a data set to an HDF5 file atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file; its directory must exist. An existing file is replaced
        only once the new one is completely written and synced.
    dataset : Dataset or Trajectory or list of Trajectory
        What to store.
    compression : str, optional
        h5py lossless filter for the arrays (e.g. ``"gzip"``); none by default.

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
    logger.info("wrote data set with %d trajectories to %s", len(dataset), path)
    return path


def _json_attr(node, name, where):
    if name not in node.attrs:
        raise ValueError(f"{where} lacks the attribute {name!r}; the file is corrupt or not a data set")
    value = node.attrs[name]
    if isinstance(value, bytes):
        value = value.decode()
    return json.loads(value)


def load_dataset(path) -> Dataset:
    """Read a data set written by :func:`save_dataset`.

    Parameters
    ----------
    path : str or os.PathLike
        HDF5 file.

    Returns
    -------
    Dataset

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        If the file is not HDF5, not a data set of this format, or corrupt.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"data set file {path} does not exist")
    if not h5py.is_hdf5(path):
        raise ValueError(f"{path} is not an HDF5 file")
    with h5py.File(path, "r") as f:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != FORMAT_NAME:
            raise ValueError(f"{path} is not a {FORMAT_NAME} file (format attribute is {fmt!r})")
        version = int(f.attrs.get("format_version", -1))
        if version > FORMAT_VERSION:
            raise ValueError(f"{path} has format version {version}; this code reads up to {FORMAT_VERSION}")
        n = int(f.attrs["n_trajectories"])
        trajs = []
        for i in range(n):
            name = f"traj_{i:03d}"
            if name not in f:
                raise ValueError(f"{path} is corrupt: group {name} is missing ({n} trajectories declared)")
            g = f[name]
            extra_names = _json_attr(g, "extra_names", name)
            trajs.append(Trajectory(
                u=g["u"][()], y=g["y"][()], dt=float(g.attrs["dt"]),
                input_names=_json_attr(g, "input_names", name),
                output_names=_json_attr(g, "output_names", name),
                input_units=_json_attr(g, "input_units", name),
                output_units=_json_attr(g, "output_units", name),
                extra={k: g["extra"][k][()] for k in extra_names},
                metadata=_json_attr(g, "metadata", name)))
        return Dataset(trajs, _json_attr(f, "metadata", "the file"))
