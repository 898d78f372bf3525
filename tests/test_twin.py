"""The twin of no control (``"twin"``): the plan on the same trips, the simulator's randomness from another seed."""
from __future__ import annotations

import pytest

from models.sumo import SumoPlant
from toolbox.studies.controllers import CONTROLLER_KEYS, TWIN_SEED_OFFSET
from toolbox.studies.pipeline import run_study
from toolbox.studies.report import format_table
from toolbox.studies.runs import run_order
from toolbox.studies.settings import LatticeSettings


def test_on_a_plant_without_randomness_of_its_own_the_twin_is_no_control(tmp_path):
    settings = LatticeSettings(plant="mfd", progress=False, data_runs=3)
    summary = run_study(settings, tmp_path / "run", scenarios=["congested"], controllers=["twin", "none"])
    got = summary["scenarios"]["congested"]
    assert list(got) == ["no_control", "no_control_twin"]  # the order of CONTROLLERS
    twin, plan = got["no_control_twin"], got["no_control"]
    for key in ("time_in_system_min", "travel_time_min", "vehicles", "unfinished"):
        assert twin[key] == plan[key]  # the MFD plant's demand is the seed's; nothing else is drawn
    assert twin["solve_time_max_ms"] == 0.0 and twin["solver_failures"] == 0
    assert twin["sim_seed"] == plan["sim_seed"] == 0  # nothing moved: the MFD plant has no seed of its own to move
    assert "no_control_twin" in format_table(summary)


def test_the_twin_runs_first_with_no_control_and_its_seed_offset_is_checked():
    assert [tuple(r) for r in run_order(["congested"], ["deepc", "twin", "none"])][:2] == [
        ("congested", "twin"), ("congested", "none")]
    assert CONTROLLER_KEYS["twin"] == "no_control_twin" and TWIN_SEED_OFFSET > 0
    with pytest.raises(ValueError, match="sim_seed_offset must be a non-negative integer"):
        LatticeSettings(sim_seed_offset=-1)
    with pytest.raises(ValueError, match="sim_seed_offset must be a non-negative integer"):
        LatticeSettings(sim_seed_offset=1.5)
    with pytest.raises(ValueError, match="sim_seed_offset must be a non-negative integer"):
        LatticeSettings(sim_seed_offset=2 ** 31)  # past SUMO's 32-bit --seed
    with pytest.raises(ValueError, match="the MFD plant draws nothing of its own"):
        LatticeSettings(plant="mfd", sim_seed_offset=5)
    for opts in ("--random", "--seed 3", "--random=true --meso-jam-threshold 0.6"):
        with pytest.raises(ValueError, match="SUMO's seed is the run's"):
            LatticeSettings(sumo_options=opts)


def test_generated_trips_stay_the_seeds_and_only_sumos_seed_moves(tmp_path):
    plants = [SumoPlant.lattice("uncongested", seed=3, sim_seed_offset=k) for k in (0, 11)]
    try:
        trips, seeds = [], []
        for plant in plants:
            plant.reset()
            trips.append(plant._trips)
            cmd = plant._command(tmp_path, tmp_path / "trips.rou.xml")
            seeds.append(int(cmd[cmd.index("--seed") + 1]))
            plant.close()
        assert trips[0] == trips[1] and len(trips[0]) > 0
        assert seeds == [3, 14]
        assert "sim_seed_offset=11" in repr(plants[1]) and "sim_seed_offset" not in repr(plants[0])
        with pytest.raises(ValueError, match="32-bit"):
            SumoPlant.lattice("uncongested", sim_seed_offset=2 ** 31)
    finally:
        for plant in plants:
            plant.close()


def test_the_sweep_report_reads_the_twin_as_chance():
    from toolbox.studies.cli import _report

    rows = [{"seed": s, "scenario": "congested", "controller": c, "status": "ok", "error": "", "run": "x",
             "travel_time_min": v, "time_in_system_min": v, "unfinished": 0}
            for s in range(3) for c, v in (("no_control", 20.0 + s), ("no_control_twin", 21.0 - s), ("deepc", 19.0))]
    text = _report(rows)
    assert "no_control_twin - no_control: time_in_system_min" in text and "is chance alone" in text
    assert "deepc - no_control_twin" not in text  # the twin is read against no control only
    assert "chance alone" not in _report([r for r in rows if r["controller"] != "no_control_twin"])
