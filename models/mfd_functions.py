"""Macroscopic fundamental diagrams (production functions) for :class:`models.mfd.MFDRegionPlant`.

A region's MFD gives its production ``P(n)`` (veh km/h) as a function of its
accumulation ``n`` (vehicles): a cubic such as the Yokohama one
(Geroliminis & Daganzo 2008), or any density -> flow function, e.g. one fitted
to SUMO data with :mod:`identification.mfd_fit`.
"""
from __future__ import annotations

import abc
import math
from typing import Callable

import numpy as np

__all__ = ["MFD", "CubicMFD", "CallableMFD"]


# ---------------------------------------------------------------------------
# Macroscopic fundamental diagrams
# ---------------------------------------------------------------------------
class MFD(abc.ABC):
    """A production function ``P(n)`` of a region (veh km/h of accumulation ``n`` veh).

    Subclasses implement :meth:`_raw` (the production before clipping) and set
    :attr:`n_jam`; the critical accumulation, maximum production and free-flow
    speed are derived numerically unless the subclass knows them in closed form.
    """

    #: Jam accumulation (veh): the largest accumulation the region holds.
    n_jam: float

    def production(self, n):
        """Production (veh km/h) at accumulation ``n`` (veh), clipped to ``[0, n_jam]``
        in ``n`` and to ``>= 0``; vectorised.

        Parameters
        ----------
        n : array_like
            Accumulations (veh).

        Returns
        -------
        numpy.ndarray or float
            Production, non-negative, same shape as ``n``.
        """
        return np.maximum(self._raw(np.clip(n, 0.0, self.n_jam)), 0.0)

    def __call__(self, n):
        """Alias of :meth:`production`."""
        return self.production(n)

    def _grid(self, num: int = 4001) -> tuple:
        n = np.linspace(0.0, self.n_jam, num)
        return n, np.asarray(self.production(n), dtype=float)

    @property
    def n_critical(self) -> float:
        """Critical accumulation (veh): where the production is largest."""
        n, p = self._grid()
        return float(n[int(np.argmax(p))])

    @property
    def p_max(self) -> float:
        """Maximum production (veh km/h), at :attr:`n_critical`."""
        return float(self.production(self.n_critical))

    @property
    def v_free(self) -> float:
        """Free-flow (space-mean) speed ``P'(0)`` (km/h)."""
        eps = 1e-6 * self.n_jam
        return float(self.production(eps)) / eps

    def speed(self, n):
        """Space-mean speed ``P(n) / n`` (km/h); ``v_free`` at ``n = 0``.

        Parameters
        ----------
        n : array_like
            Accumulations (veh).

        Returns
        -------
        numpy.ndarray
            Speeds (km/h).
        """
        n = np.asarray(n, dtype=float)
        p = np.asarray(self.production(n), dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(n > 0, p / np.where(n > 0, n, 1.0), self.v_free)
        return v

    @abc.abstractmethod
    def _raw(self, n):
        """Production before clipping at zero (also used for validation)."""

    def _validate(self) -> None:
        if not (np.isfinite(self.n_jam) and self.n_jam > 0):
            raise ValueError(f"n_jam must be finite and > 0, got {self.n_jam}")
        n = np.linspace(0.0, self.n_jam, 401)
        p = np.asarray(self._raw(n), dtype=float)
        if not np.all(np.isfinite(p)):
            raise ValueError("the production function is not finite on [0, n_jam]")
        if np.any(p < -1e-9 * max(1.0, float(np.max(np.abs(p))))):
            raise ValueError("the production function is negative somewhere on [0, n_jam]")
        if not float(np.max(p)) > 0:
            raise ValueError("the production function is not positive anywhere on [0, n_jam]")


class CubicMFD(MFD):
    """Cubic production ``P(n) = a n^3 + b n^2 + c n`` on ``[0, n_jam]``.

    The form of the Yokohama MFD (Geroliminis & Daganzo 2008) used by
    Geroliminis, Haddad & Ramezani (2013). ``n_jam`` may be a true root of the
    polynomial (production vanishes at gridlock) or, as in the Yokohama fit, a
    domain limit where some production remains.

    Parameters
    ----------
    a, b, c : float
        Coefficients (veh km/h per veh^3, veh^2, veh); ``c`` is the free-flow
        speed in km/h and must be positive.
    n_jam : float, optional
        Jam accumulation (veh). Default: the smallest positive root of the
        polynomial (an error if it has none).

    Raises
    ------
    ValueError
        If a coefficient is not finite, ``c <= 0``, there is no jam
        accumulation, or the production is negative on ``[0, n_jam]``.
    """

    def __init__(self, a: float, b: float, c: float, n_jam: float | None = None):
        coeffs = np.array([a, b, c], dtype=float)
        if not np.all(np.isfinite(coeffs)):
            raise ValueError(f"cubic MFD coefficients must be finite, got {(a, b, c)}")
        if not c > 0:
            raise ValueError(f"the linear coefficient c (free-flow speed) must be > 0, got {c}")
        self.a, self.b, self.c = (float(x) for x in coeffs)
        if n_jam is None:
            roots = np.roots([self.a, self.b, self.c]) if (self.a or self.b) else np.array([])
            real = roots[np.abs(roots.imag) < 1e-9 * np.maximum(1.0, np.abs(roots))].real
            real = real[real > 0]
            if real.size == 0:
                raise ValueError("the cubic has no positive root: give n_jam explicitly")
            n_jam = float(real.min())
        self.n_jam = float(n_jam)
        self._validate()
        self._n_cr = self._critical()

    @classmethod
    def from_shape(cls, v_free: float, n_critical: float, n_jam: float) -> "CubicMFD":
        """Cubic through the origin with slope ``v_free``, its peak at ``n_critical``
        and a root at ``n_jam``.

        Parameters
        ----------
        v_free : float
            Free-flow speed (km/h), ``P'(0)``.
        n_critical : float
            Critical accumulation (veh), where ``P' = 0``.
        n_jam : float
            Jam accumulation (veh), ``P(n_jam) = 0``.

        Returns
        -------
        CubicMFD

        Raises
        ------
        ValueError
            Unless ``v_free > 0`` and ``n_jam / 3 <= n_critical < 2 n_jam / 3``
            (outside that range a cubic of this form turns negative before
            ``n_jam`` or has no root there).
        """
        v_free, n_critical, n_jam = float(v_free), float(n_critical), float(n_jam)
        if not (np.isfinite([v_free, n_critical, n_jam]).all() and v_free > 0 and n_jam > 0):
            raise ValueError(f"need finite v_free > 0 and n_jam > 0, got {v_free}, {n_jam}")
        x = n_critical / n_jam
        if not (1.0 / 3.0 - 1e-12 <= x < 2.0 / 3.0):
            raise ValueError(
                f"n_critical / n_jam = {x:.3f} must lie in [1/3, 2/3) for a non-negative cubic")
        a = v_free * (2 * x - 1) / (n_jam ** 2 * x * (3 * x - 2))
        b = -(v_free + a * n_jam ** 2) / n_jam
        return cls(a, b, v_free, n_jam=n_jam)

    @classmethod
    def yokohama(cls, scale: float = 1.0) -> "CubicMFD":
        """The Yokohama-type MFD of Geroliminis, Haddad & Ramezani (2013), region 1.

        ``P(n) = 1.4877e-7 n^3 - 2.9815e-3 n^2 + 15.0912 n`` with ``n_jam = 10000``
        veh, read as veh m/s (``c`` is a free-flow speed of 15.1 m/s) and
        converted here to veh km/h (times 3.6). ``scale`` stretches the region
        (``n -> n / scale``, ``P -> scale * P``), e.g. for a smaller network.

        Parameters
        ----------
        scale : float
            Size factor (> 0) of the region relative to the original.

        Returns
        -------
        CubicMFD
        """
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be > 0, got {scale}")
        a, b, c = 1.4877e-7 * 3.6, -2.9815e-3 * 3.6, 15.0912 * 3.6
        return cls(a / scale ** 2, b / scale, c, n_jam=10000.0 * scale)

    def _raw(self, n):
        n = np.asarray(n, dtype=float)
        return ((self.a * n + self.b) * n + self.c) * n

    def _critical(self) -> float:
        # roots of P'(n) = 3 a n^2 + 2 b n + c inside (0, n_jam); else the end point
        cands = [self.n_jam]
        if self.a != 0:
            disc = self.b ** 2 - 3 * self.a * self.c
            if disc >= 0:
                s = math.sqrt(disc)
                cands += [(-self.b - s) / (3 * self.a), (-self.b + s) / (3 * self.a)]
        elif self.b != 0:
            cands.append(-self.c / (2 * self.b))
        cands = [x for x in cands if 0 < x <= self.n_jam]
        return float(max(cands, key=lambda x: float(self.production(x))))

    @property
    def n_critical(self) -> float:
        """Critical accumulation (veh), in closed form."""
        return self._n_cr

    @property
    def v_free(self) -> float:
        """Free-flow speed ``c`` (km/h)."""
        return self.c

    def __repr__(self) -> str:
        return f"CubicMFD(a={self.a:.6g}, b={self.b:.6g}, c={self.c:.6g}, n_jam={self.n_jam:.6g})"


class CallableMFD(MFD):
    """MFD from a per-lane density -> flow function (e.g. one fitted to SUMO data).

    ``P(n) = lane_km * flow(n / lane_km)``.

    Parameters
    ----------
    flow : callable
        ``flow(rho) -> q``: mean flow (veh/h per lane) at mean density ``rho``
        (veh/km per lane); must accept numpy arrays.
    lane_km : float
        Lane-kilometres of the region.
    rho_jam : float
        Jam density (veh/km per lane); ``n_jam = lane_km * rho_jam``.
    rho_critical : float, optional
        Critical density; found on a grid if not given.

    Raises
    ------
    ValueError
        On non-positive sizes or a flow that is not finite/non-negative on
        ``[0, rho_jam]``.
    """

    def __init__(self, flow: Callable, lane_km: float, rho_jam: float,
                 rho_critical: float | None = None):
        if not callable(flow):
            raise ValueError("flow must be callable")
        if not (np.isfinite(lane_km) and lane_km > 0):
            raise ValueError(f"lane_km must be > 0, got {lane_km}")
        self.flow = flow
        self.lane_km = float(lane_km)
        self.n_jam = float(lane_km) * float(rho_jam)
        self._validate()
        if rho_critical is not None:
            if not 0 < rho_critical <= rho_jam:
                raise ValueError(f"rho_critical must lie in (0, rho_jam], got {rho_critical}")
            self._n_cr = float(rho_critical) * self.lane_km
        else:
            self._n_cr = MFD.n_critical.fget(self)

    @property
    def n_critical(self) -> float:
        """Critical accumulation (veh)."""
        return self._n_cr

    def _raw(self, n):
        return self.lane_km * np.asarray(self.flow(np.asarray(n, dtype=float) / self.lane_km),
                                         dtype=float)
