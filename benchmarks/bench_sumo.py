"""Benchmark (and calibration runs) of the SUMO lattice plant.

Wall time of a lattice run with the plant's I/O every cycle (re-timing all 12
lights, reading every road) beside plain SUMO (just ``simulationStep``) on the
same scenario, network, trips and seed, in the same process::

    python benchmarks/bench_sumo.py            # uncongested and congested
    python benchmarks/bench_sumo.py --quick    # uncongested only

Targets: plant I/O adds <= 20 %; the uncongested hour takes <= 5 s.

Calibration (no control, metrics over several seeds)::

    python benchmarks/bench_sumo.py --calibrate uncongested --seeds 1 2 3 4 5 [--cycle 65] [--demand-scale 0.8125]
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from models.demand import LATTICE_DEMAND_SCALE
from models.networks import LATTICE_CYCLE
from models.sumo import SumoPlant

logger = logging.getLogger("bench_sumo")


def plain_run(plant: SumoPlant, seed: int, until: float) -> float:
    """Wall time (s) of plain SUMO on the plant's scenario: write the trips, then only ``simulationStep``.

    Parameters
    ----------
    plant : SumoPlant
        Plant whose network, trips and SUMO options are used.
    seed : int
        Seed.
    until : float
        Simulated seconds.

    Returns
    -------
    float
        Wall seconds from start to close.
    """
    import libsumo

    with tempfile.TemporaryDirectory(prefix="bench-plain-") as tmp:
        tmp = Path(tmp)
        routes = tmp / "trips.rou.xml"
        attrs = {"vClass": "passenger", "emissionClass": plant.emission_class}
        t0 = time.perf_counter()  # like plant_run, which writes its trips inside reset()
        plant.demand.write_trips(plant.network, routes, seed=seed, vtype_attrs=attrs)
        plant._seed = seed
        cmd = plant._command(tmp, routes)  # the same SUMO outputs as the plant's own runs
        libsumo.start(cmd)
        try:
            for _ in range(int(until)):
                libsumo.simulationStep()
        finally:
            libsumo.close()
        return time.perf_counter() - t0


def plant_run(plant: SumoPlant, seed: int, until: float, random: bool = True) -> float:
    """Wall time (s) of a plant run that re-times all lights every cycle.

    With ``random`` the ratios are drawn anew each cycle (the traffic then differs
    from the plain run's); without, every light is re-timed each cycle to its
    nominal ratio plus or minus 1e-9 (a real ``setProgramLogic`` on all 12 lights,
    the same traffic as the plain run), which isolates the cost of the I/O.

    Parameters
    ----------
    plant : SumoPlant
        The plant.
    seed : int
        Seed.
    until : float
        Simulated seconds.
    random : bool
        Random ratios (True) or the nominal plan re-timed every cycle (False).

    Returns
    -------
    float
        Wall seconds from reset to the end of SUMO.
    """
    t0 = time.perf_counter()
    plant.reset(seed)
    rng = np.random.default_rng(seed)
    k = 0
    while plant.time < until:
        if random:
            u = rng.uniform(plant.u_min, plant.u_max) if k % plant.hold == 0 else u
        else:
            u = plant.u_nominal + (1e-9 if (k // plant.hold) % 2 else -1e-9)
        plant.step(u)
        k += 1
    wall = time.perf_counter() - t0  # the run with its I/O; parsing the outputs comes after
    plant.finish(until_empty=False)
    plant.close()
    return wall


def bench(scenario: str, seed: int, until: float, cycle: float, repeat: int = 3) -> None:
    """Print plant vs plain wall times for one scenario (medians of interleaved repetitions).

    Parameters
    ----------
    scenario : str
        ``"uncongested"`` or ``"congested"``.
    seed : int
        Seed.
    until : float
        Simulated seconds.
    cycle : float
        Light cycle (s).
    repeat : int
        Repetitions of each run, interleaved (plain, plant, plain, plant, ...); the
        medians are compared (a single hour takes about a second, so one run is noisy).
    """
    plant = SumoPlant.lattice(scenario, seed=seed, cycle=cycle)
    plain_run(plant, seed, 60)  # warm-up (file cache, libsumo load)
    plains, sames = [], []
    for _ in range(repeat):
        plains.append(plain_run(plant, seed, until))
        sames.append(plant_run(plant, seed, until, random=False))
    plain, same = float(np.median(plains)), float(np.median(sames))
    rand = plant_run(plant, seed, until, random=True)
    print(f"{scenario:12s} {until:6.0f} s simulated (median of {repeat}): plain {plain:6.2f} s | plant, plan re-timed every cycle "
          f"{same:6.2f} s, ratio {same / plain:5.2f} (I/O overhead {100 * (same / plain - 1):+.0f} %) | "
          f"plant, random ratios {rand:6.2f} s (other traffic), ratio {rand / plain:5.2f}")


def calibrate(scenario: str, seeds, cycle: float, cap: float, demand_scale: float = LATTICE_DEMAND_SCALE) -> None:
    """Print no-control metrics per seed and their mean.

    Parameters
    ----------
    scenario : str
        Demand preset.
    seeds : sequence of int
        Seeds.
    cycle : float
        Light cycle (s).
    cap : float
        Latest end of each run (s).
    demand_scale : float
        Factor on the paper's peak flow per origin (1 = the paper's 180 / 1080 veh/h).
    """
    keys = ["travel_time_min", "waiting_time_min", "time_loss_min", "depart_delay_min",
            "co2_kg", "vehicles", "running", "never_inserted", "teleports", "end_time_s", "wall_s"]
    rows = []
    plant = SumoPlant.lattice(scenario, cycle=cycle, cap=cap, demand_scale=demand_scale)
    tag = f"{scenario} cycle={cycle:g} scale={demand_scale:g}"
    for seed in seeds:
        plant.reset(seed)
        while plant.time < plant.demand.duration:
            plant.step(plant.u_nominal)
        m = plant.metrics()
        plant.close()
        rows.append([m[k] for k in keys])
        print(f"{tag} seed={seed}: " +
              ", ".join(f"{k}={m[k]:.3f}" if isinstance(m[k], float) else f"{k}={m[k]}" for k in keys),
              flush=True)
    mean = np.mean(np.array(rows, dtype=float), axis=0)
    std = np.std(np.array(rows, dtype=float), axis=0)
    print(f"{tag} MEAN: " + ", ".join(f"{k}={v:.3f}" for k, v in zip(keys, mean)))
    print(f"{tag} STD:  " + ", ".join(f"{k}={v:.3f}" for k, v in zip(keys, std)))


def main(argv=None) -> None:
    """Command-line entry point.

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="skip the congested benchmark")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cycle", type=float, default=LATTICE_CYCLE, help="light cycle (s); default the calibrated one")
    ap.add_argument("--calibrate", choices=["uncongested", "congested"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--repeat", type=int, default=3, help="repetitions of each benchmark run (medians)")
    ap.add_argument("--cap", type=float, default=7200.0)
    ap.add_argument("--demand-scale", type=float, default=LATTICE_DEMAND_SCALE,
                    help="factor on the paper's peak flow (calibration only); default the calibrated one")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    if args.calibrate:
        calibrate(args.calibrate, args.seeds, args.cycle, args.cap, args.demand_scale)
        return
    bench("uncongested", args.seed, 3600, args.cycle, args.repeat)
    if not args.quick:
        bench("congested", args.seed, 3600, args.cycle, args.repeat)


if __name__ == "__main__":
    main()
