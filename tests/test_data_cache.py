"""The data cache of the pipeline (toolbox.studies.data): shared by runs that need the same data, never stale."""
from __future__ import annotations

import dataclasses
import logging
import re
import threading
import time

import numpy as np
import pytest
from numpy.testing import assert_allclose

from models.scenario import SumoScenario
from toolbox.studies import data as data_mod
from toolbox.studies.data import CONTROLLER_FIELDS, collect_data, data_key
from toolbox.studies.settings import ADDED_FIELDS, LatticeSettings, key_fields


def _settings(tmp_path, **kw):
    return LatticeSettings(plant="mfd", data_runs=3, data_duration=1800.0, progress=False,
                           data_cache=str(tmp_path / "cache"), **kw)


def test_every_excluded_field_is_a_setting():
    names = {f.name for f in dataclasses.fields(LatticeSettings)}
    assert CONTROLLER_FIELDS <= names


def test_the_key_follows_the_data_not_the_controllers(tmp_path):
    base = _settings(tmp_path)
    assert data_key(base) == data_key(dataclasses.replace(base, R=1e4, lambda_g=5.0, T_ini=3, horizon=4,
                                                          reference_share=0.8))
    for change in ({"data_runs": 4}, {"seed": 1}, {"peak_flow": 100.0}, {"exogenous": "schedule"},
                   {"excitation_cycles": 2}):
        assert data_key(dataclasses.replace(base, **change)) != data_key(base), change


def test_a_setting_added_later_keeps_the_data_keys_of_earlier_caches_at_its_default():
    s = LatticeSettings(plant="mfd", seed=3)
    assert data_key(s) == "d8b87ee40dd63e76"  # the key before gates_only existed
    assert data_key(dataclasses.replace(s, gates_only=True)) != data_key(s)  # other data runs
    assert data_key(dataclasses.replace(s, gate_reference=0.6)) == data_key(s)  # the controllers' alone
    assert data_key(dataclasses.replace(s, tracking="upper", tracking_below=0.2)) == \
        data_key(dataclasses.replace(s, tracking="upper"))


def test_a_scenario_citys_data_are_keyed_by_the_traffic_model_that_runs(tmp_path):
    for name in ("a.net.xml", "r.rou.xml"):
        (tmp_path / name).write_text("<x/>")  # only their existence is read here

    def config(extra=""):
        path = tmp_path / f"c{len(extra)}.sumocfg"
        path.write_text(f'<configuration><input><net-file value="a.net.xml"/><route-files value="r.rou.xml"/>'
                        f'</input>{extra}</configuration>')
        return str(path)

    micro = LatticeSettings(plant="city", sumocfg=config())
    meso_cfg = LatticeSettings(plant="city", sumocfg=config('<mesoscopic><mesosim value="t"/></mesoscopic>'))
    # before the model was the configuration's every scenario ran meso: "meso" keeps those keys
    assert "traffic_model" not in key_fields(dataclasses.replace(micro, traffic_model="meso"), ("progress",))
    assert key_fields(micro, ("progress",))["traffic_model"] == "micro"
    assert data_key(dataclasses.replace(micro, traffic_model="meso")) != data_key(micro)
    assert data_key(dataclasses.replace(micro, traffic_model="micro")) == data_key(micro)
    assert "traffic_model" not in key_fields(meso_cfg)  # SUMO's "t": the configuration asks for meso
    bad = LatticeSettings(plant="city", sumocfg=config('<mesoscopic><mesosim value="maybe"/></mesoscopic>'))
    with pytest.raises(ValueError, match="mesosim"):
        SumoScenario.from_sumocfg(bad.sumocfg).mesoscopic
    # an unreadable configuration still has a key (its run fails and says why)
    missing = LatticeSettings(plant="city", sumocfg=str(tmp_path / "nowhere.sumocfg"))
    assert data_key(missing) == data_key(missing) and key_fields(missing)["traffic_model"] == "scenario"
    assert data_key(bad) == data_key(bad)


def test_a_second_run_reads_the_data_back(tmp_path, monkeypatch):
    s = _settings(tmp_path)
    trajs, road = collect_data(s)
    files = list((tmp_path / "cache").glob("data-*.h5"))
    assert [f.name for f in files] == [f"data-{data_key(s)}.h5"]

    def no_runs(settings):
        raise AssertionError("the data were run again")

    monkeypatch.setattr(data_mod, "_run_data", no_runs)
    trajs2, road2 = collect_data(dataclasses.replace(s, R=1e4))  # a controller setting: same data
    assert len(trajs2) == len(trajs)
    for a, b in zip(trajs, trajs2):
        assert_allclose(b.u, a.u)
        assert_allclose(b.y, a.y)
    assert_allclose(road2["density"], road["density"])
    assert_allclose(road2["flow"], road["flow"])
    assert road2["regions"] == list(road["regions"])
    assert road2["region_lane_km"] == pytest.approx(road["region_lane_km"])


