"""Benchmark: DeePC on a Zurich-sized city in SUMO meso, one simulated hour, faster than real time.

The generated city of :mod:`models.citygen` (netgenerate: 6,000 junctions, about 14,700
edges, 120 traffic lights at the centre; the paper's Zurich has 14,566 roads and 6,917
intersections), partitioned automatically into three regions (the lights' hull, the ring
around it where the trips start, the periphery: :class:`toolbox.studies.city.CityScale`),
with inbound demand from the ring into the centre. In one process:

1. excitation runs (random green ratios of the two light groups, the gates and the interior
   lights) and the MFD of each region, as the pipeline does for every case study;
2. one simulated hour (0-3,600 s) with no control, then the same hour with DeePC re-solved
   every cycle (90 s), on the same trips and seed.

Run from the repository root::

    python benchmarks/bench_city_scale.py                # congested scenario, seed 0
    python benchmarks/bench_city_scale.py --data-runs 4 --scenario uncongested --out out/city-scale

It writes ``fig5.png`` (the centre's density and flow under no control and DeePC, the paper's
Fig. 5, with DeePC's green ratios below: the layout of the pipeline's ``fig3.png``) and ``city_scale.json`` under ``--out``, and prints, as its last line::

    edges=N lights=L regions=P realtime_factor=X peak_rss_mb=M

``realtime_factor`` is the simulated seconds per wall second of the DeePC hour (SUMO, the
plant's reading of every road every 5 s, the re-timing of the lights and the solves; the
network, the data runs and the controller's build are timed apart); ``peak_rss_mb`` the
process's peak resident memory. Target: ``realtime_factor >= 20`` on one core.
"""
from __future__ import annotations

import argparse
import json
import logging
import resource
import time
from pathlib import Path

import numpy as np

from identification.atomic import write_text_atomic
from toolbox.studies.pipeline import (build_controllers, collect_data, fit_lattice_mfd, region_names, run_scenario,
                                      unused_references)
from toolbox.studies.report import plot_fig3
from toolbox.studies.settings import LatticeSettings, case_study

log = logging.getLogger("bench_city_scale")
HOUR = 3600.0


def peak_rss_mb() -> float:
    """Peak resident memory of this process (MB; Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", choices=["uncongested", "congested"], default="congested")
    ap.add_argument("--seed", type=int, default=0, help="seed of the evaluated hour (the data runs derive theirs)")
    ap.add_argument("--data-runs", type=int, default=4, help="excitation runs of one hour each (the last validates)")
    ap.add_argument("--out", default="out/city-scale", help="folder of fig5.png and city_scale.json")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)

    settings = LatticeSettings(plant="city-scale", seed=args.seed, duration=HOUR, cap=HOUR, data_runs=args.data_runs,
                               data_duration=HOUR, progress=not args.no_progress)
    t0 = time.perf_counter()
    study = case_study(settings)
    network = study.network
    t_network = time.perf_counter() - t0
    n_edges = len(network.edges)
    n_lights = len(network.controlled_lights)
    log.info("network: %d edges in %d regions (%s), %d lights, %.1f s", n_edges, len(network.regions),
             ", ".join(f"{r} {len(e)}" for r, e in network.regions.items()), n_lights, t_network)

    t0 = time.perf_counter()
    data, road = collect_data(settings)
    t_data = time.perf_counter() - t0
    probe = study.make_plant(settings, args.scenario, settings.seed)
    names = region_names(probe)
    fits = fit_lattice_mfd(road, names, settings.mfd_degree, settings.mfd_method, settings.mfd_plateau_share,
                           settings.mfd_plateau, settings.density_aggregate,
                           quiet=unused_references(settings, names, ("none", "deepc")))
    t0 = time.perf_counter()
    ctrls, rho_cr, info = build_controllers(settings, data, fits, probe, ("none", "deepc"), road=road)
    t_build = time.perf_counter() - t0
    probe.close()
    log.info("data %.0f s, DeePC build %.2f s, rho_cr %s veh/km, reference %s veh/km", t_data, t_build,
             np.round(info["rho_cr"], 1).tolist(), np.round(rho_cr, 1).tolist())

    runs = run_scenario(settings, args.scenario, ctrls, rho_cr)
    m_none, m_deepc = runs["no_control"][0], runs["deepc"][0]
    factor = HOUR / m_deepc["wall_s"]
    plot_fig3({args.scenario: runs}, {args.scenario: rho_cr}, out / "fig5.png", settings.density_aggregate)  # the pipeline's Fig. 3 layout
    keep = ("travel_time_min", "time_in_system_min", "vehicles", "unfinished", "never_inserted", "teleports",
            "inner_density_peak_veh_km", "inner_flow_at_peak_veh_h", "wall_s", "solve_time_median_ms",
            "solve_time_max_ms", "solver_failures")
    summary = {"edges": n_edges, "junctions": len(network.net.getNodes()), "lights": n_lights,
               "regions": {r: len(e) for r, e in network.regions.items()}, "scenario": args.scenario,
               "seed": args.seed, "rho_cr": info["rho_cr"], "q_max": info["q_max"],
               "wall_network_s": t_network, "wall_data_s": t_data, "wall_build_s": t_build,
               "realtime_factor": factor, "realtime_factor_no_control": HOUR / m_none["wall_s"],
               "peak_rss_mb": peak_rss_mb(),
               "runs": {k: {f: m.get(f) for f in keep} for k, (m, _, _) in runs.items()}}
    write_text_atomic(out / "city_scale.json", json.dumps(summary, indent=2, default=float) + "\n")
    for key, (m, _, _) in runs.items():
        print(f"{key:>10}: wall {m['wall_s']:6.1f} s ({HOUR / m['wall_s']:5.1f}x real time), travel time "
              f"{m['travel_time_min']:.2f} min, {m['vehicles']} finished, {m['unfinished']} unfinished, inner peak "
              f"{m['inner_density_peak_veh_km']:.1f} veh/km, solves median {m['solve_time_median_ms']:.1f} ms "
              f"max {m['solve_time_max_ms']:.1f} ms, {m['solver_failures']} failures")
    print(f"DeePC hour / no-control hour (wall): {m_deepc['wall_s'] / m_none['wall_s']:.2f}x")
    print(f"network {t_network:.1f} s, data runs {t_data:.1f} s, DeePC build {t_build:.2f} s; {out / 'fig5.png'}")
    print(f"edges={n_edges} lights={n_lights} regions={len(network.regions)} realtime_factor={factor:.1f} "
          f"peak_rss_mb={summary['peak_rss_mb']:.0f}")
    return summary


if __name__ == "__main__":
    main()
