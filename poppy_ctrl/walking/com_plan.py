"""Centre-of-mass plan over the whole support sequence: a QP over the CoM jerk (linear inverted pendulum).

The CoM moves at a known height ``z(t)`` above the ground (:class:`HeightProfile`: constant, or higher in
single support than in double support); on a knot grid of step ``h`` the horizontal CoM state
``(c, c', c'')`` per axis is driven by a piecewise-constant jerk (exact integration), and the ZMP of the
inverted pendulum is ``p = c - z / (g + z'') c''`` (the moment balance of a point mass about the ZMP; with
``z(t)`` given it is still linear in the horizontal CoM, so the plan stays a QP; constant ``z``: the linear
inverted pendulum ``p = c - (z / g) c''``), plus an optional per-knot offset ``zmp_offset``: the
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

from poppy_ctrl.exceptions import InvalidInput, SolverFailed, TrajectoryInfeasible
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


def _smoothstep(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quintic rest-to-rest blend on s in [0, 1] and its first two derivatives in s."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s), 30 * s * s * (1 - s) ** 2, 60 * s * (1 - s) * (1 - 2 * s)


@dataclass(frozen=True)
class HeightProfile:
    """A CoM height ``z(t)`` [m] above the ground: quintic rest-to-rest blends between knots ``(times,
    heights)`` (strictly increasing times [s]), constant before the first knot and after the last, so ``z``
    is twice continuously differentiable with ``z' = z'' = 0`` at every knot."""

    times: np.ndarray  # (K,) [s]
    heights: np.ndarray  # (K,) [m]

    @classmethod
    def constant(cls, z: float) -> HeightProfile:
        return cls(np.array([0.0]), np.array([float(z)]))

    @property
    def is_constant(self) -> bool:
        return bool(np.all(self.heights == self.heights[0]))

    def at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(z, z', z'') at times ``t`` (m,), each (m,) [m, m/s, m/s^2]."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        tk, zk = self.times, self.heights
        if len(tk) == 1:
            return np.full(t.shape, zk[0]), np.zeros(t.shape), np.zeros(t.shape)
        i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, len(tk) - 2)
        T = tk[i + 1] - tk[i]
        f, df, ddf = _smoothstep((t - tk[i]) / T)
        dz = zk[i + 1] - zk[i]
        inside = (t > tk[0]) & (t < tk[-1])
        z = np.where(t <= tk[0], zk[0], np.where(t >= tk[-1], zk[-1], zk[i] + dz * f))
        return z, np.where(inside, dz * df / T, 0.0), np.where(inside, dz * ddf / T**2, 0.0)


def height_profile(phases: list[Phase], z: float, single_rise: float = 0.0, rise_time: float = 0.15) -> HeightProfile:
    """The CoM at ``z`` [m] in double support and ``z + single_rise`` throughout every single support; each
    rise ends at lift-off and each fall starts at touchdown, ``rise_time`` [s] long (quintic, at rest at both
    ends), so the height changes inside the double supports only. Raises :class:`InvalidInput` when a double
    support is too short for its fall and rise (the start and end stands for one of them)."""
    if not (math.isfinite(single_rise) and math.isfinite(rise_time) and rise_time > 0):
        raise InvalidInput(f"single_rise = {single_rise!r} must be finite and rise_time = {rise_time!r} > 0 [s]")
    if single_rise == 0.0:
        return HeightProfile.constant(z)
    times, heights = [phases[0].t0], [z]
    for ph in phases:
        if ph.kind == "double":
            continue
        for t, h in (
            (ph.t0 - rise_time, z),
            (ph.t0, z + single_rise),
            (ph.t1, z + single_rise),
            (ph.t1 + rise_time, z),
        ):
            if t < times[-1] - 1e-12 or t > phases[-1].t1 + 1e-12:
                raise InvalidInput(
                    f"rise_time = {rise_time} s does not fit the double supports around the single support at "
                    f"{ph.t0:.3f}-{ph.t1:.3f} s: at most the start and end stands and half of each double support"
                )
            if t <= times[-1] + 1e-12:  # a knot shared by a fall and the next rise
                heights[-1] = h
                continue
            times.append(t)
            heights.append(h)
    if phases[-1].t1 > times[-1] + 1e-12:
        times.append(phases[-1].t1)
        heights.append(z)
    return HeightProfile(np.array(times), np.array(heights))


@dataclass(frozen=True)
class ComPlan:
    """The planned CoM (and pendulum ZMP) on the knot grid; evaluate anywhere with :meth:`at`."""

    knots: np.ndarray  # (N + 1,) [s] knot times (every phase boundary is a knot)
    height: HeightProfile  # the CoM height above the ground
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
        """The pendulum ZMP (m, 2) [m] at times ``t``: ``c - z / (g + z'') c''``."""
        c, _, a = self.at(t)
        z, _, zdd = self.height.at(t)
        return c - (z / (GRAVITY + zdd))[:, None] * a

    def com(self, t) -> np.ndarray:
        """The planned CoM (m, 3) [m] at times ``t``."""
        c, _, _ = self.at(t)
        return np.column_stack([c, self.height.at(t)[0]])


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
    z: float | HeightProfile,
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

    ``z``: the CoM height [m], a number (constant) or a :class:`HeightProfile`.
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

    height = z if isinstance(z, HeightProfile) else HeightProfile.constant(z)
    s0 = [np.array([c_start[i], 0.0, 0.0]) for i in range(2)]
    # ZMP per constrained instant and axis: p = Zx s0 + Zu u  (Zu (2N+1, N)), p = c - z / (g + z'') c''.
    zk, _, zddk = height.at(t_all)
    if np.any(GRAVITY + zddk <= 0):
        raise InvalidInput("the CoM height profile falls faster than gravity (z'' <= -g): lengthen rise_time")
    zrow = np.column_stack([np.ones_like(zk), np.zeros_like(zk), -zk / (GRAVITY + zddk)])
    Zu = np.einsum("kj,kjn->kn", zrow, Su_all)
    Zx = [np.einsum("kj,kjm,m->k", zrow, Sx_all, s0[i]) for i in range(2)]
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
            f"no CoM motion keeps the ZMP {margin * 1000:.0f} mm inside the support polygons at height "
            f"{float(height.heights.min()):.3f}-{float(height.heights.max()):.3f} m "
            f"({e}): lengthen the phases or reduce the margin",
            status=e.status,
            requirement="zmp",
        ) from e
    u = sol.x.reshape(2, N).T
    states = np.empty((N + 1, 2, 3))
    for i in range(2):
        states[:, i, :] = Sx @ s0[i] + Su @ u[:, i]
    return ComPlan(tk, height, states, u)
