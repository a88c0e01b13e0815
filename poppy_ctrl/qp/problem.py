"""A solver-agnostic quadratic program, built separately from solving it.

    minimize    1/2 x^T P x + q^T x
    subject to  G x <= h,   A x = b,   lb <= x <= ub

Every block but the cost is optional. A problem is validated once, when it is created; hot loops that
rebuild the same-shaped problem every iteration write into its arrays in place (``problem.P[:] = ...``)
instead of allocating a new one, and backends read them as they are at solve time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput


def _matrix(name: str, value, cols: int) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise InvalidInput(f"QP matrix {name} has shape {arr.shape}; expected (m, {cols})")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"QP matrix {name} contains NaN or inf")
    return arr


def _vector(name: str, value, size: int, allow_inf: int = 0) -> np.ndarray:
    """``allow_inf`` = +1 lets entries be +inf (upper bounds), -1 lets them be -inf (lower bounds)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise InvalidInput(f"QP vector {name} has shape {arr.shape}; expected ({size},)")
    bad = np.isnan(arr) | (np.isinf(arr) & (np.sign(arr) != allow_inf))
    if np.any(bad):
        allowed = {0: "finite", 1: "finite or +inf", -1: "finite or -inf"}[allow_inf]
        raise InvalidInput(f"QP vector {name} = {arr.tolist()} has entries that are not {allowed}")
    return arr


@dataclass(eq=False)
class QPProblem:
    """Quadratic program in the variable x of size n (see the module docstring).

    Attributes:
        P: cost Hessian, shape (n, n), symmetric positive semi-definite.
        q: cost vector, shape (n,).
        G, h: inequalities ``G x <= h``, shapes (m_in, n), (m_in,), or both ``None``.
        A, b: equalities ``A x = b``, shapes (m_eq, n), (m_eq,), or both ``None``.
        lb, ub: box bounds, shape (n,) each or ``None``; entries may be -inf / +inf.
    """

    P: np.ndarray
    q: np.ndarray
    G: np.ndarray | None = None
    h: np.ndarray | None = None
    A: np.ndarray | None = None
    b: np.ndarray | None = None
    lb: np.ndarray | None = None
    ub: np.ndarray | None = None

    def __post_init__(self) -> None:
        P = np.asarray(self.P, dtype=float)
        if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] == 0:
            raise InvalidInput(f"QP Hessian P has shape {P.shape}; expected a non-empty square (n, n)")
        n = P.shape[0]
        self.P = _matrix("P", P, n)
        self.q = _vector("q", self.q, n)
        for mat, vec in (("G", "h"), ("A", "b")):
            M, v = getattr(self, mat), getattr(self, vec)
            if (M is None) != (v is None):
                raise InvalidInput(f"QP {mat} and {vec} must be given together (got only one of them)")
            if M is not None:
                M = _matrix(mat, M, n)
                setattr(self, mat, M)
                setattr(self, vec, _vector(vec, v, M.shape[0], allow_inf=1 if vec == "h" else 0))
        if self.lb is not None:
            self.lb = _vector("lb", self.lb, n, allow_inf=-1)
        if self.ub is not None:
            self.ub = _vector("ub", self.ub, n, allow_inf=1)
        if self.lb is not None and self.ub is not None and np.any(self.lb > self.ub):
            k = int(np.argmax(self.lb > self.ub))
            raise InvalidInput(f"QP box is empty at index {k}: lb = {self.lb[k]} > ub = {self.ub[k]}")

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.P.shape[0]

    @property
    def n_in(self) -> int:
        return 0 if self.G is None else self.G.shape[0]

    @property
    def n_eq(self) -> int:
        return 0 if self.A is None else self.A.shape[0]

    def objective(self, x: np.ndarray) -> float:
        return float(0.5 * x @ self.P @ x + self.q @ x)

    def primal_violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of a finite ``x`` (0 when feasible), in the constraints' units."""
        # ndarray methods, not np.max: backends call this on every hot-loop solve.
        worst = 0.0
        if self.lb is not None:
            worst = max(worst, float((self.lb - x).max()))
        if self.ub is not None:
            worst = max(worst, float((x - self.ub).max()))
        if self.G is not None and self.G.shape[0]:
            worst = max(worst, float((self.G @ x - self.h).max()))
        if self.A is not None and self.A.shape[0]:
            worst = max(worst, float(np.abs(self.A @ x - self.b).max()))
        return worst

    def scaled_violation(self, x: np.ndarray) -> float:
        """Largest constraint violation of a finite ``x``, each row's divided by ``max(1, |row| . |x| + |rhs|)``
        (dimensionless; 0 when feasible): the violation against the row's own rounding scale, for problems
        whose rows are sums of many large terms (a CoM plan's end state is a sum over every jerk)."""
        worst = 0.0
        for bound, sign in ((self.lb, -1.0), (self.ub, 1.0)):
            if bound is not None:
                fin = np.isfinite(bound)
                if fin.any():
                    r = sign * (x[fin] - bound[fin]) / np.maximum(1.0, np.abs(x[fin]) + np.abs(bound[fin]))
                    worst = max(worst, float(r.max()))
        if self.G is not None and self.G.shape[0]:
            fin = np.isfinite(self.h)
            if fin.any():
                worst = max(worst, float(scaled_residual(self.G[fin], x, self.h[fin]).max()))
        if self.A is not None and self.A.shape[0]:
            worst = max(worst, float(np.abs(scaled_residual(self.A, x, self.b)).max()))
        return worst


def scaled_residual(M: np.ndarray, x: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``(M x - rhs)`` row by row, each divided by ``max(1, |row| . |x| + |rhs|)`` (dimensionless)."""
    return (M @ x - rhs) / np.maximum(1.0, np.abs(M) @ np.abs(x) + np.abs(rhs))
