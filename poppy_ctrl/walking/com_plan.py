"""Centre-of-mass plan over the whole support sequence: a QP over the CoM jerk (linear inverted pendulum).

The CoM moves at height ``z`` above the ground; on a knot grid of step ``h`` the horizontal CoM state
``(c, c', c'')`` per axis is driven by a piecewise-constant jerk (exact integration), and the ZMP of the
linear inverted pendulum is ``p = c - (z / g) c''`` (plus an optional per-knot offset ``zmp_offset``: the
difference between the multibody ZMP and this model, measured on a first whole-body pass, so a second plan
corrects for what the pendulum leaves out: the torso's angular momentum, the legs' masses).

    minimize    sum_k w_jerk |u_k|^2 + w_zmp |p_k - p_ref_k|^2
    subject to  p_k inside the support polygon of knot k, shrunk by the ZMP margin (half-planes)
                start and end at rest: c(0) = c_start, c(T) = c_end, c' = c'' = 0 at both ends

``p_ref`` is the centre of each support polygon (moved ``zmp_inward`` towards the other foot in single
support; smoothed), so the ZMP sits well inside its polygon when
the constraints allow. Units: metres, seconds. The QP is solved with the project's QP layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from poppy_ctrl.exceptions import SolverFailed, TrajectoryInfeasible
from poppy_ctrl.qp import QPProblem, solve_qp
from poppy_ctrl.walking.footsteps import Phase

GRAVITY = 9.81  # [m/s^2]


def support_polygon(phase: Phase, length: float, width: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-planes ``A p <= b`` (A (m, 2), b (m,)) of the phase's support polygon shrunk by ``margin`` [m]."""
    pts = np.vstack([s.corners(length, width) for s in phase.stance()])
    hull = ConvexHull(pts)
    A = hull.equations[:, :2]
    b = -hull.equations[:, 2] - margin * np.linalg.norm(A, axis=1)
    return A, b


def _reference(phase: Phase, inward: float) -> np.ndarray:
    """The ZMP the cost pulls towards: the polygon's centre, moved ``inward`` [m] towards the other foot in
    single support (less sway for the same balance; Open Duck Mini does the same on 5-DOF legs)."""
    if phase.kind == "double":
        return np.mean([[s.x, s.y] for s in phase.stance()], axis=0)
    stance = phase.stance()[0]
    other = phase.right if phase.kind == "left" else phase.left
    d = np.array([other.x - stance.x, other.y - stance.y])
    lateral = np.array([-np.sin(stance.yaw), np.cos(stance.yaw)])
    side = np.sign(d @ lateral) or 1.0
    return np.array([stance.x, stance.y]) + side * inward * lateral


@dataclass(frozen=True)
class ComPlan:
    """The planned CoM (and pendulum ZMP) on the knot grid; evaluate anywhere with :meth:`at`."""

    h: float  # [s] knot spacing
    z: float  # [m] CoM height above the ground
    states: np.ndarray  # (N + 1, 2, 3): knot, axis (x, y), (c, c', c'')
    jerks: np.ndarray  # (N, 2)

    @property
    def duration(self) -> float:
        return self.h * len(self.jerks)

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c, c', c'') of the horizontal CoM at times ``t`` (m,), each (m, 2)."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        k = np.minimum((t / self.h).astype(int), len(self.jerks) - 1)
        s = (t - k * self.h)[:, None]
        x = self.states[k]
        j = self.jerks[k]
        c = x[..., 0] + s * x[..., 1] + s**2 / 2 * x[..., 2] + s**3 / 6 * j
        v = x[..., 1] + s * x[..., 2] + s**2 / 2 * j
        a = x[..., 2] + s * j
        return c, v, a

    def zmp(self, t) -> np.ndarray:
        """The pendulum ZMP (m, 2) [m] at times ``t``."""
        c, _, a = self.at(t)
        return c - self.z / GRAVITY * a


