"""Command line: ``deepc-traffic lattice ...`` runs the paper's lattice comparison, ``deepc-traffic city ...``
the same comparison on a city (a SUMO scenario, a network, or Bad Hersfeld), ``deepc-traffic sweep ...``
the lattice over seeds and a grid of settings on Dask, ``deepc-traffic gates ...`` checks a case study's
gates in SUMO (which meter the inflow, and which way the centre's density goes)."""
from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
from pathlib import Path

from .settings import PLANTS

__all__ = ["main"]


def _parser():
    p = argparse.ArgumentParser(prog="deepc-traffic", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    lat = sub.add_parser("lattice", help="DeePC vs linear MPC vs no control on the lattice (Tables I and II)")
    lat.add_argument("--scenario", choices=["uncongested", "congested", "both"], default="both")
    lat.add_argument("--controllers", default="deepc,mpc,none",
                     help="comma-separated from deepc, mpc (ARX), mpc_mfd (the paper's MPC: the MFD model "
                          "linearised), nmpc (nonlinear MPC on the fitted MFD model), gating (PI feedback "
                          "gating), rule (static rule, needs --set rule_gains=...), oracle (MFD plant only: "
                          "nonlinear MPC on the plant's own equations), none (the fixed plan), twin (the fixed "
                          "plan, SUMO's own randomness from another seed: the noise floor); default: "
                          "deepc,mpc,none, the paper's three")
    lat.add_argument("--seed", type=int, default=0)
    lat.add_argument("--peak-flow", type=float, default=None, help="peak demand per origin road (veh/h); default the calibrated 146.25 (uncongested) / 877.5 (congested)")
    lat.add_argument("--duration", type=float, default=None,
                     help="controlled duration of each run (s), then the last input is held to the end; "
                          "default: every controller stays in the loop until the network is empty or the cap")
    lat.add_argument("--out", default="out/lattice", help="output folder")
    lat.add_argument("--plant", choices=list(PLANTS), default="sumo",
                     help="the lattice in SUMO, the MFD model of the lattice, the Bad Hersfeld city in SUMO "
                          "(first steps, docs/city.rst), or the generated Zurich-sized city (models.citygen)")
    lat.add_argument("--data-runs", type=int, default=6, help="excitation runs for the data")
    lat.add_argument("--sensor-failure", type=float, default=0.0, help="fraction of failed road sensors")
    lat.add_argument("--forecast-bias", type=float, default=1.0, help="multiplier of the demand forecast")
    lat.add_argument("--tracking", choices=["two_sided", "upper"], default=None,
                     help="density tracking: the paper's two-sided cost, or only densities above critical "
                          "(default: the case study's: upper on the SUMO lattice and the cities, two-sided on the MFD plant)")
    lat.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                     help="override any toolbox.lattice.LatticeSettings field, e.g. --set horizon=6 (repeatable)")
    lat.add_argument("--quiet", action="store_true", help="no progress bars")
    lat.add_argument("-v", "--verbose", action="store_true")
    _city_parser(sub)
    _sweep_parser(sub)
    _gates_parser(sub)
    return p


