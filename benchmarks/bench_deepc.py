"""Benchmark of DeePC at the lattice's size: build time, per-solve latency, growth with the data.

Run from the repository root::

    .venv/bin/python benchmarks/bench_deepc.py [--quick] [--solves 200] [--seed 0]
    .venv/bin/python benchmarks/bench_deepc.py --city [--city-reference]   # the city-size case only

Problem (the lattice controller's size): m = 16 inputs (12 chosen green ratios in
[0.1, 0.9] and 4 exogenous demand entries), p = 2 outputs in [0, y_max],
T_ini = 6, horizon = 12, about 650 Hankel columns of data from a random stable
positive LTI system of order 6 with small measurement noise; squared-l2
regulariser on g (lambda_g) and l2 slack on y_ini (lambda_y).

It measures

1. :class:`toolbox.DeePC` build time (constructor + ``setup()``) and the median
   / p90 latency of ``ctrl.solve`` (warm-started, as a user calls it) for every
   plugin in :func:`toolbox.available_solvers`;
2. the same problem in CVXPY with ``cp.Parameter`` for u_ini, y_ini, y_ref, d
   (variables g, u, y, sigma, as PyDeePC does), solved by OSQP, and the maximum
   difference of the optimal u from DeePC's;
3. the growth of build and solve time with the number of data columns
   (300 to 3,000) for DeePC (``g_norm`` "l2" and "projection") and CVXPY+OSQP.

Targets: median DeePC solve <= 2 ms; >= 10x faster than CVXPY+OSQP; build
<= 0.5 s; DeePC solve(3000)/solve(300) <= 1.5 for l2 and projection.

``--city``: DeePC with many lights (issue 11, item 2), on its own: a random LTI plant
(``models.lti.random_system``, n = 12) with 100 chosen inputs in [0.1, 0.9] and 6 exogenous
demand inputs fixed to their forecast, 6 outputs, 2,600 samples of data (measurement noise
1e-3), ``T_ini = 6``, ``horizon = 12``, projection regulariser, squared-l2 slack on y_ini;
50 closed-loop solves (``toolbox.closed_loop`` on ``models.LTIPlant``) tracking the outputs'
mean plus two standard deviations (most inputs on a bound). It prints the build time, the
median and largest solve time, the number of successful solves and the ratios to the
targets (build <= 5 s, median <= 20 ms, slowest <= 100 ms, every solve successful), and the
path taken (:data:`toolbox.deepc.LARGE`). ``--city-reference`` runs the same loop on the
path below the size rule (SVD build, ``daqp-native``) for comparison (about 40 s).
"""
from __future__ import annotations

import argparse
import cProfile
import gc
import io
import os
import pstats
import sys
import time
import warnings

# One BLAS thread: on a small, shared machine multithreaded OpenBLAS makes the SVDs of
# the build 10x slower and noisy; the QP solvers are single-threaded anyway.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import contextlib

import numpy as np



from toolbox import DeePC, available_solvers
from toolbox.solvers import DEFAULT_SOLVER

M, P, N_ORDER = 16, 2, 6
EXO = [12, 13, 14, 15]
CHOSEN = [i for i in range(M) if i not in EXO]
T_INI, HORIZON = 6, 12
L = T_INI + HORIZON
U_MIN, U_MAX = 0.1, 0.9
Q_W, R_W = 1.0, 0.1
LAMBDA_G, LAMBDA_Y = 0.1, 1e3
NOISE = 1e-3


