"""DAQP called through its own Python interface, with a persistent (hot-started) workspace.

CasADi's ``daqp`` plugin sets DAQP up again on every call (factorising the
Hessian and forming the dual problem) and starts from an empty working set. The
QPs of a receding-horizon loop keep their Hessian and constraint matrix and only
change the linear term and the bounds, so :class:`DaqpWorkspace` sets DAQP up
once and then only updates ``f`` and the bounds: the factorisation is reused and
each solve starts from the previous active set. On the lattice-size DeePC QP
this is about 3.5x faster than the CasADi plugin for the same solution
(``benchmarks/bench_deepc.py`` prints both).

The object mimics the part of a CasADi ``conic`` Function that
:class:`toolbox.qp.ParametricQP` uses: ``workspace(h=, g=, a=, lbx=, ubx=, lba=,
uba=, ...)`` returns a dict with ``x``, ``cost``, ``lam_x``, ``lam_a``, and
:meth:`DaqpWorkspace.stats` gives ``return_status``, ``success`` and
``iter_count``.
"""
from __future__ import annotations

import numpy as np

__all__ = ["DaqpWorkspace", "daqp_available", "as_vector"]

_INF = 1e30  # DAQP's infinity
_ACTIVE, _IMMUTABLE = 1, 4
_EXIT = {1: "optimal", 2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
         -4: "iteration limit", -5: "nonconvex", -6: "overdetermined initial active set"}


def daqp_available() -> bool:
    """True when the ``daqp`` package with its ``Model`` workspace class is importable."""
    try:
        import daqp
    except ImportError:
        return False
    return hasattr(daqp, "Model")


def as_vector(v, n, name):
    """``v`` as a float vector of ``n`` entries (a scalar is broadcast), NaN-free, or ValueError."""
    arr = np.asarray(v, dtype=float).reshape(-1)
    if arr.size == 1 and n != 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got {arr.size}")
    if np.isnan(arr).any():
        raise ValueError(f"{name} contains NaN")
    return arr


def _flag(ret):
    """DAQP's exit flag from a ``setup``/``update`` return value (a tuple, an int or None)."""
    return ret[0] if isinstance(ret, tuple) else ret


def _finite(v, sign):
    v = np.asarray(v, dtype=float).reshape(-1)
    return np.where(np.isinf(v), sign * _INF, v)


class DaqpWorkspace:
    """A DAQP workspace for QPs that share ``H`` and ``A`` and differ in ``g`` and the bounds.

    Parameters
    ----------
    H : array_like, shape (n, n)
        Hessian (symmetric, positive definite; semi-definite with ``eps_prox > 0``).
    A : array_like, shape (nc, n)
        Constraint matrix (may have no rows).
    options : dict, optional
        DAQP settings (``primal_tol``, ``eps_prox``, ``iter_limit``, ...: the keys of
        ``daqp.Model().settings``). Unknown keys raise ValueError.

    Raises
    ------
    ImportError
        If the ``daqp`` package is not installed.
    ValueError
        If an option is unknown or the matrices have inconsistent shapes.
    """

    def __init__(self, H, A, options=None):
        try:
            import daqp
        except ImportError:
            raise ImportError("solver 'daqp-native' needs the daqp package: pip install 'daqp>=0.11'") from None
        if not hasattr(daqp, "Model"):
            raise ImportError("solver 'daqp-native' needs daqp.Model: pip install 'daqp>=0.11'")
        self._daqp = daqp
        self.H = np.ascontiguousarray(np.asarray(H, dtype=float))
        A = np.asarray(A, dtype=float)
        n = self.H.shape[0]
        if self.H.shape != (n, n):
            raise ValueError(f"H must be square, got shape {self.H.shape}")
        if A.size == 0:
            A = np.zeros((0, n))
        if A.ndim != 2 or A.shape[1] != n:
            raise ValueError(f"A must have {n} columns (one per variable), got shape {A.shape}")
        self.A = np.ascontiguousarray(A)
        self.n, self.nc = n, self.A.shape[0]
        probe = daqp.Model()
        known = set(probe.settings)
        options = dict(options or {})
        unknown = sorted(set(options) - known)
        if unknown:
            raise ValueError(f"unknown daqp option(s) {unknown}; known: {sorted(known)}")
        for key, val in options.items():  # a value of the wrong type fails here, not at a solve
            try:
                probe.settings = {key: val}
            except (TypeError, ValueError, OverflowError) as exc:
                raise ValueError(f"daqp option {key}={val!r}: {exc}") from None
        self.options = options
        self._model = None
        self._sense = None
        self._stats = {"return_status": "not solved", "success": False, "iter_count": 0}

    def reset(self) -> None:
        """Drop the workspace: the next call sets DAQP up again and starts cold."""
        self._model = None
        self._sense = None

    def stats(self) -> dict:
        """``return_status``, ``success`` and ``iter_count`` of the last call."""
        return dict(self._stats)

    def __call__(self, h=None, g=None, a=None, lbx=None, ubx=None, lba=None, uba=None, **_warm):
        """Solve with the workspace's ``H`` and ``A`` (``h`` and ``a`` are ignored: fixed).

        Initial guesses (``x0``, ``lam_x0``, ``lam_a0``) are not needed: the
        workspace keeps the previous active set.
        """
        n, nc = self.n, self.nc
        f = as_vector(np.zeros(n) if g is None else g, n, "g")
        lo = np.concatenate([_finite(as_vector(-np.inf if lbx is None else lbx, n, "lbx"), -1.0),
                             _finite(as_vector(-np.inf if lba is None else lba, nc, "lba"), -1.0)])
        hi = np.concatenate([_finite(as_vector(np.inf if ubx is None else ubx, n, "ubx"), 1.0),
                             _finite(as_vector(np.inf if uba is None else uba, nc, "uba"), 1.0)])
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            raise ValueError(f"inconsistent bounds: lower above upper at entries {bad.tolist()[:10]}")
        sense = np.where(lo == hi, _ACTIVE | _IMMUTABLE, 0).astype(np.intc)
        updated = False
        if self._model is not None and np.array_equal(sense, self._sense):
            flag = _flag(self._model.update(f=f, bupper=hi, blower=lo))
            updated = flag is None or flag >= 0  # a refused update: set up afresh below
        if not updated:
            model = self._daqp.Model()
            for key, val in self.options.items():
                model.settings = {key: val}
            flag = _flag(model.setup(self.H, f, self.A, hi, lo, sense))
            if flag is not None and flag < 0:
                self.reset()
                self._stats = {"return_status": f"setup failed: {_EXIT.get(flag, flag)}", "success": False,
                               "iter_count": 0}
                raise RuntimeError(f"daqp setup failed: {_EXIT.get(flag, flag)}")
            self._model, self._sense = model, sense
        x, _fval, flag, info = self._model.solve()
        ok = flag in (1, 2)
        self._stats = {"return_status": _EXIT.get(flag, str(flag)), "success": ok,
                       "iter_count": int(info.get("iterations", 0))}
        if not ok:
            self.reset()  # a failed working set is not a good start for the next QP
        x = np.asarray(x, dtype=float)
        lam = np.asarray(info.get("lam", np.zeros(n + nc)), dtype=float)
        cost = 0.5 * float(x @ (self.H @ x)) + float(f @ x)
        return {"x": x, "cost": cost, "lam_x": lam[:n], "lam_a": lam[n:n + nc]}
