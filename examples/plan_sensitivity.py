"""How far no control itself moves when its plan is shifted a little: the floor of a comparison.

Runs a study's plant with the fixed plan shifted by ``eps`` on every light (``u_nominal +
eps``), for each seed and scenario, to the empty network or the cap, and prints the time in
system of every vehicle of the demand, the completed-trip travel time and the unfinished
vehicles, with each shift's change against the unshifted plan. A controller whose gain over no
control is of the size of these changes, on as many seeds, has not shown a gain: the plant
answers that much to a plan nobody chose. A shift below half a step of green (SUMO's 1 s of
the lattice's 59 s, ``eps < 0.0085``) must give the unshifted run exactly
(:func:`models.sumo_tls.step_durations`).

Run: ``python examples/plan_sensitivity.py --seeds 100 101 --eps 0 1e-4 0.017 -0.017``
(the SUMO lattice, congested; ``--plant city --set net_file=...`` for a city; tuning seeds,
never the reported 0-9, when the figures are used to choose anything). ``--inputs boundary``
shifts the lattice's gates alone: with larger shifts (``--eps 0.1 0.2``) the runs measure how
much a constant plan other than the network's own gains, the room a controller has.

Each run also prints the inner region's peak density both ways a SUMO plant can aggregate its
roads (:attr:`~toolbox.studies.settings.LatticeSettings.density_aggregate`): the plain mean of
the road densities and the vehicles per lane-km. On a network with many short connector roads
the two can move in opposite directions under the same shift (``docs/city.rst``).
"""
from __future__ import annotations

import argparse

import numpy as np
from tqdm.auto import tqdm

from models.aggregates import AGGREGATES
from toolbox.studies.report import region_series
from toolbox.studies.settings import LatticeSettings, PLANTS, case_study, parse_overrides


def inner_peaks(road: dict, region: str = "inner") -> dict:
    """Peak over the samples of a region's density, per aggregate of :data:`models.aggregates.AGGREGATES`.

    Parameters
    ----------
    road : dict
        A plant's ``road_data()`` (``density`` (T, n), ``region`` (n,), ``lane_km`` (n,)).
    region : str
        The region.

    Returns
    -------
    dict
        ``{aggregate name: peak density (veh/km)}``; NaN where no sample has a valid road.
    """
    out = {}
    for name in AGGREGATES:
        vals = region_series(road, "density", region, name)
        out[name] = float(np.nanmax(vals)) if np.isfinite(vals).any() else float("nan")
    return out


def shifted_run(settings: LatticeSettings, scenario: str, seed: int, eps: float, inputs=None) -> dict:
    """Metrics of one run of the study's plant with the fixed plan shifted by ``eps``.

    Parameters
    ----------
    settings : LatticeSettings
        The study (plant, options, cap).
    scenario : str
        One of the study's scenarios.
    seed : int
        Trip seed of the run.
    eps : float
        Shift of the green ratios (clipped to the plant's bounds).
    inputs : sequence of str, optional
        Names of the inputs shifted (``plant.input_names``, e.g. ``["boundary"]`` on the
        lattice: the gates alone); the others keep their plan. Default: every input.

    Returns
    -------
    dict
        The plant's metrics (``time_in_system_min``, ``travel_time_min``, ``unfinished``...), and
        ``inner_peak_mean_veh_km`` and ``inner_peak_length_weighted_veh_km`` (:func:`inner_peaks`).

    Raises
    ------
    ValueError
        If ``inputs`` names an input the plant does not have.
    """
    study = case_study(settings)
    plant = study.make_plant(settings, scenario, seed)
    try:
        plant.reset(seed)
        names = list(plant.input_names)
        if isinstance(inputs, str):
            raise ValueError(f"inputs must be a sequence of input names, got the string {inputs!r}")
        unknown = sorted(set(inputs or ()) - set(names))
        if unknown:
            raise ValueError(f"inputs {unknown} are not inputs of the plant (it has {names})")
        shift = np.array([eps if inputs is None or n in inputs else 0.0 for n in names])
        u = np.clip(np.asarray(plant.u_nominal, float) + shift, plant.u_min, plant.u_max)
        plant.step(u)
        metrics = dict(plant.finish())  # the shifted plan held until the network is empty or the cap
        metrics.update({f"inner_peak_{k}_veh_km": v for k, v in inner_peaks(plant.road_data()).items()})
        return metrics
    finally:
        plant.close()


def main(argv=None) -> dict:
    """Command line; returns ``{(scenario, seed, eps): metrics}``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=[p for p in PLANTS if p != "mfd"], default="sumo")
    ap.add_argument("--scenario", nargs="+", default=["congested"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[100])
    ap.add_argument("--eps", type=float, nargs="+", default=[0.0, 1e-4, -1e-4])
    ap.add_argument("--inputs", nargs="+", default=None, metavar="NAME",
                    help="shift these inputs only (e.g. boundary: the lattice's gates); default every input")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[])
    args = ap.parse_args(argv)
    settings = LatticeSettings(plant=args.plant, progress=False, **parse_overrides(args.set))
    study = case_study(settings)
    for scen in args.scenario:
        study.check_scenario(scen)
    eps = [0.0] + [e for e in args.eps if e != 0.0]
    out = {}
    runs = [(s, k, e) for s in args.scenario for k in args.seeds for e in eps]
    for scen, seed, e in tqdm(runs, desc="runs", unit="run"):
        out[(scen, seed, e)] = shifted_run(settings, scen, seed, e, args.inputs)
    print(f"{'scenario':<12} {'seed':>4} {'eps':>9} {'time in system':>15} {'change':>8} "
          f"{'travel time':>12} {'unfinished':>10} {'inner peak (mean / per lane-km)':>32}")
    for scen, seed, e in runs:
        m, base = out[(scen, seed, e)], out[(scen, seed, 0.0)]
        change = 100.0 * (m["time_in_system_min"] / base["time_in_system_min"] - 1.0)
        print(f"{scen:<12} {seed:>4} {e:>9.4g} {m['time_in_system_min']:>15.2f} {change:>+7.1f}% "
              f"{m['travel_time_min']:>12.2f} {int(m['unfinished']):>10d} "
              f"{m['inner_peak_mean_veh_km']:>20.1f} / {m['inner_peak_length_weighted_veh_km']:.1f}")
    return out


if __name__ == "__main__":
    main()
