"""Set-up of a :class:`models.sumo.SumoPlant` run: SUMO command line and files, and its road output.

:func:`run_command` writes the ``edgeData`` additional file into the run
folder and returns the SUMO command line (mesoscopic, junction control,
tripinfo, statistics and log outputs in the run folder);
:func:`read_edgedata` reads the per-road flows back from the ``edgeData``
output after the run.
"""
from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import numpy as np

from models.networks import sumo_home

__all__ = ["run_command", "read_edgedata"]

logger = logging.getLogger(__name__)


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
    binary = "sumo-gui" if gui else "sumo"
    if mode == "traci":
        path = sumo_home() / "bin" / binary
        if not path.is_file():
            raise FileNotFoundError(f"SUMO binary not found: {path} (reinstall eclipse-sumo)")
        binary = str(path)
    add = run_dir / "edgedata.add.xml"
    add.write_text(f'<additional>\n    <edgeData id="roads" period="{period:g}" '
                   f'file="{run_dir / "edgedata.xml"}" excludeEmpty="false"/>\n</additional>\n',
                   encoding="utf-8")
    cmd = [binary, "-n", str(net_file), "-r", str(routes), "-a", str(add),
           "--mesosim", "true", "--meso-junction-control", "true",
           "--step-length", f"{step_length:g}", "--seed", str(int(seed)),
           "--time-to-teleport", f"{time_to_teleport:g}",
           "--tripinfo-output", str(run_dir / "tripinfo.xml"),
           "--tripinfo-output.write-unfinished", "true",
           "--tripinfo-output.write-undeparted", "true",
           "--device.emissions.probability", "1",
           "--statistic-output", str(run_dir / "statistics.xml"),
           "--log", str(run_dir / "sumo.log"),
           "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true"]
    if gui:
        cmd += ["--start", "true"]
    return cmd + list(extra_args), run_dir / "edgedata.xml"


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
    list of (float, numpy.ndarray, numpy.ndarray) or None
        Per interval: its end (s), the Edie flow (distance travelled /
        (lane length x interval), veh/h per lane) and the vehicles leaving
        each road (veh/h), NaN for roads the output leaves out. An incomplete
        file gives the intervals read so far (with a warning).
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
            for ed in el.iter("edge"):
                i = index.get(ed.get("id"))
                if i is None:
                    continue
                dist = float(ed.get("distance", 0.0))
                q[i] = dist / 1000.0 / lane_km[i] / T * 3600.0  # Edie, veh/h per lane
                out[i] = float(ed.get("left", 0.0)) / T * 3600.0
            rows.append((float(el.get("end")), q, out))
            el.clear()
    except ET.ParseError:
        logger.warning("edgeData output %s is incomplete", path)
    return rows
