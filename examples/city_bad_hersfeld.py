"""The real-city case study, first steps: Bad Hersfeld as a centre and its surroundings, under the fixed plans.

1. Read the network in place (``../shared/networks/bad-hersfeld``), keep the roads open to
   cars that are strongly connected, split them into an inner region (within ``--radius``
   of the centre) and an outer one, and pick the controlled lights (:mod:`models.city`);
   draw the map (``regions.png``).
2. Run the fixed-time plans of the network file for an hour of inbound demand, per
   scenario, and print the metrics (the no-control baseline of a later comparison).

The DeePC / MPC comparison on this network is ``deepc-traffic city`` (the case study
:class:`toolbox.studies.city.NetCity`; ``--sumocfg FILE`` runs a city's own scenario instead,
see ``docs/city.rst``).

Run: ``python examples/city_bad_hersfeld.py --out out/city`` (about a minute).
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import numpy as np

from models.city import CITY_PEAK, bad_hersfeld, city_plant
from models.city_plots import plot_regions
from toolbox.studies.report import save_json

log = logging.getLogger("city_bad_hersfeld")
KEYS = ("travel_time_min", "depart_delay_min", "waiting_time_min", "co2_kg", "vehicles", "unfinished", "teleports")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/city", help="output folder")
    ap.add_argument("--radius", type=float, default=1000.0, help="radius of the inner region (m)")
    ap.add_argument("--scenario", choices=["uncongested", "congested", "both"], default="both")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cap", type=float, default=7200.0, help="end of each run at the latest (s)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    net = bad_hersfeld(radius=args.radius)
    print(f"{net.name}: {net.meta['connected_edges']} connected car roads of {net.meta['car_edges']}; "
          f"inner {len(net.regions['inner'])}, outer {len(net.regions['outer'])}; "
          f"{len(net.controlled_lights)} controlled lights, cycle {net.meta['cycle']:g} s")
    plot_regions(net, out / "regions.png")
    results = {}
    for scen in (("uncongested", "congested") if args.scenario == "both" else (args.scenario,)):
        plant = city_plant(scen, seed=args.seed, network=net, cap=args.cap)
        t0 = time.perf_counter()
        try:
            plant.reset(args.seed)
            ys = np.array([plant.step(plant.u_nominal) for _ in range(int(3600 / plant.dt))])
            m = dict(plant.finish())
        finally:
            plant.close()
        m["max_density_veh_km"] = ys.max(axis=0).tolist()
        m["wall_s"] = time.perf_counter() - t0
        results[scen] = m
        print(f"{scen} (peak {CITY_PEAK[scen]:,.0f} veh/h): "
              + ", ".join(f"{k} {m[k]:.4g}" for k in KEYS if k in m)
              + f"; max density inner/outer {m['max_density_veh_km'][0]:.1f}/{m['max_density_veh_km'][1]:.1f} veh/km; "
              f"{m['wall_s']:.0f} s")
    save_json({"network": net.meta, "controlled_lights": net.controlled_lights, "no_control": results},
              out / "city.json")
    print(f"wrote {out}/regions.png, city.json")
    return results


if __name__ == "__main__":
    main()
