"""Command line: ``deepc-traffic lattice ...`` runs the paper's lattice comparison."""
from __future__ import annotations

import argparse
import logging
import signal
import sys

__all__ = ["main"]


def _parser():
    p = argparse.ArgumentParser(prog="deepc-traffic", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    lat = sub.add_parser("lattice", help="DeePC vs linear MPC vs no control on the lattice (Tables I and II)")
    lat.add_argument("--scenario", choices=["uncongested", "congested", "both"], default="both")
    lat.add_argument("--controllers", default="deepc,mpc,none",
                     help="comma-separated from deepc, mpc (ARX), mpc_mfd (the paper's MPC: the MFD model "
                          "linearised), nmpc (nonlinear MPC on the fitted MFD model), gating (PI feedback "
                          "gating), oracle (MFD plant only: nonlinear MPC on the plant's own equations), "
                          "none (the fixed plan); default: deepc,mpc,none, the paper's three")
    lat.add_argument("--seed", type=int, default=0)
    lat.add_argument("--peak-flow", type=float, default=None, help="peak demand per origin road (veh/h); default the calibrated 146.25 (uncongested) / 877.5 (congested)")
    lat.add_argument("--duration", type=float, default=None,
                     help="controlled duration of each run (s), then the last input is held to the end; "
                          "default: every controller stays in the loop until the network is empty or the cap")
    lat.add_argument("--out", default="out/lattice", help="output folder")
    lat.add_argument("--plant", choices=["sumo", "mfd", "city"], default="sumo",
                     help="the lattice in SUMO, the MFD model of the lattice, or the Bad Hersfeld city in SUMO "
                          "(first steps, docs/city.rst)")
    lat.add_argument("--data-runs", type=int, default=6, help="excitation runs for the data")
    lat.add_argument("--sensor-failure", type=float, default=0.0, help="fraction of failed road sensors")
    lat.add_argument("--forecast-bias", type=float, default=1.0, help="multiplier of the demand forecast")
    lat.add_argument("--tracking", choices=["two_sided", "upper"], default="two_sided",
                     help="density tracking: the paper's two-sided cost, or only densities above critical")
    lat.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                     help="override any toolbox.lattice.LatticeSettings field, e.g. --set horizon=6 (repeatable)")
    lat.add_argument("--quiet", action="store_true", help="no progress bars")
    lat.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv=None) -> int:
    """Entry point of the ``deepc-traffic`` console script."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    from .lattice import LatticeSettings, format_table, parse_overrides, run_lattice

    from .lattice import CONTROLLERS, check_run

    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = sorted(set(ctrls) - set(CONTROLLERS))
    if bad or not ctrls:
        print(f"deepc-traffic: unknown controller(s) {bad}; choose from {', '.join(CONTROLLERS)}", file=sys.stderr)
        return 2
    scenarios = ("uncongested", "congested") if args.scenario == "both" else (args.scenario,)
    try:
        over = parse_overrides(args.set)
        settings = LatticeSettings(**{**dict(plant=args.plant, seed=args.seed, peak_flow=args.peak_flow,
                                             duration=args.duration, data_runs=args.data_runs,
                                             sensor_failure=args.sensor_failure, forecast_bias=args.forecast_bias,
                                             tracking=args.tracking, progress=not args.quiet), **over})
        check_run(settings, args.out, scenarios, ctrls)
    except (ValueError, TypeError) as exc:
        if args.verbose:
            logging.getLogger(__name__).exception("invalid settings")
        print(f"deepc-traffic: {exc}", file=sys.stderr)
        return 2
    _exit_on_sigterm()
    summary = run_lattice(settings, args.out, scenarios=scenarios, controllers=ctrls)
    print(format_table(summary))
    print(f"\nwrote {args.out}/results.json, trajectories.h5, data.h5, fig3.png, mfd.png "
          f"in {summary['wall_s']:.0f} s")
    return 0


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into ``SystemExit`` (as SIGINT raises ``KeyboardInterrupt``), so that every
    ``finally`` runs: temporary folders are removed and nothing half-written is left."""
    def handler(signum, frame):
        raise SystemExit(128 + signum)

    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":
    sys.exit(main())
