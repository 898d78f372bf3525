"""Run metrics of a SUMO simulation, parsed from its tripinfo and statistics output.

Definitions (all per vehicle figures are means):

* ``travel_time_min``: tripinfo ``duration`` of completed trips (arrival minus
  actual departure; the insertion delay is *not* included), minutes.
* ``waiting_time_min``: tripinfo ``waitingTime`` of completed trips (time spent
  at speed < 0.1 m/s), minutes.
* ``time_loss_min``: tripinfo ``timeLoss`` of completed trips (time lost against
  driving at the desired speed), minutes.
* ``depart_delay_min``: tripinfo ``departDelay`` over every vehicle of the
  demand due by the end of the run: completed, still running, and never
  inserted (whose delay counts up to the end of the run), minutes.
* ``travel_time_with_delay_min``: ``duration + departDelay`` of completed trips.
* ``time_in_system_min``: ``departDelay + duration`` over every vehicle of the demand due by
  the end of the run (running ones up to the end, never-inserted ones their delay so far):
  the total time spent, network and origin queues, per vehicle of the demand. A controller
  that holds vehicles out pays for their wait.
* ``co_kg`` ... ``nox_kg``: emissions per completed vehicle (kg), from the
  emissions device (``CO_abs`` ... in mg).
* ``co_total_kg`` ... ``nox_total_kg``: emissions of every vehicle that was
  inserted (completed or still running at the end), kg.
* ``vehicles``: completed trips; ``running``: inserted but not arrived at the
  end; ``never_inserted``: due but never inserted; ``unfinished`` = running +
  never_inserted; ``teleports``: SUMO's teleport count.
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

__all__ = ["parse_tripinfo", "parse_statistics", "POLLUTANTS"]

#: tripinfo emission attribute -> metric prefix
POLLUTANTS = {"CO_abs": "co", "CO2_abs": "co2", "HC_abs": "hc", "PMx_abs": "pmx", "NOx_abs": "nox"}


def _mean(values) -> float:
    values = list(values)
    return float(sum(values) / len(values)) if values else math.nan


def parse_tripinfo(path) -> dict:
    """Parse a SUMO tripinfo file into the run metrics.

    Parameters
    ----------
    path : str or pathlib.Path
        Tripinfo XML, ideally written with ``--device.emissions.probability 1``,
        ``--tripinfo-output.write-unfinished`` and
        ``--tripinfo-output.write-undeparted``.

    Returns
    -------
    dict
        The keys documented in this module (``teleports`` excluded; see
        :func:`parse_statistics`). Means over empty sets are NaN.

    Raises
    ------
    FileNotFoundError
        If the file is missing.
    ValueError
        If it is not valid tripinfo XML.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"tripinfo file not found: {path}")
    done, running, never = [], [], []
    try:
        for _, el in ET.iterparse(str(path), events=("end",)):
            if el.tag != "tripinfo":
                continue
            rec = {k: el.get(k) for k in ("depart", "departDelay", "arrival", "duration",
                                          "waitingTime", "timeLoss")}
            em = el.find("emissions")
            for attr in POLLUTANTS:
                rec[attr] = float(em.get(attr, 0.0)) if em is not None else math.nan
            el.clear()
            depart = float(rec["depart"])
            delay = float(rec["departDelay"])
            if depart < 0:
                if delay >= 0:  # due but never inserted (not-yet-due ones are skipped)
                    never.append(delay)
                continue
            row = {"delay": delay, "duration": float(rec["duration"]),
                   "wait": float(rec["waitingTime"]), "loss": float(rec["timeLoss"]),
                   **{a: rec[a] for a in POLLUTANTS}}
            (done if float(rec["arrival"]) >= 0 else running).append(row)
    except ET.ParseError as exc:
        raise ValueError(f"cannot parse tripinfo file {path}: {exc}") from exc

    out = {
        "travel_time_min": _mean(r["duration"] for r in done) / 60.0,
        "waiting_time_min": _mean(r["wait"] for r in done) / 60.0,
        "time_loss_min": _mean(r["loss"] for r in done) / 60.0,
        "depart_delay_min": _mean([r["delay"] for r in done + running] + never) / 60.0,
        "travel_time_with_delay_min": _mean(r["duration"] + r["delay"] for r in done) / 60.0,
        "time_in_system_min": _mean([r["duration"] + r["delay"] for r in done + running] + never) / 60.0,
    }
    for attr, key in POLLUTANTS.items():
        out[f"{key}_kg"] = _mean(r[attr] for r in done) / 1e6
    for attr, key in POLLUTANTS.items():
        out[f"{key}_total_kg"] = float(sum(r[attr] for r in done + running)) / 1e6
    out.update(vehicles=len(done), running=len(running), never_inserted=len(never),
               unfinished=len(running) + len(never))
    return out


def parse_statistics(path) -> dict:
    """Read teleport and vehicle counts from a SUMO ``--statistic-output`` file.

    Parameters
    ----------
    path : str or pathlib.Path
        Statistics XML.

    Returns
    -------
    dict
        ``teleports`` (int) and ``loaded`` / ``inserted`` when present; empty
        if the file is missing.
    """
    path = Path(path)
    if not path.is_file():
        return {}
    root = ET.parse(str(path)).getroot()
    out = {}
    tel = root.find("teleports")
    if tel is not None:
        out["teleports"] = int(tel.get("total", 0))
    veh = root.find("vehicles")
    if veh is not None:
        out["loaded"] = int(veh.get("loaded", 0))
        out["inserted"] = int(veh.get("inserted", 0))
    return out