# -- data ----------------------------------------------------------------------
class System:
    """A random stable positive LTI system ``x+ = A x + B u``, ``y = C x + noise``."""

    def __init__(self, rng: np.random.Generator):
        A = rng.uniform(0.0, 1.0, (N_ORDER, N_ORDER))
        self.A = 0.85 * A / np.max(np.abs(np.linalg.eigvals(A)))
        self.B = rng.uniform(0.0, 1.0, (N_ORDER, M)) / M
        self.C = rng.uniform(0.0, 1.0, (P, N_ORDER))
        self.rng = rng

    def inputs(self, T: int) -> np.ndarray:
        u = np.empty((T, M))
        u[:, CHOSEN] = self.rng.uniform(U_MIN, U_MAX, (T, len(CHOSEN)))
        u[:, EXO] = self.rng.uniform(0.2, 1.0, (T, len(EXO)))
        return u

    def simulate(self, u: np.ndarray, burn: int = 50) -> np.ndarray:
        x = np.zeros(N_ORDER)
        for k in range(burn):  # start near the operating point
            x = self.A @ x + self.B @ u[k % len(u)]
        y = np.empty((len(u), P))
        for k in range(len(u)):
            y[k] = self.C @ x
            x = self.A @ x + self.B @ u[k]
        return y + NOISE * self.rng.standard_normal(y.shape)


def make_data(sys_: System, n_cols: int):
    u = sys_.inputs(n_cols + L - 1)
    return u, sys_.simulate(u)


def make_scenarios(sys_: System, n: int, y_max: float):
    """``n`` (u_ini, y_ini, y_ref, d) from one fresh trajectory, with a varying reference."""
    u = sys_.inputs(n + L)
    y = sys_.simulate(u)
    ymean = y.mean(axis=0)
    out = []
    for i in range(n):
        k = np.arange(HORIZON)[:, None]
        ref = ymean * (1.0 + 0.4 * np.sin(0.3 * (i + k) + np.arange(P)))
        out.append((u[i:i + T_INI], y[i:i + T_INI], np.clip(ref, 0.0, y_max), u[i + T_INI:i + L, EXO]))
    return out


@contextlib.contextmanager
def quiet_stdout():
    """Silence C-level stdout (qpOASES prints its licence banner when created)."""
    sys.stdout.flush()
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


# -- DeePC ---------------------------------------------------------------------
def build_deepc(u, y, y_max, solver=None, g_norm="l2"):
    t0 = time.perf_counter()
    with quiet_stdout():
        ctrl = DeePC(u, y, T_INI, HORIZON, Q=Q_W, R=R_W, u_min=U_MIN, u_max=U_MAX, y_min=0.0, y_max=y_max,
                 exogenous=EXO, lambda_g=LAMBDA_G, g_norm=g_norm, lambda_y=LAMBDA_Y, slack_norm="l2",
                     solver=solver)
        ctrl.setup()
    return ctrl, time.perf_counter() - t0


def time_deepc(ctrl, scen, budget=np.inf):
    """Wall and reported latencies (s) of ``ctrl.solve`` over the scenarios, the u's and failures."""
    wall, rep, us, costs, fails = [], [], [], [], 0
    ctrl.reset()
    gc.disable()
    try:
        start = time.perf_counter()
        for ui, yi, yr, d in scen:
            t0 = time.perf_counter()
            res = ctrl.solve(ui, yi, yr, d=d)
            wall.append(time.perf_counter() - t0)
            rep.append(res.solve_time)
            us.append(res.u)
            costs.append(res.cost)
            fails += not res.success
            if time.perf_counter() - start > budget:
                break
    finally:
        gc.enable()
    return np.array(wall), np.array(rep), us, fails, np.array(costs)


