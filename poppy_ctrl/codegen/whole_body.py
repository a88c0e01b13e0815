"""The whole-body Gauss-Newton iteration of the walk tracker and the control tick as one CasADi function.

Built here, in the code-generation package (CasADi stays in its adapters), and used by
:class:`~poppy_ctrl.walking.tracker.WholeBodyTracker` (through :mod:`poppy_ctrl.walking.tick_function`, which
re-exports these names) and by :class:`~poppy_ctrl.control.qp_stepper.QPStepper` (its compiled tick).

One iteration of :class:`~poppy_ctrl.walking.tracker.WholeBodyTracker` (its dedicated path) takes a dozen
Pinocchio and NumPy calls from Python: the joint Jacobians, three frame Jacobians, ``log3``/``Jlog3`` three
times, the CoM Jacobian, the normal equations, a Cholesky solve and the integration. Their arithmetic is a
few tens of microseconds; the rest of a ~0.15 ms iteration is Python's call overhead. Here the same iteration
is one expression graph, built from the Pinocchio model (nothing specific to Poppy but the frame names the
tracker uses), and evaluated by one call:

    (q, p) -> (q_next, dq, inside, H, g)

* ``q`` (nq,): the configuration (free-flyer root first: position, unit quaternion x, y, z, w; then the
  revolute joints); ``p``: the tick's parameters as :class:`Layout` lays them out (target poses, CoM,
  posture, the rows' square-root weights, the box ``lo <= q_j <= hi``).
* ``H``, ``g``: the normal equations ``H = J^T W J + damping``, ``g = J^T W r`` in the tangent space at
  ``q`` (root twist in the root's frame, as Pinocchio's ``integrate`` takes it); ``dq = -H^-1 g`` by a
  Cholesky factorisation written out in the graph.
* ``inside``: 1 when ``dq`` keeps the joints inside the box (then ``dq`` is the box QP's unique solution,
  the QP being strictly convex), every output is finite and no orientation error is near pi (where ``log3``
  needs Pinocchio's special case); else 0 and the caller solves the QP on ``H``, ``g`` instead.
* ``q_next``: ``q`` integrated by ``dq`` (root: ``M exp6(v, w)``, the quaternion renormalised), the joints
  clipped to the box.

Where the control tick's ``dq`` leaves the box, the stepper calls a second function,
:func:`build_box_step_function`: a few active-set passes on the box QP (:func:`_box_active_set`), whose result,
when it meets the KKT conditions, is that QP's minimiser (else the stepper's QP backend solves it).

Kinematics: each joint's placement is its parent's times ``model.jointPlacements[j]`` times its motion;
Jacobians are the geometric ones (a revolute joint's world axis ``a`` moves a point ``p`` at
``a x (p - o)``; the root's twist ``(v, w)`` at ``R v + (R w) x (p - p_root)``); the CoM is the mass-weighted
mean of the joints' inertia centres. Rows and residuals are exactly the dedicated path's (sole position rows
in the sole's axes with the residual ``R^T (p - p_target)``; orientation rows ``Jlog3(Y) J_local,angular``
with the residual ``log3(Y)``, ``Y = R_target^T R``). Tests check every output against that path.

Evaluation: the function is generated as C (CasADi's code generator), compiled once with the system's C
compiler and cached on disk (:mod:`poppy_ctrl.codegen`); without a compiler, CasADi's virtual machine
evaluates the same graph (the same results, slower).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from poppy_ctrl import codegen
from poppy_ctrl.exceptions import ModelLoadError

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
SMALL_ANGLE = 1e-2  # [rad] below it the series of (x - sin x)/x^3 and of Jlog3's coefficient are used
NEAR_PI = math.pi - 1e-3  # [rad] an orientation error this large is left to Pinocchio's log3


@dataclass(frozen=True)
class Layout:
    """Offsets of the packed parameter vector ``p`` (rotations column by column)."""

    nj: int

    @property
    def size(self) -> int:
        return 54 + 3 * self.nj

    def slices(self) -> dict[str, slice]:
        nj, k, out = self.nj, 0, {}
        for name, n in (("R_l", 9), ("p_l", 3), ("R_r", 9), ("p_r", 3), ("R_pelvis", 9), ("com", 3),
                        ("posture", nj), ("sw", 18), ("lo", nj), ("hi", nj)):  # fmt: skip
            out[name] = slice(k, k + n)
            k += n
        return out


def _joint_axis(model, j: int) -> np.ndarray:
    jm = model.joints[j]
    short = jm.shortname()
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return np.array(_AXES[short[-1]])
    if short == "JointModelRevoluteUnaligned":
        axis = np.asarray(jm.extract().axis, dtype=float)
        return axis / np.linalg.norm(axis)
    raise ModelLoadError(
        f'joint "{model.names[j]}" has type {short}; the compiled tracker step supports a free-flyer root '
        "and RX/RY/RZ/RevoluteUnaligned joints"
    )


def _skew(a):
    return ca.vertcat(ca.horzcat(0, -a[2], a[1]), ca.horzcat(a[2], 0, -a[0]), ca.horzcat(-a[1], a[0], 0))


def _rodrigues(axis: np.ndarray, angle):
    K = ca.DM([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1.0 - ca.cos(angle)) * (K @ K)


def _quat_matrix(x, y, z, w):
    return ca.vertcat(
        ca.horzcat(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        ca.horzcat(2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        ca.horzcat(2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    )


def _log3(Y):
    """(log3(Y) (3,), its angle, Jlog3(Y) (3, 3)) for a rotation ``Y`` away from pi (see NEAR_PI)."""
    axial = 0.5 * ca.vertcat(Y[2, 1] - Y[1, 2], Y[0, 2] - Y[2, 0], Y[1, 0] - Y[0, 1])  # sin(theta) * axis
    s = ca.norm_2(axial)
    c = 0.5 * (Y[0, 0] + Y[1, 1] + Y[2, 2] - 1.0)
    theta = ca.atan2(s, c)
    r = ca.if_else(s > 0, theta / ca.fmax(s, 1e-300), 1.0) * axial
    t2 = theta * theta
    # Jlog3 = I + [r]x / 2 + k [r]x^2,  k = 1/theta^2 - (1 + cos theta) / (2 theta sin theta)
    k_series = 1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    ts = ca.fmax(theta, SMALL_ANGLE)
    k_direct = 1.0 / (ts * ts) - (1.0 + ca.cos(ts)) / (2.0 * ts * ca.sin(ts))
    k = ca.if_else(theta < SMALL_ANGLE, k_series, k_direct)
    S = _skew(r)
    return r, theta, ca.DM.eye(3) + 0.5 * S + k * (S @ S)


class _Kinematics:
    """Symbolic placements of every joint of a free-flyer model, and the geometric Jacobian of points."""

    def __init__(self, model, q):
        if model.joints[1].shortname() != "JointModelFreeFlyer" or any(
            model.parents[j] == 0 for j in range(2, model.njoints)
        ):
            raise ModelLoadError("the compiled tracker step needs one free-flyer root with every joint below it")
        self.model = model
        self.nv = model.nv
        self.R = [ca.DM.eye(3)] * model.njoints
        self.o = [ca.DM.zeros(3)] * model.njoints
        self.axis_world = [None] * model.njoints  # revolute joints: the axis in the world
        self.ancestors: list[list[int]] = [[] for _ in range(model.njoints)]
        for j in range(1, model.njoints):
            parent = model.parents[j]
            M = model.jointPlacements[j]
            R_pj, p_pj = ca.DM(np.asarray(M.rotation)), ca.DM(np.asarray(M.translation))
            R0, o0 = self.R[parent], self.o[parent]
            R, o = R0 @ R_pj, o0 + R0 @ p_pj
            if j == 1:
                iq = model.joints[1].idx_q
                pos = q[iq : iq + 3]
                R, o = R @ _quat_matrix(q[iq + 3], q[iq + 4], q[iq + 5], q[iq + 6]), o + R @ pos
            else:
                axis = _joint_axis(model, j)
                self.axis_world[j] = R @ ca.DM(axis)
                R = R @ _rodrigues(axis, q[model.joints[j].idx_q])
            self.R[j], self.o[j] = R, o
            self.ancestors[j] = [*self.ancestors[parent], j]

    def point_jacobian(self, joint: int, p):
        """d p / d v (3, nv) for a point ``p`` (world) attached to ``joint``."""
        m = self.model
        J = ca.SX.zeros(3, self.nv)
        for k in self.ancestors[joint]:
            iv = m.joints[k].idx_v
            if k == 1:
                R_b, p_b = self.R[1], self.o[1]
                J[:, iv : iv + 3] = R_b
                J[:, iv + 3 : iv + 6] = -_skew(p - p_b) @ R_b
            else:
                J[:, iv] = ca.cross(self.axis_world[k], p - self.o[k])
        return J

    def angular_jacobian(self, joint: int):
        """d omega / d v (3, nv), omega the world angular velocity of ``joint``'s body."""
        m = self.model
        J = ca.SX.zeros(3, self.nv)
        for k in self.ancestors[joint]:
            iv = m.joints[k].idx_v
            if k == 1:
                J[:, iv + 3 : iv + 6] = self.R[1]
            else:
                J[:, iv] = self.axis_world[k]
        return J

    def frame(self, fid: int):
        """(R, p) of a frame in the world."""
        fr = self.model.frames[fid]
        j = fr.parentJoint
        R = self.R[j] @ ca.DM(np.asarray(fr.placement.rotation))
        p = self.o[j] + self.R[j] @ ca.DM(np.asarray(fr.placement.translation))
        return R, p

    def com(self):
        """(c (3,), dc/dv (3, nv)): the mass-weighted mean of the joints' inertia centres."""
        m = self.model
        total = sum(float(m.inertias[j].mass) for j in range(m.njoints))
        c, J = ca.DM.zeros(3), ca.SX.zeros(3, self.nv)
        for j in range(m.njoints):
            mass = float(m.inertias[j].mass)
            if mass == 0.0:
                continue
            cj = self.o[j] + self.R[j] @ ca.DM(np.asarray(m.inertias[j].lever))
            c = c + (mass / total) * cj
            if j > 0:
                J = J + (mass / total) * self.point_jacobian(j, cj)
        return c, J


