"""Re-timing of the controlled lights of :class:`models.sumo.SumoPlant`: green ratio to phase durations.

The program re-timed is the one SUMO is running: ``trafficlight.getProgram(id)`` and the
logic of that ``programID`` in ``getAllProgramLogics(id)`` (a program loaded from an
additional file, not the net's first one). Each program has green stages
separated by fixed phases (phases with a yellow signal, or without any green);
the cycle length stays fixed and so do the fixed phases, so the green total is
``G = cycle - sum(fixed)``. ``lambda`` is the share of ``G`` given to the
light's **primary stage**; the other stages share ``(1 - lambda) G``; within
a group, phases keep their original proportions. The primary stage is

* ``lambda_stage="inflow"`` (default): for a gate, a light with approaches from two
  regions, the stage whose green lets the most into the ``target`` region (``"inner"``):
  the most controlled links from a road outside it onto a road of it, net of the links
  leaving it (ties: more links in, then the earlier stage). For the lattice's 8
  core-boundary lights that is the stage serving the approach from the outer region; for
  the 4 interior core lights, inside one region, the first stage of the program (for the
  lattice netconvert's first stage serves the north-south approaches, so ``lambda`` is the
  north-south green share there). Raising every ``lambda`` gives the links into the inner
  region more green. That need not fill the centre: at Bad Hersfeld's multi-stage gates those
  stages also discharge the centre's own queues, and more open gates lower its density
  (``docs/city.rst``). (Until this release the gate's stage was the one serving the approach from the
  region with fewer approaches. At a light just outside the centre, with one approach from
  it and three from outside, that is the stage letting traffic *out*: 6 of the 14 gates of
  the 7 x 7 test grid and 4 of the 7 of Bad Hersfeld were re-timed the wrong way round.) A
  light between two other regions keeps that rule: the stage serving the approach from the
  region with fewer approaches. A gate whose stages all let as much in and out (e.g. a grid
  corner with two-phase lights) has no stage that meters its inflow; the first one is taken.
* ``lambda_stage="first"``: always the first green stage of the program.

With ``into=True`` (the scenario plants), a light whose approaches all come from one
region but some of whose links lead into or out of the target region has its stage chosen by
the same rule.

The cycle kept is a common one (``cycle``, the lattice: every light re-timed to it) or,
with ``cycle=None``, each light's own (the scenario plants: the green ratio acts on that
light's own cycle). :func:`check_program` reads a light back after a change: the
program running is still the one re-timed and its phase durations are the ones set.

:func:`read_plan` classifies a light's phases once per network (a *plan*),
:func:`plan_durations` gives the phase durations for a ratio, :func:`step_durations` rounds
them to whole simulation steps and :func:`apply_durations` installs them in the running
simulation;
:func:`network_cycle` is the cycle kept by default.
"""
from __future__ import annotations

import numpy as np

from models.base import PlantError

#: SUMO program types the scenario plants re-time: static (0); actuated (3) and delay-based (5),
#: whose phase bounds are scaled with the durations (:func:`apply_durations`).
STATIC_TYPE = 0
ACTUATED_TYPES = (3, 5)

__all__ = ["network_cycle", "classify_phases", "read_plan", "running_logic", "plan_durations",
           "step_durations", "durations_ratio", "apply_durations", "check_program"]


def network_cycle(network) -> float:
    """Cycle length (s) of a network's light programs.

    Parameters
    ----------
    network : models.networks.Network
        The network.

    Returns
    -------
    float
        ``network.meta["cycle"]`` if given, else the sum of the phase
        durations of the first controlled light's first program in the
        network file.
    """
    if "cycle" in network.meta:
        return float(network.meta["cycle"])
    tls = {t.getID(): t for t in network.net.getTrafficLights()}
    progs = list(tls[network.controlled_lights[0]].getPrograms().values())
    return float(sum(float(p.duration) for p in progs[0].getPhases()))