# -- CVXPY ---------------------------------------------------------------------
def build_cvxpy(u, y, y_max):
    """The same problem in CVXPY (PyDeePC style); returns ``(problem, params, u_var, construct_s)``."""
    import cvxpy as cp

    t0 = time.perf_counter()
    cols = u.shape[0] - L + 1
    Hu = np.column_stack([u[j:j + L].reshape(-1) for j in range(cols)])
    Hy = np.column_stack([y[j:j + L].reshape(-1) for j in range(cols)])
    Up, Uf = Hu[:M * T_INI], Hu[M * T_INI:]
    Yp, Yf = Hy[:P * T_INI], Hy[P * T_INI:]
    g = cp.Variable(cols)
    uv = cp.Variable(HORIZON * M)
    yv = cp.Variable(HORIZON * P)
    sig = cp.Variable(T_INI * P)
    u_ini = cp.Parameter(T_INI * M)
    y_ini = cp.Parameter(T_INI * P)
    y_ref = cp.Parameter(HORIZON * P)
    d = cp.Parameter(HORIZON * len(EXO))
    ch = np.array([k * M + c for k in range(HORIZON) for c in CHOSEN])
    ex = np.array([k * M + e for k in range(HORIZON) for e in EXO])
    cons = [Up @ g == u_ini, Yp @ g == y_ini + sig, Uf @ g == uv, Yf @ g == yv,
            uv[ch] >= U_MIN, uv[ch] <= U_MAX, yv >= 0.0, yv <= y_max, uv[ex] == d]
    cost = (Q_W * cp.sum_squares(yv - y_ref) + R_W * cp.sum_squares(uv[ch])
            + LAMBDA_G * cp.sum_squares(g) + LAMBDA_Y * cp.sum_squares(sig))
    prob = cp.Problem(cp.Minimize(cost), cons)
    return prob, (u_ini, y_ini, y_ref, d), uv, time.perf_counter() - t0


def cvxpy_solve(prob, params, scen_item):
    import cvxpy as cp

    ui, yi, yr, d = scen_item
    for par, val in zip(params, (ui, yi, yr, d)):
        par.value = np.asarray(val).reshape(-1)
    prob.solve(solver=cp.OSQP, warm_start=True, eps_abs=1e-6, eps_rel=1e-6, max_iter=100000)
    return prob.status


def time_cvxpy(prob, params, uv, scen, budget=np.inf):
    wall, rep, us, fails = [], [], [], 0
    gc.disable()
    try:
        start = time.perf_counter()
        for item in scen:
            t0 = time.perf_counter()
            status = cvxpy_solve(prob, params, item)
            wall.append(time.perf_counter() - t0)
            st = prob.solver_stats.solve_time
            rep.append(st if st is not None else np.nan)
            us.append(None if uv.value is None else uv.value.reshape(HORIZON, M))
            fails += status != "optimal"
            if time.perf_counter() - start > budget:
                break
    finally:
        gc.enable()
    return np.array(wall), np.array(rep), us, fails


def build_and_first_cvxpy(u, y, y_max, first):
    prob, params, uv, t_con = build_cvxpy(u, y, y_max)
    t0 = time.perf_counter()
    cvxpy_solve(prob, params, first)  # canonicalisation and OSQP setup happen here
    return prob, params, uv, t_con, time.perf_counter() - t0


# -- helpers -------------------------------------------------------------------
def ms(x):
    return 1e3 * float(x)


def pct(a, q):
    return ms(np.percentile(a, q)) if len(a) else np.nan


def verdict(ok):
    return "PASS" if ok else "MISS"


def split_solve(ctrl, scen):
    """Median ms of the three parts of one solve: ``ParametricQP.data`` (p -> q, c, b), the conic
    plugin call, and everything else in ``ctrl.solve`` (input checks, result assembly)."""
    qp = ctrl.qp
    t_data, t_conic, t_total = [], [], []
    ctrl.reset()
    gc.disable()
    try:
        for ui, yi, yr, d in scen:
            head = np.concatenate([ui.reshape(-1), yi.reshape(-1)])
            par = np.concatenate([head, yr.reshape(-1), np.zeros(HORIZON * len(CHOSEN)), d.reshape(-1)])
            t0 = time.perf_counter()
            args, _ = qp.conic_args(par)  # the data and the warm start ctrl.solve will use
            t_data.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            qp._solver(**args)
            t_conic.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            res = ctrl.solve(ui, yi, yr, d=d)
            t_total.append(time.perf_counter() - t0)
    finally:
        gc.enable()
    dat, con, tot = (ms(np.median(t)) for t in (t_data, t_conic, t_total))
    del res
    return dat, con, tot - dat - con, tot


def profile_solves(ctrl, scen, top=14):
    """cProfile of the warm-started solve loop; returns the report text."""
    ctrl.reset()
    pr = cProfile.Profile()
    pr.enable()
    for ui, yi, yr, d in scen:
        ctrl.solve(ui, yi, yr, d=d)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).strip_dirs().sort_stats("tottime").print_stats(top)
    return s.getvalue()


