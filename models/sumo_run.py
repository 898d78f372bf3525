"""Set-up of a :class:`models.sumo.SumoPlant` run: SUMO command line and files, and its road output.

:func:`run_command` writes the ``edgeData`` additional file into the run
folder and returns the SUMO command line (mesoscopic, junction control,
tripinfo, statistics and log outputs in the run folder);
:func:`scenario_command` does the same for a user's scenario
(:class:`models.scenario.SumoScenario`), run as given with the plant's options on top;
:func:`read_edgedata` reads the per-road flows back from the ``edgeData``
output after the run.

Temporary run folders: :func:`make_temp_run_dir` creates one and records it;
:func:`remove_temp_run_dir` deletes it. Whatever is still recorded is deleted
at interpreter exit (``atexit``), and the first temporary folder installs a
SIGTERM handler (see :func:`install_sigterm_exit`) so that ``kill <pid>``
unwinds the program like Ctrl-C does instead of ending it on the spot: the
folders go on SIGTERM too.
"""
from __future__ import annotations

import atexit
import logging
import os
import shutil
import signal
import tempfile
import threading
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from identification.atomic import write_text_atomic
from models.networks import sumo_home

__all__ = ["run_command", "scenario_command", "write_edgedata_additional", "read_edgedata", "make_temp_run_dir", "remove_temp_run_dir",
           "install_sigterm_exit", "register_exit_hook"]

logger = logging.getLogger(__name__)

_TEMP_DIRS: dict = {}     # temporary run folders still on disk -> pid of the process that made them
_EXIT_HOOKS: list = []    # callables run at exit before the folders are removed
_SIGTERM_INSTALLED = False


def _sigterm_exit(signum, frame):  # noqa: ARG001 - signal handler signature
    raise SystemExit(128 + signum)


def install_sigterm_exit() -> bool:
    """Make SIGTERM raise ``SystemExit(143)`` in the main thread, once, if nothing else handles it.

    The handler is installed only when called from the main thread and the
    current SIGTERM handler is the default one (a program's own handler is
    left alone). ``SystemExit`` unwinds the stack (``finally`` blocks, context
    managers) and runs the ``atexit`` hooks, which remove the temporary run
    folders; the exit status is 143 (128 + SIGTERM), as for the default action.

    Returns
    -------
    bool
        Whether the handler is (now or already) installed.
    """
    global _SIGTERM_INSTALLED
    if _SIGTERM_INSTALLED:
        return True
    if threading.current_thread() is not threading.main_thread():
        return False
    try:
        if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
            return False
        signal.signal(signal.SIGTERM, _sigterm_exit)
    except (ValueError, OSError, AttributeError):  # no SIGTERM on this platform / not allowed
        logger.debug("cannot install the SIGTERM handler", exc_info=True)
        return False
    _SIGTERM_INSTALLED = True
    return True


def register_exit_hook(hook: Callable[[], None]) -> None:
    """Run ``hook()`` at interpreter exit, before the temporary run folders are removed.

    Parameters
    ----------
    hook : callable
        Called without arguments (e.g. closing an open simulation so that it
        stops writing into its folder); its exceptions are logged, not raised.
    """
    if hook not in _EXIT_HOOKS:
        _EXIT_HOOKS.append(hook)


def make_temp_run_dir(prefix: str = "sumoplant-") -> Path:
    """Create a temporary run folder, removed by :func:`remove_temp_run_dir` or at exit.

    At exit only the folders made by the exiting process are removed (a forked
    child leaves its parent's alone).

    Also installs the SIGTERM handler (:func:`install_sigterm_exit`).

    Parameters
    ----------
    prefix : str
        Prefix of the folder name (in ``tempfile.gettempdir()``, i.e. ``$TMPDIR``).

    Returns
    -------
    pathlib.Path
        The new folder.
    """
    install_sigterm_exit()
    path = Path(tempfile.mkdtemp(prefix=prefix))
    _TEMP_DIRS[path] = os.getpid()
    return path


def remove_temp_run_dir(path) -> None:
    """Delete a folder made by :func:`make_temp_run_dir` (errors ignored) and forget it.

    Parameters
    ----------
    path : str or pathlib.Path
        The folder.
    """
    path = Path(path)
    shutil.rmtree(path, ignore_errors=True)
    _TEMP_DIRS.pop(path, None)


@atexit.register
def _cleanup_at_exit() -> None:
    for hook in list(_EXIT_HOOKS):
        try:
            hook()
        except Exception:  # noqa: BLE001 - exiting: log and go on
            logger.debug("exit hook %r raised", hook, exc_info=True)
    for path, pid in list(_TEMP_DIRS.items()):
        if pid == os.getpid():  # a forked child leaves its parent's folders alone
            remove_temp_run_dir(path)


