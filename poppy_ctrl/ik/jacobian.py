"""The paper's Jacobian IK baseline: q_(n+1) = q_n - gamma * J^+ (P_a - P_d), each update clamped.

J = d(tip position)/dq (3 x n, :meth:`Chain.jacobian`), P_a the current and P_d the desired tip
position [m, base frame]. J is not square (3 x 5 on the leg), so the paper's J^-1 is read as the
Moore-Penrose pseudo-inverse (``inverse="pinv"``, default) or the transpose (``inverse="transpose"``).
Every update is clamped into the joint ranges, so no iterate leaves the limits.

Step factor. With the pseudo-inverse and a small gamma the tip moves nearly straight to the target and
the distance shrinks by a factor (1 - gamma) per iteration, so reaching 1 cm from d0 takes about
ln(d0 / 1 cm) / gamma iterations. The paper's 560 iterations for (13, -11, -25) cm (d0 = 16.5 cm from
the zero pose) give gamma = 1 - (1 / 16.5) ** (1 / 560) = 0.0050: :data:`PAPER_GAMMA`, the default.
``gamma=1`` is the Newton-like "tuned step" (optionally damped, ``damping`` > 0: damped least squares
J^T (J J^T + damping^2 I)^-1), which converges in a handful of iterations where the problem is benign.
"""

from __future__ import annotations

import math

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.ik.base import IKSolver, PathRecorder, check_nonnegative, check_positive
from poppy_ctrl.ik.ccd import PAPER_MAX_ITER, PAPER_TOL
from poppy_ctrl.kinematics.robot import Chain

PAPER_GAMMA = 0.005  # step factor reproducing the paper's 560 iterations (module docstring)
TUNED_GAMMA = 1.0  # Newton-like full step
INVERSES = ("pinv", "transpose")

try:  # the LAPACK least-squares kernel (gelsd) behind np.linalg.lstsq, called without its argument handling
    from numpy.linalg import _umath_linalg
except ImportError:  # pragma: no cover - a NumPy without it: np.linalg.lstsq itself
    _umath_linalg = None


def _raise_lstsq_error(err, flag):
    raise np.linalg.LinAlgError("SVD did not converge in Linear Least Squares")


def min_norm_lstsq(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(J, e, rcond=None)[0]`` for a float (m, n) ``J`` and (m,) ``e``, bit for bit: the same
    LAPACK call (gelsd, cut-off max(m, n) * eps * the largest singular value) and the same error on an SVD that
    does not converge, without the wrapper's checks and conversions (half the call on a 3 x 5 Jacobian, the
    baselines' largest cost per iteration). tests/test_baselines.py pins it against np.linalg.lstsq."""
    if _umath_linalg is None:  # pragma: no cover
        return np.linalg.lstsq(J, e, rcond=None)[0]
    rcond = np.finfo(np.float64).eps * max(J.shape)
    with np.errstate(call=_raise_lstsq_error, invalid="call", over="ignore", divide="ignore", under="ignore"):
        x = _umath_linalg.lstsq(J, e[:, None], rcond, signature="ddd->ddid")[0]
    return x[:, 0]


class JacobianSolver(IKSolver):
    """The paper's Jacobian method on any revolute/prismatic :class:`Chain`.

    Args:
        chain: the serial chain; targets are tip positions [m] in its base frame.
        gamma: step factor > 0 (default :data:`PAPER_GAMMA`; :data:`TUNED_GAMMA` for a Newton-like step).
            With ``"transpose"`` it has units 1/m^2 (J^T e is in rad*m for revolute joints).
        inverse: ``"pinv"`` (Moore-Penrose; singular values below max(3, n) * eps * largest count as
            zero, Matlab's ``pinv`` default) or ``"transpose"``.
        damping: >= 0 [m], damped least squares instead of the plain pseudo-inverse (``"pinv"`` only).
        tol: stop when the tip-to-target distance is <= tol [m] (default 0.01, the paper's 1 cm).
        max_iter: maximum number of updates (default 10,000, the paper's).
        stall_tol: opt-in extra stop rule, off by default (paper-faithful): stop with status
            ``"stalled"`` when an update changes no joint by more than ``stall_tol`` [rad or m]
            (e.g. pinned against a limit).

    Result ``status``: ``"converged"``, ``"max_iter"`` or ``"stalled"``. ``extra`` holds
    ``best_error_m`` / ``best_iteration`` (the closest recorded iterate; the result is the last one).
    """

    name = "jacobian"
    default_tol = PAPER_TOL
    default_max_iter = PAPER_MAX_ITER

    def __init__(
        self,
        chain: Chain,
        *,
        gamma: float = PAPER_GAMMA,
        inverse: str = "pinv",
        damping: float = 0.0,
        tol: float | None = None,
        max_iter: int | None = None,
        stall_tol: float | None = None,
    ):
        super().__init__(chain, tol=tol, max_iter=max_iter)
        self.gamma = check_positive("gamma", gamma)
        if not isinstance(inverse, str) or inverse not in INVERSES:
            raise UnknownName("inverse", inverse, INVERSES)
        self.inverse = inverse
        damping = check_nonnegative("damping", damping)
        if damping > 0 and inverse != "pinv":
            raise InvalidInput(f'damping = {damping!r} applies only to inverse="pinv", not "{inverse}"')
        self.damping = damping
        self.stall_tol = None if stall_tol is None else check_positive("stall_tol", stall_tol)
        self._damp2 = damping * damping * np.eye(3)

    def step(self, q: np.ndarray, error: np.ndarray) -> np.ndarray:
        """Unclamped update direction J^+ e (or J^T e), shape (n,), for the tip error ``error`` [m]."""
        J = self.chain.jacobian(q)
        if self.inverse == "transpose":
            return J.T @ error
        if self.damping > 0:
            return J.T @ np.linalg.solve(J @ J.T + self._damp2, error)
        # Minimum-norm least squares = pinv(J) @ error, with Matlab's pinv cut-off for tiny singular values
        # (max(m, n) * eps * largest); faster than forming pinv(J).
        return min_norm_lstsq(J, error)

    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder) -> tuple[str, int, dict]:
        lower, upper = self.chain.lower, self.chain.upper
        q = q0.copy()
        error = rec.tips[-1] - target
        err = math.sqrt(error.dot(error))  # what np.linalg.norm computes for a vector, without its checks
        best_err, best_it = err, 0
        status = "max_iter"
        stall_tol = self.stall_tol
        for it in range(1, self.max_iter + 1):
            if err <= self.tol:
                break
            q_new = (q - self.gamma * self.step(q, error)).clip(lower, upper)
            tip = self.chain.fk(q_new)
            rec.add_owned(q_new, tip)  # both arrays are new each iteration and never written again
            error = tip - target
            err = math.sqrt(error.dot(error))
            if err < best_err:
                best_err, best_it = err, it
            if stall_tol is not None and float(np.max(np.abs(q_new - q))) <= stall_tol:
                q = q_new
                status = "stalled"
                break
            q = q_new
        if err <= self.tol:
            status = "converged"
        return status, 0, {"best_error_m": best_err, "best_iteration": best_it}