def profile_build(u, y, y_max, g_norm="l2", top=14):
    pr = cProfile.Profile()
    pr.enable()
    build_deepc(u, y, y_max, g_norm=g_norm)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).strip_dirs().sort_stats("cumulative").print_stats(top)
    return s.getvalue()


# -- the city size (--city) ------------------------------------------------------------
CITY = dict(m_c=100, n_exo=6, p=6, order=12, T=2600, T_ini=6, horizon=12, solves=50, noise=1e-3)
CITY_TARGETS = dict(build=5.0, median=0.020, max=0.100)


def city_case(seed=0):
    """The plant and its data: ``(plant, u_data, y_data)`` (inputs: chosen, then exogenous)."""
    from models import LTIPlant
    from models.lti import random_system

    c = CITY
    rng = np.random.default_rng(seed + 1)
    demand = rng.uniform(0.2, 1.0, (c["T"] + c["solves"] + 100, c["n_exo"]))
    plant = LTIPlant(random_system(n=c["order"], m=c["m_c"] + c["n_exo"], p=c["p"], seed=seed),
                     n_exogenous=c["n_exo"], exogenous_signal=demand, u_min=U_MIN, u_max=U_MAX, u_nominal=0.5,
                     measurement_noise=c["noise"], seed=seed)
    plant.reset()
    green = rng.uniform(U_MIN, U_MAX, (c["T"], c["m_c"]))
    d, y = [], []
    for g in green:
        d.append(plant.exogenous())
        y.append(plant.step(g))
    return plant, np.hstack([green, np.array(d)]), np.array(y)


def city_run(plant, u, y, reference=False):
    """Build the city-size DeePC and run the closed loop; ``reference``: the path below the size rule."""
    import toolbox.deepc as tdeepc
    from toolbox import closed_loop

    c = CITY
    saved = tdeepc.LARGE
    if reference:
        tdeepc.LARGE = 10 ** 9
    try:
        t0 = time.perf_counter()
        ctrl = DeePC(u, y, c["T_ini"], c["horizon"], Q=1.0, R=0.1, u_min=U_MIN, u_max=U_MAX,
                     exogenous=list(range(c["m_c"], c["m_c"] + c["n_exo"])), lambda_g=1.0, g_norm="projection",
                     lambda_y=1e3, slack_norm="l2")
        ctrl.setup()
        build = time.perf_counter() - t0
    finally:
        tdeepc.LARGE = saved
    y_ref = y.mean(axis=0) + 2.0 * y.std(axis=0)
    gc.disable()
    try:
        res = closed_loop(plant, ctrl, steps=c["T_ini"] + c["solves"], y_ref=y_ref, u_ref="nominal", progress=False)
    finally:
        gc.enable()
    return ctrl, build, res