def _city_parser(sub) -> None:
    city = sub.add_parser("city", allow_abbrev=False, help="the comparison on a city: a SUMO scenario, a network, "
                                                           "or Bad Hersfeld",
                          description="Collects excitation data in SUMO (random green ratios at several demand "
                                      "levels), fits each region's MFD, builds the controllers and runs them beside "
                                      "the city's own plans. With --sumocfg the scenario runs as its configuration "
                                      "names its net, route and additional files and its time window, each "
                                      "--demand-scale as a scenario scale_<S>; with --net a network gets generated "
                                      "inbound demand; with neither, Bad Hersfeld. Exit code 2 on bad input.")
    city.__class__ = _OneLineParser
    src = city.add_mutually_exclusive_group()
    src.add_argument("--sumocfg", metavar="FILE", help="a SUMO configuration (net, routes, additional files)")
    src.add_argument("--net", metavar="FILE", help="a SUMO network, run with generated inbound demand")
    city.add_argument("--demand-scale", type=float, nargs="+", metavar="S", default=None,
                      help="--sumocfg only: SUMO's --scale on the configuration's demand, one scenario scale_<S> "
                           "each (default 1)")
    city.add_argument("--scenario", nargs="+", metavar="NAME", default=None,
                      help="scenarios to run (default all: scale_<S> for --sumocfg, uncongested and congested "
                           "otherwise)")
    city.add_argument("--inner", metavar="FILE", default=None,
                      help="--sumocfg only: the inner region, a file of edge ids or a polygon (default: the loaded "
                           "centre, found by a short no-control run)")
    city.add_argument("--traffic-model", choices=["scenario", "meso", "micro"], default=None,
                      help="--sumocfg only: SUMO's traffic model (default scenario: the configuration's own, "
                           "microscopic unless it sets mesosim; meso: mesoscopic with junction control, faster)")
    city.add_argument("--controllers", default="deepc,mpc,none",
                      help="comma-separated, as for `deepc-traffic lattice` (default: deepc,mpc,none)")
    city.add_argument("--seed", type=int, default=0)
    city.add_argument("--duration", type=float, default=None,
                      help="length of each run from the scenario's begin (s); default the configuration's time "
                           "window (at most the cap of 7200 s)")
    city.add_argument("--check-gates", choices=["report", "apply"], default=None,
                      help="check the gates in SUMO first (as `deepc-traffic gates`, at gate_check_seed, default "
                           "the tuning seed 100): "
                           "report which meter in results.json, or apply the stage search's recommendation "
                           "(gate_stages, exclude_gates) to the comparison; default off")
    _run_options(city, "out/city", "data_runs=3")


def _run_options(p, out: str, example: str) -> None:
    """``--out``, ``--set``, ``--quiet`` and ``-v`` of the city and gates commands."""
    p.add_argument("--out", default=out, help="output folder")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE", default=[],
                   help=f"override any LatticeSettings field, e.g. --set {example} (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="store_true")


def _gates_parser(sub) -> None:
    g = sub.add_parser("gates", allow_abbrev=False, help="check a case study's gates in SUMO: which meter the inflow",
                       description="Runs the case study's plant once per data level with random green ratios (one per light and "
                                   "one for all the gates, plan by plan), and measures per gate the net flow into the inner region "
                                   "against its ratio (a gate meters when the slope is significantly positive), and "
                                   "the inner density's response to the gates (the sign feedback gating assumes). "
                                   "Writes gates.json and gates.png into --out. Exit code 2 on bad input, 1 when "
                                   "SUMO fails during a run.")
    g.__class__ = _OneLineParser
    g.add_argument("--plant", choices=list(PLANTS), default="city")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--sumocfg", metavar="FILE", help="a SUMO configuration (as for `deepc-traffic city`)")
    src.add_argument("--net", metavar="FILE", help="a SUMO network with generated inbound demand")
    g.add_argument("--inner", metavar="FILE", default=None, help="--sumocfg only: the inner region (edge ids or polygon)")
    g.add_argument("--seed", type=int, default=100, help="seed of the runs (default 100: a tuning seed)")
    g.add_argument("--stages", action="store_true",
                   help="also try every other green stage of every gate as the one re-timed (the runs again per "
                        "stage index) and recommend --set gate_stages / exclude_gates")
    _run_options(g, "out/gates", "demand_scales=1,2")


