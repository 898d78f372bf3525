"""Persistency-of-excitation diagnostics (Willems' fundamental lemma, Lemma 1 of the paper).

For a system with ``m`` inputs and order ``n``, a trajectory ``w = (u, y)`` gives a
data-driven representation of all trajectories of length ``L`` when the
*generalised* persistency-of-excitation condition holds::

    rank H_L(w) = m*L + n

A sufficient condition for controllable systems is that the input alone is
persistently exciting of order ``L + n``: ``rank H_{L+n}(u) = m*(L + n)``. The
weaker input check ``rank H_L(u) = m*L`` is necessary for any of this.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .hankel import as_trajectories, mosaic_hankel
from .validation import numerical_rank  # noqa: F401 (re-exported: it was defined here)

__all__ = ["PEReport", "persistency_of_excitation", "pe_report", "pe_report_from_singular_values", "min_data_length"]


@dataclass
class PEReport:
    """Result of :func:`persistency_of_excitation`.

    Attributes
    ----------
    depth : int
        Depth ``L`` of the Hankel matrices checked.
    n_inputs, n_outputs : int
        Signal counts ``m`` and ``p``.
    n_columns : int
        Number of Hankel columns available (over all trajectories).
    input_rank, input_required : int
        ``rank H_L(u)`` and ``m*L``.
    input_singular_values : numpy.ndarray
        Singular values of ``H_L(u)``, descending.
    io_rank : int or None
        ``rank [H_L(u); H_L(y)]`` (None when no outputs were given).
    io_required : int or None
        ``m*L + n`` when an order bound ``n`` was given, else None.
    io_singular_values : numpy.ndarray or None
        Singular values of the stacked matrix, descending.
    order : int or None
        The order bound used.
    min_length : int or None
        Minimum length of one trajectory for the generalised condition to be
        possible with this depth and order: ``(m+1)*L + n - 1``.
    min_length_input_pe : int or None
        Minimum length for input persistency of excitation of order ``L+n``:
        ``(m+1)*(L+n) - 1``.
    """

    depth: int
    n_inputs: int
    n_outputs: int
    n_columns: int
    input_rank: int
    input_required: int
    input_singular_values: np.ndarray
    io_rank: int | None = None
    io_required: int | None = None
    io_singular_values: np.ndarray | None = None
    order: int | None = None
    min_length: int | None = None
    min_length_input_pe: int | None = None
    estimated_order: int | None = field(default=None)

    @property
    def inputs_exciting(self) -> bool:
        """True when ``rank H_L(u) = m*L``."""
        return self.input_rank >= self.input_required

    @property
    def generalized_pe(self) -> bool | None:
        """True when ``rank H_L(w) >= m*L + n`` (None without an order bound)."""
        if self.io_required is None or self.io_rank is None:
            return None
        return self.io_rank >= self.io_required

    def summary(self) -> str:
        """One-paragraph human-readable summary."""
        lines = [
            f"depth L={self.depth}, m={self.n_inputs}, p={self.n_outputs}, columns={self.n_columns}",
            f"rank H_L(u) = {self.input_rank} (required m*L = {self.input_required}): "
            + ("ok" if self.inputs_exciting else "NOT persistently exciting"),
        ]
        if self.io_rank is not None:
            req = f" (required m*L+n = {self.io_required})" if self.io_required is not None else ""
            lines.append(f"rank [H_L(u); H_L(y)] = {self.io_rank}{req}")
        if self.estimated_order is not None:
            lines.append(f"order estimated from the rank gap: n = {self.estimated_order}")
        if self.min_length is not None:
            lines.append(f"minimum single-trajectory length for this L and n: {self.min_length}")
        return "\n".join(lines)


def min_data_length(n_inputs: int, depth: int, order: int = 0, input_pe: bool = False) -> int:
    """Minimum length of one trajectory for the fundamental lemma to be applicable.

    Parameters
    ----------
    n_inputs : int
        Number of inputs ``m``.
    depth : int
        Depth ``L``.
    order : int
        Order bound ``n``.
    input_pe : bool
        If True, the length needed for the inputs to be persistently exciting of
        order ``L + n`` (Willems' sufficient condition): ``(m+1)(L+n) - 1``;
        otherwise the length giving at least ``m*L + n`` Hankel columns:
        ``(m+1)L + n - 1``.
    """
    m, L, n = int(n_inputs), int(depth), int(order)
    if input_pe:
        return (m + 1) * (L + n) - 1
    return (m + 1) * L + n - 1


def persistency_of_excitation(u, y=None, depth: int = 1, order: int | None = None,
                              tol: float | None = 1e-9) -> PEReport:
    """Check persistency of excitation of recorded data.

    Parameters
    ----------
    u : array_like or list of array_like
        Inputs, ``(T, m)``, or a list of such trajectories (mosaic Hankel).
    y : array_like or list of array_like, optional
        Outputs, ``(T, p)`` (same lengths as ``u``). Enables the generalised check.
    depth : int
        Depth ``L`` of the Hankel matrices (for DeePC, ``T_ini + horizon``).
    order : int, optional
        Upper bound on the system order ``n``; sets ``io_required = m*L + n``.
    tol : float, optional
        Relative singular-value threshold for the numerical rank. None uses
        NumPy's default (``max(shape) * eps``).

    Returns
    -------
    PEReport
        Ranks, required ranks, singular values and minimum lengths.

    Raises
    ------
    ValueError
        If the data are invalid or shorter than ``depth``.
    """
    us = as_trajectories(u, "u")
    Hu = mosaic_hankel(us, depth)
    Hy = None
    if y is not None:
        ys = as_trajectories(y, "y")
        if [t.shape[0] for t in ys] != [t.shape[0] for t in us]:
            raise ValueError("u and y trajectories must have the same lengths")
        Hy = mosaic_hankel(ys, depth)
    return pe_report(Hu, Hy, depth, order=order, tol=tol)


def pe_report(Hu, Hy, depth: int, order: int | None = None, tol: float | None = 1e-9,
              io_singular_values=None) -> PEReport:
    """:func:`persistency_of_excitation` from Hankel matrices already built.

    Parameters
    ----------
    Hu : numpy.ndarray
        ``H_L(u)``, shape ``(m*L, columns)``.
    Hy : numpy.ndarray or None
        ``H_L(y)``, shape ``(p*L, columns)``, or None for the input check only.
    depth : int
        ``L``.
    order : int, optional
        Order bound ``n``.
    tol : float, optional
        Relative singular-value threshold.
    io_singular_values : numpy.ndarray, optional
        Singular values of ``[Hu; Hy]`` (any row order) when the caller has them
        already, to avoid a second decomposition.
    """
    su = np.linalg.svd(Hu, compute_uv=False)
    sw = None
    if Hy is not None:
        sw = io_singular_values if io_singular_values is not None else \
            np.linalg.svd(np.vstack([Hu, Hy]), compute_uv=False)
    return pe_report_from_singular_values(Hu.shape, None if Hy is None else Hy.shape, depth, order, tol, su, sw)


def pe_report_from_singular_values(hu_shape, hy_shape, depth: int, order: int | None, tol: float | None,
                                   input_singular_values, io_singular_values=None) -> PEReport:
    """:func:`pe_report` from singular values a caller has already computed (e.g. from a QR
    factorisation of the data matrix).

    Parameters
    ----------
    hu_shape : tuple of int
        Shape of ``H_L(u)``, ``(m*L, columns)``.
    hy_shape : tuple of int or None
        Shape of ``H_L(y)``, or None for the input check only.
    depth : int
        ``L``.
    order : int, optional
        Order bound ``n``.
    tol : float, optional
        Relative singular-value threshold.
    input_singular_values : numpy.ndarray
        Singular values of ``H_L(u)``.
    io_singular_values : numpy.ndarray, optional
        Singular values of ``[H_L(u); H_L(y)]`` (needed when ``hy_shape`` is given).

    Returns
    -------
    PEReport
    """
    m = hu_shape[0] // int(depth)
    su = np.asarray(input_singular_values, dtype=float)
    report = PEReport(
        depth=int(depth), n_inputs=m, n_outputs=0, n_columns=hu_shape[1],
        input_rank=numerical_rank(su, tol, hu_shape), input_required=m * int(depth), input_singular_values=su,
        order=order,
    )
    if hy_shape is not None:
        if io_singular_values is None:
            raise ValueError("io_singular_values are needed with hy_shape")
        shape = (hu_shape[0] + hy_shape[0], hu_shape[1])
        sw = np.asarray(io_singular_values, dtype=float)
        report.n_outputs = hy_shape[0] // int(depth)
        report.io_rank = numerical_rank(sw, tol, shape)
        report.io_singular_values = sw
        if report.io_rank < min(shape):
            report.estimated_order = max(report.io_rank - m * int(depth), 0)
    if order is not None:
        if int(order) != order or order < 0:
            raise ValueError(f"order must be a non-negative integer, got {order!r}")
        report.io_required = m * int(depth) + int(order)
        report.min_length = min_data_length(m, depth, order)
        report.min_length_input_pe = min_data_length(m, depth, order, input_pe=True)
    return report
