"""Tests for identification.datasets."""
import os

import h5py
import numpy as np
import pytest

import identification.atomic as atomic_mod
import identification.datasets as ds_mod
from identification.datasets import Dataset, Trajectory, load_dataset, save_dataset


def _traj(T=50, m=2, p=3, seed=0, **kw):
    rng = np.random.default_rng(seed)
    return Trajectory(u=rng.standard_normal((T, m)), y=rng.standard_normal((T, p)), **kw)


def _assert_same(a: Trajectory, b: Trajectory):
    for x, y in [(a.u, b.u), (a.y, b.y)] + [(a.extra[k], b.extra[k]) for k in a.extra]:
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()  # bit-exact, NaN payloads included
    assert list(a.extra) == list(b.extra)
    assert a.dt == b.dt
    assert a.input_names == b.input_names and a.output_names == b.output_names
    assert a.input_units == b.input_units and a.output_units == b.output_units
    assert a.metadata == b.metadata


def test_round_trip_exact(tmp_path):
    dens = np.random.default_rng(3).uniform(0, 120, (40, 7))
    dens[3, 2] = np.nan
    t0 = Trajectory(
        u=np.random.default_rng(1).random((40, 2)), y=np.random.default_rng(2).random((40, 1)) * 1e-300,
        dt=90.0, input_names=["green_A", "green_B"], output_names=["rho_1"],
        input_units=["-", "-"], output_units=["veh/km"],
        extra={"road_density": dens, "counts": np.arange(40, dtype=np.int32)},
        metadata={"scenario": "lattice", "seed": 7, "nested": {"a": [1, 2.5, None], "b": {"c": True}}})
    t1 = _traj(T=13, m=1, p=2, seed=5, dt=0.1)
    t2 = Trajectory(u=np.zeros((5, 0)), y=np.float32([[1], [2], [3], [4], [5]]))
    data = Dataset([t0, t1, t2], metadata={"city": "Zürich", "regions": [1, 2], "deep": {"x": {"y": [{}]}}})
    out = save_dataset(tmp_path / "d.h5", data)
    assert out == tmp_path / "d.h5"
    back = load_dataset(out)
    assert len(back) == 3 and back.metadata == data.metadata
    for a, b in zip(data, back):
        _assert_same(a, b)
    with h5py.File(out, "r") as f:
        assert sorted(f) == ["traj_000", "traj_001", "traj_002"]
    assert [u.shape for u in back.us] == [(40, 2), (13, 1), (5, 0)]
    assert back[1].w.shape == (13, 3)


def test_methods_defaults_and_overwrite(tmp_path):
    p = tmp_path / "x.h5"
    Dataset([_traj()]).save(p)
    d = Dataset.load(p)
    assert d[0].input_names == ["u0", "u1"] and d[0].output_units == ["", "", ""]
    save_dataset(p, [_traj(seed=1), _traj(seed=2)], compression="gzip")
    d2 = load_dataset(p)
    assert len(d2) == 2
    _assert_same(d2[1], _traj(seed=2))
    assert [f for f in os.listdir(tmp_path)] == ["x.h5"]


def test_atomic_failure_mid_write_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "d.h5"
    save_dataset(p, Dataset([_traj(seed=0)], metadata={"version": "old"}))
    before = p.read_bytes()
    calls = {"n": 0}
    real = ds_mod._write_trajectory

    def failing(group, traj, compression=None):
        calls["n"] += 1
        if calls["n"] == 2:
            group.create_dataset("u", data=traj.u)
            raise RuntimeError("disk on fire")
        real(group, traj, compression)

    monkeypatch.setattr(ds_mod, "_write_trajectory", failing)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_dataset(p, Dataset([_traj(seed=1), _traj(seed=2)], metadata={"version": "new"}))
    assert p.read_bytes() == before
    assert os.listdir(tmp_path) == ["d.h5"]
    assert load_dataset(p).metadata == {"version": "old"}


def test_atomic_failure_at_replace_and_new_file(tmp_path, monkeypatch):
    def boom(src, dst):
        raise OSError("replace failed")

    monkeypatch.setattr(atomic_mod.os, "replace", boom)
    with pytest.raises(OSError, match="replace failed"):
        save_dataset(tmp_path / "new.h5", Dataset([_traj()]))
    assert os.listdir(tmp_path) == []


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_dataset(tmp_path / "missing.h5")
    txt = tmp_path / "a.txt"
    txt.write_text("hello")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        load_dataset(txt)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = [1, 2]
    with pytest.raises(ValueError, match="not a deepc-traffic-dataset"):
        load_dataset(other)
    with pytest.raises(FileNotFoundError, match="directory"):
        save_dataset(tmp_path / "nodir" / "d.h5", Dataset([_traj()]))


def test_bad_inputs():
    with pytest.raises(ValueError, match="samples"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((9, 1)))
    with pytest.raises(ValueError, match="input_names has 1 entries but the array has 2 columns"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), input_names=["a"])
    with pytest.raises(ValueError, match="output_units"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), output_units=["a", "b"])
    with pytest.raises(ValueError, match="first dimension"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), extra={"rho": np.zeros((9, 3))})
    with pytest.raises(ValueError, match="'/'"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), extra={"a/b": np.zeros(10)})
    with pytest.raises(ValueError, match="JSON"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), metadata={"f": object()})
    with pytest.raises(ValueError, match="non-string key"):
        Dataset([], metadata={"a": {1: 2}})
    with pytest.raises(ValueError, match="dt"):
        Trajectory(u=np.zeros((10, 2)), y=np.zeros((10, 1)), dt=0)
    with pytest.raises(ValueError, match="2-D"):
        Trajectory(u=np.zeros((10, 2, 2)), y=np.zeros((10, 1)))
    with pytest.raises(ValueError, match="numeric"):
        Trajectory(u=np.array([["a"]]), y=np.zeros((1, 1)))
    with pytest.raises(ValueError, match="not a Trajectory"):
        Dataset([np.zeros(3)])