def _gates(args) -> int:
    from .gates import check_gates, format_gates
    from .settings import LatticeSettings, parse_overrides

    try:
        given = dict(plant=args.plant, seed=args.seed, progress=not args.quiet, inner=args.inner)
        if args.sumocfg or args.net:
            if args.plant != "city":
                raise ValueError(f"--sumocfg and --net describe a city: they need --plant city, not {args.plant}")
            given.update(sumocfg=args.sumocfg, net_file=args.net)
        settings = LatticeSettings(**{**given, **parse_overrides(args.set)})
    except (ValueError, TypeError, OSError) as exc:
        return _fail(exc, args.verbose, "deepc-traffic gates")
    try:
        result = check_gates(settings, args.out, stages=args.stages)
    except (ValueError, TypeError, OSError) as exc:
        return _fail(exc, args.verbose, "deepc-traffic gates")
    except RuntimeError as exc:  # SUMO failed during a run (models.base.PlantError), or its output is short
        _fail(exc, args.verbose, "deepc-traffic gates")
        return 1
    print(format_gates(result))
    print(f"\nwrote {args.out}/gates.json, gates.png")
    return 0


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
                                    "per run, scenario and controller) and DIR/paired.png (every seed's paired "
                                    "difference), and prints paired comparisons by seed. "
                                    "Runs that finished before are read back, not recomputed. Exit code 1 when "
                                    "a run failed (its rows say why), 2 on bad input.")
    sw.__class__ = _OneLineParser  # its own usage errors in one line; the lattice parser is left as it was
    sw.add_argument("--plant", choices=list(PLANTS), default="sumo")
    sw.add_argument("--scenario", nargs="+", metavar="NAME", default=None,
                    help="scenarios of every run (default, or 'both': all of the case study's: uncongested and "
                         "congested, or scale_<S> of a city given by --set sumocfg=FILE --set demand_scales=S,...)")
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
                    help="only print the paired comparisons of an existing DIR/sweep.csv and draw DIR/paired.png "
                         "again (with --out alone)")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.add_argument("-v", "--verbose", action="store_true")


def main(argv=None) -> int:
    """Entry point of the ``deepc-traffic`` console script."""
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra:
        if args.command in ("sweep", "city", "gates"):
            return _fail(ValueError(f"unrecognized arguments: {' '.join(extra)}"), False, f"deepc-traffic {args.command}")
        parser.error(f"unrecognized arguments: {' '.join(extra)}")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.command == "sweep":
        return _sweep(args, argv if argv is not None else sys.argv[1:])
    if args.command == "gates":
        return _gates(args)
    from .settings import LatticeSettings, parse_overrides

    try:
        ctrls = _controllers(args.controllers)
        over = parse_overrides(args.set)
        if args.command == "city":
            given = dict(plant="city", sumocfg=args.sumocfg, net_file=args.net, inner=args.inner, seed=args.seed,
                         progress=not args.quiet)
            if args.demand_scale is not None:
                given["demand_scales"] = tuple(args.demand_scale)
            if args.duration is not None:
                given["cap"] = args.duration
            if args.traffic_model is not None:
                given["traffic_model"] = args.traffic_model
            if args.check_gates is not None:
                given["gate_check"] = args.check_gates
            settings = LatticeSettings(**{**given, **over})
            scenarios = None if args.scenario is None else tuple(args.scenario)
        else:
            settings = LatticeSettings(**{**dict(plant=args.plant, seed=args.seed, peak_flow=args.peak_flow,
                                                 duration=args.duration, data_runs=args.data_runs,
                                                 sensor_failure=args.sensor_failure,
                                                 forecast_bias=args.forecast_bias, tracking=args.tracking,
                                                 progress=not args.quiet), **over})
            scenarios = ("uncongested", "congested") if args.scenario == "both" else (args.scenario,)
        from .pipeline import check_run

        check_run(settings, args.out, scenarios, ctrls)
    except (ValueError, TypeError, OSError) as exc:
        return _fail(exc, args.verbose, f"deepc-traffic {args.command}")
    _exit_on_sigterm()
    from .pipeline import run_study
    from .report import format_table

    try:
        summary = run_study(settings, args.out, scenarios=scenarios, controllers=ctrls)
    except Exception:
        _stopped()
        raise
    print(format_table(summary))
    sumo = ", sumo/<scenario>/<controller>/" if (Path(args.out) / "sumo").is_dir() else ""
    figures = ", ".join(summary["info"].get("figures", ["fig3.png", "mfd.png"]))
    print(f"\nwrote {args.out}/results.json, trajectories.h5, data.h5, {figures}{sumo} "
          f"in {summary['wall_s']:.0f} s")
    return 0


