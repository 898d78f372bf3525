"""Synthetic discrete-time LTI plants on python-control systems."""
from __future__ import annotations

from typing import Callable

import numpy as np

from .base import Plant, as_vector

__all__ = ["LTIPlant", "random_system"]


class LTIPlant(Plant):
    """A discrete-time LTI system ``x+ = A x + B u + w,  y = C x + D u + v``.

    The last ``n_exogenous`` inputs of the system are exogenous (measured, not
    chosen); the others are chosen by the controller.

    Parameters
    ----------
    system : control.StateSpace or tuple
        Discrete-time system, or ``(A, B, C, D)`` with ``dt`` given separately.
    n_exogenous : int
        How many of the last inputs are exogenous.
    exogenous_signal : callable or array_like, optional
        Exogenous inputs: a function ``k -> (n_exogenous,)`` of the sample index,
        or an array ``(T, n_exogenous)`` (held at its last row past the end).
        Zero when not given.
    x0 : array_like, optional
        Initial state (zero by default).
    process_noise, measurement_noise : float
        Standard deviations of the white Gaussian noises ``w`` and ``v``.
    u_min, u_max : float or array_like
        Bounds of the chosen inputs (``-inf``/``inf`` by default).
    u_nominal : float or array_like
        Nominal chosen input (used for warm-up in the closed loop).
    dt : float, optional
        Sampling time; taken from the system when it has one.
    seed : int, optional
        Default seed of the noise generator (``reset(seed)`` overrides it).
    """

    def __init__(self, system, n_exogenous: int = 0, exogenous_signal=None, x0=None,
                 process_noise: float = 0.0, measurement_noise: float = 0.0,
                 u_min=-np.inf, u_max=np.inf, u_nominal=0.0, dt: float | None = None, seed: int | None = None):
        if isinstance(system, (tuple, list)):
            A, B, C, D = (np.atleast_2d(np.asarray(M, dtype=float)) for M in system)
            sys_dt = None
        else:
            A, B, C, D = (np.asarray(M, dtype=float) for M in (system.A, system.B, system.C, system.D))
            sys_dt = system.dt
            if sys_dt in (0, None, False):
                raise ValueError("system must be discrete-time")
        self.A, self.B, self.C, self.D = A, B, C, D
        n, m_all, p = A.shape[0], B.shape[1], C.shape[0]
        if not (0 <= n_exogenous < m_all):
            raise ValueError(f"n_exogenous must be in [0, {m_all}), got {n_exogenous}")
        self.dt = float(dt if dt is not None else (1.0 if sys_dt in (True, None) else sys_dt))
        mc = m_all - n_exogenous
        self.input_names = tuple(f"u{i}" for i in range(mc))
        self.exogenous_names = tuple(f"d{i}" for i in range(n_exogenous))
        self.output_names = tuple(f"y{i}" for i in range(p))
        self.input_units = ("",) * mc
        self.exogenous_units = ("",) * n_exogenous
        self.output_units = ("",) * p
        self.u_min = as_vector(u_min, mc, "u_min")
        self.u_max = as_vector(u_max, mc, "u_max")
        if np.any(self.u_min > self.u_max):
            raise ValueError("u_min above u_max")
        self.u_nominal = as_vector(u_nominal, mc, "u_nominal")
        self._x0 = np.zeros(n) if x0 is None else as_vector(x0, n, "x0")
        if process_noise < 0 or measurement_noise < 0:
            raise ValueError("noise standard deviations must be non-negative")
        self.process_noise, self.measurement_noise = float(process_noise), float(measurement_noise)
        if exogenous_signal is None or callable(exogenous_signal):
            self._exo: Callable | np.ndarray | None = exogenous_signal
        else:
            arr = np.asarray(exogenous_signal, dtype=float)
            if arr.ndim == 1:
                arr = arr[:, None]
            if arr.ndim != 2 or arr.shape[1] != n_exogenous:
                raise ValueError(f"exogenous_signal must have shape (T, {n_exogenous}), got {np.shape(exogenous_signal)}")
            self._exo = arr
        self._seed = seed
        self.reset(seed)

    def reset(self, seed=None):
        """Restart at ``x0`` with a fresh noise generator; return the first output."""
        self._rng = np.random.default_rng(self._seed if seed is None else seed)
        self.x = self._x0.copy()
        self.k = 0
        self._record_exogenous(None)
        return self._output(np.concatenate([self.u_nominal, self.exogenous()]))

    def _exo_at(self, k):
        if self.n_exogenous == 0:
            return np.zeros(0)
        if self._exo is None:
            return np.zeros(self.n_exogenous)
        if callable(self._exo):
            return as_vector(self._exo(k), self.n_exogenous, "exogenous_signal(k)")
        return self._exo[min(k, len(self._exo) - 1)]

    def exogenous(self):
        """Exogenous inputs over the coming sample."""
        return self._exo_at(self.k)

    def forecast(self, horizon):
        """Exact forecast of the exogenous inputs, ``(horizon, n_exogenous)``."""
        return np.array([self._exo_at(self.k + i) for i in range(int(horizon))]).reshape(int(horizon), self.n_exogenous)

    def _output(self, u_full):
        y = self.C @ self.x + self.D @ u_full
        if self.measurement_noise:
            y = y + self.measurement_noise * self._rng.standard_normal(self.n_outputs)
        return y

    def step(self, u):
        """Apply chosen inputs for one sample; return ``y = C x + D u (+ noise)`` at that sample.

        The output is measured with the input applied, so that ``(u(k), y(k))``
        pairs follow the usual DeePC convention ``y(k) = C x(k) + D u(k)``.
        The exogenous inputs of the sample are kept for
        :meth:`~models.base.Plant.measured_exogenous` (exact: an LTI plant has
        no backlog and is never :meth:`~models.base.Plant.done`).
        """
        u = self.check_input(u)
        d = self.exogenous()
        self._record_exogenous(d)
        u_full = np.concatenate([u, d])
        y = self._output(u_full)
        self.x = self.A @ self.x + self.B @ u_full
        if self.process_noise:
            self.x = self.x + self.process_noise * self._rng.standard_normal(self.x.shape)
        self.k += 1
        return y


def random_system(n: int = 4, m: int = 2, p: int = 2, seed: int = 0, radius: float = 0.8, direct: bool = False):
    """A random stable, controllable and observable discrete-time system ``(A, B, C, D)``.

    Parameters
    ----------
    n, m, p : int
        Order, number of inputs and of outputs.
    seed : int
        Seed of the generator (the result is deterministic for a seed).
    radius : float
        Spectral radius of ``A`` (below 1: stable).
    direct : bool
        Draw a non-zero feedthrough ``D`` (scaled by 0.3); zero otherwise.
    """
    rng = np.random.default_rng(seed)
    while True:
        A = rng.standard_normal((n, n))
        A *= radius / max(abs(np.linalg.eigvals(A)))
        B = rng.standard_normal((n, m))
        C = rng.standard_normal((p, n))
        D = rng.standard_normal((p, m)) * 0.3 if direct else np.zeros((p, m))
        ctrb = np.hstack([np.linalg.matrix_power(A, k) @ B for k in range(n)])
        obsv = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
        if np.linalg.matrix_rank(ctrb) == n and np.linalg.matrix_rank(obsv) == n:
            return A, B, C, D
