"""Validation helpers shared by every package: vectors, integers, ranks, weights, bounds, references.

One module checks the arguments of the plants (:mod:`models`), the identification
routines (:mod:`identification`) and the controllers (:mod:`toolbox`), so that the
same mistake gets the same error everywhere. It is published as
:mod:`toolbox.validation` (the name to import it by).

Where it lives: the import graph is ``models -> identification`` and
``toolbox -> identification`` (identification imports neither), so the one place all
three can import without a cycle is :mod:`identification`; :mod:`toolbox.validation`
re-exports this module and :mod:`models.base` re-exports :func:`as_vector` for
compatibility.

Every helper raises ``ValueError`` with a message that names the argument and says
what was wrong with it.
"""
from __future__ import annotations

import numbers
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["as_vector", "check_int", "numerical_rank", "rank_and_gap", "as_weight", "as_bounds",
           "check_bound_order", "as_array", "chosen_weight", "check_exogenous", "check_positive_weight",
           "check_fraction", "references", "previous_input", "check_sampling_time", "input_bounds"]


def as_vector(value: ArrayLike, size: int, name: str) -> np.ndarray:
    """A float vector of ``size`` entries, NaN-free (a scalar is broadcast).

    Parameters
    ----------
    value : array_like
        Scalar, sequence, or an array with one non-singleton dimension (e.g. a column).
    size : int
        Required number of entries.
    name : str
        Name used in error messages.

    Returns
    -------
    numpy.ndarray
        Float array of shape ``(size,)`` (infinite entries are kept).

    Raises
    ------
    ValueError
        If the value is not numeric, the array does not have ``size`` entries along one
        dimension, or an entry is NaN.
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numbers, got {value!r}") from exc
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    elif arr.ndim > 1 and sum(d != 1 for d in arr.shape) <= 1:
        arr = arr.reshape(-1)  # a column, a row or any array with a single non-singleton dimension
    if arr.shape != (size,):
        raise ValueError(f"{name} must have {size} entries (shape ({size},)), got shape {np.shape(value)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr


def check_int(value: object, name: str, minimum: int = 1) -> int:
    """An integer of at least ``minimum``.

    Accepts Python and NumPy integers and integral floats (``3.0``); rejects booleans,
    fractional, non-finite and non-numeric values.

    Parameters
    ----------
    value : object
        The value to check.
    name : str
        Name used in error messages.
    minimum : int
        Smallest value allowed.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If ``value`` is not an integer ``>= minimum``.
    """
    ok = not isinstance(value, (bool, np.bool_)) and (
        isinstance(value, numbers.Integral)
        or (isinstance(value, numbers.Real) and np.isfinite(float(value)) and float(value).is_integer()))
    if not ok or int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def numerical_rank(singular_values: ArrayLike, tol: float | None = None, shape: Sequence[int] | None = None) -> int:
    """Rank from singular values (descending): those above ``tol`` relative to the largest.

    Parameters
    ----------
    singular_values : array_like
        Singular values, largest first.
    tol : float, optional
        Relative threshold; None uses NumPy's default ``max(shape) * eps``.
    shape : sequence of int, optional
        Shape of the matrix, for the default threshold (else the number of singular values).

    Returns
    -------
    int
    """
    s = np.asarray(singular_values, dtype=float)
    if s.size == 0 or s[0] == 0.0:
        return 0
    if tol is None:
        tol = (max(shape) if shape is not None else s.size) * np.finfo(float).eps
    return int(np.sum(s > tol * s[0]))


def rank_and_gap(singular_values: ArrayLike, tol: float | None = None, min_rank: int = 0) -> tuple[int, float]:
    """Rank by a threshold, or at the largest gap, and the gap ``s_r / s_{r+1}`` there.

    Parameters
    ----------
    singular_values : array_like
        Singular values, largest first.
    tol : float, optional
        Relative threshold (see :func:`numerical_rank`). None: the rank is where the ratio
        of consecutive singular values is largest (at ranks ``>= min_rank``); without a
        ratio above 10 the matrix is taken as full rank.
    min_rank : int
        Smallest rank the gap rule may return (e.g. ``m L`` for a Hankel matrix of inputs).

    Returns
    -------
    tuple
        ``(rank, gap)``; ``gap`` is ``inf`` at full rank or above an exact zero.
    """
    sv = np.asarray(singular_values, dtype=float)
    if sv.size == 0 or sv[0] == 0:
        return 0, np.inf
    if tol is not None:
        r = numerical_rank(sv, tol)
    else:
        s = np.maximum(sv, sv[0] * 1e-15)
        ratios = s[:-1] / s[1:]
        lo = max(min_rank - 1, 0)
        r = int(np.argmax(ratios[lo:]) + lo + 1) if ratios[lo:].size else len(sv)
        if ratios[lo:].size and ratios[r - 1] < 10.0:  # no clear gap: full rank
            r = len(sv)
    gap = np.inf if r >= len(sv) or sv[r] == 0 else float(sv[r - 1] / sv[r]) if r > 0 else 0.0
    return r, gap


def as_weight(W: ArrayLike, n: int, name: str) -> np.ndarray:
    """A symmetric positive semi-definite ``(n, n)`` weight from a scalar, vector or matrix.

    Parameters
    ----------
    W : float or array_like
        Scalar (times the identity), vector (the diagonal) or ``(n, n)`` matrix.
    n : int
        Size.
    name : str
        Name used in error messages.

    Returns
    -------
    numpy.ndarray
        ``(n, n)``.

    Raises
    ------
    ValueError
        On NaN/inf, a wrong size, or a matrix that is not symmetric positive semi-definite.
    """
    arr = np.asarray(W, dtype=float)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    if arr.ndim == 0:
        arr = float(arr) * np.eye(n)
    elif arr.ndim == 1:
        if arr.size != n:
            raise ValueError(f"{name} as a vector must have {n} entries, got {arr.size}")
        arr = np.diag(arr)
    elif arr.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, a vector of {n} or a ({n}, {n}) matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T, atol=1e-12 * max(1.0, np.abs(arr).max())):
        raise ValueError(f"{name} must be symmetric")
    if n and np.linalg.eigvalsh(arr).min() < -1e-10 * max(1.0, np.abs(arr).max()):
        raise ValueError(f"{name} must be positive semi-definite")
    return arr


def as_bounds(value: ArrayLike, n: int, m_full: int, keep: Sequence[int], name: str) -> np.ndarray:
    """Bounds of ``n`` signals: a scalar, ``n`` values, or ``m_full`` values restricted to ``keep``.

    Parameters
    ----------
    value : float or array_like
        The bounds (may be infinite).
    n : int
        Number of bounded signals (e.g. the chosen inputs).
    m_full : int
        Number of all signals (e.g. every input, exogenous included).
    keep : sequence of int
        Indices of the bounded signals among the ``m_full``.
    name : str
        Name used in error messages.

    Returns
    -------
    numpy.ndarray
        ``(n,)``.

    Raises
    ------
    ValueError
        On a wrong size or NaN.
    """
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    arr = arr.reshape(-1)
    if arr.size == m_full and m_full != n:
        arr = arr[list(keep)]
    if arr.size != n:
        raise ValueError(f"{name} must be a scalar or have {n} entries, got {arr.size}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr


def check_bound_order(lower: np.ndarray, upper: np.ndarray, name: str) -> None:
    """Raise unless ``lower <= upper`` entry by entry.

    Parameters
    ----------
    lower, upper : numpy.ndarray
        Bounds of the same shape.
    name : str
        Signal name (``"u"``: the message names ``u_min`` and ``u_max``).

    Raises
    ------
    ValueError
        Naming the signals whose lower bound is above the upper one.
    """
    bad = np.nonzero(np.asarray(lower) > np.asarray(upper))[0]
    if bad.size:
        raise ValueError(f"inconsistent bounds: {name}_min above {name}_max for signal(s) {bad.tolist()}")


def input_bounds(u_min: ArrayLike, u_max: ArrayLike, n: int, m_full: int, keep: Sequence[int]) -> tuple:
    """Checked input bounds ``(u_min, u_max)`` of ``n`` chosen inputs (see :func:`as_bounds`).

    The one check of every controller's ``set_input_bounds``.

    Parameters
    ----------
    u_min, u_max : float or array_like
        The bounds: a scalar, ``n`` values, or ``m_full`` values restricted to ``keep``.
    n, m_full : int
        Number of chosen inputs, and of all inputs (exogenous included).
    keep : sequence of int
        Indices of the chosen inputs among the ``m_full``.

    Returns
    -------
    tuple of numpy.ndarray
        ``(u_min, u_max)``, each ``(n,)``.

    Raises
    ------
    ValueError
        On a wrong size, NaN, or a lower bound above its upper bound.
    """
    lo, hi = as_bounds(u_min, n, m_full, keep, "u_min"), as_bounds(u_max, n, m_full, keep, "u_max")
    check_bound_order(lo, hi, "u")
    return lo, hi


def as_array(value: ArrayLike, shape: tuple[int, int], name: str, allow_broadcast: bool = False) -> np.ndarray:
    """A finite float array of a given 2-D shape.

    Parameters
    ----------
    value : array_like
        The array; a vector of ``shape[0]`` entries is taken as a column when ``shape[1]`` is 1.
    shape : tuple of int
        Required shape ``(rows, columns)``.
    name : str
        Name used in error messages.
    allow_broadcast : bool
        Accept a ``(columns,)`` vector, repeated over the rows.

    Returns
    -------
    numpy.ndarray

    Raises
    ------
    ValueError
        On a wrong shape, NaN or inf.
    """
    arr = np.asarray(value, dtype=float)
    if allow_broadcast and arr.ndim == 1 and arr.shape == (shape[1],):
        arr = np.tile(arr, (shape[0], 1))
    if arr.ndim == 1 and shape[1] == 1 and arr.shape == (shape[0],):
        arr = arr[:, None]
    if arr.shape != shape:
        extra = f" or ({shape[1]},)" if allow_broadcast else ""
        raise ValueError(f"{name} must have shape {shape}{extra}, got {np.shape(value)}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains inf")
    return arr


def chosen_weight(W: ArrayLike, m: int, chosen: Sequence[int]) -> np.ndarray:
    """A weight given for all ``m`` inputs restricted to the chosen ones (otherwise as given).

    Parameters
    ----------
    W : float or array_like
        Scalar, vector or matrix, of the chosen inputs' size or of size ``m``.
    m : int
        Number of inputs, exogenous included.
    chosen : sequence of int
        Indices of the chosen inputs.

    Returns
    -------
    numpy.ndarray
        The weight to validate with :func:`as_weight` for ``len(chosen)`` inputs.
    """
    Wm = np.asarray(W, dtype=float)
    chosen = list(chosen)
    if m != len(chosen):
        if Wm.ndim == 2 and Wm.shape == (m, m):
            return Wm[np.ix_(chosen, chosen)]
        if Wm.ndim == 1 and Wm.size == m:
            return Wm[chosen]
    return Wm


def check_exogenous(exogenous: Sequence[int], m: int) -> tuple[int, ...]:
    """Sorted, distinct indices of exogenous inputs among ``m`` (at least one input left to choose).

    Parameters
    ----------
    exogenous : sequence of int
        Indices of the measured, not chosen, inputs.
    m : int
        Number of inputs.

    Returns
    -------
    tuple of int

    Raises
    ------
    ValueError
        On repeated or out-of-range indices, or when every input is exogenous.
    """
    exo = tuple(int(i) for i in np.atleast_1d(np.asarray(exogenous, dtype=int))) if len(exogenous) else ()
    if len(set(exo)) != len(exo) or any(i < 0 or i >= m for i in exo):
        raise ValueError(f"exogenous must list distinct input indices in [0, {m}), got {exogenous!r}")
    if len(exo) == m:
        raise ValueError("every input is exogenous: nothing to control")
    return tuple(sorted(exo))


def check_positive_weight(value: object, name: str, kind: str = "weight") -> float | None:
    """None, or a finite positive number (booleans and strings rejected).

    Parameters
    ----------
    value : object
        The weight.
    name : str
        Name used in error messages.
    kind : str
        What the number is, for the message (``"weight"``, ``"number of seconds"``).

    Returns
    -------
    float or None

    Raises
    ------
    ValueError
        If ``value`` is neither None nor a finite number above 0.
    """
    if value is None:
        return None
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real)
            or not (np.isfinite(value) and value > 0)):
        raise ValueError(f"{name} must be None or a positive {kind}, got {value!r}")
    return float(value)


def check_fraction(value: object, name: str) -> float:
    """A finite number in ``[0, 1]`` (booleans and strings rejected).

    Parameters
    ----------
    value : object
        The number.
    name : str
        Name used in error messages.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If ``value`` is not a number in ``[0, 1]``.
    """
    if (isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real)
            or not (np.isfinite(value) and 0.0 <= value <= 1.0)):
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}")
    return float(value)


def references(y_ref: ArrayLike, u_ref: ArrayLike | None, d: ArrayLike | None, horizon: int, p: int, m: int,
               chosen: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The references and the exogenous forecast of a predictive controller, validated.

    Parameters
    ----------
    y_ref : array_like
        Output reference, ``(horizon, p)`` or ``(p,)``.
    u_ref : array_like or None
        Input reference: ``(horizon, m)``/``(m,)`` (exogenous columns dropped) or of the chosen
        inputs' size; None is zero.
    d : array_like or None
        Forecast of the exogenous inputs ``(horizon, m - len(chosen))``; required when there are any.
    horizon, p, m : int
        Horizon, number of outputs and of inputs.
    chosen : sequence of int
        Indices of the chosen inputs.

    Returns
    -------
    tuple of numpy.ndarray
        ``(y_ref (horizon, p), u_ref (horizon, m_c), d (horizon, n_exo))``.

    Raises
    ------
    ValueError
        On wrong shapes, NaN or inf, a missing forecast, or a forecast without exogenous inputs.
    """
    chosen = list(chosen)
    m_c, n_exo = len(chosen), m - len(chosen)
    yref = as_array(y_ref, (horizon, p), "y_ref", allow_broadcast=True)
    if u_ref is None:
        uref = np.zeros((horizon, m_c))
    else:
        ur = np.asarray(u_ref, dtype=float)
        if ur.shape in ((m,), (horizon, m)) and m != m_c:
            ur = ur[..., chosen]
        uref = as_array(ur, (horizon, m_c), "u_ref", allow_broadcast=True)
    if n_exo:
        if d is None:
            raise ValueError(f"d (forecast of the {n_exo} exogenous input(s) over the horizon) is required")
        dd = as_array(d, (horizon, n_exo), "d")
    else:
        if d is not None and np.size(d):
            raise ValueError("d was given but the controller has no exogenous inputs")
        dd = np.zeros((horizon, 0))
    return yref, uref, dd