def classify_phases(states) -> tuple:
    """Fixed phases and green stages of a program, from its phase states.

    A phase is *fixed* when it shows yellow or no green; green phases between two fixed
    phases form one stage.

    Parameters
    ----------
    states : sequence of str
        The phases' signal states (e.g. ``"GGrr"``).

    Returns
    -------
    tuple of (numpy.ndarray, numpy.ndarray)
        ``fixed`` (bool per phase) and ``stage`` (the stage index of each green phase, -1 for
        fixed phases).
    """
    fixed = np.array([("y" in s.lower()) or not any(c in "Gg" for c in s) for s in states], dtype=bool)
    stage = np.zeros(len(states), dtype=int)
    k, seen_green = 0, False
    for i, f in enumerate(fixed):
        if f and seen_green:
            k += 1
            seen_green = False
        elif not f:
            seen_green = True
        stage[i] = k if not f else -1
    return fixed, stage


def running_logic(tl, light: str):
    """The logic of the program a light is running (``getProgram`` in ``getAllProgramLogics``).

    Parameters
    ----------
    tl : module or object
        The ``trafficlight`` domain of the running simulation (libsumo or a TraCI connection).
    light : str
        Light id.

    Returns
    -------
    object
        The ``Logic`` whose ``programID`` is ``tl.getProgram(light)``.

    Raises
    ------
    PlantError
        If SUMO lists no logic of that id (e.g. the light is switched ``"off"``).
    """
    pid = tl.getProgram(light)
    for logic in tl.getAllProgramLogics(light):
        if logic.programID == pid:
            return logic
    raise PlantError(f"traffic light {light} runs program {pid!r}, which SUMO lists no logic for "
                     "(switched off?)")


def _green_links(states, fixed, stage, links: set) -> dict:
    """Per green stage, the green signals its phases give the controlled links in ``links``."""
    count = {}
    for i, s in enumerate(states):
        if not fixed[i]:
            count[stage[i]] = count.get(stage[i], 0) + sum(1 for j in links if j < len(s) and s[j] in "Gg")
    return count


def _inflow_stage(links, states, fixed, stage, region_of: dict, target: str, into: bool, first: int) -> int:
    """The primary stage of ``lambda_stage="inflow"`` (module docstring)."""
    in_edge, out_edge = {}, {}
    for idx, link in enumerate(links):
        if link:
            in_edge[idx] = link[0][0].rsplit("_", 1)[0]
            out_edge[idx] = link[0][1].rsplit("_", 1)[0]
    regs = [r for r in (region_of.get(e) for e in set(in_edge.values())) if r is not None]
    crossing = len(set(regs)) > 1
    enter = {i for i in in_edge if region_of.get(out_edge[i]) == target and region_of.get(in_edge[i]) != target}
    leave = {i for i in in_edge if region_of.get(in_edge[i]) == target and region_of.get(out_edge[i]) != target}
    if (crossing or into) and (enter or leave):
        # the stage whose green lets the most into the target region, net of what it lets out
        n_in, n_out = _green_links(states, fixed, stage, enter), _green_links(states, fixed, stage, leave)
        return int(max(n_in, key=lambda st: (n_in[st] - n_out[st], n_in[st], -st)))
    # a light between two other regions: the stage serving the approach from the minority region
    minor_links = set()
    if crossing:
        major = max(set(regs), key=regs.count)
        minor_links = {i for i, e in in_edge.items() if region_of.get(e) not in (None, major)}
    elif into and regs:
        minor_links = {i for i, e in out_edge.items() if region_of.get(e) not in (None, regs[0])}
    if not minor_links:
        return first
    score = _green_links(states, fixed, stage, minor_links)
    return int(max(score, key=lambda st: (score[st], -st)))