def _integrate(model, q, dq, lo, hi):
    """Pinocchio's integrate for a free-flyer root and revolute joints, the joints clipped to [lo, hi]."""
    iq, iv = model.joints[1].idx_q, model.joints[1].idx_v
    v, w = dq[iv : iv + 3], dq[iv + 3 : iv + 6]
    x, y, z, qw = q[iq + 3], q[iq + 4], q[iq + 5], q[iq + 6]
    R = _quat_matrix(x, y, z, qw)
    theta = ca.norm_2(w)
    ts = ca.fmax(theta, 1e-300)
    half = ca.sin(0.5 * ts) / ts  # the quaternion of exp3(w): (half * w, cos(theta / 2))
    a = 2.0 * half * half  # (1 - cos theta) / theta^2
    t2 = theta * theta
    b = ca.if_else(theta < SMALL_ANGLE, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0, (ts - ca.sin(ts)) / (ts * ts * ts))
    S = _skew(w)
    pos = q[iq : iq + 3] + R @ ((ca.DM.eye(3) + a * S + b * (S @ S)) @ v)
    e = half * w
    ew = ca.cos(0.5 * theta)
    qv = ca.vertcat(x, y, z)
    quat_v = qw * e + ew * qv + ca.cross(qv, e)
    quat_w = qw * ew - ca.dot(qv, e)
    quat = ca.vertcat(quat_v, quat_w)
    quat = quat / ca.norm_2(quat)
    joints = q[iq + 7 :] + dq[iv + 6 :]
    joints = ca.fmin(ca.fmax(joints, lo), hi)
    return ca.vertcat(pos, quat, joints)


