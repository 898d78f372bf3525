"""Sweeps of the lattice comparison on Dask (toolbox.sweep, ``deepc-traffic sweep``), on the fast MFD plant."""
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from toolbox.cli import main  # noqa: E402
from toolbox.studies.sweep import format_jams, jam_days  # noqa: E402
from toolbox.sweep import (FIXED_COLUMNS, format_paired, paired_differences, paired_figure, plot_paired,  # noqa: E402
                           read_table, run_sweep, seeds_for_power, signed_rank_p, t_interval, write_table)

ROOT = Path(__file__).resolve().parents[1]
SWEEP = dict(plant="mfd", seeds=(0, 1), scenarios=("uncongested",), controllers=("deepc", "none"),
             grid={"R": ["20", "300"], "T_ini": ["0", "6"]}, fixed={"data_runs": 4})
CLI = ["sweep", "--plant", "mfd", "--scenario", "uncongested", "--seeds", "0", "1", "--controllers", "deepc,none",
       "--grid", "R=20,300", "T_ini=0,6", "--set", "data_runs=4", "--quiet"]
TIMING = ("wall_s", "solve_time_median_ms", "solve_time_max_ms")  # measured times differ from run to run


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The sweep on a LocalCluster of 2 workers; also its wall time."""
    out = tmp_path_factory.mktemp("sweep")
    t0 = time.perf_counter()
    sweep = run_sweep(out, **SWEEP, workers=2, progress=False)
    return out, sweep, time.perf_counter() - t0


def _comparable(table):
    return [{k: ("nan" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items() if k not in TIMING}
            for row in table]


def test_table_rows_and_columns(local):
    out, sweep, wall = local
    print(f"local sweep of 4 runs on 2 workers: {wall:.1f} s")
    table = read_table(out / "sweep.csv")
    assert table == sweep.table
    header = list(table[0])
    assert header[:2] == ["R", "T_ini"] and header[2:8] == list(FIXED_COLUMNS)
    for m in ("travel_time_min", "travel_time_with_delay_min", "unfinished", "vehicles", "solver_failures",
              "inner_density_peak_veh_km"):
        assert m in header
    assert len(table) == 2 * 2 * 2 * 2  # grid points x seeds x controllers (one scenario)
    assert {(r["R"], r["T_ini"], r["seed"], r["controller"]) for r in table} == {
        (R, T, s, c) for R in ("20", "300") for T in ("0", "6") for s in (0, 1) for c in ("deepc", "no_control")}
    assert (sweep.computed, sweep.reused, sweep.failed) == (4, 0, 4)
    for row in table:
        if row["T_ini"] == "6":
            assert row["status"] == "ok" and row["error"] == "" and row["travel_time_min"] > 0
            assert (out / "runs" / row["run"] / "results.json").is_file()
        else:
            assert row["status"] == "error" and "T_ini must be a positive integer, got 0" in row["error"]
            assert row["travel_time_min"] is None
    ok = [r for r in table if r["status"] == "ok"]
    assert len({r["run"] for r in ok}) == 4  # one run per R and seed
    no_control = {r["travel_time_min"] for r in ok if r["controller"] == "no_control" and r["seed"] == 0}
    assert len(no_control) == 1  # R does not touch the fixed plan


def test_grid_points_of_a_seed_share_their_data(local):
    out, sweep, _ = local
    from identification.datasets import load_dataset

    files = sorted((out / "data").glob("data-*.h5"))
    assert len(files) == 2  # one per seed: the points R=20 and R=300 ran the same excitation runs once
    seeds = sorted(load_dataset(f).metadata["settings"]["seed"] for f in files)
    assert seeds == [0, 1]
    # the run folders' data.h5 are the cached data
    for row in sweep.table:
        if row["status"] == "ok" and row["controller"] == "deepc":
            run = load_dataset(out / "runs" / row["run"] / "data.h5")
            cached = load_dataset(next(f for f in files if load_dataset(f).metadata["settings"]["seed"] == row["seed"]))
            assert all((a.y == b.y).all() for a, b in zip(run, cached))


def test_tuning_runs_on_the_sweep_and_resumes(tmp_path, monkeypatch, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("tune_lattice", ROOT / "examples" / "tune_lattice.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    monkeypatch.setitem(tune.GRIDS, "gating", ((1e-5, 0.05), (0.0,)))  # a 2-point grid
    argv = ["--plant", "mfd", "--seeds", "100", "--only", "gating", "--out", str(tmp_path), "--workers", "1",
            "--set", "data_runs=3"]
    rows = tune.main(argv)
    assert [(r[0], r[1], r[2]) for r in rows] == [("gating", 1e-5, 0.0), ("gating", 0.05, 0.0)]
    assert all(math.isfinite(r[3]) and r[3] > 0 for r in rows)
    assert "best gating" in capsys.readouterr().out
    assert len(list((tmp_path / "data").glob("data-*.h5"))) == 1  # one seed: one set of excitation runs
    stamps = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("results.json")}
    assert len(stamps) == 3  # no control and the two grid points
    assert tune.main(argv) == rows  # a rerun reads every run back
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("results.json")} == stamps
    with pytest.raises(SystemExit):
        tune.main(["--plant", "mfd", "--seeds", "3", "--out", str(tmp_path)])  # a reporting seed


def test_tuning_keeps_a_given_data_cache_and_records_the_command_without_it(tmp_path, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("tune_lattice", ROOT / "examples" / "tune_lattice.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    monkeypatch.setitem(tune.GRIDS, "gating", ((1e-5,), (0.0,)))  # one point
    written = {}

    def record(entry, values, kinds, command, path=None):  # instead of writing toolbox/tuned.json
        written.update(entry=entry, values=values, command=command)
        return tmp_path / "tuned.json"

    monkeypatch.setattr(tune, "write_tuned_values", record)
    cache = tmp_path / "cache"
    tune.main(["--plant", "mfd", "--seeds", "100", "--only", "gating", "--out", str(tmp_path / "out"), "--workers", "1",
               "--set", "data_runs=3", "--set", f"data_cache={cache}", "--tracking", "upper", "--write"])
    assert len(list(cache.glob("data-*.h5"))) == 1  # the folder given, not --out's
    assert not (tmp_path / "out" / "data").exists()
    assert written["command"] == ("examples/tune_lattice.py --plant mfd --seeds 100 --tracking upper --only gating "
                                  "--set data_runs=3")
    assert written["entry"] == "mfd" and written["values"] == {"gating_ki": 1e-5, "gating_kp": 0.0}


def test_the_rule_is_tuned_over_its_two_gains_from_no_control(tmp_path, monkeypatch, capsys):
    import importlib.util

    spec = importlib.util.spec_from_file_location("tune_lattice", ROOT / "examples" / "tune_lattice.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    grid = tune.sweep_grid("rule")  # the product of the two gains' grids, as values of the one tuple setting
    assert list(grid) == ["rule_gains"] and len(grid["rule_gains"]) == 9
    assert tune.knob_values({"rule_gains": grid["rule_gains"][5]}, "rule") == (0.02, 0.02)
    monkeypatch.setitem(tune.GRIDS, "rule", ((0.0, 0.05), (0.0,)))  # a 2-point grid: no control and a gain
    written = {}
    monkeypatch.setattr(tune, "write_tuned_values", lambda *a, **k: written.update(called=True))
    argv = ["--plant", "mfd", "--seeds", "100", "--only", "rule", "--out", str(tmp_path), "--workers", "1",
            "--set", "data_runs=3", "--write", "--twin"]
    rows = tune.main(argv)
    assert [(r[0], r[1], r[2]) for r in rows] == [("rule", 0.0, 0.0), ("rule", 0.05, 0.0)]
    assert rows[0][3] == 1.0  # zero gains: no control's time in system exactly
    assert rows[1][3] != 1.0  # a gain moves it
    out = capsys.readouterr().out
    assert "--set rule_gains=" in out and not written  # printed, not stored: rule_gains is no tuned field
    # the MFD plant draws nothing of its own: its twin is no control exactly, and the floor is zero
    assert "no control's twin: score=1.000  noise floor +-0.000 over 2 of 2 cells" in out
    monkeypatch.setitem(tune.KNOBS, "rule", ("rule_gains[0]", "R"))
    with pytest.raises(ValueError, match="elements 0, 1"):
        tune.sweep_grid("rule")


def test_the_twin_sets_the_noise_floor_of_the_tuning_scores():
    import importlib.util

    spec = importlib.util.spec_from_file_location("tune_lattice", ROOT / "examples" / "tune_lattice.py")
    tune = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tune)
    ref = {(s, "congested"): {"time_in_system_min": 20.0} for s in (100, 101, 102)}

    def rows(values, status="ok"):
        return [{"seed": s, "scenario": "congested", "controller": "no_control_twin", "status": status,
                 "time_in_system_min": v} for s, v in zip((100, 101, 102), values)]

    score, floor, used = tune.noise_floor(rows([18.0, 22.0, 20.0]), ref)  # relative 0.9, 1.1, 1.0
    assert score == pytest.approx(1.0) and used == 3
    assert floor == pytest.approx(4.302652729911275 * 0.1 / math.sqrt(3))  # the interval's half width
    score, floor, used = tune.noise_floor(rows([16.0, 16.0]) + rows([1.0], status="error"), ref)
    assert (score, floor, used) == (pytest.approx(0.8), pytest.approx(0.2), 2)  # no spread, 20% off; the error left out
    assert "not told apart" in tune.against_floor(0.9, 0.2) and "better than" in tune.against_floor(0.7, 0.2)
    assert "worse than" in tune.against_floor(1.2, 0.2) and "failed" in tune.against_floor(math.inf, 0.2)
    assert tune.against_floor(0.5, None) == ""
    with pytest.raises(ValueError, match="no run of no control's twin finished"):
        tune.noise_floor(rows([16.0], status="error"), ref)


def test_rerun_recomputes_nothing(local):
    out, sweep, _ = local
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/results.json")}
    assert len(stamps) == 4
    again = run_sweep(out, **SWEEP, workers=2, progress=False)
    assert (again.computed, again.reused, again.failed) == (0, 4, 4)
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/results.json")} == stamps
    assert again.table == sweep.table


def test_a_second_sweep_in_a_held_folder_is_refused_and_a_killed_runs_leftovers_go(local):
    from toolbox.studies.sweep import folder_lock

    out, sweep, _ = local
    left = [out / "runs" / ".0123456789ab.partial-feedfacecafe", out / "runs" / ".0123456789ab.old-feedfacecafe"]
    for d in left:
        (d / "sumo").mkdir(parents=True)  # what a run killed mid-write leaves
    with folder_lock(out):
        with pytest.raises(ValueError, match=f"in use by another sweep \\(pid {os.getpid()}\\)"):
            run_sweep(out, **SWEEP, workers=2, progress=False)
        assert all(not d.exists() for d in left)
    again = run_sweep(out, **SWEEP, workers=2, progress=False)  # released: the folder is usable again
    assert (again.computed, again.reused) == (0, 4) and again.table == sweep.table


def test_paired_differences_by_hand():
    rows = []
    for seed, (d, n) in enumerate([(11.0, 10.0), (12.0, 10.0), (14.0, 10.0)]):
        for ctrl, v in (("deepc", d), ("no_control", n)):
            rows.append({"R": "20", "seed": seed, "scenario": "congested", "controller": ctrl, "status": "ok",
                         "error": "", "run": "x", "time_in_system_min": v})
    rows.append({**rows[-1], "seed": 3, "status": "error", "time_in_system_min": None})  # not paired
    (p,) = paired_differences(rows, "deepc", "none")
    mean, sd, t975 = 7 / 3, math.sqrt(7 / 3), 4.302652729911275  # diffs 1, 2, 4; t(0.975, 2 dof)
    assert p["n"] == 3 and p["seeds"] == [0, 1, 2] and p["R"] == "20" and p["a_at_or_below"] == 0
    assert p["mean"] == pytest.approx(mean)
    assert p["ci_low"] == pytest.approx(mean - t975 * sd / math.sqrt(3))
    assert p["ci_high"] == pytest.approx(mean + t975 * sd / math.sqrt(3))
    assert math.isnan(t_interval([1.0])[1]) and "fewer than 2" in format_paired([{**p, "ci_low": math.nan}])
    # signed ranks: all three positive is 1 of the 8 equally likely sign patterns, twice for two sides
    assert p["median"] == 2.0 and p["p_signed_rank"] == pytest.approx(0.25)
    assert "median +2.00, signed-rank p = 0.25" in format_paired([p])
    with pytest.raises(ValueError, match="no controller 'mpc'"):
        paired_differences(rows, "deepc", "mpc")


def test_jam_days_by_hand():
    # unfinished per seed: no control jams 1 and 2, DeePC clears 1, keeps 2, jams 3; 51 jams, 50 does not
    counts = {"no_control": [0, 400, 51, 50, 7], "deepc": [3, 10, 60, 51, 50]}
    rows = [{"R": "20", "seed": s, "scenario": "congested", "controller": c, "status": "ok", "error": "", "run": "x",
             "unfinished": counts[c][s]} for s in range(5) for c in counts]
    rows.append({**rows[-1], "seed": 5, "status": "error", "unfinished": None})  # not paired
    (j,) = jam_days(rows, "deepc", "none")
    assert (j["a"], j["b"], j["R"], j["n"], j["seeds"]) == ("deepc", "no_control", "20", 5, [0, 1, 2, 3, 4])
    assert (j["b_jams"], j["a_jams"]) == ([1, 2], [2, 3])
    assert (j["cleared"], j["kept"], j["made"]) == ([1], [2], [3])
    assert "no_control jams 2/5 seeds [1, 2]; deepc clears [1], keeps [2], makes [3]" in format_jams([j])
    (k,) = jam_days(rows, "deepc", "none", unfinished=500)
    assert k["unfinished"] == 500 and "neither deepc nor no_control jams on 5 seeds" in format_jams([k])
    failed = [{**r, "status": "error"} if r["controller"] == "deepc" else r for r in rows]
    assert "deepc - no_control: no seed where both ran" in format_jams(jam_days(failed, "deepc"))
    with pytest.raises(ValueError, match="no controller 'mpc'"):
        jam_days(rows, "mpc")
    with pytest.raises(ValueError, match="unfinished must be >= 0"):
        jam_days(rows, "deepc", unfinished=-1)
    with pytest.raises(ValueError, match="no metric 'unfinished'"):
        jam_days([{k: v for k, v in r.items() if k != "unfinished"} for r in rows], "deepc")


def test_the_signed_rank_test_is_not_swayed_by_one_jammed_seed():
    # nine seeds a little better, one jammed: the mean says worse, the ranks say better
    diff = [-1.0 - 0.1 * i for i in range(9)] + [60.0]
    assert t_interval(diff)[0] > 0
    # W+ = 10 (the jam's rank); P(W+ <= 10) counts the sign patterns of ranks 1..10 summing to at most 10
    counts = np.zeros(56)
    counts[0] = 1
    for r in range(1, 11):
        counts[r:] = counts[r:] + counts[:-r].copy()
    assert signed_rank_p(diff) == pytest.approx(2 * counts[:11].sum() / 2 ** 10)
    assert signed_rank_p(diff) < 0.2
    assert signed_rank_p([0.0, 1.0, 2.0, 4.0]) == pytest.approx(0.25)  # zeros dropped
    assert math.isnan(signed_rank_p([0.0, 0.0])) and math.isnan(signed_rank_p([]))


def test_seeds_for_power_gives_the_textbook_counts():
    # a paired t-test, two-sided 5%, 80% power: 34 / 15 / 10 pairs for a standardised effect 0.5 / 0.8 / 1
    unit = np.array([-1.0, 1.0] * 20) / np.std([-1.0, 1.0] * 20, ddof=1)
    assert [seeds_for_power(unit, effect=e) for e in (0.5, 0.8, 1.0)] == [34, 15, 10]
    assert seeds_for_power(2 * unit, effect=1.0) == 34  # the sample's spread sets the scale
    assert seeds_for_power(unit + 0.5) == 34  # default: the sample's mean
    assert seeds_for_power(np.r_[np.full(5, 1.1), np.full(5, 0.9)]) == 3  # far out: no NaN from scipy
    assert seeds_for_power(unit, effect=0.0) == math.inf and seeds_for_power(unit, effect=1e-3, most=500) == math.inf
    assert math.isnan(seeds_for_power([1.0])) and math.isnan(seeds_for_power([1.0, 1.0]))
    with pytest.raises(ValueError, match="power and level must lie in"):
        seeds_for_power(unit, power=1.0)
    rows = [{"seed": s, "scenario": "c", "controller": c, "status": "ok", "error": "", "run": "x",
             "time_in_system_min": v}
            for s, d in enumerate(unit[:10] + 0.5) for c, v in (("deepc", d), ("no_control", 0.0))]
    (p,) = paired_differences(rows, "deepc", "none")
    assert p["seeds_for_power"] == seeds_for_power(unit[:10] + 0.5)
    assert f"80% power at this size: {p['seeds_for_power']:.0f} seeds" in format_paired([p])


def test_paired_differences_of_the_sweep(local, tmp_path):
    out, sweep, _ = local
    res = paired_differences(out / "sweep.csv", "deepc", "no_control")
    assert [(p["R"], p["T_ini"]) for p in res] == [("20", "0"), ("20", "6"), ("300", "0"), ("300", "6")]
    for p in res:
        if p["T_ini"] == "0":
            assert p["n"] == 0
            continue
        v = {(r["seed"], r["controller"]): r["time_in_system_min"] for r in sweep.table
             if r["R"] == p["R"] and r["T_ini"] == "6"}
        diff = [v[s, "deepc"] - v[s, "no_control"] for s in (0, 1)]
        assert p["n"] == 2 and p["mean"] == pytest.approx(sum(diff) / 2)
        assert (p["ci_low"], p["ci_high"]) == pytest.approx(t_interval(diff)[1:])
    write_table(sweep.table, tmp_path / "copy.csv")  # the table survives a round trip
    assert read_table(tmp_path / "copy.csv") == sweep.table
    assert sweep.figure == out / "paired.png" and sweep.figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_paired_figure_draws_what_there_is_to_compare(tmp_path):
    rows = [{"seed": s, "scenario": "congested", "controller": c, "status": "ok", "error": "", "run": "x",
             "time_in_system_min": v} for s in range(4) for c, v in (("deepc", 10.0 + s), ("no_control", 11.0))]
    path = plot_paired(rows, tmp_path / "p.png")
    assert path == tmp_path / "p.png" and path.read_bytes()[:4] == b"\x89PNG"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["p.png"]  # nothing half-written beside it
    alone = [r for r in rows if r["controller"] == "deepc"]
    assert plot_paired(alone, tmp_path / "q.png") is None and not (tmp_path / "q.png").exists()  # no pair
    failed = [{**r, "status": "error", "time_in_system_min": None} for r in rows]
    assert paired_figure(failed, tmp_path / "f") is None  # no finished run: no figure
    bare = [{k: v for k, v in r.items() if k != "time_in_system_min"} for r in rows]
    assert paired_figure(bare, tmp_path) is None  # a table without the metric: a warning, not a lost sweep
    with pytest.raises(ValueError, match="no metric 'travel_time_min'"):
        plot_paired(rows, tmp_path / "r.png", metric="travel_time_min")


def test_cli_reads_the_finished_runs_and_reports(local, capsys):
    out, sweep, _ = local
    assert main(CLI + ["--out", str(out)]) == 1  # the T_ini=0 point failed
    text = capsys.readouterr().out
    assert "0 computed, 4 read back, 4 failed" in text
    assert "uncongested R=20 T_ini=6: deepc - no_control: time_in_system_min" in text
    assert main(["sweep", "--report", "--out", str(out)]) == 0
    report = capsys.readouterr().out
    assert "paired by seed" in report and "95% CI" in report and "no seed where both ran" in report
    assert "days that jam, against no control:" in report and "neither deepc nor no_control jams" in report
    assert f"wrote {out / 'paired.png'}" in report


@pytest.mark.parametrize("args, message", [
    (["--grid", "R="], "empty list of values for R"),
    (["--grid", "Rx=1,2"], "Rx: unknown setting"),
    (["--set", "Rx=1"], "'Rx=1': expected FIELD=VALUE"),
    (["--grid", "seed=1,2"], "seed is set by the sweep's seeds"),
    (["--controllers", "deepc,foo"], "unknown controller(s) ['foo']"),
    (["--scheduler", "tcp://127.0.0.1:1", "--timeout", "1"], "cannot reach the Dask scheduler"),
    (["--grid", "T_ini=0"], "no run has valid settings"),
    (["--bogus"], "unrecognized arguments: --bogus"),
    ([], "no seeds"),
])
def test_cli_bad_input(tmp_path, capsys, args, message):
    seeds = [] if not args else ["--seeds", "0"]
    out = tmp_path / "never"
    assert main(["sweep", "--plant", "mfd", "--out", str(out)] + seeds + args) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err.count("\n") == 1 and message in cap.err, cap.err
    assert not out.exists()  # nothing ran


def test_cli_report_needs_a_table(tmp_path, capsys):
    assert main(["sweep", "--report", "--out", str(tmp_path)]) == 2
    assert "no sweep table" in capsys.readouterr().err
    assert main(["sweep", "--report", "--out", str(tmp_path), "--seeds", "0"]) == 2
    assert "--report takes only --out DIR" in capsys.readouterr().err


def _wait(predicate, seconds, what):
    end = time.monotonic() + seconds
    while not predicate():
        if time.monotonic() > end:
            raise TimeoutError(f"{what} not up within {seconds} s")
        time.sleep(0.2)


@pytest.fixture()
def scheduler(tmp_path):
    """A Dask scheduler and 2 workers started by hand (subprocesses on 127.0.0.1), stopped after the test."""
    from distributed import Client

    file = tmp_path / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    common = dict(cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(file)], **common)]
    try:
        _wait(file.exists, 30, "the scheduler")
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                       str(file), "--host", "127.0.0.1", "--nworkers", "2", "--nthreads", "1",
                                       "--no-dashboard", "--death-timeout", "20"], **common))
        address = json.loads(file.read_text())["address"]
        client = Client(address, timeout=10)
        try:
            client.wait_for_workers(2, timeout=30)
            yield address, client
        finally:
            client.shutdown()  # the scheduler and its workers stop
    finally:
        for p in reversed(procs):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def test_scheduler_started_by_hand_gives_the_same_table(local, scheduler, tmp_path):
    out, sweep, _ = local
    address, client = scheduler
    assert address.startswith("tcp://127.0.0.1:")
    remote = run_sweep(tmp_path / "remote", **SWEEP, client=client, progress=False)
    assert (remote.computed, remote.failed) == (4, 4)
    assert _comparable(remote.table) == _comparable(sweep.table)
    # a run that fails on the worker (too little data for the window) gives error rows, the others go on
    failing = run_sweep(tmp_path / "failing", plant="mfd", seeds=(0,), scenarios=("uncongested",),
                        controllers=("deepc", "none"), grid=[{"data_duration": 1800}, {}],
                        fixed={"data_runs": 4}, client=client, progress=False)
    status = {(r["data_duration"], r["controller"]): (r["status"], r["error"]) for r in failing.table}
    assert status["1800", "deepc"][0] == "error" and "too little data" in status["1800", "deepc"][1]
    assert status["", "deepc"] == ("ok", "")
    assert (failing.computed, failing.reused, failing.failed) == (2, 0, 1)


def test_a_setting_added_later_keeps_the_keys_of_earlier_runs_at_its_default():
    import dataclasses

    from toolbox.studies.settings import LatticeSettings
    from toolbox.studies.sweep import run_key

    s = LatticeSettings(plant="mfd", seed=3)
    scen, ctrls = ["uncongested", "congested"], ["deepc", "none"]
    assert run_key(s, scen, ctrls) == "c45afd0c59a1"  # the key before reference_share existed
    assert run_key(dataclasses.replace(s, reference_share=0.8), scen, ctrls) != run_key(s, scen, ctrls)
    assert run_key(dataclasses.replace(s, gate_reference=0.6), scen, ctrls) != run_key(s, scen, ctrls)
    assert run_key(dataclasses.replace(s, plan_floor=("interior",)), scen, ctrls) != run_key(s, scen, ctrls)
    assert run_key(dataclasses.replace(s, deepc_regimes=1.0), scen, ctrls) != run_key(s, scen, ctrls)
    up = dataclasses.replace(s, tracking="upper")
    assert run_key(dataclasses.replace(up, tracking_below=0.1), scen, ctrls) != run_key(up, scen, ctrls)
