"""The QP solvers the toolbox supports, with their capabilities.

One table lists every solver, its default options (quiet, tight tolerances)
and what it can do; the tests run against every solver in it that loads here.
All but two are CasADi ``conic`` plugins; ``"daqp-native"`` is DAQP called
through its own Python package with a workspace kept between solves (see
:mod:`toolbox.native`), the default because it is the fastest on the
lattice-size benchmark; CasADi's ``"daqp"`` plugin solves the same QPs and is
the reference it is tested against. ``"ipm"`` is the toolbox's own interior-point
method (:class:`toolbox.native.InteriorPointWorkspace`), the default of the l1-regularised
DeePC, whose QP has one pair of variables per data column. ``"lowrank"``
(:class:`toolbox.native.LowRankBoxWorkspace`) is special-purpose: an interior point for
QPs with bounds only and a Hessian that is diagonal plus low rank, which DeePC picks for
many chosen inputs (see :data:`toolbox.deepc.LARGE`); it is selectable by name but not
listed by :func:`available_solvers` (it does not solve every QP the toolbox builds).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

__all__ = ["SolverInfo", "SOLVERS", "DEFAULT_SOLVER", "available_solvers", "solver_info"]


@dataclass(frozen=True)
class SolverInfo:
    """Capabilities and defaults of one QP solver.

    Attributes
    ----------
    name : str
        Solver name (for CasADi plugins, the plugin name).
    options : dict
        Default plugin options (merged under the user's ``solver_options``).
    exact : bool
        True for solvers that reach about 1e-9 accuracy (active-set or
        interior-point); False for first-order methods (ADMM) whose results are
        accurate to roughly their tolerances.
    warm_start : bool
        True when the plugin uses the initial guess / multipliers given to it.
    detects_infeasibility : bool
        True when an infeasible QP is reported as a failure status rather than
        an inaccurate "solution".
    semidefinite_options : dict or None
        Extra options the plugin needs when the Hessian is only positive
        semi-definite (e.g. l1 terms, or no regularisation in the full DeePC
        formulation); None when it handles that case as it is.
    backend : str
        ``"casadi"`` (a ``casadi.conic`` plugin), ``"daqp"``
        (:class:`toolbox.native.DaqpWorkspace`), ``"ipm"``
        (:class:`toolbox.native.InteriorPointWorkspace`) or ``"lowrank"``
        (:class:`toolbox.native.LowRankBoxWorkspace`).
    general : bool
        True for solvers of any convex QP the toolbox builds (listed by
        :func:`available_solvers`); False for special-purpose ones (``"lowrank"``).
    """

    name: str
    options: dict = field(default_factory=dict)
    exact: bool = True
    warm_start: bool = True
    detects_infeasibility: bool = True
    semidefinite_options: dict | None = None
    backend: str = "casadi"
    general: bool = True


SOLVERS = {
    # Warm start is internal: the workspace keeps its factorisation and active set.
    "daqp-native": SolverInfo("daqp-native", {}, semidefinite_options={"eps_prox": 1e-6}, backend="daqp"),
    "daqp": SolverInfo("daqp", {"error_on_fail": False}, semidefinite_options={"daqp": {"eps_prox": 1e-6}}),
    "qpoases": SolverInfo("qpoases", {"error_on_fail": False, "printLevel": "none", "sparse": False}),
    # qrqp is not warm-started: from a previous solution it reported success on non-optimal
    # points (benchmarks/bench_deepc.py measured u off by up to 2.9 and costs 59% too high).
    "qrqp": SolverInfo("qrqp", {"error_on_fail": False, "print_iter": False, "print_header": False,
                                "print_info": False, "max_iter": 2000}, warm_start=False),
    "proxqp": SolverInfo("proxqp", {"error_on_fail": False,
                                    "proxqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "max_iter": 10000}},
                         warm_start=False),
    "osqp": SolverInfo("osqp", {"error_on_fail": False, "warm_start_primal": True, "warm_start_dual": True,
                                "osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9,
                                         "max_iter": 200000, "polishing": True}},
                       exact=False),
    "highs": SolverInfo("highs", {"error_on_fail": False, "highs": {"output_flag": False}}, warm_start=False),
    # Interior point on the normal equations (toolbox.native.InteriorPointWorkspace): for QPs with few
    # constraint rows and many variables without curvature (the full DeePC QP, l1 regulariser).
    "ipm": SolverInfo("ipm", {}, warm_start=False, backend="ipm"),
    # Interior point for bounds only and a diagonal-plus-low-rank Hessian (toolbox.native.LowRankBoxWorkspace):
    # the reduced DeePC QP with many chosen inputs and few outputs. Polished to the exact active-set solution.
    "lowrank": SolverInfo("lowrank", {}, warm_start=False, backend="lowrank", general=False),
}
"""Supported plugins, by name."""

DEFAULT_SOLVER = "daqp-native"
"""The solver used when none is given (fastest on the lattice-size benchmark)."""


def solver_info(name: str) -> SolverInfo:
    """Return the :class:`SolverInfo` of a plugin, with a clear error for unknown names."""
    if name not in SOLVERS:
        raise ValueError(f"unknown QP solver {name!r}; supported: {', '.join(sorted(SOLVERS))}")
    return SOLVERS[name]


def merged_options(name: str, user: dict | None) -> dict:
    """Plugin defaults recursively updated with the user's options (nothing dropped)."""
    opts = copy.deepcopy(solver_info(name).options)
    for key, val in (user or {}).items():
        if isinstance(val, dict) and isinstance(opts.get(key), dict):
            opts[key] = {**opts[key], **val}
        else:
            opts[key] = val
    return opts


_AVAILABLE: list | None = None


def available_solvers() -> list:
    """Names of the general-purpose supported solvers that load here (probed once).

    Special-purpose solvers (``SolverInfo.general`` False: ``"lowrank"``) are not listed.
    """
    global _AVAILABLE
    if _AVAILABLE is None:
        import casadi as ca

        from .native import daqp_available

        found = []
        for name, info in SOLVERS.items():
            if not info.general:
                continue
            if info.backend == "daqp":
                if daqp_available():
                    found.append(name)
                continue
            if info.backend == "ipm":  # pure NumPy/SciPy: always there
                found.append(name)
                continue
            try:
                ca.conic("probe", name, {"h": ca.Sparsity.dense(1, 1), "a": ca.Sparsity(0, 1)},
                         merged_options(name, None))
                found.append(name)
            except RuntimeError:
                pass
        _AVAILABLE = found
    return list(_AVAILABLE)