def write_edgedata_additional(run_dir: Path, period: float, begin: float | None = None) -> tuple:
    """Write the plant's ``edgeData`` additional file into a run folder.

    Parameters
    ----------
    run_dir : pathlib.Path
        Folder of the run's files.
    period : float
        Aggregation period (s), the sampling time.
    begin : float, optional
        Start of the first interval (s), the simulation's begin; default SUMO's
        (the simulation begin).

    Returns
    -------
    add : pathlib.Path
        The additional file.
    edgedata : pathlib.Path
        Where SUMO will write the output.
    """
    add = run_dir / "edgedata.add.xml"
    out = run_dir / "edgedata.xml"
    start = "" if begin is None else f' begin="{begin:g}"'
    write_text_atomic(add, f'<additional>\n    <edgeData id="roads" period="{period:g}"{start} '
                           f'file="{out}" excludeEmpty="false"/>\n</additional>\n')
    return add, out


def _binary(mode: str, gui: bool) -> str:
    """The SUMO binary of a run: its name for libsumo, the eclipse-sumo path for TraCI."""
    binary = "sumo-gui" if gui else "sumo"
    if mode == "traci":
        path = sumo_home() / "bin" / binary
        if not path.is_file():
            raise FileNotFoundError(f"SUMO binary not found: {path} (reinstall eclipse-sumo)")
        binary = str(path)
    return binary


def _output_args(run_dir: Path) -> list:
    """The plant's output and logging options (trip metrics, statistics, log)."""
    return ["--tripinfo-output", str(run_dir / "tripinfo.xml"),
            "--tripinfo-output.write-unfinished", "true",
            "--tripinfo-output.write-undeparted", "true",
            "--device.emissions.probability", "1",
            "--statistic-output", str(run_dir / "statistics.xml"),
            "--log", str(run_dir / "sumo.log"),
            "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"]


#: The mesoscopic options of every plant run (without junction control meso ignores the lights).
MESO_ARGS = ("--mesosim", "true", "--meso-junction-control", "true")


def run_command(run_dir: Path, routes: Path, *, net_file, period: float, seed: int,
                step_length: float, time_to_teleport: float, mode: str = "libsumo",
                gui: bool = False, extra_args: Sequence[str] = ()) -> tuple:
    """SUMO command line of a run, after writing its ``edgeData`` additional file.

    Parameters
    ----------
    run_dir : pathlib.Path
        Folder of the run's files (additional file and outputs).
    routes : pathlib.Path
        Trips file.
    net_file : str or pathlib.Path
        Network file.
    period : float
        ``edgeData`` aggregation period (s), the sampling time.
    seed : int
        SUMO ``--seed``.
    step_length : float
        SUMO step length (s).
    time_to_teleport : float
        SUMO ``--time-to-teleport`` (s).
    mode : {"libsumo", "traci"}
        With ``"traci"`` the binary is the full path of the eclipse-sumo one.
    gui : bool
        Use ``sumo-gui`` (and start the simulation at once).
    extra_args : sequence of str
        Extra options appended to the command.

    Returns
    -------
    cmd : list of str
        The command line.
    edgedata : pathlib.Path
        Where SUMO will write the ``edgeData`` output.

    Raises
    ------
    FileNotFoundError
        If ``mode="traci"`` and the SUMO binary is missing.
    """
    binary = _binary(mode, gui)
    add, out = write_edgedata_additional(run_dir, period)
    cmd = [binary, "-n", str(net_file), "-r", str(routes), "-a", str(add), *MESO_ARGS,
           "--step-length", f"{step_length:g}", "--seed", str(int(seed)),
           "--time-to-teleport", f"{time_to_teleport:g}", *_output_args(run_dir)]
    if gui:
        cmd += ["--start", "true"]
    return cmd + list(extra_args), out