def _tick_graph(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float):
    """(q, p, [q_next, dq, inside, H, g], the three orientation errors' angles) of the iteration."""
    nq, nv = model.nq, model.nv
    nj = nv - 6
    if nq != nv + 1 or len(sqrt_posture) != nj:
        raise ModelLoadError(f"expected a free-flyer root and {nj} revolute joints (nq = nv + 1)")
    lay = Layout(nj).slices()
    q = ca.SX.sym("q", nq)
    p = ca.SX.sym("p", Layout(nj).size)

    def mat(name):
        return ca.reshape(p[lay[name]], 3, 3)  # packed column by column

    kin = _Kinematics(model, q)
    rows, res, thetas = [], [], []
    for fid, (Rn, pn) in zip(sole_fids, (("R_l", "p_l"), ("R_r", "p_r")), strict=True):
        joint = model.frames[fid].parentJoint
        R, pos = kin.frame(fid)
        J_lin = R.T @ kin.point_jacobian(joint, pos)
        J_ang = R.T @ kin.angular_jacobian(joint)
        r, theta, Jlog = _log3(mat(Rn).T @ R)
        rows += [J_lin, Jlog @ J_ang]
        res += [R.T @ (pos - p[lay[pn]]), r]
        thetas.append(theta)
    R, _ = kin.frame(pelvis_fid)
    r, theta, Jlog = _log3(mat("R_pelvis").T @ R)
    rows.append(Jlog @ (R.T @ kin.angular_jacobian(model.frames[pelvis_fid].parentJoint)))
    res.append(r)
    thetas.append(theta)
    c, Jc = kin.com()
    rows.append(Jc)
    res.append(c - p[lay["com"]])
    sw = p[lay["sw"]]
    A = ca.vertcat(*rows) * ca.repmat(sw, 1, nv)
    b = ca.vertcat(*res) * sw
    qj = q[7:]
    r_post = ca.DM(sqrt_posture) * (qj - p[lay["posture"]])
    w_post = ca.DM(sqrt_posture**2)
    H = A.T @ A + damping * ca.DM.eye(nv)
    H[6:, 6:] = H[6:, 6:] + ca.diag(w_post)
    g = A.T @ b
    g[6:] = g[6:] + ca.DM(sqrt_posture) * r_post
    H = ca.triu(H) + ca.triu(H, False).T  # symmetric by construction (only the upper half computed)
    dq = -codegen.cholesky_solve(H, g)
    lo, hi = p[lay["lo"]], p[lay["hi"]]
    lb, ub = ca.fmin(lo - qj, 0.0), ca.fmax(hi - qj, 0.0)
    dqj = dq[6:]
    inside = 1
    for i in range(nj):
        inside = ca.logic_and(inside, ca.logic_and(dqj[i] >= lb[i], dqj[i] <= ub[i]))  # NaN: false
    for theta in thetas:
        inside = ca.logic_and(inside, theta < NEAR_PI)
    q_next = _integrate(model, q, dq, lo, hi)
    return q, p, [q_next, dq, inside, H, g], thetas