def _integration(h: float, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Matrices Sx (N+1, 3, 3), Su (N+1, 3, N): state_k = Sx[k] s0 + Su[k] u for one axis."""
    A = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    B = np.array([h**3 / 6, h * h / 2, h])
    Sx = np.empty((N + 1, 3, 3))
    Su = np.zeros((N + 1, 3, N))
    Sx[0] = np.eye(3)
    for k in range(N):
        Sx[k + 1] = A @ Sx[k]
        Su[k + 1] = A @ Su[k]
        Su[k + 1, :, k] = B
    return Sx, Su


def plan_com(
    phases: list[Phase],
    z: float,
    foot_length: float,
    foot_width: float,
    margin: float,
    c_start: np.ndarray,
    c_end: np.ndarray,
    h: float = 0.08,
    zmp_inward: float = 0.0,
    zmp_offset=None,
    w_jerk: float = 1e-6,
    w_zmp: float = 1.0,
) -> ComPlan:
    """The CoM plan of the module docstring over ``phases`` (see :mod:`footsteps`).

    ``zmp_offset``: a callable t -> (m, 2) offset added to the pendulum ZMP in the constraints and the cost.
    Raises :class:`TrajectoryInfeasible` (requirement ``"zmp"``) when no CoM motion keeps the ZMP inside.
    """
    T = phases[-1].t1
    N = max(round(T / h), 2)
    h = T / N
    Sx, Su = _integration(h, N)
    tk = np.arange(N + 1) * h
    # Which phase each knot belongs to (a knot on a boundary takes the phase with the smaller polygon, so
    # the ZMP is already inside the next stance sole at lift-off and still inside the last one at touchdown).
    A_rows, refs = [], []
    polygons = {id(p): support_polygon(p, foot_length, foot_width, margin) for p in phases}
    for k, t in enumerate(tk):
        cands = [p for p in phases if p.t0 - 1e-9 <= t <= p.t1 + 1e-9]
        single = [p for p in cands if p.kind != "double"]
        ph = single[0] if single else cands[0]
        A, b = polygons[id(ph)]
        A_rows.append((k, A, b))
        refs.append(_reference(ph, zmp_inward))
    refs = np.array(refs)
    # Smooth the reference (a moving average over ~0.2 s) so the cost does not ask for ZMP jumps.
    width = max(1, round(0.1 / h))
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    padded = np.pad(refs, ((width, width), (0, 0)), mode="edge")
    refs = np.column_stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)])
    off = np.zeros((N + 1, 2)) if zmp_offset is None else np.asarray(zmp_offset(tk), dtype=float)

    s0 = [np.array([c_start[i], 0.0, 0.0]) for i in range(2)]
    # ZMP per knot and axis: p = Zx s0 + Zu u  (Zu (N+1, N)).
    zrow = np.array([1.0, 0.0, -z / GRAVITY])
    Zu = np.einsum("j,kjn->kn", zrow, Su)
    Zx = [np.einsum("j,kjm,m->k", zrow, Sx, s0[i]) for i in range(2)]
    n = 2 * N  # u = [u_x (N), u_y (N)]
    P = w_jerk * np.eye(n)
    q = np.zeros(n)
    for i in range(2):
        sl = slice(i * N, (i + 1) * N)
        r = Zx[i] + off[:, i] - refs[:, i]
        P[sl, sl] += w_zmp * Zu.T @ Zu
        q[sl] += w_zmp * Zu.T @ r
    G, hv = [], []
    for k, A, b in A_rows:
        row = np.zeros((len(b), n))
        row[:, :N] = A[:, :1] * Zu[k]
        row[:, N:] = A[:, 1:] * Zu[k]
        G.append(row)
        hv.append(b - A[:, 0] * (Zx[0][k] + off[k, 0]) - A[:, 1] * (Zx[1][k] + off[k, 1]))
    Aeq, beq = [], []
    for i in range(2):
        for j, target in enumerate((c_end[i], 0.0, 0.0)):
            row = np.zeros(n)
            row[i * N : (i + 1) * N] = Su[N, j]
            Aeq.append(row)
            beq.append(target - Sx[N, j] @ s0[i])
    problem = QPProblem(P, q, G=np.vstack(G), h=np.concatenate(hv), A=np.array(Aeq), b=np.array(beq))
    try:
        sol = solve_qp(problem, "proxsuite")
    except SolverFailed as e:
        raise TrajectoryInfeasible(
            f"no CoM motion keeps the ZMP {margin * 1000:.0f} mm inside the support polygons at height {z} m "
            f"({e}): lengthen the phases or reduce the margin",
            status=e.status,
            requirement="zmp",
        ) from e
    u = sol.x.reshape(2, N).T
    states = np.empty((N + 1, 2, 3))
    for i in range(2):
        states[:, i, :] = Sx @ s0[i] + Su @ u[:, i]
    return ComPlan(h, z, states, u)
