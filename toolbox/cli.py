"""Command line: ``deepc-traffic lattice ...`` runs the paper's lattice comparison, ``deepc-traffic sweep ...``
runs it over seeds and a grid of settings on Dask."""
from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
from pathlib import Path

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
    _sweep_parser(sub)
    return p


class _OneLineParser(argparse.ArgumentParser):
    """A parser whose usage errors are one line on stderr (and exit code 2)."""

    def error(self, message):
        """Print ``prog: message`` and exit with code 2."""
        self.exit(2, f"{self.prog}: {message}\n")


def _sweep_parser(sub) -> None:
    sw = sub.add_parser("sweep", allow_abbrev=False,
                        help="the lattice comparison over seeds x a grid of settings, on Dask",
                        description="Runs one lattice comparison per seed and grid point as Dask tasks (a local "
                                    "cluster of one process per core by default), writes DIR/sweep.csv (one row "
                                    "per run, scenario and controller) and prints paired comparisons by seed. "
                                    "Runs that finished before are read back, not recomputed. Exit code 1 when "
                                    "a run failed (its rows say why), 2 on bad input.")
    sw.__class__ = _OneLineParser  # its own usage errors in one line; the lattice parser is left as it was
    sw.add_argument("--plant", choices=["sumo", "mfd", "city"], default="sumo")
    sw.add_argument("--scenario", choices=["uncongested", "congested", "both"], default="both")
    sw.add_argument("--seeds", type=int, nargs="+", metavar="S", help="seeds of the runs (required unless --report)")
    sw.add_argument("--controllers", default="deepc,mpc,none",
                    help="comma-separated, as for `deepc-traffic lattice` (default: deepc,mpc,none)")
    sw.add_argument("--grid", nargs="+", action="extend", metavar="NAME=V1,V2", default=[],
                    help="LatticeSettings field and its values; the sweep runs the product of the lists")
    sw.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                    help="a LatticeSettings field fixed for every run (repeatable)")
    sw.add_argument("--out", default="out/sweep", help="sweep folder (runs/ and sweep.csv)")
    sw.add_argument("--scheduler", metavar="ADDRESS", default=None,
                    help="address of a running Dask scheduler (default: a local cluster, one worker per core)")
    sw.add_argument("--workers", type=int, default=None, help="workers of the local cluster (default: the cores)")
    sw.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the scheduler (default 5)")
    sw.add_argument("--report", action="store_true",
                    help="only print the paired comparisons of an existing DIR/sweep.csv (with --out alone)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.add_argument("-v", "--verbose", action="store_true")


def main(argv=None) -> int:
    """Entry point of the ``deepc-traffic`` console script."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if args.command == "sweep":
            return _fail(ValueError(f"unrecognized arguments: {' '.join(extra)}"), False)
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command == "sweep":
        return _sweep(args, argv if argv is not None else sys.argv[1:])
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


def _fail(exc: BaseException, verbose: bool) -> int:
    """Report bad input as one line on stderr; return the exit code 2."""
    if verbose:
        logging.getLogger(__name__).exception("invalid input")
    print(f"deepc-traffic sweep: {exc}", file=sys.stderr)
    return 2


def _report(table) -> str:
    """The summary and the standard paired comparisons of a sweep table, as text."""
    from .sweep import comparisons, format_paired, format_summary, paired_differences

    lines = [format_summary(table)]
    pairs = comparisons({row["controller"] for row in table})
    if pairs:
        lines.append("\npaired by seed, a - b, travel_time_with_delay_min (min), t-based 95% CI:")
        lines += [format_paired(paired_differences(table, a, b)) for a, b in pairs]
    return "\n".join(lines)


def _sweep(args, argv) -> int:
    """``deepc-traffic sweep``: run (or with ``--report`` only report) a sweep."""
    from .sweep import dask_client, parse_grid, plan_sweep, read_table, run_sweep

    if args.report:
        given = [a.split("=")[0] for a in argv[1:] if a.startswith("-")]
        extra = sorted(set(given) - {"--report", "--out", "-v", "--verbose", "--quiet"})
        if extra:
            return _fail(ValueError(f"--report takes only --out DIR, not {', '.join(extra)}"), args.verbose)
        try:
            table = read_table(Path(args.out) / "sweep.csv")
        except ValueError as exc:
            return _fail(exc, args.verbose)
        print(_report(table))
        return 0
    from .lattice import parse_overrides

    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    scenarios = ("uncongested", "congested") if args.scenario == "both" else (args.scenario,)
    if args.workers is not None and args.workers < 1:
        return _fail(ValueError(f"--workers must be at least 1, got {args.workers}"), args.verbose)
    _exit_on_sigterm()
    with contextlib.ExitStack() as stack:
        try:
            kw = dict(plant=args.plant, seeds=args.seeds or (), scenarios=scenarios, controllers=ctrls,
                      grid=parse_grid(args.grid), fixed=parse_overrides(args.set))
            runs = plan_sweep(**kw)
            if all(r.settings is None for r in runs):
                raise ValueError(f"no run has valid settings; the first: {runs[0].error}")
            client = stack.enter_context(dask_client(args.scheduler, timeout=args.timeout)) if args.scheduler else None
            sweep = run_sweep(args.out, **kw, client=client, workers=args.workers, progress=not args.quiet)
        except (ValueError, TypeError) as exc:
            return _fail(exc, args.verbose)
    print(_report(sweep.table))
    print(f"\n{len(sweep.runs)} runs: {sweep.computed} computed, {sweep.reused} read back, {sweep.failed} failed "
          f"(their rows say why); wrote {sweep.path}")
    return 1 if sweep.failed else 0


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into ``SystemExit`` (as SIGINT raises ``KeyboardInterrupt``), so that every
    ``finally`` runs: temporary folders are removed and nothing half-written is left."""
    def handler(signum, frame):
        raise SystemExit(128 + signum)

    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":
    sys.exit(main())
