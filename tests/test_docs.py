"""The tutorial scripts in examples/ run and return sane results; the Sphinx docs build with -W."""
import importlib.util
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import load_example

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def finite(*values):
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


def test_lti_deepc_vs_mpc_example(tmp_path, capsys):
    out = load_example("lti_deepc_vs_mpc").main(["--out", str(tmp_path)])
    assert "DeePC" in capsys.readouterr().out
    assert out["pe_inputs_exciting"] and out["pe_generalized"]
    for key in ("deepc", "mpc"):
        row = out[key]
        assert finite(row["rms_error"], row["mean_abs_error_last_quarter"],
                      row["solve_time_median_ms"], row["solve_time_max_ms"])
        assert row["failures"] == 0 and row["solves"] > 0
        # both track the (reachable) set-point closely on the noisy plant
        assert row["mean_abs_error_last_quarter"] < 0.05, row
    assert all(finite(v) and v < 0.1 for v in out["n4sid_nrmse"])
    assert out["plot"] == tmp_path / "lti_deepc_vs_mpc.png"
    assert out["plot"].is_file() and out["plot"].stat().st_size > 1000


def test_mfd_lattice_example(tmp_path, capsys):
    out = load_example("mfd_lattice").main(["--out", str(tmp_path)])
    assert "travel_time_min" in capsys.readouterr().out
    # the always-zero demand channels are not exciting; the selected channel is
    assert not out["pe_all_inputs_exciting"] and out["pe_selected_inputs_exciting"]
    nc, dc = out["no_control"], out["deepc"]
    for row in (nc, dc):
        assert finite(row["travel_time_min"], row["unfinished"], row["co2_kg"], row["vehicles"])
        assert row["unfinished"] < 1.0          # both runs empty the network before the cap
    assert abs(nc["vehicles"] - dc["vehicles"]) < 1.0  # judged on the same vehicles
    assert dc["failures"] == 0
    assert dc["travel_time_min"] < 0.8 * nc["travel_time_min"]
    assert out["plot"] == tmp_path / "mfd_lattice.png"
    assert out["plot"].is_file() and out["plot"].stat().st_size > 1000


def test_sumo_lattice_example(tmp_path, capsys):
    out = load_example("sumo_lattice").main(["--out", str(tmp_path)])
    assert "Travel time (min)" in capsys.readouterr().out
    assert out["regions"] == {"inner": 48, "outer": 160}
    res = out["results"]
    assert set(res) == {"deepc", "mpc", "no_control"}
    demand = {round(r["vehicles"] + r["unfinished"]) for r in res.values()}
    assert len(demand) == 1  # every controller is judged on the same vehicles
    for r in res.values():
        assert finite(r["travel_time_min"], r["co2_kg"]) and r["travel_time_min"] > 0
    for name in ("results.json", "fig3.png", "mfd.png", "data.h5", "trajectories.h5"):
        assert (tmp_path / name).is_file()


def test_lattice_seeds_example_pairs_the_seeds(tmp_path, capsys):
    summary = load_example("lattice_seeds").main(["--plant", "mfd", "--seeds", "0", "1", "--no-robustness", "--jobs", "1",
                                                  "--controllers", "deepc,mpc,none,gating", "--out", str(tmp_path)])
    text = capsys.readouterr().out
    assert "deepc - gating" in text and "deepc - mpc" in text and "mpc - no_control" in text and "95% CI" in text
    for scen in ("uncongested", "congested"):
        tt = {k: summary[scen][k]["travel_time_min"]["values"] for k in ("deepc", "mpc", "gating", "no_control")}
        pair = summary[scen]["deepc_minus_gating"]
        mean = pair["travel_time_min"]["mean"]
        assert math.isclose(mean, sum(a - b for a, b in zip(tt["deepc"], tt["gating"])) / 2, rel_tol=1e-12)
        lo, hi = pair["travel_time_min"]["ci95"]
        assert lo <= mean <= hi
        assert pair["deepc_at_or_below"]["tt"] == sum(a <= b for a, b in zip(tt["deepc"], tt["gating"]))
    assert (tmp_path / "seeds.json").is_file()
    with pytest.raises(SystemExit):
        load_example("lattice_seeds").main(["--controllers", "mpc,none"])  # DeePC is what is compared