def read_plan(tl, light: str, region_of: dict, cycle: float | None, lambda_stage: str,
              into: bool = False, target: str = "inner", primary_stage: int | None = None) -> dict:
    """Read the program a light is running and classify its phases (see the module docstring).

    Parameters
    ----------
    tl : module or object
        The ``trafficlight`` domain of the running simulation (libsumo or a
        TraCI connection).
    light : str
        Controlled light id.
    region_of : dict
        Region name of each road (``Network.region_of()``).
    cycle : float or None
        Cycle length (s) the re-timing keeps; None: the program's own.
    lambda_stage : {"inflow", "first"}
        Which stage the ratio refers to.
    into : bool
        Also take as a gate a light whose approaches come from one region and whose
        links lead into another (module docstring).
    target : str
        The region whose inflow a gate's ratio meters (module docstring).
    primary_stage : int, optional
        The primary stage chosen by hand, overriding ``lambda_stage``: the index of a green
        stage in the program's order (0: the first), e.g. the stage ``deepc-traffic gates
        --stages`` measures metering the inflow best.

    Returns
    -------
    dict
        The plan: ``logic`` (the program), ``program`` (its id), ``states``,
        ``durs`` (original durations), ``fixed``, ``is_p``, ``is_o`` (phase masks:
        fixed, primary stage, other stages), ``share_p``, ``share_o`` (each phase's
        share of its group), ``green`` (green total at the kept cycle), ``cycle``
        (the kept cycle), ``lambda0`` (the program's own ratio), ``cycle0`` (its
        cycle), ``n_stages`` (its green stages) and ``primary_index`` (the primary's index
        among them, 0 the first).

    Raises
    ------
    PlantError
        If the light runs no listed program, has no green phase or a single green stage, or
        has no green stage ``primary_stage``.
    ValueError
        If ``cycle`` leaves no green time.
    """
    logic = running_logic(tl, light)
    states = [p.state for p in logic.phases]
    durs = np.array([float(p.duration) for p in logic.phases])
    fixed, stage = classify_phases(states)
    if fixed.all():
        raise PlantError(f"traffic light {light} has no green phase in its program {logic.programID!r}")
    # primary stage
    first = int(stage[np.flatnonzero(~fixed)[0]])
    primary = first
    greens = list(dict.fromkeys(int(st) for st in stage[~fixed]))  # in program order
    if primary_stage is not None:
        if not 0 <= int(primary_stage) < len(greens):
            raise PlantError(f"traffic light {light} has no green stage {primary_stage} (its program "
                             f"{logic.programID!r} has {len(greens)}, numbered from 0)")
        primary = greens[int(primary_stage)]
    elif lambda_stage == "inflow":
        primary = _inflow_stage(tl.getControlledLinks(light), states, fixed, stage, region_of, target, into, first)
    cyc = float(durs.sum())
    keep = cyc if cycle is None else float(cycle)
    green = keep - float(durs[fixed].sum())
    if green <= 0:
        raise ValueError(f"cycle={keep} s leaves no green time at light {light}")
    is_p = (~fixed) & (stage == primary)
    is_o = (~fixed) & (stage != primary)
    if not is_o.any():
        raise PlantError(f"traffic light {light} has a single green stage in its program "
                         f"{logic.programID!r}; cannot split it")
    plan = {"logic": logic, "program": logic.programID, "states": states, "durs": durs, "fixed": fixed,
            "min_durs": np.array([float(p.minDur) for p in logic.phases]),
            "max_durs": np.array([float(p.maxDur) for p in logic.phases]),
            "is_p": is_p, "is_o": is_o,
            "share_p": durs * is_p / durs[is_p].sum(),
            "share_o": durs * is_o / durs[is_o].sum(),
            "green": green, "cycle": keep, "cycle0": cyc,
            "n_stages": len(greens), "primary_index": greens.index(primary)}
    plan["lambda0"] = durations_ratio(plan, durs)  # the program's own ratio
    return plan


