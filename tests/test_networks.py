"""Tests of models.networks (lattice, validation) and models.demand."""
from __future__ import annotations

import numpy as np
import pytest

from models.demand import TriangularDemand
from models.networks import LATTICE_LIGHTS, Network, lattice, lattice_layout


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    return lattice(out_dir=tmp_path_factory.mktemp("net"))


def test_lattice_counts(net):
    assert len(net.net.getNodes()) == 64
    assert len(net.net.getEdges()) == 208
    assert len(net.controlled_lights) == 12
    assert set(net.controlled_lights) == set(LATTICE_LIGHTS)
    assert list(net.regions) == ["inner", "outer"]
    assert len(net.regions["inner"]) == 48
    assert len(net.regions["outer"]) == 160
    assert len(set(net.edges)) == 208
    tls = {t.getID() for t in net.net.getTrafficLights()}
    assert tls == set(LATTICE_LIGHTS)  # the other 52 junctions are priority junctions
    types = {n.getType() for n in net.net.getNodes() if n.getID() not in tls}
    assert types == {"priority"}


def test_lattice_geometry(net):
    layout = lattice_layout()
    assert len(layout["roads"]) == 104 and len(layout["boundary_nodes"]) == 28
    geom = net.edge_geometry()
    assert all(lanes == 1 for _, lanes in geom.values())
    assert all(50.0 < length <= 100.0 for length, _ in geom.values())
    # inner edges join core nodes (x, y in 200..500)
    for e in net.regions["inner"]:
        a, b = e.split("-")
        for n in (a, b):
            i, j = map(int, n[1:].split("_"))
            assert 2 <= i <= 5 and 2 <= j <= 5
    assert len(net.origin_edges()) == 160
    assert len(net.origin_edges("boundary")) == 80
    with pytest.raises(ValueError, match="origin kind"):
        net.origin_edges("nowhere")


def test_lattice_cache(tmp_path):
    a = lattice(out_dir=tmp_path)
    mtime = a.net_file.stat().st_mtime_ns
    b = lattice(out_dir=tmp_path)
    assert b.net_file == a.net_file and b.net_file.stat().st_mtime_ns == mtime
    c = lattice(out_dir=tmp_path, cycle=60.0)
    assert c.net_file != a.net_file
    prog = list(c.net.getTrafficLights()[0].getPrograms().values())[0]
    assert sum(float(p.duration) for p in prog.getPhases()) == pytest.approx(60.0)
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob("lattice-build-*"))


