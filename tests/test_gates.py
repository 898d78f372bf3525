"""The gate check: metering slopes and the region's density gain (synthetic), then ``deepc-traffic gates``
on the small scenario grid of tests/test_scenario.py."""
from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from test_scenario import folder  # noqa: F401  (the fixture: grid, routes, programs, configurations)

from identification.gates import density_gain, input_gains, metering_gains
from toolbox.lattice import LatticeSettings, case_study
from toolbox.studies.cli import main


def test_metering_gains_tell_a_metering_gate_from_one_that_lets_traffic_out():
    rng = np.random.default_rng(0)
    T = 200
    u = rng.uniform(0.1, 0.9, (T, 3))
    q = np.column_stack([300.0 * u[:, 0], -150.0 * u[:, 1], np.zeros(T)]) + rng.normal(0.0, 20.0, (T, 3))
    g = metering_gains(u, q, names=["in", "out", "flat"])
    assert_allclose(g.gain[:2], [300.0, -150.0], atol=4 * g.se.max())
    assert list(g.metering) == [True, False, False]
    assert g.non_metering() == ["out", "flat"]
    d = g.as_dict()
    assert d["gates"]["in"]["meters"] and d["non_metering"] == ["out", "flat"] and d["samples"] == T
    assert json.loads(json.dumps(d)) == d  # JSON-ready


def test_metering_gains_reject_bad_input():
    u = np.linspace(0.1, 0.9, 10)[:, None]
    with pytest.raises(ValueError, match="same shape"):
        metering_gains(u, np.zeros((10, 2)))
    with pytest.raises(ValueError, match="NaN"):
        metering_gains(u, np.full((10, 1), np.nan))
    with pytest.raises(ValueError, match="never varies"):
        metering_gains(np.full((10, 1), 0.5), np.zeros((10, 1)), names=["B2"])
    with pytest.raises(ValueError, match="at least 4 samples"):
        metering_gains(u[:3], np.zeros((3, 1)))
    with pytest.raises(ValueError, match="names"):
        metering_gains(u, np.zeros((10, 1)), names=["a", "b"])
    with pytest.raises(ValueError, match="moves with the others"):  # one common ratio: no gate's own slope
        metering_gains(np.tile(u, (1, 3)), np.zeros((10, 3)))


@pytest.mark.parametrize("b, sign", [(4.0, 1), (-4.0, -1), (0.0, 0)])
def test_density_gain_recovers_the_one_step_effect_and_its_sign(b, sign):
    rng = np.random.default_rng(1)
    runs = [60, 60, 60]
    u = rng.uniform(0.1, 0.9, sum(runs))
    d = rng.uniform(500.0, 1500.0, (sum(runs), 1))
    y = np.zeros(sum(runs))
    start = 0
    for r in runs:  # each run starts afresh: no pair may span two runs
        y[start] = 20.0
        for k in range(start, start + r - 1):
            y[k + 1] = 0.7 * y[k] + b * u[k] + 0.01 * d[k, 0] + 1.0 + rng.normal(0.0, 0.3)
        start += r
    g = density_gain(y, u, d, runs=runs)
    assert g.samples == sum(runs) - len(runs)
    assert_allclose([g.pole, g.one_step], [0.7, b], atol=0.3)
    assert_allclose(g.static, b / 0.3, atol=4 * g.se)
    assert g.sign() == sign
    with pytest.raises(ValueError, match="sum to"):
        density_gain(y, u, d, runs=[10, 10])
    with pytest.raises(ValueError, match="same length"):
        density_gain(y, u[:-1], d)