def build_tick_function(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float) -> ca.Function:
    """The Gauss-Newton iteration ``(q, p) -> (q_next, dq, inside, H, g)`` (see the module docstring)."""
    q, p, outputs, _ = _tick_graph(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    outputs = [ca.densify(x) for x in outputs]  # the callers read dense buffers
    return ca.Function("poppy_tracker_step", [q, p], outputs, ["q", "p"], ["q_next", "dq", "inside", "H", "g"])


def _box_active_set(H, g, dq, lb, ub, passes: int):
    """``passes`` primal active-set passes on the box QP ``min 1/2 x^T H x + g^T x``, ``lb <= x[6:] <= ub`` (the
    free-flyer's six coordinates unbounded), from the unconstrained minimiser ``dq``: each pass releases the active
    bounds whose multiplier has the wrong sign, adds the joints its iterate puts outside the box (fixed at the
    bound they cross) and solves for the free coordinates (one Cholesky of ``H`` with the active rows and columns
    replaced by the identity). Returns
    ``(x, ok)``: ``ok`` is 1 when ``x`` satisfies the KKT conditions (every free joint inside the box, every active
    bound's multiplier of the right sign), which make it the QP's unique minimiser; else the caller solves it."""
    nv = H.shape[0]
    nj = nv - 6
    x = dq
    a_lo, a_hi = ca.DM.zeros(nj), ca.DM.zeros(nj)
    for k in range(passes):
        xj = x[6:]
        if k:  # an active bound whose multiplier has the wrong sign is released
            gj = (H @ x + g)[6:]
            a_lo, a_hi = a_lo * (gj >= 0), a_hi * (gj <= 0)
        a_lo = ca.fmax(a_lo, xj < lb)  # a joint beyond a bound is fixed at it
        a_hi = ca.fmax(a_hi, xj > ub)
        act = ca.vertcat(ca.DM.zeros(6), a_lo + a_hi)
        free = 1 - act
        fixed = ca.vertcat(ca.DM.zeros(6), a_lo * lb + a_hi * ub)  # the active joints' values
        M = H * (free @ free.T) + ca.diag(act)  # symmetric positive definite: H's free block, identity elsewhere
        x = codegen.cholesky_solve(M, free * (-g - H @ fixed) + fixed)
    grad = H @ x + g  # the multipliers of the active bounds
    xj, gj = x[6:], grad[6:]
    ok = 1
    for i in range(nj):
        inside = ca.logic_and(xj[i] >= lb[i], xj[i] <= ub[i])  # NaN: false
        sign = ca.if_else(a_lo[i], gj[i] >= 0, ca.if_else(a_hi[i], gj[i] <= 0, 1))
        ok = ca.logic_and(ok, ca.logic_and(inside, sign))
    return x, ok


BOX_PASSES = 3  # active-set passes of the control tick's box step (then the caller's QP backend)


def build_step_function(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float) -> ca.Function:
    """The control tick's function ``(q, p) -> (q_next, dq, inside, H, g, regular)``: the iteration of
    :func:`build_tick_function` and ``regular``, 1 when no orientation error is near pi (then ``H``, ``g`` are
    the normal equations even where ``inside`` is 0: the caller may solve the box QP on them), else 0."""
    q, p, outputs, thetas = _tick_graph(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    regular = 1
    for theta in thetas:
        regular = ca.logic_and(regular, theta < NEAR_PI)
    outputs = [ca.densify(x) for x in (*outputs, regular)]
    names = ["q_next", "dq", "inside", "H", "g", "regular"]
    return ca.Function("poppy_lower_body_step", [q, p], outputs, ["q", "p"], names)


def build_box_step_function(model, passes: int = BOX_PASSES) -> ca.Function:
    """The control tick's box step ``(q, H, g, dq, lo, hi) -> (q_next, x, ok)`` for a tick whose Gauss-Newton step
    ``dq`` leaves the box ``lo <= q_j + x_j <= hi`` (a separate function: SX evaluates both sides of a
    conditional, and most ticks do not need it): :func:`_box_active_set`'s ``passes`` passes on the box QP of the
    normal equations ``H`` (nv, nv, column by column), ``g``; ``ok`` 1 when ``x`` meets its KKT conditions (it is
    then the QP's unique minimiser), ``q_next`` its integration (the joints clipped to the box)."""
    nq, nv = model.nq, model.nv
    if nq != nv + 1:
        raise ModelLoadError("expected a free-flyer root and revolute joints (nq = nv + 1)")
    nj = nv - 6
    q, H, g, dq = ca.SX.sym("q", nq), ca.SX.sym("H", nv, nv), ca.SX.sym("g", nv), ca.SX.sym("dq", nv)
    lo, hi = ca.SX.sym("lo", nj), ca.SX.sym("hi", nj)
    qj = q[7:]
    x, ok = _box_active_set(H, g, dq, ca.fmin(lo - qj, 0.0), ca.fmax(hi - qj, 0.0), passes)
    outputs = [ca.densify(v) for v in (_integrate(model, q, x, lo, hi), x, ok)]
    return ca.Function("poppy_box_step", [q, H, g, dq, lo, hi], outputs, ["q", "H", "g", "dq", "lo", "hi"],
                       ["q_next", "x", "ok"])  # fmt: skip


def model_fingerprint(model, frame_ids) -> str:
    """A digest of everything of ``model`` the step's graph depends on (joints, placements, inertias, frames)."""
    h = hashlib.sha256()
    for j in range(model.njoints):
        jm, M, inertia = model.joints[j], model.jointPlacements[j], model.inertias[j]
        h.update(f"{model.names[j]}|{jm.shortname()}|{model.parents[j]}|{jm.idx_q}|{jm.idx_v}|".encode())
        if jm.shortname() == "JointModelRevoluteUnaligned":
            h.update(np.asarray(jm.extract().axis, dtype=float).tobytes())
        for a in (M.rotation, M.translation, [inertia.mass], inertia.lever):
            h.update(np.asarray(a, dtype=float).tobytes())
    for fid in frame_ids:
        fr = model.frames[fid]
        h.update(f"{fr.name}|{fr.parentJoint}|".encode())
        h.update(np.asarray(fr.placement.homogeneous, dtype=float).tobytes())
    return h.hexdigest()


def _key(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float) -> str:
    return "|".join([
        hashlib.sha256(Path(__file__).read_bytes()).hexdigest(),  # this module's code
        model_fingerprint(model, [*sole_fids, pelvis_fid]),
        np.asarray(sqrt_posture, dtype=float).tobytes().hex(),
        repr(float(damping)),
    ])  # fmt: skip


def tracker_step(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float) -> ca.Function:
    """:func:`build_tick_function`'s function, compiled when possible (:func:`poppy_ctrl.codegen.compiled`)."""
    key = _key(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    return codegen.compiled(
        "poppy_tracker_step", key, lambda: build_tick_function(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    )


def box_step(model) -> ca.Function:
    """:func:`build_box_step_function`'s function, compiled when possible (:func:`poppy_ctrl.codegen.compiled`)."""
    key = "|".join([hashlib.sha256(Path(__file__).read_bytes()).hexdigest(), model_fingerprint(model, []),
                    repr(BOX_PASSES)])  # fmt: skip
    return codegen.compiled("poppy_box_step", key, lambda: build_box_step_function(model))


def lower_body_step(model, sole_fids, pelvis_fid, sqrt_posture: np.ndarray, damping: float) -> ca.Function:
    """:func:`build_step_function`'s function, compiled when possible (:func:`poppy_ctrl.codegen.compiled`)."""
    key = _key(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    return codegen.compiled(
        "poppy_lower_body_step", key, lambda: build_step_function(model, sole_fids, pelvis_fid, sqrt_posture, damping)
    )
