"""Flat-foot inverse kinematics: the flattest in-limit configuration putting the sole at a position.

A 5-DOF leg has no ankle roll, so a flat sole (normal along the pelvis z axis) fixes two of its five
degrees of freedom and a position fixes the other three: the yaw is then decided by the position, and a
lateral offset directly under the hip can only come from rolling the whole leg, i.e. from tilting the
sole. This solver therefore treats the position (and the yaw when one is asked for) as the primary task
and the tilt as the secondary one, minimised in the null space of the first: hierarchical Gauss-Newton
with damping, joint limits enforced by freezing the joints that would leave them (every iterate is in
the limits).

Tilt residual: ``e_t = (R[0, 2], R[1, 2])``, the horizontal part of the sole normal (``|e_t|`` is the
sine of the tilt). Yaw residual: ``e_y = R[1, 0] cos(yaw) - R[0, 0] sin(yaw)`` (the sine of the yaw
error for a flat sole).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from poppy_ctrl.interrupt import interruptible
from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.trajopt.symbolic_fk import symbolic_placement

LIMIT_TOL = 1e-9  # [rad]
# Free yaw: the secondary task is tilt, then the yaw towards 0 with this weight, so that a yaw is used
# to flatten the sole only where it pays (e.g. a lateral offset ahead of the hip), not to shave a
# fraction of a degree of tilt with a 40 degree toe-in.
FREE_YAW_WEIGHT = 0.1


@dataclass(frozen=True)
class FlatIKResult:
    """Outcome of one flat-foot IK solve.

    Attributes:
        q: configuration [rad], shape (n,), inside the limits.
        position_error: distance [m] from the sole to the target.
        tilt: angle [rad] between the sole normal and the pelvis z axis.
        yaw_error: |yaw - target| [rad] (0 when no yaw was asked for).
        iterations: Gauss-Newton iterations used.
    """

    q: np.ndarray
    position_error: float
    tilt: float
    yaw_error: float
    iterations: int


class FlatFootIK:
    """Flat-foot IK on a base->sole chain (CasADi-evaluated residuals and Jacobians)."""

    @interruptible()  # Ctrl-C inside CasADi is raised, not swallowed (poppy_ctrl.interrupt)
    def __init__(self, chain: Chain):
        self.chain = chain
        n = chain.n
        q = ca.SX.sym("q", n)
        target = ca.SX.sym("target", 3)
        yaw = ca.SX.sym("yaw")
        p, R = symbolic_placement(chain, q)
        e_p = p - target
        e_t = ca.vertcat(R[0, 2], R[1, 2])
        e_y = R[1, 0] * ca.cos(yaw) - R[0, 0] * ca.sin(yaw)
        e_y0 = R[1, 0]  # yaw residual towards 0 (toes forward), the free-yaw regulariser
        outs = [e_p, e_t, e_y, e_y0, R[2, 2], ca.jacobian(e_p, q), ca.jacobian(e_t, q), ca.jacobian(e_y, q)]
        outs.append(ca.jacobian(e_y0, q))
        # One flat output read through CasADi's buffer interface: ~1 us per call instead of ~50 us.
        f = ca.Function(
            "flat_ik_residuals",
            [ca.vertcat(q, target, yaw)],
            [ca.densify(ca.vertcat(*[ca.vec(ca.densify(o)) for o in outs]))],
        )
        self._arg = np.zeros(n + 4)
        self._res = np.zeros(f.size1_out(0))
        self._buf, self._eval = f.buffer()
        self._buf.set_arg(0, memoryview(self._arg))
        self._buf.set_res(0, memoryview(self._res))
        self.lower, self.upper = chain.lower, chain.upper

    def _residuals(self, q: np.ndarray, target: np.ndarray, yaw: float):
        """(e_p (3,), e_t (2,), e_y, e_y0, R22, J_p (3, n), J_t (2, n), J_y (1, n), J_y0 (1, n))."""
        n = self.chain.n
        self._arg[:n] = q
        self._arg[n : n + 3] = target
        self._arg[n + 3] = yaw
        self._eval()
        r = self._res
        J = r[8:]
        # CasADi stores matrices column-major.
        J_p = J[: 3 * n].reshape(n, 3).T
        J_t = J[3 * n : 5 * n].reshape(n, 2).T
        J_y = J[5 * n : 6 * n].reshape(1, n)
        J_y0 = J[6 * n : 7 * n].reshape(1, n)
        return r[0:3].copy(), r[3:5].copy(), r[5:6].copy(), r[6:7].copy(), float(r[7]), J_p, J_t, J_y, J_y0

    def _tasks(self, q, target, yaw, yaw_v):
        """(primary Jacobian, primary residual, secondary Jacobian, secondary residual) at ``q``."""
        e_p, e_t, e_y, e_y0, _, J_p, J_t, J_y, J_y0 = self._residuals(q, target, yaw_v)
        if yaw is None:  # secondary: flat, then toes forward (weakly)
            J_s = np.vstack((J_t, FREE_YAW_WEIGHT * J_y0))
            return J_p, e_p, J_s, np.concatenate((e_t, FREE_YAW_WEIGHT * e_y0))
        return np.vstack((J_p, J_y)), np.concatenate((e_p, e_y)), J_t, e_t

    def guess(self) -> np.ndarray:
        """A bent-knee in-limit starting configuration (the straight knee is singular)."""
        n = self.chain.n
        q = np.zeros(n)
        # Pitch joints of a leg (hip, knee, ankle) are the last three: bend them as a crouch.
        if n >= 3:
            q[-3:] = [-0.4, 0.8, -0.4]
        return np.clip(q, self.lower, self.upper)

    def solve(
        self,
        target: np.ndarray,
        yaw: float | None = None,
        q0: np.ndarray | None = None,
        max_iter: int = 60,
        tol: float = 1e-7,
    ) -> FlatIKResult:
        """Flattest configuration with the sole at ``target`` [m] (and yaw ``yaw`` [rad] if given)."""
        q = self.guess() if q0 is None else np.clip(np.asarray(q0, dtype=float), self.lower, self.upper)
        yaw_v = 0.0 if yaw is None else float(yaw)
        n = self.chain.n
        it = 0
        damping = 1e-6
        A, e_a, J_s, e_s = self._tasks(q, target, yaw, yaw_v)
        merit = _merit(e_a, e_s)
        for it in range(1, max_iter + 1):  # noqa: B007 - the count is reported
            free = np.ones(n, dtype=bool)
            for _ in range(n):  # active set: freeze joints pushed against a limit
                dq = np.zeros(n)
                Af, Jf = A[:, free], J_s[:, free]
                Af_pinv = _damped_pinv(Af, damping)
                d1 = -Af_pinv @ e_a
                N = np.eye(Af.shape[1]) - Af_pinv @ Af
                JN = Jf @ N
                d2 = N @ (_damped_pinv(JN, damping) @ (-e_s - Jf @ d1))
                dq[free] = d1 + d2
                at_lo = q <= self.lower + LIMIT_TOL
                at_hi = q >= self.upper - LIMIT_TOL
                out = free & ((at_lo & (dq < 0)) | (at_hi & (dq > 0)))
                if not out.any():
                    break
                free &= ~out  # a joint at a limit and pushed outward stays there this iteration
                if not free.any():
                    dq[:] = 0.0
                    break
            # Scale the step so that no joint leaves its range.
            alpha = 1.0
            for k in range(n):
                if dq[k] > 0 and q[k] + dq[k] > self.upper[k]:
                    alpha = min(alpha, (self.upper[k] - q[k]) / dq[k])
                elif dq[k] < 0 and q[k] + dq[k] < self.lower[k]:
                    alpha = min(alpha, (self.lower[k] - q[k]) / dq[k])
            # Backtrack until the merit decreases: the secondary task's Gauss-Newton step can overshoot
            # when its residual cannot vanish (a tilt the position forces).
            accepted = False
            for _ in range(12):
                q_new = np.clip(q + alpha * dq, self.lower, self.upper)
                tasks = self._tasks(q_new, target, yaw, yaw_v)
                m_new = _merit(tasks[1], tasks[3])
                if m_new < merit or alpha * np.linalg.norm(dq) < tol:
                    accepted = True
                    break
                alpha *= 0.5
            step = np.linalg.norm(q_new - q)
            if accepted:
                q, (A, e_a, J_s, e_s), merit = q_new, tasks, m_new
            if (step < tol or not accepted) and np.linalg.norm(e_a) < 1e-10:
                break
        e_p, _, e_y, _, r22, *_ = self._residuals(q, target, yaw_v)
        tilt = math.acos(min(1.0, max(-1.0, r22)))
        yaw_err = 0.0 if yaw is None else abs(math.asin(min(1.0, max(-1.0, float(e_y[0])))))
        return FlatIKResult(q, float(np.linalg.norm(e_p)), tilt, yaw_err, it)


def _merit(e_a: np.ndarray, e_s: np.ndarray) -> float:
    """Line-search merit: the primary residual weighted far above the secondary (1 mm ~ 5.7 deg)."""
    return float(1e4 * (e_a @ e_a) + e_s @ e_s)


def _damped_pinv(A: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares pseudo-inverse ``A^T (A A^T + d^2 I)^-1``, shape (cols, rows)."""
    if A.size == 0:
        return np.zeros((A.shape[1], A.shape[0]))
    return A.T @ np.linalg.inv(A @ A.T + damping**2 * np.eye(A.shape[0]))
