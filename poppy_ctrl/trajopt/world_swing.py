"""A swing foot path in the world frame, optimised with CasADi: minimum jerk, clearance, vertical lift-off.

The swing sole's (x, y, z, yaw) follow piecewise-constant jerks on ``N`` equal intervals (exact
integration, C2), from rest at the lift-off pose to rest at the touchdown pose (both on the ground z = 0):

    minimize    integral of |jerk|^2 (yaw weighted by a length scale)
    subject to  z >= 0 at every knot, z(T/2) >= clearance,
                near lift-off and touchdown the horizontal distance to the ground pose <= slope * z
                (the foot lifts before it moves and lands vertically: no scuffing),

solved as one NLP (IPOPT; it is a convex QP) built once and re-used with the endpoints, the duration and
the clearance as parameters. This is the walking swing: the pelvis moves under it, and the whole-body
tracker, not this module, turns it into joint angles (the joint-space :class:`SwingPlanner` plans a swing
under a fixed pelvis).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from poppy_ctrl.exceptions import TrajectoryInfeasible
from poppy_ctrl.interrupt import interruptible

YAW_SCALE = 0.05  # [m/rad] weights yaw jerk like a 5 cm lever arm


@dataclass(frozen=True)
class FootPath:
    """The optimised path: knot states (N+1, 4, 3) of (x, y, z, yaw) x (value, rate, acceleration) and
    jerks (N, 4), over ``duration`` [s]."""

    duration: float
    states: np.ndarray
    jerks: np.ndarray

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(pose, velocity, acceleration) at times ``t`` (m,), each (m, 4): x, y, z [m], yaw [rad]."""
        N = len(self.jerks)
        h = self.duration / N
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        k = np.minimum((t / h).astype(int), N - 1)
        s = (t - k * h)[:, None]
        x, j = self.states[k], self.jerks[k]
        p = x[..., 0] + s * x[..., 1] + s**2 / 2 * x[..., 2] + s**3 / 6 * j
        v = x[..., 1] + s * x[..., 2] + s**2 / 2 * j
        a = x[..., 2] + s * j
        return p, v, a

    def homogeneous(self, t: float) -> np.ndarray:
        """4x4 world pose of the sole at time ``t`` (flat: yaw only)."""
        (x, y, z, yaw), _, _ = (a[0] for a in self.at(t))
        c, s = np.cos(yaw), np.sin(yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:3, 3] = (x, y, z)
        return T


class WorldSwingOptimizer:
    """Builds the NLP once (``N`` intervals); :meth:`plan` solves it for one swing."""

    @interruptible()  # Ctrl-C inside CasADi is raised, not swallowed (poppy_ctrl.interrupt)
    def __init__(self, intervals: int = 16, slope: float = 2.0, edge_fraction: float = 0.3):
        self.N = N = intervals
        opti = ca.Opti()
        J = opti.variable(4, N)  # jerk in normalised time (tau = t / T)
        self.p_start = opti.parameter(4)
        self.p_end = opti.parameter(4)
        self.p_clear = opti.parameter()
        self.p_T = opti.parameter()
        h = 1.0 / N
        A = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
        B = np.array([h**3 / 6, h * h / 2, h])
        X = [ca.horzcat(self.p_start, ca.DM.zeros(4, 2))]  # (4, 3) per knot, normalised time
        for k in range(N):
            X.append(X[-1] @ ca.DM(A.T) + J[:, k] @ ca.DM(B).T)
        scale = ca.DM([1.0, 1.0, 1.0, YAW_SCALE])
        opti.minimize(ca.sumsqr(J * ca.repmat(scale, 1, N)) * h)
        end = X[-1]
        opti.subject_to(end[:, 0] == self.p_end)
        opti.subject_to(end[:, 1] == 0)
        opti.subject_to(end[:, 2] == 0)
        edge = max(1, round(edge_fraction * N))
        for k in range(1, N):
            z = X[k][2, 0]
            opti.subject_to(z >= 0)
            for ref, near in ((self.p_start, k <= edge), (self.p_end, k >= N - edge)):
                if near:
                    for axis in (0, 1):
                        d = X[k][axis, 0] - ref[axis]
                        opti.subject_to(opti.bounded(-slope * z, d, slope * z))
        mid = X[N // 2][2, 0]  # N even: mid-swing is a knot
        opti.subject_to(mid >= self.p_clear)
        opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-10})
        self.opti, self.J, self.X = opti, J, X
        self._last = None
        self._A, self._B = A, B
        # The NLP is invariant to translating both ends (x, y, yaw): its solution depends on the step's shape
        # (end - start, clearance) only, so a walk's repeated strides re-use one solve.
        self._shapes: dict[tuple, np.ndarray] = {}

    @interruptible()  # an interrupted IPOPT raises RuntimeError: it becomes KeyboardInterrupt, not infeasible
    def plan(self, start, end, duration: float, clearance: float) -> FootPath:
        """The swing from ``start`` to ``end`` ((x, y, yaw) on the ground) in ``duration`` [s] with
        ``clearance`` [m] at mid-swing. Raises :class:`TrajectoryInfeasible` if IPOPT fails."""
        sx, sy, syaw = (float(v) for v in start)
        ex, ey, eyaw = (float(v) for v in end)
        key = (round(ex - sx, 12), round(ey - sy, 12), round(eyaw - syaw, 12), round(float(clearance), 12))
        Jn = self._shapes.get(key)
        if Jn is None:
            Jn = self._solve(sx, sy, syaw, ex, ey, eyaw, clearance, start, end)
            self._shapes[key] = Jn
        # Knot states by the same exact integration as the NLP (normalised time), from rest at the start.
        Xn = np.zeros((self.N + 1, 4, 3))
        Xn[0, :, 0] = [sx, sy, 0.0, syaw]
        for k in range(self.N):
            Xn[k + 1] = Xn[k] @ self._A.T + np.outer(Jn[:, k], self._B)
        T = float(duration)
        states = Xn.copy()
        states[..., 1] /= T
        states[..., 2] /= T**2
        return FootPath(T, states, Jn.T / T**3)

    def _solve(self, sx, sy, syaw, ex, ey, eyaw, clearance, start, end) -> np.ndarray:
        """The NLP's jerks (4, N) in normalised time for one swing."""
        o = self.opti
        o.set_value(self.p_start, [sx, sy, 0.0, syaw])
        o.set_value(self.p_end, [ex, ey, 0.0, eyaw])
        o.set_value(self.p_clear, clearance)
        o.set_value(self.p_T, 1.0)  # unused by the NLP (normalised time); the path scales by the duration
        if self._last is not None:
            o.set_initial(self.J, self._last)
        try:
            sol = o.solve()
        except RuntimeError as e:
            raise TrajectoryInfeasible(
                f"no swing path from {start} to {end} with {clearance} m clearance: {e}", requirement="clearance"
            ) from e
        Jn = np.array(sol.value(self.J)).reshape(4, self.N)
        self._last = Jn
        return Jn