def test_gate_check_cli_measures_every_gate_of_a_scenario(folder, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "gates"
    rc = main(["gates", "--sumocfg", str(folder / "city.sumocfg"), "--seed", "100", "--out", str(out), "--quiet",
               "--stages"])
    assert rc == 0
    result = json.loads((out / "gates.json").read_text())
    study = case_study(LatticeSettings(plant="city", sumocfg=str(folder / "city.sumocfg"), progress=False))
    assert list(result["gates"]["gates"]) == list(study.network.meta["gates"])
    assert result["gates"]["samples"] == len(result["runs"]) * result["samples_per_run"]
    assert {r["seed"] for r in result["runs"]} == {2000 + 17 * 100 + i for i in range(len(result["runs"]))}
    for row in result["gates"]["gates"].values():
        assert np.isfinite([row["gain_veh_h"], row["se_veh_h"], row["mean_net_inflow_veh_h"]]).all()
        assert row["se_veh_h"] > 0  # measured flows vary: SUMO's edgeData reached the check
    assert result["density"]["sign"] in (-1, 0, 1)
    assert (out / "gates.png").stat().st_size > 0
    # the stage search: every green stage of every gate measured, the rule's stage among them
    search, rec = result["stage_search"], result["recommended"]
    for g, info in result["stages"].items():
        assert sorted(map(int, search[g])) == list(range(info["green_stages"]))
        assert search[g][str(info["primary"])] == result["gates"]["gates"][g]
    for g in rec["exclude_gates"]:
        assert not any(r["meters"] for r in search[g].values())
    for entry in rec["gate_stages"]:
        g, k = entry.rsplit("=", 1)
        best = max((r["gain_veh_h"] / r["se_veh_h"], j) for j, r in search[g].items() if r["meters"])
        assert best[1] == k and k != str(result["stages"][g]["primary"])
    text = capsys.readouterr().out
    assert "gates meter" in text and all(g in text for g in result["gates"]["gates"])
    assert "recommended" in text


def test_gate_roads_are_the_inner_roads_on_each_gates_links(folder):  # noqa: F811
    from models.city import gate_roads

    study = case_study(LatticeSettings(plant="city", sumocfg=str(folder / "city.sumocfg"), progress=False))
    net = study.network
    region_of = net.region_of()
    roads = gate_roads(net, net.meta["gates"])
    for lid, (onto, off) in roads.items():
        assert onto and all(region_of[e] == "inner" for e in onto + off), lid
    with pytest.raises(ValueError, match="not a region"):
        gate_roads(net, net.meta["gates"], inner="centre")
    with pytest.raises(ValueError, match="not a traffic light"):
        gate_roads(net, ["nowhere"])


def test_gate_check_needs_a_sumo_plant_with_gates(capsys):
    rc = main(["gates", "--plant", "mfd", "--quiet"])
    assert rc == 2
    assert "SUMO plant" in capsys.readouterr().err


def test_excluded_gates_leave_the_boundary_group_and_keep_their_plan(folder):  # noqa: F811
    from toolbox.studies.settings import parse_overrides

    cfg = str(folder / "city.sumocfg")
    over = parse_overrides(["exclude_gates=B0, B1"])
    assert over == {"exclude_gates": ("B0", "B1")}
    settings = LatticeSettings(plant="city", sumocfg=cfg, progress=False, **over)
    study = case_study(settings)
    gates = list(study.network.meta["gates"])
    plant = study.make_plant(settings, "scale_1", 0)
    try:
        assert list(plant.members["boundary"]) == [g for g in gates if g not in ("B0", "B1")]
        full = plant.expand(np.full(plant.n_inputs, 0.8))  # every group at 0.8: the excluded gates at plan
        names = list(plant.plant.input_names)
        nominal = np.asarray(plant.plant.u_nominal)
        for g in ("B0", "B1"):
            assert full[names.index(g)] == nominal[names.index(g)]
        assert all(full[names.index(g)] != nominal[names.index(g)] for g in plant.members["boundary"])
    finally:
        plant.close()
    for bad, message in ((("B0", "Z9"), "Z9 not among the gates"), (tuple(gates), "no gate to control")):
        with pytest.raises(ValueError, match=message):
            case_study(settings).make_plant(LatticeSettings(plant="city", sumocfg=cfg, progress=False,
                                                            exclude_gates=bad), "scale_1", 0)
    with pytest.raises(ValueError, match="exclude_gates must be light ids"):
        LatticeSettings(exclude_gates=(3,))


def test_gate_stages_set_the_stage_each_light_re_times(folder):  # noqa: F811
    cfg = str(folder / "city.sumocfg")
    base = LatticeSettings(plant="city", sumocfg=cfg, progress=False)
    study = case_study(base)
    plant = study.make_plant(base, "scale_1", 0)
    try:
        plant.reset(0)
        rule = plant.plant.light_stages()
    finally:
        plant.close()
    gate = next(g for g in study.network.meta["gates"] if rule[g][0] >= 2)
    other = 1 - rule[gate][1] if rule[gate][0] == 2 else (rule[gate][1] + 1) % rule[gate][0]
    chosen = LatticeSettings(plant="city", sumocfg=cfg, progress=False, gate_stages=(f"{gate}={other}", "B1=9"))
    plant = case_study(chosen).make_plant(chosen, "scale_1", 0)
    try:
        plant.reset(0)
        stages = plant.plant.light_stages()
        assert stages[gate][1] == other  # the stage chosen by hand
        assert all(stages[g] == rule[g] for g in stages if g not in (gate, "B1"))  # the others as before
        assert "B1" in plant.plant.uncontrolled_lights and "no green stage 9" in plant.plant.uncontrolled_lights["B1"]
    finally:
        plant.close()
    with pytest.raises(ValueError, match="nowhere not among the controlled lights"):
        study.make_plant(LatticeSettings(plant="city", sumocfg=cfg, progress=False, gate_stages=("nowhere=0",)),
                         "scale_1", 0)
    with pytest.raises(ValueError, match="gate_stages must be 'id=k'"):
        LatticeSettings(gate_stages=("B1=x",))


def test_input_gains_sign_each_input_on_each_region_with_the_others_as_regressors():
    # inner: +4 per unit of u0, -2 of u1; outer: only u1 acts; the demand (last column) moves both
    rng = np.random.default_rng(5)
    runs = [80, 80]
    T = sum(runs)
    u = np.column_stack([rng.uniform(0.1, 0.9, (T, 2)), rng.uniform(500.0, 1500.0, T)])
    y = np.zeros((T, 2))
    start = 0
    for r in runs:
        y[start] = [20.0, 10.0]
        for k in range(start, start + r - 1):
            y[k + 1, 0] = 0.6 * y[k, 0] + 4.0 * u[k, 0] - 2.0 * u[k, 1] + 0.01 * u[k, 2] + rng.normal(0.0, 0.2)
            y[k + 1, 1] = 0.5 * y[k, 1] + 3.0 * u[k, 1] + 0.005 * u[k, 2] + rng.normal(0.0, 0.2)
        start += r
    g = input_gains(u, y, 2, runs=runs, input_names=["boundary", "interior"], output_names=["inner", "outer"])
    assert list(g) == ["boundary", "interior"] and all(list(v) == ["inner", "outer"] for v in g.values())
    assert_allclose(g["boundary"]["inner"].static, 4.0 / 0.4, atol=4 * g["boundary"]["inner"].se)
    assert_allclose(g["interior"]["inner"].static, -2.0 / 0.4, atol=4 * g["interior"]["inner"].se)
    assert [g["boundary"]["inner"].sign(), g["interior"]["inner"].sign(), g["boundary"]["outer"].sign(),
            g["interior"]["outer"].sign()] == [1, -1, 0, 1]
    assert g["boundary"]["inner"].one_step_sign() == 1 and g["interior"]["inner"].one_step_sign() == -1
    assert_allclose([g["boundary"]["inner"].one_step, g["interior"]["inner"].one_step], [4.0, -2.0],
                    atol=4 * g["boundary"]["inner"].one_step_se)
    alone = input_gains(u, y, 2, runs=runs)  # default names
    assert list(alone) == ["u0", "u1"] and list(alone["u0"]) == ["y0", "y1"]
    with pytest.raises(ValueError, match="n_inputs must be an integer in 1..3"):
        input_gains(u, y, 4)
    with pytest.raises(ValueError, match="1 input names for 2 inputs"):
        input_gains(u, y, 2, input_names=["boundary"])
    with pytest.raises(ValueError, match="same length"):
        input_gains(u[:-1], y, 2)


def test_density_gain_of_a_density_that_does_not_settle_has_no_static_gain():
    rng = np.random.default_rng(2)
    u = rng.uniform(0.1, 0.9, 80)
    y = np.empty(80)
    y[0] = 10.0
    for k in range(79):  # a density that only grows (a jam): y(k+1) = 1.03 y(k) + ...
        y[k + 1] = 1.03 * y[k] + 0.5 * u[k] + rng.normal(0.0, 0.1)
    g = density_gain(y, u)
    assert g.pole >= 1.0 and np.isnan(g.static) and g.sign() == 0
    assert g.one_step_sign() == 1 and abs(g.one_step - 0.5) < 4 * g.one_step_se  # its effect one sample on is there
    d = g.as_dict()
    assert d["static_veh_km"] is None and d["se_veh_km"] is None and json.loads(json.dumps(d)) == d


def test_gate_check_refuses_bad_input_before_any_run(folder, tmp_path, capsys):  # noqa: F811
    afile = tmp_path / "taken"
    afile.write_text("")
    for argv, message in ((["--sumocfg", str(folder / "city.sumocfg"), "--out", str(afile)], "is not a folder"),
                          (["--plant", "sumo", "--sumocfg", str(folder / "city.sumocfg")], "need --plant city"),
                          (["--inner", str(afile)], "inner"),
                          (["--plant", "mfd", "--set", "gate_stages=n2_3=0"], "MFD plant has no light programs")):
        assert main(["gates", *argv, "--quiet"]) == 2, argv
        assert message in capsys.readouterr().err, argv


SMALL = ["--set", "data_runs=3", "--set", "T_ini=2", "--set", "horizon=2", "--quiet"]
"""As tests/test_city_study.py: three data runs of the 900 s window fill a window of 2 + 2 samples."""


def test_city_run_applies_the_gate_check_at_its_tuning_seed(folder, tmp_path, capsys):  # noqa: F811
    cache = tmp_path / "cache"
    argv = ["city", "--sumocfg", str(folder / "city.sumocfg"), "--check-gates", "apply", "--controllers", "deepc,none",
            "--set", f"data_cache={cache}", *SMALL]
    assert main([*argv, "--seed", "0", "--out", str(tmp_path / "a")]) == 0
    text = capsys.readouterr().out
    res = json.loads((tmp_path / "a" / "results.json").read_text())
    check = json.loads((tmp_path / "a" / "gates.json").read_text())
    verdict = res["info"]["gate_check"]
    assert verdict["mode"] == "apply" and verdict["seed"] == 100
    assert {r["seed"] for r in check["runs"]} == {2000 + 17 * 100 + i for i in range(len(check["runs"]))}
    assert verdict["gates"] == list(check["gates"]["gates"])
    assert verdict["metering"] == [g for g, r in check["gates"]["gates"].items() if r["meters"]]
    assert sorted(verdict["metering"] + verdict["non_metering"]) == sorted(verdict["gates"])
    rec = check["recommended"]
    if set(verdict["gates"]) - set(rec["exclude_gates"]):  # the run used the recommendation
        assert verdict["applied"] == rec
    else:  # no gate meters on any stage: the gates as they are, and a warning says so
        assert verdict["applied"] == {"gate_stages": [], "exclude_gates": []} and verdict["warnings"]
    assert res["settings"]["exclude_gates"] == verdict["applied"]["exclude_gates"]
    assert res["settings"]["gate_stages"] == verdict["applied"]["gate_stages"]
    plant_gates = set(res["info"]["case_study"]["gates"]) if "gates" in res["info"]["case_study"] else None
    assert plant_gates is None or plant_gates == set(verdict["gates"])
    assert "gates.png" in res["info"]["figures"] and (tmp_path / "a" / "gates.png").stat().st_size > 0
    assert f"{len(verdict['metering'])} of {len(verdict['gates'])} gates meter" in text and "Gate check" in text
    # another reported seed: the same check (its seed is the tuning seed), read from the cache
    cached = next(cache.glob("gates-*")) / "gates.json"
    stamp = cached.stat().st_mtime_ns
    assert main([*argv, "--seed", "1", "--controllers", "none", "--out", str(tmp_path / "b")]) == 0
    assert cached.stat().st_mtime_ns == stamp
    assert json.loads((tmp_path / "b" / "results.json").read_text())["info"]["gate_check"]["applied"] == verdict["applied"]
    assert (tmp_path / "b" / "gates.json").read_bytes() == (tmp_path / "a" / "gates.json").read_bytes()


def _fake_check(gates, meters, stages_meter=None, exclude=(), gate_stages=(), calls=None):
    """A stand-in for check_gates: per gate its verdict on the stage as re-timed and on stage 1."""
    def check(settings, out, stages=False, warn=True):
        if calls is not None:
            calls.append(settings.seed)
        rows = {g: {"gain_veh_h": 100.0 if m else -10.0, "se_veh_h": 20.0, "mean_net_inflow_veh_h": 100.0,
                    "meters": bool(m)} for g, m in zip(gates, meters)}
        result = {"gates": {"gates": rows, "non_metering": [g for g, m in zip(gates, meters) if not m], "z": 2.0,
                            "samples": 40},
                  "density": {"static_veh_km": None, "se_veh_km": None, "pole": 1.01, "sign": 0},
                  "gating_sign_holds": False, "stages": {g: {"green_stages": 2, "primary": 0} for g in gates}}
        if stages:
            other = stages_meter or [False] * len(gates)
            result["stage_search"] = {g: {"0": rows[g], "1": {**rows[g], "meters": bool(o)}}
                                      for g, o in zip(gates, other)}
            result["recommended"] = {"gate_stages": list(gate_stages), "exclude_gates": list(exclude)}
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            for f in ("gates.json", "gates.png"):
                (out / f).write_text(json.dumps(result))
        return result
    return check


def test_apply_keeps_the_gates_when_none_meters(tmp_path, monkeypatch, caplog):
    from toolbox.studies import gates as gates_module

    monkeypatch.setattr(gates_module, "check_gates",
                        _fake_check(["G1", "G2"], [False, False], exclude=["G1", "G2"]))
    monkeypatch.setattr(gates_module, "_plot_gates", lambda result, path: path.write_bytes(b"png"))
    settings = LatticeSettings(plant="sumo", gate_check="apply", progress=False)
    with caplog.at_level("WARNING"):
        applied, verdict = gates_module.apply_gate_check(settings, tmp_path / "new")  # out made if missing
    assert applied == settings  # a group cannot be emptied: the run keeps its gates
    assert verdict["metering"] == [] and verdict["applied"] == {"gate_stages": [], "exclude_gates": []}
    assert verdict["controlled_gates"] == ["G1", "G2"] and verdict["metering_applied"] == []
    assert any("no gate of the 2 meters" in w and "on any stage" in w for w in verdict["warnings"])
    assert "on any of its green stages" in caplog.text and (tmp_path / "new" / "gates.json").is_file()
    _, verdict = gates_module.apply_gate_check(LatticeSettings(plant="sumo", gate_check="report",
                                                               progress=False), tmp_path)
    assert "applied" not in verdict and verdict["mode"] == "report"
    assert gates_module.apply_gate_check(LatticeSettings(plant="sumo", progress=False), tmp_path)[1] is None


def test_apply_runs_on_the_stages_that_meter_and_reports_them(folder, tmp_path, monkeypatch):  # noqa: F811
    """No gate meters as re-timed, one does on its other stage: the run controls it there, the rest left out."""
    from toolbox.studies import gates as gates_module

    cfg = str(folder / "city.sumocfg")
    gates = list(case_study(LatticeSettings(plant="city", sumocfg=cfg, progress=False)).network.meta["gates"])
    first, rest = gates[0], gates[1:]
    monkeypatch.setattr(gates_module, "check_gates", _fake_check(
        gates, [False] * len(gates), stages_meter=[True] + [False] * len(rest), exclude=rest,
        gate_stages=[f"{first}=1"]))
    settings = LatticeSettings(plant="city", sumocfg=cfg, gate_check="apply", progress=False)
    applied, verdict = gates_module.apply_gate_check(settings, tmp_path)
    assert applied.exclude_gates == tuple(rest) and applied.gate_stages == (f"{first}=1",)
    assert verdict["metering"] == [] and verdict["metering_applied"] == [first]
    assert verdict["controlled_gates"] == [first] and verdict["checked_with"] == {"gate_stages": [], "exclude_gates": []}
    assert not any("no measured lever" in w for w in verdict["warnings"])  # the run has a gate that meters
    plant = case_study(applied).make_plant(applied, "scale_1", 0, sensors=False)
    try:  # what the run controls: the one gate, on its stage 1
        assert list(plant.members["boundary"]) == [first]
        plant.reset(0)
        stages = plant.plant.light_stages()
        assert stages[first] == (2, 1), stages  # B0: two green stages, its ratio now the second's
    finally:
        plant.close()
    from toolbox.studies.report import format_table

    text = format_table({"scenarios": {}, "info": {"gate_check": verdict}})
    assert "0 of" in text and "controls 1 of them, 1 metering on the stage it re-times" in text
    assert f"--set gate_stages={first}=1" in text


def test_gate_check_cache_is_read_back_and_a_bad_entry_checked_again(tmp_path, monkeypatch):
    from toolbox.studies import gates as gates_module

    calls = []
    monkeypatch.setattr(gates_module, "check_gates", _fake_check(["G1"], [True], calls=calls))
    monkeypatch.setattr(gates_module, "_plot_gates", lambda result, path: path.write_bytes(b"png"))
    settings = LatticeSettings(plant="sumo", gate_check="report", seed=3, gate_check_seed=101,
                               data_cache=str(tmp_path / "cache"), progress=False)
    _, verdict = gates_module.apply_gate_check(settings, tmp_path / "a")
    assert calls == [101] and verdict["metering"] == ["G1"] and verdict["seed"] == 101
    gates_module.apply_gate_check(dataclasses_replace(settings, seed=4), tmp_path / "b")  # another run seed
    assert calls == [101]  # read back
    assert (tmp_path / "b" / "gates.json").read_bytes() == (tmp_path / "a" / "gates.json").read_bytes()
    entry = next((tmp_path / "cache").glob("gates-*/gates.json"))
    entry.write_text("{not json")
    gates_module.apply_gate_check(settings, tmp_path / "c")
    assert calls == [101, 101]  # a corrupt entry is checked again, and replaced
    assert json.loads(entry.read_text())["gates"]["gates"]["G1"]["meters"] is True
    gates_module.apply_gate_check(dataclasses_replace(settings, gate_check_seed=102), tmp_path / "d")
    assert calls == [101, 101, 102]  # another seed, another check


def dataclasses_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_gate_check_setting_is_validated_and_keeps_earlier_keys():
    from toolbox.studies.data import data_key
    from toolbox.studies.sweep import run_key

    with pytest.raises(ValueError, match="gate_check must be 'off', 'report' or 'apply'"):
        LatticeSettings(gate_check="yes")
    with pytest.raises(ValueError, match="MFD plant has no light programs"):
        LatticeSettings(plant="mfd", gate_check="report")
    with pytest.raises(ValueError, match="gate_check_seed"):
        LatticeSettings(gate_check_seed=-1)
    base = LatticeSettings(progress=False)
    checked = LatticeSettings(gate_check="report", progress=False)
    assert data_key(checked) == data_key(base)  # the check's choices enter as gate_stages / exclude_gates
    scen, ctrls = ("congested",), ("deepc", "none")
    assert run_key(checked, scen, ctrls) != run_key(base, scen, ctrls)
    applied = LatticeSettings(gate_check="apply", progress=False)
    other_seed = LatticeSettings(gate_check="report", gate_check_seed=101, progress=False)
    assert len({run_key(s, scen, ctrls) for s in (base, checked, applied, other_seed)}) == 4
    # with no check its seed changes nothing, so it keys nothing
    assert run_key(LatticeSettings(gate_check_seed=101, progress=False), scen, ctrls) == run_key(base, scen, ctrls)


def test_input_bound_share_is_the_longest_any_input_sits_at_a_bound():
    from toolbox.studies.report import input_bound_share

    u = np.column_stack([np.r_[0.05, 0.05, 0.5, 0.95], np.r_[0.5, 0.5, 0.5, 0.5]])  # (T, m)
    assert input_bound_share(u, [0.05, 0.05], [0.95, 0.95]) == 0.75  # the first input, 3 of 4 samples
    assert input_bound_share(u[:, 1:], 0.05, 0.95) == 0.0
    assert input_bound_share(np.zeros((0, 2)), 0.05, 0.95) == 0.0


def test_a_check_inside_a_run_warns_once_of_each_finding(tmp_path, monkeypatch, caplog):
    """apply_gate_check reports the check's findings itself: check_gates does not log them a second time."""
    from identification import gates as ident_gates
    from toolbox.studies import gates as gates_module

    rng = np.random.default_rng(1)
    T = 60
    U = rng.uniform(0.1, 0.9, (T, 2))
    Q = np.column_stack([300.0 * U[:, 0], rng.normal(0.0, 20.0, T)])  # G2 does not meter
    measured = (["G1", "G2"], [U], [Q], [np.zeros(T)], [np.zeros((T, 1))],
                [{"scenario": "congested", "scale": 1.0, "seed": 100}], [], {"G1": (2, 0), "G2": (2, 0)})
    monkeypatch.setattr(gates_module, "_measure", lambda *args: measured)
    monkeypatch.setattr(gates_module, "density_gain", lambda *args, **kw: ident_gates.DensityGain(
        one_step=-10.0, pole=0.5, static=-20.0, se=2.0, samples=T))  # opening the gates lowers the density
    monkeypatch.setattr(gates_module, "_plot_gates", lambda result, path: path.write_bytes(b"png"))
    settings = LatticeSettings(plant="sumo", gate_check="report", progress=False)
    with caplog.at_level("WARNING"):
        direct = gates_module.check_gates(settings)
    assert direct["gates"]["non_metering"] == ["G2"]
    assert caplog.text.count("lowers the inner density") == 1 and "do not meter" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING"):
        _, verdict = gates_module.apply_gate_check(settings, tmp_path)
    assert verdict["non_metering"] == ["G2"] and verdict["gating_sign"] < 0
    assert caplog.text.count("lowers the inner density") == 1  # the verdict's warning, not check_gates' too
