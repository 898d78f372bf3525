"""No silent wrong results from data set files: checksums, truncation, missing parts, file modes.

Each damage is done to a file written by :func:`save_dataset` and must make
:func:`load_dataset` raise a ``ValueError`` naming the file and the damaged part.
"""
import json
import logging
import os
import struct
import threading

import h5py
import numpy as np
import pytest

import identification.atomic as atomic_mod
from identification.atomic import atomic_path, write_text_atomic
from identification.datasets import Dataset, Trajectory, load_dataset, save_dataset


def _data(T=2000, seed=0, dt=90.0) -> Dataset:
    """One trajectory with a large float array (``road_flow``: 2000 x 40 doubles, 640 kB)."""
    rng = np.random.default_rng(seed)
    traj = Trajectory(u=rng.random((T, 2)), y=rng.random((T, 1)), dt=dt,
                      extra={"road_flow": rng.uniform(0, 1800, (T, 40))}, metadata={"seed": 7})
    return Dataset([traj], metadata={"scenario": "lattice"})


def _data_extent(ds: h5py.Dataset) -> tuple:
    """File offset and size of the bytes of a middle part of ``ds``'s stored data (contiguous or chunked)."""
    offset = ds.id.get_offset()
    if offset is not None:
        return offset, ds.id.get_storage_size()
    info = ds.id.get_chunk_info(ds.id.get_num_chunks() // 2)
    return info.byte_offset, info.size


def _flip(path, start: int, count: int) -> None:
    """Invert ``count`` bytes of the file from ``start`` on."""
    raw = bytearray(path.read_bytes())
    raw[start:start + count] = bytes(b ^ 0xFF for b in raw[start:start + count])
    path.write_bytes(bytes(raw))


def _replace_once(path, old: bytes, new: bytes) -> None:
    """Replace the single occurrence of ``old`` in the file's bytes by ``new`` (same length)."""
    raw = path.read_bytes()
    assert len(old) == len(new) and raw.count(old) == 1, raw.count(old)
    path.write_bytes(raw.replace(old, new))


@pytest.fixture
def saved(tmp_path):
    """A data set written uncompressed to ``d.h5``: ``(path, dataset)``."""
    data = _data()
    return save_dataset(tmp_path / "d.h5", data), data


# -- truncation ---------------------------------------------------------------------------------

@pytest.mark.parametrize("keep", [0.999, 0.5, 0.1, 0.01])
def test_truncated_file_raises_value_error_naming_the_file(saved, keep):
    path, _ = saved
    raw = path.read_bytes()
    path.write_bytes(raw[:int(len(raw) * keep)])
    with pytest.raises(ValueError, match="truncated") as err:
        load_dataset(path)
    assert str(path) in str(err.value)


def test_file_cut_to_a_few_bytes_is_not_hdf5(saved):
    path, _ = saved
    path.write_bytes(path.read_bytes()[:6])
    with pytest.raises(ValueError, match="not an HDF5 file"):
        load_dataset(path)


# -- damaged bytes ---------------------------------------------------------------------------------

@pytest.mark.parametrize("count", [2000, 8, 1])
def test_flipped_bytes_in_the_data_raise_naming_the_dataset(saved, count):
    path, _ = saved
    with h5py.File(path, "r") as f:
        offset, size = _data_extent(f["traj_000/extra/road_flow"])
    assert size > 2 * count
    _flip(path, offset + size // 2 - count // 2, count)
    with pytest.raises(ValueError, match="road_flow") as err:
        load_dataset(path)
    assert str(path) in str(err.value) and "/traj_000/extra/road_flow" in str(err.value)


def test_flipped_bytes_in_compressed_data_raise(tmp_path):
    path = save_dataset(tmp_path / "z.h5", _data(), compression="gzip")
    with h5py.File(path, "r") as f:
        offset, size = _data_extent(f["traj_000/y"])
    _flip(path, offset + size // 2, 4)
    with pytest.raises(ValueError, match="/traj_000/y"):
        load_dataset(path)


def test_data_rewritten_behind_the_checksum_raise(saved):
    """Data changed through HDF5 (its chunk checksums recomputed) fail the SHA-256."""
    path, _ = saved
    with h5py.File(path, "r+") as f:
        f["traj_000/extra/road_flow"][1000, 3] += 1.0
    with pytest.raises(ValueError, match="road_flow.*SHA-256"):
        load_dataset(path)


def test_damaged_dt_raises(tmp_path):
    path = save_dataset(tmp_path / "d.h5", _data(dt=90.0))
    _replace_once(path, struct.pack("<d", 90.0), struct.pack("<d", 45.0))
    with pytest.raises(ValueError, match="/traj_000 fails its checksum"):
        load_dataset(path)


def test_damaged_metadata_raises(saved):
    path, _ = saved
    _replace_once(path, b'"seed": 7', b'"seed": 8')
    with pytest.raises(ValueError, match="/traj_000 fails its checksum"):
        load_dataset(path)


def test_damaged_trajectory_count_raises(saved):
    path, _ = saved
    with h5py.File(path, "r+") as f:
        f.attrs["n_trajectories"] = 0       # would silently drop the trajectory
    with pytest.raises(ValueError, match="root group"):
        load_dataset(path)


def test_downgraded_version_does_not_switch_verification_off(saved):
    path, _ = saved
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 1
    with pytest.raises(ValueError, match="root group fails its checksum"):
        load_dataset(path)


# -- incomplete files -------------------------------------------------------------------------------

def _delete_member(name):
    def damage(f):
        del f[name]
    return damage


def _delete_attr(node, name):
    def damage(f):
        del f[node].attrs[name]
    return damage


@pytest.mark.parametrize("damage, named", [
    (_delete_member("traj_000/y"), "dataset /traj_000/y is missing"),
    (_delete_member("traj_000/u"), "dataset /traj_000/u is missing"),
    (_delete_member("traj_000/extra/road_flow"), "dataset /traj_000/extra/road_flow is missing"),
    (_delete_member("traj_000/extra"), "group /traj_000/extra is missing"),
    (_delete_member("traj_000"), "group /traj_000 is missing"),
    (_delete_attr("traj_000", "dt"), "group /traj_000 lacks the attribute.*'dt'"),
    (_delete_attr("traj_000", "metadata"), "group /traj_000 lacks the attribute.*'metadata'"),
    (_delete_attr("/", "n_trajectories"), "root group lacks the attribute.*'n_trajectories'"),
    (_delete_attr("traj_000/y", "sha256"), "dataset /traj_000/y lacks its 'sha256' checksum"),
])
def test_incomplete_file_raises_naming_what_is_missing(saved, damage, named):
    path, _ = saved
    with h5py.File(path, "r+") as f:
        damage(f)
    with pytest.raises(ValueError, match=named) as err:
        load_dataset(path)
    assert str(path) in str(err.value)


def test_unexpected_members_raise(saved):
    path, _ = saved
    with h5py.File(path, "r+") as f:
        f.copy("traj_000", "traj_001")
    with pytest.raises(ValueError, match="traj_001.*beyond"):
        load_dataset(path)


# -- what still loads ----------------------------------------------------------------------------

def test_round_trip_exact_with_checksums_on_every_array(tmp_path):
    rng = np.random.default_rng(4)
    flow = rng.random((60, 3))
    flow[5, 1] = np.nan
    traj = Trajectory(
        u=rng.random((60, 2)).astype(">f8"), y=np.float32(rng.random((60, 1))), dt=0.5,
        extra={"flow": flow, "flags": rng.random(60) > 0.5, "counts": np.arange(60, dtype=np.int8),
               "z": rng.random((60, 2)) + 1j, "none": np.zeros((60, 0)), "cube": rng.random((60, 2, 2))},
        metadata={"a": [1, None, {"b": "ü"}]})
    empty = Trajectory(u=np.zeros((0, 1)), y=np.zeros((0, 2)))
    data = Dataset([traj, empty], metadata={"k": 1})
    for compression in (None, "gzip"):
        path = save_dataset(tmp_path / f"r{compression}.h5", data, compression=compression)
        back = load_dataset(path, require_checksums=True)
        assert back.metadata == data.metadata and len(back) == 2
        for a, b in zip(data, back):
            for x, y in [(a.u, b.u), (a.y, b.y)] + [(a.extra[k], b.extra[k]) for k in a.extra]:
                assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
            assert list(a.extra) == list(b.extra) and a.dt == b.dt and a.metadata == b.metadata
        with h5py.File(path, "r") as f:
            assert "sha256" in f.attrs and "sha256" in f["traj_000"].attrs
            arrays = []
            f.visititems(lambda name, obj: arrays.append(obj) if isinstance(obj, h5py.Dataset) else None)
            assert len(arrays) == 10
            for ds in arrays:
                assert "sha256" in ds.attrs, ds.name
                assert ds.fletcher32 == (ds.size > 0), ds.name
                assert ds.compression == (compression if ds.size else None), ds.name


def _write_version_1(path) -> None:
    """A file as the writer before checksums (format version 1) laid it out."""
    with h5py.File(path, "w") as f:
        f.attrs.update({"format": "deepc-traffic-dataset", "format_version": 1, "n_trajectories": 1,
                        "metadata": json.dumps({"old": True})})
        g = f.create_group("traj_000")
        g["u"] = np.arange(6.0).reshape(3, 2)
        g["y"] = np.ones((3, 1))
        g.create_group("extra")["rho"] = np.arange(3)
        g.attrs.update({"dt": 2.0, "input_names": '["a", "b"]', "output_names": '["c"]',
                        "input_units": '["", ""]', "output_units": '[""]', "extra_names": '["rho"]',
                        "metadata": "{}"})


def test_version_1_files_load_unverified_or_are_refused(tmp_path, caplog):
    path = tmp_path / "old.h5"
    _write_version_1(path)
    with caplog.at_level(logging.WARNING, logger="identification.datasets"):
        data = load_dataset(path)
    assert "unverified" in caplog.text and str(path) in caplog.text
    assert data.metadata == {"old": True} and data[0].input_names == ["a", "b"]
    assert data[0].u.tolist() == [[0, 1], [2, 3], [4, 5]] and data[0].extra["rho"].tolist() == [0, 1, 2]
    with pytest.raises(ValueError, match="without checksums.*require_checksums"):
        load_dataset(path, require_checksums=True)
    with h5py.File(path, "r+") as f:
        del f["traj_000/y"]
    with pytest.raises(ValueError, match="dataset /traj_000/y is missing"):
        load_dataset(path)


# -- file modes --------------------------------------------------------------------------------------

@pytest.fixture
def umask():
    """Set the process umask for one test (restored afterwards)."""
    old = os.umask(0o022)
    os.umask(old)
    yield os.umask
    os.umask(old)


def _mode(path) -> int:
    return path.stat().st_mode & 0o777


@pytest.mark.parametrize("mask, mode", [(0o022, 0o644), (0o077, 0o600), (0o027, 0o640), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path, umask, mask, mode):
    umask(mask)
    assert _mode(save_dataset(tmp_path / "d.h5", _data(T=20))) == mode
    assert _mode(write_text_atomic(tmp_path / "t.json", "{}")) == mode
    with open(tmp_path / "plain.txt", "w"):
        pass
    assert _mode(tmp_path / "plain.txt") == mode       # what an ordinary open gives


def test_current_umask_reads_without_changing_it(umask):
    umask(0o027)
    assert atomic_mod.current_umask() == 0o027
    assert atomic_mod.default_file_mode() == 0o640
    assert os.umask(0o027) == 0o027


def test_replaced_file_gets_the_umask_mode_not_the_old_one(tmp_path, umask):
    target = tmp_path / "d.h5"
    target.write_bytes(b"old")
    target.chmod(0o600)
    umask(0o022)
    save_dataset(target, _data(T=20))
    assert _mode(target) == 0o644


def test_umask_fallback_without_proc(tmp_path, umask, monkeypatch):
    monkeypatch.setattr(atomic_mod, "_umask_from_proc", lambda: None)
    umask(0o027)
    assert atomic_mod.current_umask() == 0o027
    with atomic_path(tmp_path / "a.bin") as tmp:
        tmp.write_bytes(b"x")
    assert _mode(tmp_path / "a.bin") == 0o640
    assert os.umask(0o027) == 0o027     # the fallback restored the umask


def test_umask_fallback_is_consistent_across_threads(umask, monkeypatch):
    monkeypatch.setattr(atomic_mod, "_umask_from_proc", lambda: None)
    umask(0o023)
    seen = []
    threads = [threading.Thread(target=lambda: seen.extend(atomic_mod.current_umask() for _ in range(200)))
               for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert set(seen) == {0o023} and len(seen) == 800