def test_parallel_runs_of_one_key_run_the_data_once(tmp_path, monkeypatch):
    # the seeds of a parallel sweep that need the same data: one runs them, the other waits and reads
    s = _settings(tmp_path)
    real, calls, started = data_mod._run_data, [], threading.Event()

    def slow(settings):
        calls.append(settings.seed)
        started.set()
        time.sleep(0.5)  # the second caller arrives while the first still runs
        return real(settings)

    monkeypatch.setattr(data_mod, "_run_data", slow)
    results = [None, None]

    def run(i):
        if i:
            started.wait(10)
        results[i] = collect_data(dataclasses.replace(s, R=10.0 ** i))  # same key
    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert calls == [s.seed]
    assert_allclose(results[1][0][0].y, results[0][0][0].y)
    assert (tmp_path / "cache" / f".data-{data_key(s)}.lock").is_file()


def test_a_corrupt_cache_file_is_run_again(tmp_path, caplog):
    s = _settings(tmp_path)
    trajs, _ = collect_data(s)
    path = tmp_path / "cache" / f"data-{data_key(s)}.h5"
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])  # a truncated file (a copy cut short)
    with caplog.at_level(logging.WARNING, logger="toolbox.studies.data"):
        again, _ = collect_data(s)
    assert "unusable" in caplog.text
    assert_allclose(again[0].y, trajs[0].y)
    collect_data(s)  # the replaced file reads back
    assert np.isfinite(again[0].y).all()


def test_no_cache_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    s = LatticeSettings(plant="mfd", data_runs=2, data_duration=1800.0, progress=False)
    assert s.data_cache is None
    collect_data(s)
    assert not list(tmp_path.rglob("data-*.h5"))


def test_a_default_resolved_per_case_study_keeps_the_lattices_keys_and_moves_the_citys():
    """``density_aggregate=None`` is the case study's: the lattice's keys stay, a city's name its aggregate."""
    lattice = LatticeSettings(plant="mfd", seed=3)
    assert lattice.density_aggregate == "mean" and data_key(lattice) == "d8b87ee40dd63e76"
    assert LatticeSettings(plant="sumo").density_aggregate == "mean"
    assert "density_aggregate" not in key_fields(LatticeSettings(plant="sumo"), (), ADDED_FIELDS)
    city = LatticeSettings(plant="city")
    assert city.density_aggregate == "length_weighted"
    assert key_fields(city, (), ADDED_FIELDS)["density_aggregate"] == "length_weighted"
    # the default is the same run as asking for it, and the plain mean is the key it always had
    assert data_key(city) == data_key(LatticeSettings(plant="city", density_aggregate="length_weighted"))
    mean = LatticeSettings(plant="city", density_aggregate="mean")
    assert data_key(mean) != data_key(city)
    assert "density_aggregate" not in key_fields(mean, (), ADDED_FIELDS)


def test_a_plant_revised_since_the_first_keys_is_keyed_by_its_revision():
    from toolbox.studies.settings import PLANT_REVISIONS

    city = LatticeSettings(plant="city")
    assert key_fields(city)["plant_revision"] == PLANT_REVISIONS["city"] >= 2  # cities' gates meter the inflow
    assert "plant_revision" not in key_fields(LatticeSettings(plant="sumo"))  # the lattice did not change
    assert "plant_revision" not in key_fields(LatticeSettings(plant="mfd"))


def test_the_roads_lane_km_come_back_from_the_cache(tmp_path):
    """The MFD fit weighs roads by ``road["lane_km"]``: a cached data set gives the same as a fresh run."""
    s = _settings(tmp_path)
    _, fresh = collect_data(s)
    _, cached = collect_data(s)
    assert len(fresh["lane_km"]) == fresh["density"].shape[1]
    assert_allclose(cached["lane_km"], fresh["lane_km"])
    for region, km in fresh["region_lane_km"].items():
        assert km == pytest.approx(sum(k for k, r in zip(fresh["lane_km"], fresh["regions"]) if r == region))


def test_short_road_share_and_its_warning(caplog):
    """Roads under 30 m that carry most of a region's plain-mean density are flagged, unless weighted."""
    from toolbox.studies.data import short_road_share
    from toolbox.studies.pipeline import _warn_short_roads

    road = {"density": np.array([[10.0, 900.0, 8.0], [np.nan, 300.0, 6.0]]), "regions": ["inner", "inner", "outer"],
            "lane_km": [0.2, 0.002, 0.5]}
    shares = short_road_share(road)
    assert shares["inner"] == pytest.approx(1200.0 / 1210.0) and shares["outer"] == 0.0
    assert short_road_share({k: v for k, v in road.items() if k != "lane_km"}) is None  # an old cache
    with caplog.at_level("WARNING"):
        _warn_short_roads(shares, LatticeSettings(plant="city", density_aggregate="mean"))
    assert "region inner: roads of less than 30 m of lane carry 99%" in caplog.text and "region outer" not in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        _warn_short_roads(shares, LatticeSettings(plant="city"))  # a city's default: per lane-km
    assert caplog.text == ""