def previous_input(u_prev: ArrayLike | None, u_ini: ArrayLike | None, m: int, chosen: Sequence[int]) -> np.ndarray:
    """The last applied chosen input (for an input-increment cost): ``u_prev``, else ``u_ini[-1]``.

    Parameters
    ----------
    u_prev : array_like or None
        Last applied input, of the chosen inputs' size or of size ``m``.
    u_ini : array_like or None
        Past inputs ``(T, m)``; its last row is used when ``u_prev`` is None.
    m : int
        Number of inputs.
    chosen : sequence of int
        Indices of the chosen inputs.

    Returns
    -------
    numpy.ndarray
        ``(len(chosen),)``.

    Raises
    ------
    ValueError
        On a wrong size, NaN or inf, or when neither ``u_prev`` nor ``u_ini`` is given.
    """
    chosen = list(chosen)
    m_c = len(chosen)
    if u_prev is not None:
        up = np.asarray(u_prev, dtype=float).reshape(-1)
        if up.size == m and m != m_c:
            up = up[chosen]
        if up.size != m_c:
            raise ValueError(f"u_prev must have {m_c} entries (the chosen inputs) or {m}, got {up.size}")
        if not np.isfinite(up).all():
            raise ValueError("u_prev contains NaN or inf")
        return up
    if u_ini is None or len(u_ini) == 0:
        raise ValueError("R_delta > 0 needs the last applied input: give u_ini or u_prev")
    return np.asarray(u_ini, dtype=float)[-1, chosen]


def check_sampling_time(dt: object, name: str = "dt") -> float | None:
    """None (unitless), or a positive finite sampling time in seconds (see :func:`check_positive_weight`).

    Parameters
    ----------
    dt : object
        The sampling time.
    name : str
        Name used in error messages.

    Returns
    -------
    float or None

    Raises
    ------
    ValueError
        If ``dt`` is neither None nor a finite number above 0.
    """
    return check_positive_weight(dt, name, "number of seconds")