def test_plan_sensitivity_example_runs_the_plan_itself_for_a_hair_of_a_shift(capsys):
    out = load_example("plan_sensitivity").main(["--scenario", "uncongested", "--seeds", "100", "--eps", "1e-4",
                                                  "0.1", "--set", "cap=1800"])
    text = capsys.readouterr().out
    assert "time in system" in text and "+0.0%" in text
    base, hair, moved = (out[("uncongested", 100, e)] for e in (0.0, 1e-4, 0.1))
    assert hair["time_in_system_min"] == base["time_in_system_min"]  # below half a step: the same plan
    assert hair["travel_time_min"] == base["travel_time_min"]
    assert moved["time_in_system_min"] != base["time_in_system_min"]  # 6 s of green: another run
    assert base["vehicles"] > 100
    assert "inner peak (mean / per lane-km)" in text
    assert 0 < base["inner_peak_mean_veh_km"] and 0 < base["inner_peak_length_weighted_veh_km"]


def test_inner_peaks_takes_each_aggregate_over_the_valid_roads():
    mod = load_example("plan_sensitivity")
    road = {"density": np.array([[10.0, 1000.0, 7.0], [20.0, np.nan, 7.0]]), "region": ["inner", "inner", "outer"],
            "lane_km": np.array([0.5, 0.001, 1.0])}
    peaks = mod.inner_peaks(road)
    assert peaks["mean"] == pytest.approx(505.0)  # the 1 m connector dominates the plain mean
    assert peaks["length_weighted"] == pytest.approx(20.0)  # 6.0 / 0.501 = 12.0 in the first sample, 20 in the second


def test_plan_sensitivity_shifts_only_the_inputs_named_and_refuses_unknown_ones():
    mod = load_example("plan_sensitivity")
    settings = mod.LatticeSettings(plant="sumo", progress=False, cap=900.0)
    base = mod.shifted_run(settings, "uncongested", 100, 0.0)
    gates = mod.shifted_run(settings, "uncongested", 100, 0.2, ["boundary"])
    both = mod.shifted_run(settings, "uncongested", 100, 0.2)
    assert gates["time_in_system_min"] != base["time_in_system_min"]
    assert gates["time_in_system_min"] != both["time_in_system_min"]  # the interior lights kept their plan
    with pytest.raises(ValueError, match=r"\['gate'\] are not inputs of the plant"):
        mod.shifted_run(settings, "uncongested", 100, 0.1, ["gate"])


def test_sphinx_docs_build_without_warnings(tmp_path):
    for mod in ("sphinx", "numpydoc"):
        if importlib.util.find_spec(mod) is None:
            pytest.skip(f"{mod} is not installed (pip install -e '.[docs]')")
    html = tmp_path / "html"
    proc = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                           str(ROOT / "docs"), str(html)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert (html / "index.html").is_file()
    for page in ("getting_started", "concepts", "tutorials", "calibration", "api"):
        assert (html / f"{page}.html").is_file(), page
    api = (html / "api.html").read_text(encoding="utf-8")
    assert 'id="toolbox.deepc.DeePC"' in api and 'id="models.mfd.MFDRegionPlant"' in api


def test_closed_loop_predictions_example(tmp_path, capsys):
    from toolbox.lattice import LatticeSettings, run_lattice

    run_lattice(LatticeSettings(plant="mfd", data_runs=4, progress=False, duration=3600.0), tmp_path / "sweep" / "runs" / "a",
                ("congested",), ("deepc", "none"))
    rows = load_example("closed_loop_predictions").main([str(tmp_path / "sweep"), "--ahead", "1", "3"])
    assert {(r["controller"], r["ahead"]) for r in rows} == {(c, a) for c in ("deepc", "no_control") for a in (1, 3)}
    assert all(len(r["bias"]) == 2 and min(r["rms"]) > 0 for r in rows)
    assert "inner" in capsys.readouterr().out
    never = load_example("closed_loop_predictions").main([str(tmp_path / "sweep"), "--cusum", "inner", "0", "1e9"])
    at_once = load_example("closed_loop_predictions").main([str(tmp_path / "sweep"), "--cusum", "inner", "0", "1e-9"])
    assert all(r["switch"] is None for r in never) and all(r["switch"] is not None for r in at_once)
    with pytest.raises(SystemExit, match="--cusum: ramp is not among the regions"):
        load_example("closed_loop_predictions").main([str(tmp_path / "sweep"), "--cusum", "ramp", "0.5", "10"])
    with pytest.raises(SystemExit, match="neither a run folder"):
        load_example("closed_loop_predictions").main([str(tmp_path)])