def city_main(args) -> int:
    c = CITY
    print(f"DeePC at city size: m = {c['m_c']} chosen in [{U_MIN}, {U_MAX}] + {c['n_exo']} exogenous, p = {c['p']}, "
          f"n = {c['order']}, {c['T']} samples (noise {c['noise']}), T_ini = {c['T_ini']}, horizon = {c['horizon']}, "
          f"projection (lambda_g = 1), l2 slack (lambda_y = 1e3), {c['solves']} closed-loop solves, seed={args.seed}")
    plant, u, y = city_case(args.seed)
    runs = [("fast path", False)] + ([("reference", True)] if args.city_reference else [])
    hdr = (f"{'path':<10} {'build s':>8} {'median ms':>10} {'max ms':>8} {'ok':>7} {'factor':>6} {'solver':>12} "
           f"{'nx':>5} {'r.build':>8} {'r.median':>9} {'r.max':>7}")
    print(hdr)
    print("-" * len(hdr))
    ok_all = True
    for label, ref in runs:
        ctrl, build, res = city_run(plant, u, y, reference=ref)
        st = res.solve_times
        n_ok = len(st) - res.failures
        med, mx = float(np.median(st)), float(np.max(st))
        print(f"{label:<10} {build:8.2f} {ms(med):10.2f} {ms(mx):8.2f} {n_ok:>3}/{len(st):<3} {ctrl.factorization:>6} "
              f"{ctrl.solver:>12} {ctrl.qp.n_solver:5d} {build / CITY_TARGETS['build']:8.2f} "
              f"{med / CITY_TARGETS['median']:9.2f} {mx / CITY_TARGETS['max']:7.2f}")
        if not ref:
            ok_all = (build <= CITY_TARGETS["build"] and med <= CITY_TARGETS["median"] and mx <= CITY_TARGETS["max"]
                      and n_ok == len(st))
    print(f"(r.* = ratio to the targets: build {CITY_TARGETS['build']:g} s, median {ms(CITY_TARGETS['median']):g} ms, "
          f"slowest {ms(CITY_TARGETS['max']):g} ms; 'ok' = successful solves)")
    print(f"targets {verdict(ok_all)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short run (fewer solves, smaller growth sweep)")
    ap.add_argument("--solves", type=int, default=None, help="solves per lattice-size measurement (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--profile", action="store_true", help="always print the cProfile reports")
    ap.add_argument("--city", action="store_true", help="only the city-size case (100 lights, 6 regions)")
    ap.add_argument("--city-reference", action="store_true",
                    help="with --city: also the path below the size rule (SVD build, daqp-native), about 40 s")
    args = ap.parse_args(argv)
    if args.city:
        warnings.simplefilter("ignore", RuntimeWarning)
        return city_main(args)
    n_solve = args.solves or (40 if args.quick else 200)
    n_grow = 20 if args.quick else 60
    n_grow_cvx = 8 if args.quick else 25
    sizes = [300, 650, 1500] if args.quick else [300, 650, 1500, 3000]
    budget = 5.0 if args.quick else 15.0  # per-solver wall budget for slow plugins
    warnings.simplefilter("ignore", RuntimeWarning)

    rng = np.random.default_rng(args.seed)
    plant = System(rng)
    data = {n: make_data(plant, n) for n in sizes}
    u650, y650 = data[650]
    y_max = 1.5 * float(y650.max())
    scen = make_scenarios(plant, max(n_solve, n_grow), y_max)
    t_start = time.perf_counter()

    print(f"DeePC benchmark: m={M} ({len(CHOSEN)} chosen in [{U_MIN}, {U_MAX}], exogenous={EXO}), p={P}, "
          f"T_ini={T_INI}, horizon={HORIZON}, n={N_ORDER}, noise={NOISE}, lambda_g={LAMBDA_G} (l2), "
          f"lambda_y={LAMBDA_Y} (l2), y in [0, {y_max:.3f}], seed={args.seed}")
    build_deepc(u650, y650, y_max)  # warm-up: loads the plugins, JIT-free but first-call costs
    with quiet_stdout():
        solvers = available_solvers()
    print(f"available solvers: {', '.join(solvers)}; default: {DEFAULT_SOLVER}")

    # 1. lattice size, every plugin ---------------------------------------------
    print(f"\n[1] lattice size: {u650.shape[0] - L + 1} data columns, {n_solve} warm-started solves per solver "
          f"(budget {budget:.0f} s each)")
    hdr = (f"{'solver':<9} {'build ms':>9} {'nx':>4} {'ng':>4} {'solves':>6} {'fail':>4} {'med wall':>9} "
           f"{'p90 wall':>9} {'med rep':>8} {'p90 rep':>8} {'max|du|':>9} {'max dJ/J':>9}")
    print(hdr)
    print("-" * len(hdr))
    rows = {}
    ref_u = None
    for name in [DEFAULT_SOLVER] + [s for s in solvers if s != DEFAULT_SOLVER]:
        try:
            builds = []
            for _ in range(1 if args.quick else 3):
                ctrl, tb = build_deepc(u650, y650, y_max, solver=name)
                builds.append(tb)
            wall, rep, us, fails, costs = time_deepc(ctrl, scen[:n_solve], budget)
        except (RuntimeError, ValueError) as exc:  # a plugin that fails is reported, not fatal
            print(f"{name:<9} error: {type(exc).__name__}: {str(exc).splitlines()[0][:80]}")
            continue
        if ref_u is None:
            ref_u, ref_cost = us, costs
        du = max(float(np.max(np.abs(a - b))) for a, b in zip(us, ref_u))
        dj = float(np.max((costs - ref_cost[:len(costs)]) / np.abs(ref_cost[:len(costs)])))
        rows[name] = {"build": float(np.median(builds)), "med": np.median(wall), "ctrl": ctrl}
        print(f"{name:<9} {ms(np.median(builds)):9.1f} {ctrl.qp.n_solver:4d} {ctrl.qp.ng:4d} {len(wall):6d} {fails:4d} "
              f"{pct(wall, 50):9.3f} {pct(wall, 90):9.3f} {pct(rep, 50):8.3f} {pct(rep, 90):8.3f} {du:9.2e} {dj:9.2e}")
    fastest = min(rows, key=lambda k: rows[k]["med"])
    print(f"fastest plugin (median wall): {fastest} ({ms(rows[fastest]['med']):.3f} ms)")
    print(f"times in ms; 'rep' = res.solve_time; max|du|, max dJ/J = largest difference of u and largest relative "
          f"excess of the optimal cost against {DEFAULT_SOLVER} on the same solves (dJ/J > 0: worse optimum)")

    # 2. CVXPY + OSQP --------------------------------------------------------------
    print(f"\n[2] CVXPY + OSQP (eps_abs = eps_rel = 1e-6, warm_start=True), same problem, {n_solve} solves")
    prob, params, uv, t_con, t_first = build_and_first_cvxpy(u650, y650, y_max, scen[0])
    cw, crep, cus, cfails = time_cvxpy(prob, params, uv, scen[:n_solve], budget=4 * budget)
    dref = rows[DEFAULT_SOLVER]
    ctrl = dref["ctrl"]
    dw, drep, dus, _, _ = time_deepc(ctrl, scen[:len(cw)])
    du = max(float(np.max(np.abs(a - b))) for a, b in zip(dus, cus) if b is not None)
    print(f"{'':<28} {'DeePC/' + DEFAULT_SOLVER:>14} {'CVXPY+OSQP':>12} {'CVXPY/DeePC':>12}")
    dbuild = dref["build"]
    cbuild = t_con + t_first
    for label, a, b in (("build (ms)", dbuild, cbuild),
                        ("median solve, wall (ms)", np.median(dw), np.median(cw)),
                        ("p90 solve, wall (ms)", np.percentile(dw, 90), np.percentile(cw, 90)),
                        ("median solve, reported (ms)", np.median(drep), np.nanmedian(crep))):
        print(f"{label:<28} {ms(a):14.3f} {ms(b):12.3f} {b / a:12.1f}")
    print(f"CVXPY build = construction {ms(t_con):.1f} ms + first solve (canonicalisation, OSQP setup) "
          f"{ms(t_first):.1f} ms; CVXPY reported = OSQP's own solve time; failures: {cfails}/{len(cw)}")
    print(f"max |u_DeePC - u_CVXPY| over {len(cw)} solves: {du:.2e} (OSQP tolerance 1e-6)")
    speedup = np.median(cw) / np.median(dw)

    # 3. growth -------------------------------------------------------------------------
    print(f"\n[3] growth with the number of data columns (DeePC: best of 3 medians of {n_grow} solves; "
          f"CVXPY: median of {n_grow_cvx} solves; build = one build)")
    hdr = f"{'method':<22}" + "".join(f"{'cols=' + str(n):>18}" for n in sizes) + f"{'ratio':>8}{'ratio2':>8}"
    print(hdr)
    print(f"{'':<22}" + "".join(f"{'build / median':>18}" for _ in sizes) + f"{'solve':>8}{'':>8}")
    print("-" * len(hdr))
    growth, growth2, notes = {}, {}, []
    for method in ("DeePC l2", "DeePC projection", "CVXPY+OSQP l2"):
        cells, meds = [], []
        for n in sizes:
            u, y = data[n]
            if method.startswith("DeePC"):
                c, tb = build_deepc(u, y, y_max, g_norm=method.split()[1])
                # best of 3 medians: the QP does not change, so this only filters out interference
                w = min((time_deepc(c, scen[:n_grow])[0] for _ in range(3)), key=np.median)
                notes.append(f"  {method:<16} @ {n:>4} cols: H {c.H.shape[0]}x{c.H.shape[1]}, rank {c.rank}, "
                             f"{c._E.shape[0]} equality rows, regulariser rows {c._Preg.shape[0]}, "
                             f"QP nx={c.qp.n_solver} (of {c.qp.nx} before condensing) ng={c.qp.ng}")
            else:
                pr, pa, v, t_c, t_f = build_and_first_cvxpy(u, y, y_max, scen[0])
                tb = t_c + t_f
                w, _, _, _ = time_cvxpy(pr, pa, v, scen[:n_grow_cvx], budget=budget)
            meds.append(np.median(w))
            cells.append(f"{ms(tb):8.0f} /{ms(np.median(w)):8.3f}")
        growth[method] = meds[-1] / meds[0]
        growth2[method] = meds[-1] / meds[1]
        print(f"{method:<22}" + "".join(f"{c:>18}" for c in cells) + f"{growth[method]:8.2f}"
              f"{growth2[method]:8.2f}")
    print(f"(ms; ratio = median solve at {sizes[-1]} / at {sizes[0]} columns, ratio2 = at {sizes[-1]} / at "
          f"{sizes[1]}; at {sizes[0]} columns H has fewer columns than rows, so the reduced QP differs: see below)")
    print("reduced QP structure:")
    print("\n".join(notes))

    # targets ---------------------------------------------------------------------------
    med = rows[DEFAULT_SOLVER]["med"]
    targets = [
        (f"median DeePC solve at lattice size <= 2 ms ({DEFAULT_SOLVER})", f"{ms(med):.3f} ms", med <= 2e-3),
        (f"median DeePC solve <= 2 ms (fastest: {fastest})", f"{ms(rows[fastest]['med']):.3f} ms",
         rows[fastest]["med"] <= 2e-3),
        (">= 10x faster than CVXPY+OSQP (median wall)", f"{speedup:.1f}x", speedup >= 10),
        ("build (constructor + setup) <= 0.5 s", f"{dbuild:.3f} s", dbuild <= 0.5),
        (f"DeePC l2 solve({sizes[-1]})/solve({sizes[0]}) <= 1.5", f"{growth['DeePC l2']:.2f}",
         growth["DeePC l2"] <= 1.5),
        (f"DeePC projection solve({sizes[-1]})/solve({sizes[0]}) <= 1.5", f"{growth['DeePC projection']:.2f}",
         growth["DeePC projection"] <= 1.5),
    ]
    print("\ntargets")
    for label, val, ok in targets:
        print(f"  {verdict(ok)}  {label:<52} {val}")

    missed_solve = not (targets[0][2] and targets[4][2] and targets[5][2])
    if args.profile or missed_solve:
        print(f"\ncProfile of {min(n_solve, 100)} solves ({DEFAULT_SOLVER}, lattice size), by own time:")
        print(profile_solves(ctrl, scen[:min(n_solve, 100)]))
        print("split of one solve (median ms) into CasADi qp_data | conic plugin | rest of ctrl.solve | total:")
        for name in rows:
            if name == "qrqp":
                continue
            parts = split_solve(rows[name]["ctrl"], scen[:min(n_solve, 60)])
            print(f"  {name:<9} " + " | ".join(f"{x:7.3f}" for x in parts))
        dim = ctrl.qp.n_solver
        print(f"  (QP: {dim} variables, dense Hessian with {ctrl.qp.H.nnz()} nonzeros, {ctrl.qp.ng} constraints)")
    if args.profile or not targets[3][2]:
        print("cProfile of one build (lattice size), by cumulative time:")
        print(profile_build(u650, y650, y_max))
    print(f"total benchmark time: {time.perf_counter() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