def test_from_files_errors(net, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.net.xml"):
        Network.from_files(tmp_path / "nope.net.xml", {"a": ["x"]}, [])
    bad = tmp_path / "bad.net.xml"
    bad.write_text("this is not xml")
    with pytest.raises(ValueError, match="bad.net.xml"):
        Network.from_files(bad, {"a": ["x"]}, [])
    with pytest.raises(ValueError, match="ghost1.*ghost2|2 edge"):
        Network.from_files(net.net_file, {"inner": ["n2_3-n3_3", "ghost1", "ghost2"]}, [])
    with pytest.raises(ValueError, match="no edges"):
        Network.from_files(net.net_file, {"inner": []}, [])
    with pytest.raises(ValueError, match="shares"):
        Network.from_files(net.net_file, {"a": ["n2_3-n3_3"], "b": ["n2_3-n3_3"]}, [])
    with pytest.raises(ValueError, match="n9_9"):
        Network.from_files(net.net_file, {"a": ["n2_3-n3_3"]}, ["n3_3", "n9_9"])
    ok = Network.from_files(net.net_file, {"a": ["n2_3-n3_3"]}, ["n3_3"])
    assert ok.edges == ["n2_3-n3_3"]


# -- demand ---------------------------------------------------------------------

def test_triangular_profile_and_integral():
    d = TriangularDemand(180.0)
    assert d.rate(1800.0)[1, 0] == pytest.approx(160 * 180.0)
    assert d.rate(1800.0)[0, 0] == 0 and d.rate(1800.0)[0, 1] == 0
    assert d.rate(1400.0).sum() == 0 and d.rate(2200.0).sum() == 0
    assert d.rate(1600.0)[1, 0] == pytest.approx(160 * 90.0)
    # total = peak * base / 2 per origin
    assert d.total() == pytest.approx(160 * 180.0 / 3600.0 * 800.0 / 2)
    assert d.total() == pytest.approx(3200.0)
    assert TriangularDemand.scenario("congested").total() == pytest.approx(19200.0)
    # integral matches a numerical quadrature of the profile
    t = np.linspace(1300.0, 1700.0, 40001)
    num = np.trapezoid([d.rate(x)[1, 0] for x in t], t) / 3600.0
    assert d.vehicles_between(1300.0, 1700.0)[1, 0] == pytest.approx(num, rel=1e-6)
    assert d.vehicles_between(0.0, 1800.0)[1, 0] == pytest.approx(1600.0)
    assert d.mean_rate(1700.0, 1900.0)[1, 0] == pytest.approx(
        d.vehicles_between(1700.0, 1900.0)[1, 0] * 18.0)
    s = d.scaled(1.5)
    assert s.total() == pytest.approx(1.5 * d.total())
    assert TriangularDemand(180.0, scale=0.5).total() == pytest.approx(1600.0)
    with pytest.raises(ValueError):
        TriangularDemand.scenario("rush")
    with pytest.raises(ValueError):
        TriangularDemand(-1.0)


def test_trips_deterministic(net, tmp_path):
    d = TriangularDemand.scenario("uncongested")
    a = d.sample_trips(net, seed=3)
    b = d.sample_trips(net, seed=3)
    c = d.sample_trips(net, seed=4)
    assert a == b and a != c
    assert len(a) == 3200
    inner, outer = set(net.regions["inner"]), set(net.regions["outer"])
    assert all(o in outer and dd in inner for _, o, dd in a)
    times = np.array([t for t, _, _ in a])
    assert np.all(np.diff(times) >= 0)
    assert times.min() >= 1400.0 and times.max() <= 2200.0
    assert abs(np.mean(times) - 1800.0) < 10.0
    # sampled departures follow the profile: counts in windows vs the integral
    for t0, t1 in ((1400, 1600), (1600, 1800), (1800, 2000)):
        n = np.sum((times >= t0) & (times < t1))
        assert n == pytest.approx(d.vehicles_between(t0, t1)[1, 0], rel=0.2)
    # and precisely on a large sample
    x = np.concatenate(d.sample_departures(np.random.default_rng(0), 16000))
    for t1 in (1500.0, 1600.0, 1800.0, 2000.0):
        assert np.mean(x < t1) == pytest.approx(d.vehicles_between(0, t1)[1, 0] / d.total(), abs=0.003)
    p1, p2 = tmp_path / "a.rou.xml", tmp_path / "b.rou.xml"
    assert d.write_trips(net, p1, seed=3) == 3200
    d.write_trips(net, p2, seed=3)
    assert p1.read_bytes() == p2.read_bytes()
    with pytest.raises(ValueError, match="origin edges"):
        TriangularDemand(180.0, n_origins=10).sample_trips(net)


def test_run_tool_names_the_failure_and_the_missing_output(tmp_path):
    import sys

    from models.networks import run_tool

    run_tool([sys.executable, "-c", "print('fine')"], "a fine tool")  # no error
    with pytest.raises(RuntimeError, match=r"netconvert building x failed \(exit 3\):\nboom"):
        run_tool([sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"], "netconvert building x")
    log = tmp_path / "sumo.log"
    log.write_text("line 1\nError: the net is broken\n")
    with pytest.raises(RuntimeError, match=r"no out.xml written\):\nline 1\nError: the net is broken"):
        run_tool([sys.executable, "-c", "pass"], "sumo", log=log, output=tmp_path / "out.xml")


def test_sumo_versions_that_differ_are_named(monkeypatch, caplog):
    """libsumo and the sumo binary of another version run other engines: said once, naming both."""
    from importlib import metadata

    from models import networks

    installed = {"libsumo": "1.28.0", "eclipse-sumo": "1.29.0"}
    monkeypatch.setattr(metadata, "version", lambda name: installed[name])
    networks.check_sumo_versions.cache_clear()
    try:
        with caplog.at_level("WARNING", logger="models.networks"):
            assert networks.check_sumo_versions() == installed
            networks.check_sumo_versions()
        assert caplog.text.count("SUMO versions differ: libsumo 1.28.0, eclipse-sumo 1.29.0") == 1
        caplog.clear()
        installed["eclipse-sumo"] = "1.28.0"
        networks.check_sumo_versions.cache_clear()
        with caplog.at_level("WARNING", logger="models.networks"):
            networks.check_sumo_versions()
        assert caplog.text == ""
    finally:
        networks.check_sumo_versions.cache_clear()


def test_the_installed_sumo_engines_are_one_version():
    """What make installs (constraints.txt): no control through the plant is then plain SUMO."""
    from models.networks import check_sumo_versions

    check_sumo_versions.cache_clear()
    found = check_sumo_versions()
    assert len(set(found.values())) == 1, found