def scenario_command(scenario, run_dir: Path, *, period: float, seed: int, step_length: float,
                     time_to_teleport: float, scale: float = 1.0, mode: str = "libsumo",
                     gui: bool = False, extra_args: Sequence[str] = ()) -> tuple:
    """SUMO command line running a :class:`~models.scenario.SumoScenario` as given, with the plant's options.

    A scenario read from a configuration runs with ``-c`` (every option of the
    configuration holds, its relative paths resolved by SUMO); otherwise its net and
    route files are given with ``-n`` / ``-r`` and its window with ``--begin`` /
    ``--end``. The plant adds, without clashing: one ``-a`` with the scenario's
    additional files (absolute, in order) and the plant's ``edgeData`` file after
    them; the traffic model (:attr:`~models.scenario.SumoScenario.mesoscopic`: the meso
    options with junction control, else ``--mesosim false``); ``--seed`` with ``--random false`` (a
    configuration's ``random`` is overridden: runs repeat by seed); ``--step-length``; ``--scale`` (the
    configuration's scale times ``scale``, only when ``scale != 1``);
    ``--time-to-teleport`` only when the configuration does not set it; the plant's
    outputs (tripinfo with unfinished and undeparted vehicles, statistics, log), which
    replace outputs of the same name in the configuration.

    Parameters
    ----------
    scenario : models.scenario.SumoScenario
        The scenario.
    run_dir : pathlib.Path
        Folder of the run's files.
    period : float
        ``edgeData`` aggregation period (s), the sampling time.
    seed : int
        SUMO ``--seed``.
    step_length : float
        SUMO step length (s).
    time_to_teleport : float
        SUMO ``--time-to-teleport`` (s), unless the configuration sets it.
    scale : float
        Demand scale on top of the configuration's own (> 0).
    mode : {"libsumo", "traci"}
        With ``"traci"`` the binary is the full path of the eclipse-sumo one.
    gui : bool
        Use ``sumo-gui``.
    extra_args : sequence of str
        Extra options appended to the command (they must not repeat the ones above).

    Returns
    -------
    cmd : list of str
        The command line.
    edgedata : pathlib.Path
        Where SUMO will write the ``edgeData`` output.

    Raises
    ------
    ValueError
        If ``scale`` is not positive, or ``extra_args`` repeats an option the command
        already sets.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"demand scale must be a positive number, got {scale!r}")
    binary = _binary(mode, gui)
    add, out = write_edgedata_additional(run_dir, period, begin=scenario.begin)
    adds = ",".join([str(Path(a).resolve()) for a in scenario.additional_files] + [str(add)])
    if scenario.config_file is not None:
        cmd = [binary, "-c", str(scenario.config_file)]
    else:
        cmd = [binary, "-n", str(scenario.net_file), "--begin", f"{scenario.begin:g}"]
        if scenario.route_files:
            cmd += ["-r", ",".join(str(Path(r).resolve()) for r in scenario.route_files)]
        if scenario.end is not None:
            cmd += ["--end", f"{scenario.end:g}"]
    model = MESO_ARGS if scenario.mesoscopic else ("--mesosim", "false")
    # the run's seed governs: a configuration's random=true (a seed from the clock) is switched off
    cmd += ["-a", adds, *model, "--step-length", f"{step_length:g}", "--seed", str(int(seed)), "--random", "false"]
    if scale != 1.0:
        cmd += ["--scale", f"{scenario.scale * scale:.12g}"]
    if scenario.option("time-to-teleport") is None:
        cmd += ["--time-to-teleport", f"{time_to_teleport:g}"]
    cmd += _output_args(run_dir)
    if gui:
        cmd += ["--start", "true"]
    given = {a.lstrip("-") for a in cmd[1:] if a.startswith("-")}
    clash = sorted({a.lstrip("-") for a in extra_args if str(a).startswith("-")} & given)
    if clash:
        raise ValueError(f"extra SUMO options repeat options the scenario plant sets: {', '.join(clash)} "
                         "(change them in the scenario's configuration instead)")
    return cmd + list(extra_args), out


def read_edgedata(path, edges: Sequence[str], lane_km: np.ndarray):
    """Per-road flows of every interval of an ``edgeData`` output.

    Parameters
    ----------
    path : str or pathlib.Path, optional
        The output file; ``None`` or a missing file gives ``None``.
    edges : sequence of str
        Road ids, in output column order (other roads are ignored).
    lane_km : numpy.ndarray
        Lane length (km) of each road, ``(n,)``.

    Returns
    -------
    list of (float, numpy.ndarray, numpy.ndarray, numpy.ndarray) or None
        Per interval: its end (s), the Edie flow (distance travelled /
        (lane length x interval), veh/h per lane), the vehicles leaving
        each road and those entering it from another road (SUMO's ``left`` and
        ``entered``: departures and arrivals are not counted; veh/h), NaN for
        roads the output leaves out. An incomplete file gives the intervals
        read so far (with a warning).
    """
    if path is None or not Path(path).is_file():
        return None
    index = {e: i for i, e in enumerate(edges)}
    rows = []
    try:
        for _, el in ET.iterparse(str(path), events=("end",)):
            if el.tag != "interval":
                continue
            T = float(el.get("end")) - float(el.get("begin"))
            q = np.full(len(edges), np.nan)
            out = np.full(len(edges), np.nan)
            into = np.full(len(edges), np.nan)
            for ed in el.iter("edge"):
                i = index.get(ed.get("id"))
                if i is None:
                    continue
                dist = float(ed.get("distance", 0.0))
                q[i] = dist / 1000.0 / lane_km[i] / T * 3600.0  # Edie, veh/h per lane
                out[i] = float(ed.get("left", 0.0)) / T * 3600.0
                into[i] = float(ed.get("entered", 0.0)) / T * 3600.0
            rows.append((float(el.get("end")), q, out, into))
            el.clear()
    except ET.ParseError:
        logger.warning("edgeData output %s is incomplete", path)
    return rows
