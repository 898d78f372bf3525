"""DeePC against identified linear MPC on a noisy random LTI plant.

The tutorial walks through the whole data-driven pipeline on a system whose
truth is known:

1. draw a random stable, controllable and observable LTI system and wrap it in
   :class:`models.LTIPlant` with process and measurement noise;
2. record one trajectory with uniformly random inputs;
3. check persistency of excitation of the data
   (:func:`identification.excitation.persistency_of_excitation`);
4. build a regularised :class:`toolbox.DeePC` directly from the data, and a
   :class:`toolbox.LinearMPC` on a model identified from the *same* data with
   :func:`identification.sysid.n4sid` (indirect, model-based control);
5. run both with :func:`toolbox.closed_loop` on the noisy plant, tracking a
   piecewise-constant set-point, and compare tracking error and solve times.

Run it with::

    python examples/lti_deepc_vs_mpc.py --out out/lti

It prints a small table and writes ``lti_deepc_vs_mpc.png`` into ``--out``
(a temporary folder by default). ``main`` returns the numbers as a dict.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from identification.excitation import persistency_of_excitation
from identification.sysid import n4sid, prediction_error
from models import LTIPlant
from models.lti import random_system
from toolbox import DeePC, LinearMPC, closed_loop

log = logging.getLogger("lti_deepc_vs_mpc")


def collect(plant, T: int, amplitude: float, seed: int):
    """Apply ``T`` uniformly random inputs; return time-major ``(u, y)``."""
    rng = np.random.default_rng(seed)
    plant.reset(seed)
    u = rng.uniform(-amplitude, amplitude, (T, plant.n_inputs))
    y = np.array([plant.step(uk) for uk in u])
    return u, y


def steady_state_output(system, u_ss):
    """Output of the (true) system at rest under the constant input ``u_ss``."""
    A, B, C, D = system
    return C @ np.linalg.solve(np.eye(A.shape[0]) - A, B @ u_ss) + D @ u_ss


def summarise(name: str, res, T_ini: int) -> dict:
    """Tracking error over the controlled samples and solve-time statistics."""
    e = res.y[T_ini:] - res.y_ref[T_ini:]
    return {
        "controller": name,
        "rms_error": float(np.sqrt(np.mean(e ** 2))),
        "mean_abs_error_last_quarter": float(np.mean(np.abs(e[-len(e) // 4:]))),
        "solve_time_median_ms": float(1e3 * np.median(res.solve_times)),
        "solve_time_max_ms": float(1e3 * np.max(res.solve_times)),
        "solves": int(len(res.solve_times)),
        "failures": int(res.failures),
    }


def plot(results: dict, path: Path) -> Path:
    """Outputs against the reference and the applied inputs, one column per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    styles = {"DeePC": "-", "MPC (n4sid)": "--"}
    for name, res in results.items():
        for i in range(res.y.shape[1]):
            axes[0].plot(res.t, res.y[:, i], styles[name], color=f"C{i}", label=f"{name} y{i}")
            axes[1].step(res.t, res.u[:, i], styles[name], color=f"C{i}", where="post", label=f"{name} u{i}")
    first = next(iter(results.values()))
    for i in range(first.y_ref.shape[1]):
        axes[0].plot(first.t, first.y_ref[:, i], ":", color="k", lw=1)
    axes[0].set_ylabel("output (reference dotted)")
    axes[1].set_ylabel("input")
    axes[1].set_xlabel("sample")
    for ax in axes:
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    """Run the comparison; return a dict of results (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="output folder (default: a new temp dir)")
    ap.add_argument("--seed", type=int, default=3, help="seed of the random system")
    ap.add_argument("--steps", type=int, default=160, help="closed-loop samples")
    ap.add_argument("--data", type=int, default=400, help="length of the recorded data trajectory")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    out = args.out if args.out is not None else Path(tempfile.mkdtemp(prefix="lti_deepc_vs_mpc_"))
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    # 1. the plant: order 4, two inputs, two outputs, noisy
    n, m, p = 4, 2, 2
    system = random_system(n, m, p, seed=args.seed)
    u_lim = 2.0
    plant = LTIPlant(system, process_noise=0.002, measurement_noise=0.01,
                     u_min=-u_lim, u_max=u_lim, seed=0)

    # 2. data: one trajectory of random inputs
    u_d, y_d = collect(plant, args.data, amplitude=1.0, seed=1)

    # 3. persistency of excitation at the depth DeePC will use
    T_ini, horizon = 6, 15
    pe = persistency_of_excitation(u_d, y_d, depth=T_ini + horizon, order=n)
    log.info("persistency of excitation:\n%s", pe.summary())

    # 4a. DeePC, regularised against the noise (projection regulariser + slack on y_ini)
    weights = dict(Q=10.0, R=0.01, u_min=-u_lim, u_max=u_lim)
    deepc = DeePC(u_d, y_d, T_ini=T_ini, horizon=horizon, lambda_g=1.0, g_norm="projection",
                  lambda_y=1e4, **weights)
    log.info("DeePC: %d data columns, data rank %d, %s formulation",
             deepc.n_columns, deepc.rank, deepc.formulation)

    # 4b. indirect route: identify a model from the same data, then linear MPC on it
    model = n4sid(u_d, y_d, order=n, dt=1.0)
    fit = prediction_error(model, u_d, y_d, horizon=horizon)
    log.info("n4sid model, %d-step prediction NRMSE on the data: %s", horizon, np.round(fit.nrmse, 4))
    mpc = LinearMPC(model, horizon, T_ini=T_ini, **weights)

    # 5. closed loop: a reachable set-point that changes halfway through
    ref1 = steady_state_output(system, np.array([0.5, -0.3]))
    ref2 = steady_state_output(system, np.array([-0.4, 0.6]))
    y_ref = np.vstack([np.tile(ref1, (args.steps // 2, 1)), np.tile(ref2, (args.steps - args.steps // 2, 1))])
    runs = {}
    for name, ctrl in (("DeePC", deepc), ("MPC (n4sid)", mpc)):
        runs[name] = closed_loop(plant, ctrl, args.steps, y_ref, apply=1, seed=7, progress=False)

    table = {name: summarise(name, res, T_ini) for name, res in runs.items()}
    print(f"{'controller':<14}{'RMS error':>11}{'|e| last 1/4':>14}{'median ms':>11}{'max ms':>9}{'fails':>7}")
    for row in table.values():
        print(f"{row['controller']:<14}{row['rms_error']:>11.4f}{row['mean_abs_error_last_quarter']:>14.4f}"
              f"{row['solve_time_median_ms']:>11.2f}{row['solve_time_max_ms']:>9.2f}{row['failures']:>7d}")
    png = plot(runs, out / "lti_deepc_vs_mpc.png")
    elapsed = time.perf_counter() - t_start
    log.info("plot written to %s (%.1f s in all)", png, elapsed)
    return {
        "deepc": table["DeePC"],
        "mpc": table["MPC (n4sid)"],
        "pe_inputs_exciting": bool(pe.inputs_exciting),
        "pe_generalized": pe.generalized_pe,
        "pe_input_rank": int(pe.input_rank),
        "n4sid_nrmse": [float(v) for v in fit.nrmse],
        "plot": png,
        "out": out,
        "elapsed_s": elapsed,
    }


if __name__ == "__main__":
    main()
