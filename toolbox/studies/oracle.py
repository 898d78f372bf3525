"""The oracle: nonlinear MPC on the MFD plant's own equations, with its exact state and demand.

:class:`OracleController` reads a :class:`models.mfd.MFDRegionPlant`'s stocks, queues, clock
and future demand at each solve and runs :class:`toolbox.nmpc.NonlinearMPC` on the plant's
equations written in CasADi (:func:`models.mfd_symbolic.mfd_casadi_step`): the optimum a
controller could reach on the MFD case study (``--controllers oracle``). It lives with the case
studies because it joins a plant of :mod:`models` and a controller of :mod:`toolbox`.
"""
from __future__ import annotations

import numpy as np

from models.mfd import MFDRegionPlant
from models.mfd_symbolic import mfd_casadi_output, mfd_casadi_step, mfd_state
from models.wrappers import GroupedPlant

from ..nmpc import NonlinearMPC

__all__ = ["OracleController"]


class OracleController:
    """Nonlinear MPC on the MFD plant's own equations, with its exact state and future demand.

    At each :meth:`solve` it reads the plant's current stocks and queues
    (``plant.n``, ``plant.w``) and clock (``plant.t``, ``plant.k``), builds the
    demand at every sub-step of the horizon from the plant's demand schedule
    (``plant._rate``) times the plant's own demand fluctuation (``plant._eps``:
    drawn in order from the plant's seeded generator and cached, so reading it
    ahead is exact and changes nothing; ``use_noise=False`` uses the noise-free
    schedule), and solves a :class:`toolbox.nmpc.NonlinearMPC` on
    :func:`mfd_casadi_step`. The forecast bias is not applied (the oracle knows
    the demand). Measurement noise does not reach it.

    Parameters
    ----------
    plant : MFDRegionPlant or GroupedPlant
        The plant the closed loop runs (a GroupedPlant around an MFDRegionPlant: the
        controller's inputs are the group values).
    horizon : int
        Prediction horizon (samples).
    Q : float or array_like
        Output weight (``objective="tracking"`` only).
    R : float or array_like
        Weight of the chosen inputs' deviation from ``u_ref`` (default the plant's nominal plan).
    objective : {"tts", "tracking"}
        ``"tts"``: total time spent (vehicles in the network and origin queues, veh h).
    hold : int, optional
        Input hold (default ``plant.hold``).
    smoothing : float
        See :func:`mfd_casadi_step`.
    use_noise : bool
        Include the plant's demand fluctuation in the demand the oracle sees.
    shooting : {"multiple", "single"}
        NLP form (:class:`toolbox.nmpc.NonlinearMPC`); both solve every lattice sample
        (measured), multiple shooting about 1.5 times faster.
    **options
        Passed to :class:`toolbox.nmpc.NonlinearMPC` (``R_delta``, ``y_min``, ``y_max``,
        ``y_soft``, ``solver``, ``solver_options``; IPOPT's ``max_iter`` defaults to 300 here).

    Attributes
    ----------
    T_ini : int
        1 (the state is read, not estimated).
    horizon, m, p, dt, hold, nmpc

    Raises
    ------
    ValueError
        If ``plant`` is not an MFDRegionPlant (possibly inside a GroupedPlant).
    """

    T_ini = 1

    def __init__(self, plant, horizon: int, Q=0.0, R=1.0, *, objective: str = "tts", hold: int | None = None,
                 smoothing: float = 0.01, use_noise: bool = True, shooting: str = "multiple", **options):
        if isinstance(plant, GroupedPlant):
            inner = plant.plant
            if not isinstance(inner, MFDRegionPlant):
                raise ValueError(f"OracleController needs an MFDRegionPlant inside the GroupedPlant, "
                                 f"got {type(inner).__name__}")
            nom = np.asarray(inner.u_nominal, dtype=float)
            M = np.zeros((inner.n_inputs, plant.n_inputs))
            b = nom.copy()
            for k, g in enumerate(plant._groups):
                M[g, k] = 1.0
                b[g] = nom[g] - nom[g].mean()
            imap = (M, b)
        elif isinstance(plant, MFDRegionPlant):
            inner, imap = plant, None
        else:
            raise ValueError(f"OracleController needs an MFDRegionPlant (or a GroupedPlant around one), "
                             f"got {type(plant).__name__}: it reads the plant's exact state and equations")
        self.plant, self._mfd = plant, inner
        self.use_noise = bool(use_noise)
        self.dt = float(inner.dt)
        self.p = inner.p
        self.m_c = plant.n_inputs
        self.n_exo = plant.n_exogenous
        self.m = self.m_c + self.n_exo
        self._nsub, self._pp = inner._nsub, inner.p * inner.p
        step = mfd_casadi_step(inner, smoothing=smoothing, demand="substep", input_map=imap,
                               input_box=(plant.u_min, plant.u_max))
        ne = self._nsub * self._pp
        self.hold = int(plant.hold if hold is None else hold)
        options.setdefault("solver_options", {"ipopt.max_iter": 300})
        self.nmpc = NonlinearMPC(step, mfd_casadi_output(inner), 2 * self._pp, horizon, Q, R, dt=self.dt,
                                 u_min=plant.u_min, u_max=plant.u_max, hold=self.hold,
                                 exogenous=tuple(range(self.m_c, self.m_c + ne)), objective=objective,
                                 shooting=shooting, **options)
        self.horizon = self.nmpc.horizon

    def reset(self) -> None:
        """Forget the warm start."""
        self.nmpc.reset()

    def set_input_bounds(self, u_min, u_max) -> tuple:
        """Change the inputs' bounds of the solves to come (:meth:`toolbox.nmpc.NonlinearMPC.set_input_bounds`)."""
        return self.nmpc.set_input_bounds(u_min, u_max)

    def _last_chosen(self) -> np.ndarray:
        """The last applied chosen input (group means of the lights for a GroupedPlant)."""
        last = np.asarray(self._mfd._u_last, dtype=float)
        if isinstance(self.plant, GroupedPlant):
            return np.array([last[g].mean() for g in self.plant._groups])
        return last

    def demand(self, horizon: int | None = None) -> np.ndarray:
        """The demand the plant will see at each sub-step, ``(horizon, nsub * p * p)`` (veh/h)."""
        N = self.horizon if horizon is None else int(horizon)
        pl = self._mfd
        h = pl._h
        out = np.empty((N, self._nsub, self._pp))
        for k in range(N):
            t0 = pl.t + k * pl.dt
            for q in range(self._nsub):
                out[k, q] = np.asarray(pl._rate(t0 + (q + 0.5) * h), dtype=float).reshape(-1)
        if self.use_noise and pl.settings.demand_noise > 0:
            out *= pl._eps(pl.k, pl.k + N)[:, None, None]
        return out.reshape(N, -1)

    def solve(self, u_ini=None, y_ini=None, y_ref=None, u_ref=None, d=None):
        """Plan from the plant's exact current state (``u_ini``, ``y_ini`` are not used).

        Parameters
        ----------
        u_ini, y_ini : array_like, optional
            Ignored (the closed loop passes them).
        y_ref : array_like, optional
            Output reference (tracking objective only).
        u_ref : array_like, optional
            Input reference; default the plant's nominal plan.
        d : array_like, optional
            Forecast ``(horizon, n_exogenous)`` of the wrapped plant's exogenous inputs: only
            copied into the returned ``u`` (the oracle uses the true demand).

        Returns
        -------
        toolbox.predictive.PredictiveResult
            ``u`` ``(horizon, m)`` (chosen inputs, then the exogenous columns).
        """
        N = self.horizon
        if u_ref is None:
            u_ref = np.asarray(self.plant.u_nominal, dtype=float)
        res = self.nmpc.solve(y_ref=y_ref, u_ref=u_ref, d=self.demand(N), x0=mfd_state(self._mfd),
                              u_prev=self._last_chosen() if self.nmpc.uses_increment_cost else None)
        if self.n_exo:
            dd = np.asarray(self.plant.forecast(N) if d is None else d, dtype=float).reshape(N, self.n_exo)
        else:
            dd = np.zeros((N, 0))
        res.u = np.hstack([res.u[:, : self.m_c], dd])
        return res