def _controllers(text: str) -> list:
    """The controllers of a comma-separated list, checked against :data:`~toolbox.studies.controllers.CONTROLLERS`."""
    from .controllers import CONTROLLERS

    ctrls = [c.strip() for c in text.split(",") if c.strip()]
    bad = sorted(set(ctrls) - set(CONTROLLERS))
    if bad or not ctrls:
        raise ValueError(f"unknown controller(s) {bad}; choose from {', '.join(CONTROLLERS)}")
    return ctrls


def _fail(exc: BaseException, verbose: bool, prog: str = "deepc-traffic sweep") -> int:
    """Report bad input as one line on stderr (``prog: message``); return the exit code 2."""
    if verbose:
        logging.getLogger(__name__).exception("invalid input")
    text = " ".join(str(exc).split()) or type(exc).__name__
    print(f"{prog}: {text}", file=sys.stderr)
    return 2


def _report(table) -> str:
    """The summary and the standard paired comparisons of a sweep table, as text."""
    from .sweep import comparisons, format_jams, format_paired, format_summary, jam_days, paired_differences

    lines = [format_summary(table)]
    pairs = comparisons({row["controller"] for row in table})
    if pairs:
        lines.append("\npaired by seed, a - b, time_in_system_min (min: every vehicle of the demand, insertion delay "
                     "included), t-based 95% CI:")
        lines += [format_paired(paired_differences(table, a, b)) for a, b in pairs]
        if ("no_control_twin", "no_control") in pairs:
            lines.append("  (no_control_twin - no_control is chance alone: the plan again at another seed of SUMO's own "
                         "draws; a controller's difference of its size is not told apart from it)")
    plan = [(a, b) for a, b in pairs if b == "no_control"]
    if plan and "unfinished" in table[0]:
        lines.append("\ndays that jam, against no control:")
        lines += [format_jams(jam_days(table, a, b)) for a, b in plan]
    return "\n".join(lines)


def _sweep(args, argv) -> int:
    """``deepc-traffic sweep``: run (or with ``--report`` only report) a sweep."""
    from .sweep import dask_client, paired_figure, parse_grid, plan_sweep, read_table, run_sweep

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
        figure = paired_figure(table, args.out)
        if figure is not None:
            print(f"\nwrote {figure}")
        return 0
    from .settings import parse_overrides

    ctrls = [c.strip() for c in args.controllers.split(",") if c.strip()]
    scenarios = None if args.scenario in (None, ["both"]) else tuple(args.scenario)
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
            _stopped()
            return _fail(exc, args.verbose)
        except Exception:
            _stopped()
            raise
    print(_report(sweep.table))
    print(f"\n{len(sweep.runs)} runs: {sweep.computed} computed, {sweep.reused} read back, {sweep.failed} failed "
          f"(their rows say why); wrote {sweep.path}" + (f" and {sweep.figure}" if sweep.figure else ""))
    return 1 if sweep.failed else 0


def _stopped() -> None:
    """Exit as the SIGTERM did when one was requested: its ``SystemExit``, raised inside a C
    extension's call (a CasADi function), can come out as another exception (SWIG's
    ``NotImplementedError``); the run then stopped because of the signal, not of that error."""
    from .stop import STOP

    if STOP["requested"]:
        raise SystemExit(128 + signal.SIGTERM) from None


def _exit_on_sigterm() -> None:
    """Turn SIGTERM into ``SystemExit`` (as SIGINT raises ``KeyboardInterrupt``), so that every
    ``finally`` runs: temporary folders are removed and nothing half-written is left."""
    from .stop import STOP

    def handler(signum, frame):
        STOP["requested"] = True  # seen by run_folder even if this SystemExit is swallowed
        raise SystemExit(128 + signum)

    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, handler)


if __name__ == "__main__":
    sys.exit(main())
