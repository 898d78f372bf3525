"""Data matrices built from time-major trajectories.

A trajectory of ``T`` samples of ``q`` signals is an array of shape ``(T, q)``.
The block Hankel matrix of depth ``L`` (eq. (1) of the paper) stacks ``L``
consecutive samples in each column::

    H_L(w) = [[w(1), w(2),   ..., w(T-L+1)],
              [w(2), w(3),   ..., w(T-L+2)],
              ...
              [w(L), w(L+1), ..., w(T)    ]]

so it has shape ``(q*L, T-L+1)``, block row ``i`` holding the samples
``w(i), ..., w(T-L+i)``.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["as_trajectory", "as_trajectories", "as_io_trajectories", "hankel", "page", "mosaic_hankel", "n_columns"]


def as_trajectory(w, name: str = "w", n_signals: int | None = None) -> np.ndarray:
    """Validate one time-major trajectory and return it as a float ``(T, q)`` array.

    Parameters
    ----------
    w : array_like
        Shape ``(T, q)``, or ``(T,)`` for a single signal.
    name : str
        Name used in error messages.
    n_signals : int, optional
        Required number of signals ``q``.

    Raises
    ------
    ValueError
        If the array is not 1-D or 2-D, has the wrong number of signals, is
        empty, or holds NaN or inf.
    """
    arr = np.asarray(w, dtype=float)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be time-major with shape (T, q); got an array with {arr.ndim} dimensions")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} is empty")
    if n_signals is not None and arr.shape[1] != n_signals:
        raise ValueError(f"{name} must have {n_signals} signals (columns), got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains inf")
    return arr


def as_trajectories(w, name: str = "w", n_signals: int | None = None) -> list:
    """Validate one trajectory, or several, and return a list of ``(T_k, q)`` arrays.

    A list or tuple whose items are all NumPy arrays is taken as several
    trajectories; anything else (an array, nested lists of numbers) as one.

    Raises
    ------
    ValueError
        If a trajectory is invalid, the list is empty, or the trajectories
        have different numbers of signals.
    """
    if isinstance(w, (list, tuple)) and w and all(isinstance(x, np.ndarray) for x in w):
        trajs = [as_trajectory(x, f"{name}[{i}]", n_signals) for i, x in enumerate(w)]
        q = {t.shape[1] for t in trajs}
        if len(q) != 1:
            raise ValueError(f"all trajectories in {name} must have the same number of signals, got {sorted(q)}")
        return trajs
    if isinstance(w, (list, tuple)) and not w:
        raise ValueError(f"{name} is an empty list of trajectories")
    return [as_trajectory(w, name, n_signals)]


def as_io_trajectories(u, y, u_name: str = "u", y_name: str = "y") -> tuple:
    """Validate paired input/output trajectories; return lists of ``(T_k, m)`` and ``(T_k, p)``.

    Raises
    ------
    ValueError
        If either side is invalid (see :func:`as_trajectories`), the numbers of
        trajectories differ, or a pair is not time-aligned.
    """
    us = as_trajectories(u, u_name)
    ys = as_trajectories(y, y_name)
    if len(us) != len(ys):
        raise ValueError(f"{u_name} holds {len(us)} trajectories but {y_name} holds {len(ys)}")
    for k, (uk, yk) in enumerate(zip(us, ys)):
        if uk.shape[0] != yk.shape[0]:
            raise ValueError(
                f"trajectory {k}: {u_name} has {uk.shape[0]} samples but {y_name} has {yk.shape[0]}; "
                "inputs and outputs must be time-aligned with shapes (T, m) and (T, p)")
    return us, ys


def n_columns(lengths: Sequence[int], depth: int) -> int:
    """Number of Hankel columns that trajectories of the given lengths give at depth ``depth``."""
    return int(sum(max(T - depth + 1, 0) for T in lengths))


def hankel(w, depth: int) -> np.ndarray:
    """Block Hankel matrix ``H_L(w)`` of a time-major trajectory.

    Parameters
    ----------
    w : array_like
        Trajectory, shape ``(T, q)`` (or ``(T,)``).
    depth : int
        Number of block rows ``L`` (``1 <= L <= T``).

    Returns
    -------
    numpy.ndarray
        Shape ``(q*L, T-L+1)``; rows ``i*q:(i+1)*q`` hold ``w(i+1), ..., w(T-L+i+1)``.

    Raises
    ------
    ValueError
        If ``depth`` is not in ``[1, T]`` or ``w`` is invalid.
    """
    w = as_trajectory(w)
    T, q = w.shape
    L = _check_depth(depth, T)
    cols = T - L + 1
    # Column j is vec(w[j:j+L]) (time-major, so samples stack block by block).
    view = np.lib.stride_tricks.sliding_window_view(w, (L, q))[:, 0]  # (cols, L, q)
    return np.ascontiguousarray(view.reshape(cols, L * q).T)


def page(w, depth: int) -> np.ndarray:
    """Page matrix: non-overlapping windows of length ``depth`` as columns.

    Returns shape ``(q*L, T // L)``; column ``j`` holds ``w(jL+1), ..., w((j+1)L)``.
    Samples past the last full window are left out.
    """
    w = as_trajectory(w)
    T, q = w.shape
    L = _check_depth(depth, T)
    cols = T // L
    return np.ascontiguousarray(w[: cols * L].reshape(cols, L * q).T)


def mosaic_hankel(trajectories, depth: int) -> np.ndarray:
    """Mosaic Hankel matrix of several trajectories: their Hankel matrices side by side.

    Columns are taken inside each trajectory; none crosses a boundary between
    two trajectories. Trajectories shorter than ``depth`` contribute nothing.

    Parameters
    ----------
    trajectories : sequence of array_like
        Each ``(T_k, q)`` with the same ``q``.
    depth : int
        Number of block rows ``L``.

    Raises
    ------
    ValueError
        If no trajectory is at least ``depth`` long, or the signal counts differ.
    """
    trajs = as_trajectories(list(trajectories), "trajectories")
    if isinstance(depth, bool) or int(depth) != depth or depth < 1:
        raise ValueError(f"depth must be a positive integer, got {depth!r}")
    blocks = [hankel(t, depth) for t in trajs if t.shape[0] >= depth]
    if not blocks:
        longest = max(t.shape[0] for t in trajs)
        raise ValueError(f"no trajectory is as long as the depth {depth} (longest has {longest} samples)")
    return np.hstack(blocks)


def _check_depth(depth, T: int) -> int:
    if isinstance(depth, bool) or int(depth) != depth:
        raise ValueError(f"depth must be an integer, got {depth!r}")
    depth = int(depth)
    if depth < 1 or depth > T:
        raise ValueError(f"depth must be between 1 and the trajectory length {T}, got {depth}")
    return depth