@pytest.mark.parametrize("plant", ["mfd", "sumo"])
def test_the_data_runs_side_by_side_are_those_made_one_after_another(plant, monkeypatch):
    from toolbox.studies import processes

    forked = []
    real = processes.fork_map
    monkeypatch.setattr(data_mod, "fork_map", lambda fn, items, jobs, **kw: forked.append(jobs) or real(fn, items, jobs, **kw))
    kw = {"data_runs": 3, "data_duration": 900.0 if plant == "sumo" else 1800.0, "progress": False}
    serial = data_mod._run_data(LatticeSettings(plant=plant, jobs=1, **kw))
    side = data_mod._run_data(LatticeSettings(plant=plant, jobs=2, **kw))
    assert forked == [2]  # the second went through the processes, the first did not
    for a, b in zip(serial[0], side[0]):
        assert_allclose(a.u, b.u)
        assert_allclose(a.y, b.y)
        assert a.metadata == b.metadata
    for name in ("density", "flow"):
        assert_allclose(serial[1][name], side[1][name])
    assert serial[1]["regions"] == side[1]["regions"] and serial[1]["region_lane_km"] == side[1]["region_lane_km"]
    assert serial[1]["lane_km"] == side[1]["lane_km"]


def test_a_data_run_that_fails_in_its_process_names_itself(monkeypatch):
    from toolbox.studies.settings import case_study

    s = LatticeSettings(plant="mfd", jobs=2, data_runs=2, data_duration=1800.0, progress=False)

    def broken(self, *a, **k):
        raise RuntimeError("no plant here")

    monkeypatch.setattr(type(case_study(s)), "make_plant", broken)
    with pytest.raises(RuntimeError, match="no plant here") as info:
        data_mod._run_data(s)
    # both runs fail at once: whichever process is seen first names itself
    assert re.search(r"in the process of data run [01]:", str(info.value.__cause__))


def test_a_data_seed_gives_every_seed_the_data_of_that_seed(tmp_path, monkeypatch):
    # data collected once and used on many days: seeds 3 and 4 with data_seed 7 both read seed 7's data
    s7 = _settings(tmp_path, seed=7)
    assert data_key(dataclasses.replace(s7, seed=3, data_seed=7)) == data_key(s7)
    assert data_key(dataclasses.replace(s7, seed=3, data_seed=7)) != data_key(dataclasses.replace(s7, seed=3))
    assert data_key(dataclasses.replace(s7, data_seed=None)) == data_key(s7)  # unset: the keys of before
    no_cache = dataclasses.replace(s7, seed=3, data_seed=7, data_cache=None)
    trajs, _ = collect_data(no_cache)
    assert [t.metadata["seed"] for t in trajs] == [1000 + 17 * 7 + i for i in range(3)]  # seed 7's data runs
    ref, _ = collect_data(dataclasses.replace(s7, data_cache=None))
    for a, b in zip(trajs, ref):
        assert_allclose(a.y, b.y)
        assert_allclose(a.u, b.u)
    collect_data(s7)  # seed 7 fills the cache; seeds 3 and 4 read it, never run it
    monkeypatch.setattr(data_mod, "_run_data", lambda settings: pytest.fail("the data were run again"))
    for seed in (3, 4):
        back, _ = collect_data(dataclasses.replace(s7, seed=seed, data_seed=7))
        assert_allclose(back[0].y, ref[0].y)
    with pytest.raises(ValueError, match="data_seed must be None or a non-negative integer"):
        dataclasses.replace(s7, data_seed=-1)


def test_data_sets_of_adjacent_seeds_share_no_run():
    from toolbox.studies.data import run_seed

    assert [run_seed(7, i) for i in range(17)] == [1000 + 17 * 7 + i for i in range(17)]  # the data sets of before
    seeds = {s: {run_seed(s, i) for i in range(40)} for s in (100, 101, 102)}
    assert all(len(v) == 40 for v in seeds.values())
    assert not seeds[100] & seeds[101] and not seeds[101] & seeds[102] and not seeds[100] & seeds[102]

def test_a_set_of_more_runs_than_the_stride_has_a_key_of_its_own(monkeypatch):
    import toolbox.studies.data as data

    short, long = LatticeSettings(plant="mfd", data_runs=17), LatticeSettings(plant="mfd", data_runs=18)
    keys = data_key(short), data_key(long)
    monkeypatch.setattr(data, "RUN_SEED_STRIDE", 100)  # the keys as the first seed scheme made them
    assert data_key(short) == keys[0]  # up to 17 runs: the data, and their caches, of before
    assert data_key(long) != keys[1]  # 18 runs: new seeds past the 17th, so not the old cache's key
