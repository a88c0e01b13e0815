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
the constraints allow. Units: metres, seconds. The QP is solved with the project's QP layer (DAQP), on a
working set of its half-planes (few are active: ~20 of ~800); its offset-free part is kept between calls
with the same arguments (the correction pass changes only the offset). See :func:`_solve_screened`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cholesky, solve_triangular

from poppy_ctrl.exceptions import InvalidInput, SolverFailed, TrajectoryInfeasible
from poppy_ctrl.qp import QPProblem, make_backend
from poppy_ctrl.qp.backends import FEASIBILITY_TOL
from poppy_ctrl.qp.problem import scaled_residual
from poppy_ctrl.walking.footsteps import Phase

GRAVITY = 9.81  # [m/s^2]


def _hull(pts: np.ndarray) -> np.ndarray:
    """The convex hull's vertices of the points (m, 2), counter-clockwise, without collinear points (Andrew's
    monotone chain; a turn smaller than 1e-12 of the squared extent counts as straight)."""
    order = np.lexsort((pts[:, 1], pts[:, 0]))
    p = pts[order].tolist()
    ext = float(np.ptp(pts, axis=0).max()) ** 2
    tol = 1e-12 * ext

    def chain(points):
        out: list = []
        for x, y in points:
            while len(out) >= 2:
                (ax, ay), (bx, by) = out[-2], out[-1]
                if (bx - ax) * (y - ay) - (by - ay) * (x - ax) > tol:  # a left turn: keep b
                    break
                out.pop()
            out.append((x, y))
        return out

    lower, upper = chain(p), chain(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def support_polygon(phase: Phase, length: float, width: float, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Half-planes ``A p <= b`` (A (m, 2) unit outward normals, b (m,)) of the phase's support polygon (the
    convex hull of its stance soles) shrunk by ``margin`` [m]."""
    v = _hull(np.vstack([s.corners(length, width) for s in phase.stance()]))
    d = np.roll(v, -1, axis=0) - v  # counter-clockwise edges: the outward normal is d turned clockwise
    A = np.column_stack([d[:, 1], -d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None]
    b = np.einsum("ij,ij->i", A, v) - margin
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


def _response(s: np.ndarray, tk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For one axis, the states at times ``s`` (m,) as ``Sx s0 + Su u`` (Sx (m, 3, 3), Su (m, 3, N)): the
    triple integrator from the state ``s0`` at t = 0 driven by the jerk ``u_j`` on the knot interval
    ``[tk_j, tk_j+1]`` (exact integration, in closed form: the transition over a time ``tau`` is
    ``[[1, tau, tau^2/2], [0, 1, tau], [0, 0, 1]]``; a jerk pulse of duration ``h`` ending ``tau`` before ``s``
    adds ``(h^3/6 + tau h^2/2 + tau^2 h/2, h^2/2 + tau h, h)``, one still under way ``d`` after its start
    ``(d^3/6, d^2/2, d)``)."""
    m, N = len(s), len(tk) - 1
    Sx = np.zeros((m, 3, 3))
    Sx[:, 0, 0] = Sx[:, 1, 1] = Sx[:, 2, 2] = 1.0
    Sx[:, 0, 1] = Sx[:, 1, 2] = s
    Sx[:, 0, 2] = s * s / 2
    t0, t1 = tk[:-1], tk[1:]
    hs = t1 - t0
    tau = s[:, None] - t1[None, :]  # (m, N)
    full = tau >= 0.0
    d = np.where(full, 0.0, np.maximum(s[:, None] - t0[None, :], 0.0))  # a pulse under way (0: not started)
    tau = np.where(full, tau, 0.0)
    h = np.where(full, hs[None, :], 0.0)
    Su = np.empty((m, 3, N))
    Su[:, 0] = h**3 / 6 + tau * h * h / 2 + tau * tau * h / 2 + d**3 / 6
    Su[:, 1] = h * h / 2 + tau * h + d * d / 2
    Su[:, 2] = h + d
    return Sx, Su


@dataclass(frozen=True)
class _Structure:
    """Everything of the plan's QP that does not depend on ``zmp_offset`` (cached between the passes)."""

    tk: np.ndarray  # (N + 1,) knot times
    t_all: np.ndarray  # (2N + 1,) constrained instants: the knots, then the interval middles
    Sx: np.ndarray  # (N + 1, 3, 3)
    Su: np.ndarray  # (N + 1, 3, N)
    height: HeightProfile
    s0: tuple[np.ndarray, np.ndarray]
    Zu_cost: np.ndarray  # (N + 1, N) the ZMP of the knots: p = Zx s0 + Zu u
    r_base: tuple[np.ndarray, np.ndarray]  # Zx s0 - p_ref at the knots, per axis
    P: np.ndarray  # (2N, 2N)
    G: np.ndarray  # (M, 2N) the half-planes of every constrained instant
    h_base: np.ndarray  # (M,) their bounds without the offset
    normal: np.ndarray  # (M, 2) each half-plane's (a_x, a_y)
    instant: np.ndarray  # (M,) each half-plane's instant (index into t_all)
    A: np.ndarray  # (6, 2N) rest-to-rest end: c(T) = c_end, c' = c'' = 0
    b: np.ndarray  # (6,)
    L: np.ndarray  # (2N, 2N) lower Cholesky factor of P
    A_t: np.ndarray  # (6, 2N) A L^-T
    eye: np.ndarray  # (2N, 2N) the identity (the Hessian in y = L^T x)


# The plan's QP for the last structure built, and the half-planes active at its last solution: the
# generator's correction pass re-plans with the same phases and only a new ZMP offset.
# One entry, (key, _Structure, working set), replaced whole: a reader takes one consistent snapshot.
_LAST: list = [None]
SCREEN_TOL = 1e-9  # [m] a half-plane violated by more than this at a reduced solution joins the working set
SCREEN_ROUNDS = 50  # reduced solves before the full QP is solved instead


_BLAS: list = []  # the process's BLAS libraries (a threadpoolctl controller), found on first use


def _one_blas_thread():
    """A context with one BLAS thread for the plan's factorisations and products (n ~ 200-400). Measured on a
    busy 2-core machine: the plan of the 6.7 s forward walk took 295 ms of CPU time with OpenBLAS' threads
    and 14 ms with one (the threads spin against the other processes)."""
    if not _BLAS:
        from threadpoolctl import ThreadpoolController

        _BLAS.append(ThreadpoolController())
    return _BLAS[0].limit(limits=1, user_api="blas")


def _start_state(c_start) -> np.ndarray:
    """The start state (2, 3) per axis (c, c', c''): ``c_start`` (2,) at rest, or (2, 3) as given."""
    c = np.asarray(c_start, dtype=float)
    if c.shape == (2,):
        return np.column_stack([c, np.zeros(2), np.zeros(2)])
    if c.shape != (2, 3) or not np.isfinite(c).all():
        raise InvalidInput(f"c_start must be (2,) or (2, 3) finite [m, m/s, m/s^2], got shape {c.shape}")
    return c


def _key(phases, height: HeightProfile, foot_length, foot_width, margin, c_start, c_end, h, zmp_inward, w_jerk, w_zmp):
    return (
        tuple(phases),
        height.times.tobytes(),
        height.heights.tobytes(),
        np.asarray(c_start, dtype=float).tobytes(),
        *(float(v) for v in (foot_length, foot_width, margin, c_end[0], c_end[1])),
        *(float(v) for v in (h, zmp_inward, w_jerk, w_zmp)),
    )


def _structure(phases, height, foot_length, foot_width, margin, c_start, c_end, h, zmp_inward, w_jerk, w_zmp):
    # Knots: every phase boundary, each phase cut into equal intervals of at most h.
    knots = [0.0]
    for ph in phases:
        n_k = max(1, math.ceil(ph.duration / h - 1e-9))
        knots.extend(ph.t0 + ph.duration * np.arange(1, n_k + 1) / n_k)
    tk = np.array(knots)
    hs = np.diff(tk)
    N = len(hs)
    # The polygon of each constrained instant (knots and interval middles). A knot on a boundary takes the
    # single-support polygon, so the ZMP is already inside the stance sole at lift-off and still at touchdown.
    polygons = [support_polygon(p, foot_length, foot_width, margin) for p in phases]
    t_all = np.concatenate([tk, tk[:-1] + hs / 2])
    # The phase of each instant: the first single support containing it, else the first phase containing it.
    t0s, t1s = np.array([p.t0 for p in phases]), np.array([p.t1 for p in phases])
    inside = (t0s[None, :] - 1e-9 <= t_all[:, None]) & (t_all[:, None] <= t1s[None, :] + 1e-9)
    single = inside & np.array([p.kind != "double" for p in phases])[None, :]
    phase_of = np.where(single.any(axis=1), single.argmax(axis=1), inside.argmax(axis=1))
    refs = np.array([_reference(p, zmp_inward) for p in phases])[phase_of[: N + 1]]
    # Smooth the reference (a moving average over ~0.2 s) so the cost does not ask for ZMP jumps.
    width = max(1, round(0.1 / h))
    kernel = np.ones(2 * width + 1) / (2 * width + 1)
    padded = np.pad(refs, ((width, width), (0, 0)), mode="edge")
    refs = np.column_stack([np.convolve(padded[:, i], kernel, mode="valid") for i in range(2)])
    Sx_all, Su_all = _response(t_all, tk)
    Sx, Su = Sx_all[: N + 1], Su_all[: N + 1]
    s0 = tuple(_start_state(c_start))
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
    ZtZ = w_zmp * Zu[:nk].T @ Zu[:nk]
    P[:N, :N] += ZtZ
    P[N:, N:] += ZtZ
    # The half-planes of every instant, stacked: a . p <= b with p = Zx s0 + Zu u (+ the offset).
    normals = [polygons[i][0] for i in phase_of]
    bounds = [polygons[i][1] for i in phase_of]
    instants = [np.full(len(polygons[i][1]), k) for k, i in enumerate(phase_of)]
    normal, bound, instant = np.vstack(normals), np.concatenate(bounds), np.concatenate(instants)
    G = np.empty((len(bound), n))
    np.multiply(normal[:, :1], Zu[instant], out=G[:, :N])
    np.multiply(normal[:, 1:], Zu[instant], out=G[:, N:])
    h_base = bound - normal[:, 0] * Zx[0][instant] - normal[:, 1] * Zx[1][instant]
    A_eq, b_eq = np.zeros((6, n)), np.empty(6)
    for i in range(2):
        for j, target in enumerate((c_end[i], 0.0, 0.0)):
            A_eq[3 * i + j, i * N : (i + 1) * N] = Su[N, j]
            b_eq[3 * i + j] = target - Sx[N, j] @ s0[i]
    r_base = tuple(Zx[i][:nk] - refs[:, i] for i in range(2))
    L = cholesky(P, lower=True, check_finite=False)
    A_t = solve_triangular(L, A_eq.T, lower=True, check_finite=False).T
    return _Structure(
        tk, t_all, Sx, Su, height, s0, Zu[:nk].copy(), r_base, P, G, h_base, normal, instant, A_eq, b_eq,
        L, A_t, np.eye(n),
    )  # fmt: skip


def _solve_screened(st: _Structure, q: np.ndarray, h: np.ndarray, working: np.ndarray | None):
    """The plan's QP solved on a working set of its half-planes: solve with the set, add every half-plane the
    solution violates, repeat. The QP is strictly convex (the jerk weight), so a reduced solution that
    satisfies every half-plane is the full QP's unique solution (the reduced QP is a relaxation of it).

    Each reduced QP is solved in the variable ``y = L^T x`` (``P = L L^T``, factorised once per structure):
    ``min |y|^2 / 2 + (L^-1 q)^T y`` under the same constraints, so DAQP skips its own dense factorisation
    of ``P``. Without a working set, the first one is the half-planes the equality-constrained minimiser
    violates (none: that minimiser is the solution).

    Returns (solution, the half-planes active at it). Raises :class:`SolverFailed` when a reduced QP (and so
    the full one) is infeasible.
    """
    L = st.L
    qt = solve_triangular(L, q, lower=True, check_finite=False)
    work = np.zeros(len(h), bool)
    if working is None:
        At = st.A_t
        mu = np.linalg.solve(At @ At.T, -(At @ qt) - st.b)
        x = solve_triangular(L, -qt - At.T @ mu, lower=True, trans="T", check_finite=False)
        slack = st.G @ x - h
        if not (slack > SCREEN_TOL).any():
            eq = float(np.abs(scaled_residual(st.A, x, st.b)).max())
            if not eq <= FEASIBILITY_TOL:
                raise SolverFailed(
                    f"the CoM plan's equality constraints are violated by {eq:.3g} (relative to each row)", "equality"
                )
            return x, np.flatnonzero(slack >= -SCREEN_TOL)
        work |= slack > SCREEN_TOL
    else:
        work[working] = True
    # Each row of this QP sums every jerk of the plan (|row| . |x| of 30-70 on the shipped walks), and DAQP
    # accepts a primal violation of 1e-6 itself (its default primal_tol), so an absolute 1e-6 check sat on
    # the solver's own edge (it refused a 4 cm, 20 deg arc over 1.7e-6 m). The check is relative to each
    # row's magnitude; the walk checker then checks the walk itself, in metres.
    backend = make_backend("daqp_direct", scaled=True)
    for _ in range(SCREEN_ROUNDS):
        idx = np.flatnonzero(work)
        if len(idx):
            Gt = solve_triangular(L, st.G[idx].T, lower=True, check_finite=False).T
            problem = QPProblem(st.eye, qt, G=Gt, h=h[idx], A=st.A_t, b=st.b)
        else:
            problem = QPProblem(st.eye, qt, A=st.A_t, b=st.b)
        y = backend.solve(problem).x
        x = solve_triangular(L, y, lower=True, trans="T", check_finite=False)
        slack = st.G @ x - h
        violated = slack > SCREEN_TOL
        if not violated.any():
            return x, np.flatnonzero(slack >= -SCREEN_TOL)
        work |= violated
    # Not settled (never seen): the full QP.
    return backend.solve(QPProblem(st.P, q, G=st.G, h=h, A=st.A, b=st.b)).x, None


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
    ``c_start``: the start CoM (2,) [m] at rest, or the start state (2, 3) per axis (c, c', c'') [m, m/s,
    m/s^2] (a receding-horizon replan from a moving CoM: :mod:`poppy_ctrl.walking.engine`).
    ``zmp_offset``: a callable t -> (m, 2) offset added to the pendulum ZMP in the constraints and the cost.
    Raises :class:`TrajectoryInfeasible` (requirement ``"zmp"``) when no CoM motion keeps the ZMP inside.

    The QP's offset-free part is kept from the previous call with the same arguments (the generator's
    correction pass changes the offset only), and the QP is solved on a working set of its half-planes
    (:func:`_solve_screened`, warm-started from the previous call's active ones): the same unique solution.
    """
    height = z if isinstance(z, HeightProfile) else HeightProfile.constant(z)
    args = (phases, height, foot_length, foot_width, margin, c_start, c_end, h, zmp_inward, w_jerk, w_zmp)
    with _one_blas_thread():
        return _plan(args, height, margin, w_zmp, zmp_offset)


def _plan(args, height, margin, w_zmp, zmp_offset) -> ComPlan:
    key = _key(*args)
    entry = _LAST[0]
    if entry is not None and entry[0] == key:
        _, st, working = entry
    else:
        st, working = _structure(*args), None
    N = len(st.tk) - 1
    nk = N + 1
    q = np.empty(2 * N)
    h_in = st.h_base
    off = None if zmp_offset is None else np.asarray(zmp_offset(st.t_all), dtype=float)
    for i in range(2):
        r = st.r_base[i] if off is None else st.r_base[i] + off[:nk, i]
        q[i * N : (i + 1) * N] = w_zmp * st.Zu_cost.T @ r
    if off is not None:
        h_in = h_in - st.normal[:, 0] * off[st.instant, 0] - st.normal[:, 1] * off[st.instant, 1]
    try:
        x, active = _solve_screened(st, q, h_in, working)
    except SolverFailed as e:
        raise TrajectoryInfeasible(
            f"no CoM motion keeps the ZMP {margin * 1000:.0f} mm inside the support polygons at height "
            f"{float(height.heights.min()):.3f}-{float(height.heights.max()):.3f} m "
            f"({e}): lengthen the phases or reduce the margin",
            status=e.status,
            requirement="zmp",
        ) from e
    _LAST[0] = (key, st, active)
    u = x.reshape(2, N).T
    states = np.empty((N + 1, 2, 3))
    for i in range(2):
        states[:, i, :] = st.Sx @ st.s0[i] + st.Su @ u[:, i]
    return ComPlan(st.tk.copy(), height, states, u)  # a copy: the structure is cached