def plan_durations(plan: dict, lam: float) -> np.ndarray:
    """Phase durations (s) of a plan for green ratio ``lam``.

    Parameters
    ----------
    plan : dict
        A plan from :func:`read_plan`.
    lam : float
        Green ratio of the primary stage.

    Returns
    -------
    numpy.ndarray
        One duration per phase: fixed phases unchanged, ``lam`` of the green
        total to the primary stage and the rest to the other stages; sums to
        the plan's cycle.
    """
    green = plan["green"]
    return np.where(plan["fixed"], plan["durs"],
                    lam * green * plan["share_p"] + (1 - lam) * green * plan["share_o"])


def durations_ratio(plan: dict, durations: np.ndarray) -> float:
    """The green ratio a light's phase durations run: the primary stage's share of the green.

    The inverse of :func:`plan_durations` (``durations_ratio(plan, plan_durations(plan, lam)) ==
    lam``); of the program's own durations it is ``plan["lambda0"]``, and of durations rounded to
    the step (:func:`step_durations`) the ratio they run.

    Parameters
    ----------
    plan : dict
        A plan from :func:`read_plan`.
    durations : numpy.ndarray
        One duration (s) per phase of the plan's program.

    Returns
    -------
    float
        Green of the primary stage over the green of every stage.
    """
    d = np.asarray(durations, dtype=float)
    return float(d[plan["is_p"]].sum() / d[~plan["fixed"]].sum())


def step_durations(durations: np.ndarray, fixed: np.ndarray, step: float) -> np.ndarray:
    """Phase durations rounded to whole simulation steps, their sum kept.

    SUMO switches a light at the first step at or after a phase's end, so a fractional
    phase lasts up to a step longer than asked, the delays add up over the cycle, and a
    light restarted at the cycle boundary loses them from its last phase (a yellow).
    Measured on the lattice: a ratio moved by 1e-4 from the nominal plan lengthened a green
    by 1 s and cut the following yellow by 1 s, and the congested run's time in system (seed
    100, run until the network was empty) moved from 88.6 to 127.8 or 76.5 min depending on
    the sign. Rounding the switch times instead (the cumulative sums of the variable phases to
    the nearest step) gives every ratio a plan SUMO runs exactly; the ratio's resolution is
    then one step of the light's green.

    Parameters
    ----------
    durations : numpy.ndarray
        One duration (s) per phase.
    fixed : numpy.ndarray of bool
        The phases the ratio does not change (yellow, all-red); kept as they are.
    step : float
        SUMO's step length (s).

    Returns
    -------
    numpy.ndarray
        The rounded durations; ``durations`` unchanged when the fixed phases or the total are
        not whole steps, or when rounding would empty a phase that was not empty.
    """
    d = np.asarray(durations, float)
    fixed = np.asarray(fixed, bool)

    def whole(x):
        q = np.asarray(x, float) / step
        return np.all(np.abs(q - np.round(q)) < 1e-9)

    var = ~fixed
    if step <= 0 or not var.any() or not whole(d[fixed]) or not whole(d.sum()):
        return d.copy()
    cum = np.cumsum(d[var]) / step
    total = int(round(cum[-1]))
    q = np.diff(np.concatenate([[0.0], np.minimum(np.round(cum), total)])) * step
    if np.any((q <= 0) & (d[var] > 0)):
        return d.copy()
    out = d.copy()
    out[var] = q
    return out


