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

import math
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

    knots: np.ndarray  # (N + 1,) [s] knot times (every phase boundary is a knot)
    z: float  # [m] CoM height above the ground
    states: np.ndarray  # (N + 1, 2, 3): knot, axis (x, y), (c, c', c'')
    jerks: np.ndarray  # (N, 2)

    @property
    def duration(self) -> float:
        return float(self.knots[-1])

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(c, c', c'') of the horizontal CoM at times ``t`` (m,), each (m, 2)."""
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        k = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.jerks) - 1)
        s = (t - self.knots[k])[:, None]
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


def _step(h: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]]), np.array([h**3 / 6, h * h / 2, h])


def _integration(hs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For one axis, knot states ``Sx[k] s0 + Su[k] u`` (Sx (N+1, 3, 3), Su (N+1, 3, N)) and the states at the
    middle of each interval (Mx (N, 3, 3), Mu (N, 3, N)), for interval durations ``hs`` (N,)."""
    N = len(hs)
    Sx = np.empty((N + 1, 3, 3))
    Su = np.zeros((N + 1, 3, N))
    Mx = np.empty((N, 3, 3))
    Mu = np.zeros((N, 3, N))
    Sx[0] = np.eye(3)
    for k, h in enumerate(hs):
        A, B = _step(h)
        Ah, Bh = _step(h / 2)
        Sx[k + 1], Su[k + 1] = A @ Sx[k], A @ Su[k]
        Su[k + 1, :, k] = B
        Mx[k], Mu[k] = Ah @ Sx[k], Ah @ Su[k]
        Mu[k, :, k] = Bh
    return Sx, Su, Mx, Mu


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
    # Knots: every phase boundary, each phase cut into equal intervals of at most h.
    knots = [0.0]
    for ph in phases:
        n_k = max(1, math.ceil(ph.duration / h - 1e-9))
        knots.extend(ph.t0 + ph.duration * np.arange(1, n_k + 1) / n_k)
    tk = np.array(knots)
    hs = np.diff(tk)
    N = len(hs)
    Sx, Su, Mx, Mu = _integration(hs)
    tm = tk[:-1] + hs / 2
    # The polygon of each constrained instant (knots and interval middles). A knot on a boundary takes the
    # single-support polygon, so the ZMP is already inside the stance sole at lift-off and still at touchdown.
    polygons = {id(p): support_polygon(p, foot_length, foot_width, margin) for p in phases}

    def phase_at(t: float) -> Phase:
        cands = [p for p in phases if p.t0 - 1e-9 <= t <= p.t1 + 1e-9]
        single = [p for p in cands if p.kind != "double"]
        return single[0] if single else cands[0]

    refs = np.array([_reference(phase_at(t), zmp_inward) for t in tk])
    # Smooth the reference (a moving average over ~0.2 s) so the cost does not ask for ZMP jumps.
    width = max(1, round(0.1 / h))
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    padded = np.pad(refs, ((width, width), (0, 0)), mode="edge")
    refs = np.column_stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)])
    t_all = np.concatenate([tk, tm])
    Sx_all, Su_all = np.concatenate([Sx, Mx]), np.concatenate([Su, Mu])
    A_rows = [(k, *polygons[id(phase_at(t))]) for k, t in enumerate(t_all)]
    off = np.zeros((len(t_all), 2)) if zmp_offset is None else np.asarray(zmp_offset(t_all), dtype=float)

    s0 = [np.array([c_start[i], 0.0, 0.0]) for i in range(2)]
    # ZMP per knot and axis: p = Zx s0 + Zu u  (Zu (N+1, N)).
    zrow = np.array([1.0, 0.0, -z / GRAVITY])
    Zu = np.einsum("j,kjn->kn", zrow, Su_all)
    Zx = [np.einsum("j,kjm,m->k", zrow, Sx_all, s0[i]) for i in range(2)]
    nk = N + 1  # the cost uses the knots only
    n = 2 * N  # u = [u_x (N), u_y (N)]
    P = w_jerk * np.eye(n)
    q = np.zeros(n)
    for i in range(2):
        sl = slice(i * N, (i + 1) * N)
        r = Zx[i][:nk] + off[:nk, i] - refs[:, i]
        P[sl, sl] += w_zmp * Zu[:nk].T @ Zu[:nk]
        q[sl] += w_zmp * Zu[:nk].T @ r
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
        sol = solve_qp(problem, "daqp_direct")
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
    return ComPlan(tk, z, states, u)
