"""DeePC perimeter and internal light control on the two-region MFD lattice.

The tutorial reproduces, on the fast accumulation model
:class:`models.MFDRegionPlant`, the traffic set-up of the paper:

* the plant is ``MFDRegionPlant.lattice("congested")``: two regions
  (``inner``, ``outer``), 12 controlled lights (4 internal to the inner
  region, 8 on the outer -> inner boundary), outputs the two region densities
  (veh/km), sampled every 30 s; a green ratio is held over a 90 s cycle
  (``plant.hold = 3`` samples);
* the full input is ``u = (green ratios, demand)``: the 2 x 2 origin-destination
  demand ``d_ij`` (veh/h) is an exogenous input, measured and forecast
  (``plant.forecast``) but not chosen;
* the reference is the critical density of each region
  (``plant.rho_critical``, the density of largest flow on its MFD) and the
  input reference the fixed-time plan (``plant.u_nominal``).

Data are collected on the same model: random green ratios, each held over a
cycle, under several demand levels (the preset's ``peak`` override) with a
10 % per-sample demand fluctuation so that the demand channel is itself
exciting.

**Which demand channels enter DeePC.** Every trip of the lattice goes from the
outer to the inner region, so three of the four demand channels
(``d_inner_inner``, ``d_inner_outer``, ``d_outer_outer``) are identically
zero. Their rows of the Hankel matrix are zero, and the inputs cannot be
persistently exciting: ``rank H_L(u) < m L`` (the script prints this check).
The DeePC of this script is therefore built on the 12 green ratios plus the one
non-zero channel ``d_outer_inner`` (13 inputs, exogenous index 12, as in the
README). The closed loop runs on :class:`models.wrappers.GroupedPlant` with
one group per light and ``exogenous=["d_outer_inner"]``: the same simulation,
seen as a plant with that single exogenous input, so the windows and
forecasts :func:`toolbox.closed_loop` passes match the data. The alternative
is to keep all 16 inputs and pass ``pe_check="warn"``: the zero rows then only
add the (satisfied) constraints ``d = 0`` on those channels, but the check no
longer tells a real lack of excitation from a structural one.

Run it with::

    python examples/mfd_lattice.py --out out/mfd

It prints the metrics of both runs and writes ``mfd_lattice.png`` into
``--out`` (a temporary folder by default). ``main`` returns the numbers.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from identification.excitation import persistency_of_excitation
from models import MFDRegionPlant
from models.wrappers import GroupedPlant
from toolbox import ConstantController, DeePC, closed_loop

log = logging.getLogger("mfd_lattice")

METRICS = ("travel_time_min", "waiting_time_min", "depart_delay_min", "co2_kg", "vehicles", "unfinished")


def collect(peaks, samples: int, seed: int, demand_noise: float = 0.1):
    """Excitation data on the lattice model: one trajectory per demand peak.

    Green ratios are drawn uniformly in ``[u_min, u_max]`` and held over a
    cycle (``plant.hold`` samples), as the controller will apply them.

    Returns
    -------
    us, ds, ys : list of numpy.ndarray
        Green ratios ``(T, 12)``, demand ``(T, 4)`` and densities ``(T, 2)``
        of each trajectory.
    """
    rng = np.random.default_rng(seed)
    us, ds, ys = [], [], []
    for i, peak in enumerate(peaks):
        plant = MFDRegionPlant.lattice("congested", peak=float(peak), demand_noise=demand_noise)
        plant.reset(seed + i)
        U, D, Y = [], [], []
        for k in range(samples):
            if k % plant.hold == 0:
                lam = rng.uniform(plant.u_min, plant.u_max)
            D.append(plant.exogenous())
            Y.append(plant.step(lam))
            U.append(lam)
        us.append(np.array(U))
        ds.append(np.array(D))
        ys.append(np.array(Y))
    return us, ds, ys


def run(plant, controller, steps: int, u_ref, cap: float):
    """Closed loop for ``steps`` samples, then hold the last inputs until empty (or ``cap`` s)."""
    res = closed_loop(plant, controller, steps, plant.rho_critical, u_ref=u_ref, progress=False)
    metrics = plant.finish(cap=cap)
    return res, metrics


def plot(runs: dict, plant, path: Path) -> Path:
    """Region densities of both runs, the applied green ratios of DeePC and the demand."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for name, (res, _) in runs.items():
        ls = "-" if name == "DeePC" else "--"
        for i, region in enumerate(plant.region_names):
            axes[0].plot(res.t / 60, res.y[:, i], ls, color=f"C{i}", label=f"{name}: {region}")
    for i, rc in enumerate(plant.rho_critical):
        axes[0].axhline(rc, color=f"C{i}", lw=0.8, ls=":")
    axes[0].set_ylabel("density (veh/km)\ncritical dotted")
    res = runs["DeePC"][0]
    internal = [i for i, lt in enumerate(plant.lights) if lt.to_region is None]
    boundary = [i for i, lt in enumerate(plant.lights) if lt.to_region is not None]
    axes[1].step(res.t / 60, res.u[:, internal].mean(1), where="post", label="DeePC: internal lights (mean)")
    axes[1].step(res.t / 60, res.u[:, boundary].mean(1), where="post", label="DeePC: boundary lights (mean)")
    axes[1].axhline(plant.u_nominal.mean(), color="k", lw=0.8, ls=":", label="fixed-time plan")
    axes[1].set_ylabel("green ratio")
    axes[2].plot(res.t / 60, res.d[:, plant.exogenous_names.index("d_outer_inner")], color="C3")
    axes[2].set_ylabel("demand outer->inner\n(veh/h)")
    axes[2].set_xlabel("time (min)")
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    """Run no control and DeePC on the congested lattice; return metrics and paths."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a new temp dir)")
    ap.add_argument("--steps", type=int, default=180, help="closed-loop samples of 30 s (then the run is finished)")
    ap.add_argument("--cap", type=float, default=7200.0, help="end of the run at the latest (s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the excitation data")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="mfd_lattice_"))
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    base = MFDRegionPlant.lattice("congested")
    log.info("%r: inputs %d + %d exogenous, hold %d, critical density %s veh/km",
             base, base.n_inputs, base.n_exogenous, base.hold, base.rho_critical)

    # excitation data: random green ratios held over cycles, several demand levels
    peaks = (8000.0, 14000.0, 20000.0, 26000.0)
    us, ds, ys = collect(peaks, samples=200, seed=args.seed)
    T_ini, horizon = 4, 12          # 2 min of past, 6 min (4 cycles) of prediction
    L = T_ini + horizon
    d_col = base.exogenous_names.index("d_outer_inner")
    full = persistency_of_excitation([np.hstack([u, d]) for u, d in zip(us, ds)], depth=L)
    data_u = [np.hstack([u, d[:, [d_col]]]) for u, d in zip(us, ds)]
    pe = persistency_of_excitation(data_u, ys, depth=L)
    log.info("all 16 inputs: rank H_L(u) = %d of %d (the zero demand channels are not exciting)",
             full.input_rank, full.input_required)
    log.info("12 green ratios + d_outer_inner:\n%s", pe.summary())

    # the plant the controller sees: every light its own input, one demand channel
    plant = GroupedPlant(base, {name: [name] for name in base.input_names}, exogenous=["d_outer_inner"])
    # DeePC on the 13 inputs; the demand (index 12) is exogenous, fixed to the forecast
    n_chosen = plant.n_inputs
    deepc = DeePC(data_u, ys, T_ini=T_ini, horizon=horizon,
                  Q=np.array([1.0, 0.1]),  # the inner region is the bottleneck
                  R=10.0,
                  u_min=plant.u_min, u_max=plant.u_max, hold=plant.hold, exogenous=[n_chosen],
                  y_min=0.0, y_max=plant.rho_jam,
                  lambda_g=1e3, g_norm="projection", lambda_y=1e4)
    log.info("DeePC: %d data columns, rank %d, %s formulation", deepc.n_columns, deepc.rank, deepc.formulation)

    runs = {
        "no control": run(plant, ConstantController(plant.u_nominal, horizon=horizon, T_ini=T_ini),
                          args.steps, plant.u_nominal, args.cap),
        "DeePC": run(plant, deepc, args.steps, plant.u_nominal, args.cap),
    }
    table = {name: {k: float(m[k]) for k in METRICS} for name, (_, m) in runs.items()}
    res = runs["DeePC"][0]
    table["DeePC"].update(solves=int(len(res.solve_times)), failures=int(res.failures),
                          solve_time_median_ms=float(1e3 * np.median(res.solve_times)),
                          solve_time_max_ms=float(1e3 * np.max(res.solve_times)))
    print(f"{'':<12}" + "".join(f"{k:>18}" for k in METRICS))
    for name, row in table.items():
        print(f"{name:<12}" + "".join(f"{row[k]:>18.3f}" for k in METRICS))
    print(f"DeePC: {table['DeePC']['solves']} solves, median {table['DeePC']['solve_time_median_ms']:.2f} ms, "
          f"max {table['DeePC']['solve_time_max_ms']:.2f} ms, {table['DeePC']['failures']} failures")
    png = plot(runs, plant, out / "mfd_lattice.png")
    elapsed = time.perf_counter() - t_start
    log.info("plot written to %s (%.1f s in all)", png, elapsed)
    return {
        "no_control": table["no control"],
        "deepc": table["DeePC"],
        "pe_all_inputs_exciting": bool(full.inputs_exciting),
        "pe_selected_inputs_exciting": bool(pe.inputs_exciting),
        "plot": png,
        "out": out,
        "elapsed_s": elapsed,
    }


if __name__ == "__main__":
    main()