def apply_durations(tl, light: str, plan: dict, durations: np.ndarray, restart: bool = True,
                    keep_actuation: bool = False, now: float | None = None, elapsed: float = 0.0) -> None:
    """Install a program with the given phase durations (same program id, states and type).

    Parameters
    ----------
    tl : module or object
        The ``trafficlight`` domain of the running simulation.
    light : str
        Controlled light id.
    plan : dict
        The light's plan from :func:`read_plan`.
    durations : numpy.ndarray
        One duration (s) per phase, e.g. from :func:`plan_durations`.
    restart : bool
        Restart the program at phase 0 now (at a cycle boundary); the lattice re-times every
        light at ``t = k * cycle``, the scenario plants at each light's own boundary (when its
        program has just entered phase 0), so either way the cycle is kept in phase. False:
        the light stays in its current phase, which ends when it would have; the new durations
        apply from the next phase on (actuated programs in the generated-demand plant, whose
        cycle is not the plant's: restarting them at every change of the ratio cost 9% of
        travel time in Bad Hersfeld with a ratio that barely moved).
    now : float, optional
        The simulation time (s); needed with ``restart=False``.
    elapsed : float
        With ``restart``: how long (s) the light has already been in phase 0, which is then
        shortened by as much, so the cycle keeps its length. The scenario plants see a light's
        boundary one simulation step after it (the light entered phase 0 during the step):
        restarting phase 0 in full added that step to every re-timed cycle, which alone cost
        1.9% of travel time on a 7 x 7 grid with a ratio wiggling by 0.001.
    keep_actuation : bool
        For an actuated or delay-based program (``ACTUATED_TYPES``; the scenario plants):
        scale each phase's minimum and maximum duration by the same factor as its duration,
        so the ratio shifts the bounds the actuation works within (:class:`models.sumo.SumoPlant`
        passes True, for every network). Otherwise every phase gets its minimum and maximum
        equal to its duration, i.e. a re-timed actuated program runs as fixed-time. Static
        programs (the lattice's) are the same either way.
    """
    logic = plan["logic"]
    if keep_actuation and int(logic.type) in ACTUATED_TYPES:
        f = np.divide(durations, plan["durs"], out=np.ones(len(durations)), where=plan["durs"] > 0)
        phases = [tl.Phase(float(d), s, float(lo * k), float(hi * k))
                  for d, s, lo, hi, k in zip(durations, plan["states"], plan["min_durs"], plan["max_durs"], f)]
    else:
        phases = [tl.Phase(float(d), s, float(d), float(d)) for d, s in zip(durations, plan["states"])]
    if restart:
        tl.setProgramLogic(light, tl.Logic(logic.programID, logic.type, 0, phases))
        tl.setPhase(light, 0)
        tl.setPhaseDuration(light, max(float(durations[0]) - float(elapsed), 0.0))
        return
    # where the light is now: the same phase, ending when it would have (the new durations from
    # the next phase on); for actuated programs, re-timed whenever the plant's ratio changes
    if now is None:
        raise ValueError("apply_durations(restart=False) needs now, the simulation time (s)")
    phase, left = tl.getPhase(light), max(float(tl.getNextSwitch(light)) - float(now), 0.0)
    tl.setProgramLogic(light, tl.Logic(logic.programID, logic.type, phase, phases))
    tl.setPhase(light, phase)
    tl.setPhaseDuration(light, left)


def check_program(tl, light: str, plan: dict, durations: np.ndarray, tol: float = 1e-3) -> None:
    """Read a light back after a change: the program running is the plan's and has ``durations``.

    Parameters
    ----------
    tl : module or object
        The ``trafficlight`` domain of the running simulation.
    light : str
        Light id.
    plan : dict
        The plan re-timed (:func:`read_plan`).
    durations : numpy.ndarray
        The phase durations set (s).
    tol : float
        Tolerance (s) on each duration (SUMO keeps times in milliseconds).

    Raises
    ------
    PlantError
        If SUMO runs another program, or that program's durations differ from those set: the
        change would have no effect.
    """
    running = tl.getProgram(light)
    if running != plan["program"]:
        raise PlantError(f"traffic light {light} runs program {running!r} after the plant re-timed program "
                         f"{plan['program']!r}: the change has no effect")
    got = np.array([float(p.duration) for p in running_logic(tl, light).phases])
    if got.shape != np.shape(durations) or np.any(np.abs(got - durations) > tol):
        raise PlantError(f"traffic light {light}: program {running!r} reads back durations {got.tolist()} "
                         f"after the plant set {np.round(durations, 3).tolist()}")
