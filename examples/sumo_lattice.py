"""Tutorial: the paper's lattice in SUMO, from the network to a DeePC run, in about a minute.

1. Build the lattice of case study 1 (64 junctions, 208 roads, 12 controlled lights) and look
   at its regions.
2. Run the whole comparison pipeline of :mod:`toolbox.lattice` on a shortened setting
   (fewer and shorter data runs, a shorter controlled period), for the uncongested scenario:
   excitation data, MFD fit, DeePC, linear MPC and the fixed-time plan.
3. Read the results and the files it wrote.

The full comparison is ``deepc-traffic lattice`` (the README's ``make demo``); this script
is the same code on a budget, so that CI can run it.

Run: ``python examples/sumo_lattice.py --out /tmp/sumo_lattice``
"""
from __future__ import annotations

import argparse
import logging
import tempfile
from pathlib import Path

from models import lattice
from toolbox.lattice import LatticeSettings, format_table, run_lattice

log = logging.getLogger("sumo_lattice")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default: a temporary folder)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    out = Path(args.out or tempfile.mkdtemp(prefix="sumo_lattice_"))

    net = lattice()  # built with netconvert once, then cached
    sizes = {name: len(edges) for name, edges in net.regions.items()}
    print(f"lattice: {len(net.edges)} roads, regions {sizes}, {len(net.controlled_lights)} controlled lights")

    settings = LatticeSettings(plant="sumo", seed=0, data_runs=4, data_duration=3600.0, duration=2700.0,
                               cap=5400.0, progress=False)
    summary = run_lattice(settings, out, scenarios=("uncongested",))
    print(format_table(summary))
    res = summary["scenarios"]["uncongested"]
    return {"regions": sizes, "results": res, "out": out, "rho_cr": summary["info"]["rho_cr"]}


if __name__ == "__main__":
    main()
