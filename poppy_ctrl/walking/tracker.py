"""Whole-body tracking of a walk, one control tick at a time: a converged IK per tick on the floating base.

Each tick solves, from the previous tick's configuration ``q_prev``, the position-level IK

    minimize  sum of weighted task residuals^2   over q
    subject to  joint limits,   |q_j - q_prev_j| <= v_max dt   (the motors' speeds over one tick)

by Gauss-Newton steps (each a QP in the tangent displacement, the project's IK builder and a QP backend)
until the step is below ``step_tol``, at most ``max_iterations`` (2 by default: from the previous tick's
configuration two steps leave the stance soles within ~5 um, as eight do). Tasks: both soles' poses (as
stiff for a swinging sole as for a contact: a weight switch at lift-off kicks the ZMP), the CoM, the pelvis
orientation (yaw and pitch; roll left free so the stance hip can roll the pelvis), and a weak posture. The
targets are exactly reachable, so the stiff soles stay where they are to a few micrometres; the
independent checker measures the slip on the written trajectory.

Two implementations of one step, the same QP: with the default backend (``"daqp_direct"``) a dedicated path
forms the Gauss-Newton normal equations directly (the posture task as constant rows, the damping on the
diagonal) and takes the unconstrained step from a Cholesky factorisation, which is the QP's unique solution
whenever it stays inside the box (the QP is strictly convex, the damping): the one DAQP returns too (a dual
active-set method that starts from the unconstrained minimiser and stops at once when it is feasible;
Arnström, Bemporad and Axehill, IEEE TAC 2022). The iteration is one call of a CasADi function compiled to C
(:mod:`poppy_ctrl.walking.tick_function`: kinematics, Jacobians, normal equations, Cholesky and integration
in one graph); a tick it cannot take (the box binds, never on the shipped walks; an orientation error near
pi) is taken by the same iteration from Pinocchio's kinematics and, when the box binds, DAQP.
:meth:`WholeBodyTracker.track` runs consecutive ticks with their targets checked and packed at once. Any
other backend, or ``fast=False``, takes the generic path (the project's IK task objects and builder); the
paths agree to rounding (measured: 5e-8 rad per tick at most, the normal equations weighing the soles 1e6
against the posture's 1e-2; whole shipped walks within 2e-9 rad of the Pinocchio-only dedicated path).

Why the torso joint: with both soles flat the legs and the pelvis form a locked linkage (no lateral CoM
motion at all); the CoM shifts sideways by rolling the upper body on ``abs_x``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from poppy_ctrl.exceptions import InvalidInput, SolverFailed
from poppy_ctrl.ik.qp import IKProblemBuilder
from poppy_ctrl.ik.tasks import ComTask, FloatingState, FramePoseTask, OrientationTask, PostureTask
from poppy_ctrl.ik.tasks.frame_pose_task import check_pose
from poppy_ctrl.ik.tasks.task import check_rotation, check_vector
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.qp import make_backend
from poppy_ctrl.walking import tick_function

FEET = ("l_sole", "r_sole")


@dataclass(frozen=True)
class TrackerWeights:
    """Soft-task weights ([cost] / [residual unit]^2)."""

    contact: float = 1e6  # sole in contact, position and orientation
    swing_position: float = 1e6
    swing_orientation: float = 1e6
    com_xy: float = 1e3
    com_z: float = 1e2
    pelvis: tuple[float, float, float] = (1e-2, 1.0, 1.0)  # roll, pitch, yaw (pelvis axes)
    posture: float = 1e-2
    damping: float = 1e-6


@dataclass(frozen=True)
class TickTargets:
    """World-frame targets of one tick: sole poses (4, 4), which soles are in contact, CoM (3,), pelvis
    orientation (3, 3), and optionally the posture task's joint reference (n_joints,) [rad] (``None``: the
    tracker's own)."""

    left_sole: np.ndarray
    right_sole: np.ndarray
    contact: tuple[bool, bool]
    com: np.ndarray
    pelvis_rotation: np.ndarray
    posture: np.ndarray | None = None


def track_by_steps(tracker, q0: np.ndarray, ticks: Sequence[TickTargets], speed_limited: bool = True) -> np.ndarray:
    """``tracker.step`` tick after tick from ``q0``: the configurations (n, nq)."""
    qs = np.empty((len(ticks), len(q0)))
    q = q0
    for i, tk in enumerate(ticks):
        q = qs[i] = tracker.step(q, tk, speed_limited)
    return qs


def settle_by_steps(tracker, q0: np.ndarray, targets: TickTargets, iterations: int = 200) -> np.ndarray:
    """``tracker.step`` on the same ``targets`` without speed limits from ``q0`` until no coordinate moves
    more than 1e-10 [m or rad] or ``iterations`` steps: the converged pose (nq,)."""
    q = q0.copy()
    for _ in range(iterations):
        q_next = tracker.step(q, targets, speed_limited=False)
        moved = float(np.abs(q_next - q).max())
        q = q_next
        if moved < 1e-10:
            break
    return q


def _stack(ticks: Sequence[TickTargets], posture_ref: np.ndarray) -> dict[str, np.ndarray]:
    """The ticks' targets as arrays: "l", "r" (n, 4, 4), "pelvis" (n, 3, 3), "com" (n, 3), "posture" (n, nj),
    "contact" (n, 2) bool."""
    return {
        "l": np.array([tk.left_sole for tk in ticks], dtype=float),
        "r": np.array([tk.right_sole for tk in ticks], dtype=float),
        "pelvis": np.array([tk.pelvis_rotation for tk in ticks], dtype=float),
        "com": np.array([tk.com for tk in ticks], dtype=float),
        "posture": np.array([posture_ref if tk.posture is None else tk.posture for tk in ticks], dtype=float),
        "contact": np.array([tk.contact for tk in ticks], dtype=bool),
    }


def _rotations_valid(R: np.ndarray) -> bool:
    """Whether every (3, 3) block is a rotation to 1e-6 (the one-tick check's test, is_rotation)."""
    E = np.abs(R @ R.transpose(0, 2, 1) - np.eye(3))
    return bool((E <= 1e-6).all() and (np.abs(np.linalg.det(R) - 1.0) <= 1e-6).all())


def _stack_is_valid(st: dict[str, np.ndarray], n: int, nj: int) -> bool:
    shapes = {"l": (n, 4, 4), "r": (n, 4, 4), "pelvis": (n, 3, 3), "com": (n, 3), "posture": (n, nj), "contact": (n, 2)}
    if any(st[k].shape != shape for k, shape in shapes.items()):
        return False
    last = np.array([0.0, 0.0, 0.0, 1.0])
    for T in (st["l"], st["r"]):
        if not ((T[:, 3] == last).all() and np.isfinite(T[:, :3, 3]).all() and _rotations_valid(T[:, :3, :3])):
            return False
    return bool(_rotations_valid(st["pelvis"]) and np.isfinite(st["com"]).all() and np.isfinite(st["posture"]).all())


class WholeBodyTracker:
    """Converged IK per control tick for a floating-base model with ``l_sole``, ``r_sole`` and ``pelvis``.

    Args:
        robot: floating-base model (the lumped model with ``abs_x``).
        dt: control period [s] (the velocity limits allow ``v_max dt`` per tick).
        posture: joint reference (n_joints,) [rad] the weak posture task pulls to.
        weights: task weights.
        max_iterations: Gauss-Newton steps per tick at most.
        step_tol: stop when the largest tangent step is below this [m or rad].
        backend: QP backend name; ``"daqp_direct"`` (default) allows the dedicated path.
        fast: use the dedicated path when the backend allows it (``False``: the generic IK path, the
            reference the dedicated one is tested against).
    """

    def __init__(
        self,
        robot: RobotModel,
        dt: float,
        posture: np.ndarray,
        weights: TrackerWeights | None = None,
        max_iterations: int = 2,
        step_tol: float = 1e-8,
        backend: str = "daqp_direct",
        fast: bool = True,
    ):
        if not robot.floating:
            raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
        self.robot = robot
        self.dt = float(dt)
        self.w = TrackerWeights() if weights is None else weights
        self.state = FloatingState(robot)
        st = self.state
        self.max_iterations, self.step_tol = max_iterations, step_tol
        self.backend = make_backend(backend)
        self.feet = [FramePoseTask(f, np.eye(4)) for f in FEET]
        self.com = ComTask(np.zeros(3), [self.w.com_xy, self.w.com_xy, self.w.com_z])
        self.pelvis = OrientationTask("pelvis", np.eye(3), self.w.pelvis)
        self.posture_ref = np.asarray(posture, dtype=float)
        self.posture = PostureTask(self.posture_ref, self.w.posture)
        self.tasks = [*self.feet, self.com, self.pelvis, self.posture]
        self.builder = IKProblemBuilder(st.nv, [])
        self.lower, self.upper = st.joint_lower, st.joint_upper
        self.vmax = st.joint_velocity_limit
        self.jq, self.jv = st.joint_q_idx, st.joint_v_idx
        self._contact: list[bool | None] = [None, None]
        self._damping = self.w.damping * np.eye(st.nv)
        self.fast = bool(fast) and backend == "daqp_direct"
        if self.fast:
            self._init_fast()

    # ------------------------------------------------------------------ the dedicated path
    def _init_fast(self) -> None:
        st, w = self.state, self.w
        nv = st.nv
        self._model, self._data = st.model, st.model.createData()
        self._fids = [self.robot.frame_id(f) for f in (*FEET, "pelvis")]
        # Views of the data's frame placements and CoM (fixed storage, updated in place by the calls below).
        d = self._data
        self._R = [d.oMf[f].rotation for f in self._fids]
        self._p = [d.oMf[f].translation for f in self._fids]
        self._c = d.com[0]
        jv, jq = self.jv, self.jq
        if not (np.array_equal(jv, np.arange(jv[0], jv[0] + len(jv))) and np.array_equal(jq, jv + 1)):
            raise InvalidInput(f"robot {self.robot.source!r}: the joints must follow the root in q and v")
        self._jv, self._jq = slice(int(jv[0]), nv), slice(int(jq[0]), st.model.nq)
        nj = len(jv)
        # Task rows: soles (6 each), pelvis (3), CoM (3), unweighted then scaled by sqrt(w) in place; then the
        # posture rows, constant and already scaled (sqrt(w) on the joints' columns).
        self._rows = np.zeros((18 + nj, nv))
        self._res = np.zeros(18 + nj)
        self._rows[18:, self._jv] = np.diag(np.sqrt(self.posture.weight))
        self._sqrt_posture = np.sqrt(self.posture.weight)
        self._rv = [self._rows[a:b] for a, b in ((0, 3), (3, 6), (6, 9), (9, 12), (12, 15), (15, 18), (0, 18))]
        self._ev = [self._res[a:b] for a, b in ((0, 3), (3, 6), (6, 9), (9, 12), (12, 15), (15, 18), (0, 18))]
        self._res_posture = self._res[18:]
        self._H, self._g = np.empty((nv, nv)), np.empty(nv)
        self._diag = np.full(nv, w.damping)
        self._step_max = self.vmax * self.dt
        self._lb_j, self._ub_j = np.empty(len(jv)), np.empty(len(jv))
        # The iteration as one compiled function (tick_function); the Pinocchio iteration below stays for the
        # ticks it leaves (a binding box, an orientation error near pi, a non-finite result). Both read the
        # targets from the packed parameters ``_tick_p`` (views in ``_pv``).
        self._tick = tick_function.tracker_step(st.model, self._fids[:2], self._fids[2], self._sqrt_posture, w.damping)
        self._tick_q = np.empty(st.model.nq)
        self._tick_p = np.zeros(tick_function.Layout(nj).size)
        self._tick_out = (np.empty(st.model.nq), np.empty(nv), np.empty(1), np.empty((nv, nv)), np.empty(nv))
        self._tick_buffer, self._tick_eval = self._tick.buffer()
        self._tick_buffer.set_arg(0, memoryview(self._tick_q))
        self._tick_buffer.set_arg(1, memoryview(self._tick_p))
        for k, out in enumerate(self._tick_out):
            self._tick_buffer.set_res(k, memoryview(out))
        self._pv_slices = tick_function.Layout(nj).slices()
        pv = self._pv = {k: self._tick_p[sl] for k, sl in self._pv_slices.items()}
        # sqrt(w) per task row: soles (position, orientation; set per tick with the contacts), pelvis, CoM.
        self._sw = np.concatenate([np.zeros(12), np.sqrt(self.pelvis.weight), np.sqrt(self.com.weight)])
        self._sw_col = pv["sw"][:, None]  # a view of the packed weights
        # The targets as the Pinocchio iteration reads them: views of the packed parameters.
        self._t_sole_RT = [pv[k].reshape((3, 3), order="F").T for k in ("R_l", "R_r")]
        self._t_sole_p = [pv["p_l"], pv["p_r"]]
        self._t_pelvis_RT = pv["R_pelvis"].reshape((3, 3), order="F").T

    def _set_targets_fast(self, targets: TickTargets) -> None:
        """Check one tick's targets and pack them into the step's parameters (``self._tick_p``)."""
        for i, T in enumerate((targets.left_sole, targets.right_sole)):
            check_pose(f"FramePoseTask({FEET[i]}) target", T)
        check_vector("ComTask target", targets.com, 3)
        check_rotation("OrientationTask(pelvis) target", targets.pelvis_rotation)
        if targets.posture is not None:
            check_vector("PostureTask target", targets.posture, len(self.jq))
        self._pack(_stack([targets], self.posture_ref), self._tick_p[None])

    def _checked_stack(self, ticks) -> dict[str, np.ndarray]:
        """The ticks' targets stacked and checked at once; a bad one is named with the one-tick check's message."""
        try:
            st = _stack(ticks, self.posture_ref)
            if _stack_is_valid(st, len(ticks), len(self.jq)):
                return st
        except (TypeError, ValueError):
            pass
        for i, tk in enumerate(ticks):
            try:
                self._set_targets_fast(tk)
            except InvalidInput as e:
                raise InvalidInput(f"tick {i}: {e}") from None
        return _stack(ticks, self.posture_ref)  # valid to the one-tick check (the stack's failed on round-off)

    def _pack(self, st: dict[str, np.ndarray], out: np.ndarray) -> np.ndarray:
        """Stacked targets -> rows of packed parameters ``out`` (n, Layout.size), all but the box."""
        w, sl = self.w, self._pv_slices
        for i, key in enumerate(("l", "r")):
            T = st[key]
            out[:, sl[f"R_{key}"]] = T[:, :3, :3].transpose(0, 2, 1).reshape(-1, 9)  # R column by column
            out[:, sl[f"p_{key}"]] = T[:, :3, 3]
            contact = st["contact"][:, i, None]
            sw = out[:, sl["sw"]]  # a view
            sw[:, 6 * i : 6 * i + 3] = np.where(contact, math.sqrt(w.contact), math.sqrt(w.swing_position))
            sw[:, 6 * i + 3 : 6 * i + 6] = np.where(contact, math.sqrt(w.contact), math.sqrt(w.swing_orientation))
            sw[:, 12:] = self._sw[12:]  # pelvis and CoM: constant
        out[:, sl["R_pelvis"]] = st["pelvis"].transpose(0, 2, 1).reshape(-1, 9)
        out[:, sl["com"]] = st["com"]
        out[:, sl["posture"]] = st["posture"]
        return out

    def _step_fast(self, q_prev: np.ndarray, speed_limited: bool) -> np.ndarray:
        lo, hi = self.lower, self.upper
        if speed_limited:
            qj = q_prev[self._jq]
            lo = np.maximum(lo, qj - self._step_max)
            hi = np.minimum(hi, qj + self._step_max)
        self._pv["lo"][:] = lo
        self._pv["hi"][:] = hi
        q_in = self._tick_q
        q_next, dq, inside = self._tick_out[:3]
        q = q_prev
        last = self.max_iterations - 1
        for it in range(self.max_iterations):
            q_in[:] = q
            self._tick_eval()
            if inside[0] == 1.0:
                q, step = q_next.copy(), dq
            else:
                q, step = self._iteration_pinocchio(q, lo, hi)
            if it < last and float(np.abs(step).max()) < self.step_tol:
                break
        return q

    def _iteration_pinocchio(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One Gauss-Newton iteration from Pinocchio's kinematics: (the next configuration, the step)."""
        m, d = self._model, self._data
        fl, fr, fp = self._fids
        rows, res, H, g, sw_col = self._rows, self._res, self._H, self._g, self._sw_col
        jv, jq = self._jv, self._jq
        lb, ub = self._lb_j, self._ub_j
        diag = H.reshape(-1)[:: H.shape[0] + 1]  # a view of H's diagonal
        sole_RT, sole_p = self._t_sole_RT, self._t_sole_p
        rv, ev, sw_res, res_posture = self._rv, self._ev, self._pv["sw"], self._res_posture
        Rs, ps = self._R, self._p
        feet = ((fl, 0, rv[0], rv[1], ev[0], ev[1]), (fr, 1, rv[2], rv[3], ev[2], ev[3]))
        # One kinematic pass; the task rows are unweighted, then scaled by sqrt(w) at once. Sole position
        # rows are in the sole's axes (J_local) with the residual R^T (p - p_target): the weights are the
        # same on x, y, z, so the normal equations are those of the world-axes rows (R^T R = I).
        pin.computeJointJacobians(m, d, q)
        for fid, i, rows_p, rows_o, res_p, res_o in feet:
            J = pin.getFrameJacobian(m, d, fid, pin.LOCAL)  # also places the frame (data.oMf)
            R = Rs[i]
            Y = np.dot(sole_RT[i], R)  # the sole in its target's axes
            rows_p[:] = J[:3]
            np.dot(pin.Jlog3(Y), J[3:], out=rows_o)
            np.dot(ps[i] - sole_p[i], R, out=res_p)
            res_o[:] = pin.log3(Y)
        J = pin.getFrameJacobian(m, d, fp, pin.LOCAL)
        Y = np.dot(self._t_pelvis_RT, Rs[2])
        np.dot(pin.Jlog3(Y), J[3:], out=rv[4])
        ev[4][:] = pin.log3(Y)
        rv[5][:] = pin.jacobianCenterOfMass(m, d, False)  # from the joint Jacobians; sets data.com[0]
        np.subtract(self._c, self._pv["com"], out=ev[5])
        rv[6] *= sw_col
        ev[6] *= sw_res
        qj = q[jq]
        np.subtract(qj, self._pv["posture"], out=res_posture)
        res_posture *= self._sqrt_posture
        # Normal equations: H = J^T W J + damping (diagonal), g = J^T W r.
        np.dot(rows.T, rows, out=H)
        diag += self._diag
        np.dot(rows.T, res, out=g)
        np.subtract(lo, qj, out=lb)
        np.minimum(lb, 0.0, out=lb)
        np.subtract(hi, qj, out=ub)
        np.maximum(ub, 0.0, out=ub)
        _, x, info = lapack.dposv(H, g)
        dq = np.negative(x, out=x)
        dqj = dq[jv]
        if info != 0 or not ((dqj >= lb).all() and (dqj <= ub).all()):  # a bound binds (or NaN): the QP
            dq = self._solve_box(H, g, lb, ub)
        q = pin.integrate(m, q, dq)
        qj = q[jq]  # a view: clip in place (the box keeps it inside to the solver's tolerance)
        np.maximum(qj, lo, out=qj)
        np.minimum(qj, hi, out=qj)
        return q, dq

    def _solve_box(self, H: np.ndarray, g: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> np.ndarray:
        p = self.builder.problem
        p.P[:] = H
        p.q[:] = g
        p.lb.fill(-np.inf)
        p.ub.fill(np.inf)
        p.lb[self._jv] = lb
        p.ub[self._jv] = ub
        try:
            return self.backend.solve(p).x.copy()
        except SolverFailed as e:
            raise SolverFailed(f"whole-body tracking QP failed: {e}", status=e.status) from e

    # ------------------------------------------------------------------ both paths
    def set_targets(self, targets: TickTargets) -> None:
        if self.fast:
            self._set_targets_fast(targets)
            return
        w = self.w
        for i, (task, T, contact) in enumerate(
            zip(self.feet, (targets.left_sole, targets.right_sole), targets.contact)
        ):
            task.set_target(T)
            if self._contact[i] != contact:  # the weights change only at lift-off and touchdown
                pos, rot = (w.contact, w.contact) if contact else (w.swing_position, w.swing_orientation)
                task.set_weight(np.concatenate((np.full(3, pos), np.full(3, rot))))
                self._contact[i] = contact
        self.com.set_target(targets.com)
        self.pelvis.set_target(targets.pelvis_rotation)
        self.posture.set_target(self.posture_ref if targets.posture is None else targets.posture)

    def step(self, q_prev: np.ndarray, targets: TickTargets, speed_limited: bool = True) -> np.ndarray:
        """The configuration of the next tick (inside the joint limits, and within ``v_max dt`` of
        ``q_prev`` per joint when ``speed_limited``)."""
        self.set_targets(targets)
        if self.fast:
            return self._step_fast(q_prev, speed_limited)
        st = self.state
        qj_prev = q_prev[self.jq]
        lo, hi = self.lower, self.upper
        if speed_limited:
            lo = np.maximum(lo, qj_prev - self.vmax * self.dt)
            hi = np.minimum(hi, qj_prev + self.vmax * self.dt)
        q = q_prev.copy()
        p = self.builder.problem
        for _ in range(self.max_iterations):
            st.update(q)
            H, g, _, _ = self.builder.linearise(st, self.tasks)
            np.add(H, self._damping, out=p.P)
            p.q[:] = g
            p.lb.fill(-np.inf)
            p.ub.fill(np.inf)
            qj = q[self.jq]
            p.lb[self.jv] = np.minimum(lo - qj, 0.0)
            p.ub[self.jv] = np.maximum(hi - qj, 0.0)
            try:
                dq = self.backend.solve(p).x.copy()
            except SolverFailed as e:
                raise SolverFailed(f"whole-body tracking QP failed: {e}", status=e.status) from e
            q = st.integrate(q, dq)
            q[self.jq] = np.clip(q[self.jq], lo, hi)
            if float(np.abs(dq).max()) < self.step_tol:
                break
        return q

    def track(self, q0: np.ndarray, ticks: Sequence[TickTargets], speed_limited: bool = True) -> np.ndarray:
        """The configurations (n, nq) of consecutive ticks from ``q0``: :meth:`step` tick after tick, the
        targets checked and packed at once (a bad one raises InvalidInput naming its tick)."""
        if not self.fast or not ticks:
            return track_by_steps(self, q0, ticks, speed_limited)
        qs = np.empty((len(ticks), len(q0)))
        q = np.asarray(q0, dtype=float)
        packed = self._pack(self._checked_stack(ticks), np.zeros((len(ticks), self._tick_p.size)))
        for i in range(len(ticks)):
            self._tick_p[:] = packed[i]
            q = qs[i] = self._step_fast(q, speed_limited)
        return qs

    def settle(self, q0: np.ndarray, targets: TickTargets, iterations: int = 200) -> np.ndarray:
        """A converged pose for ``targets`` from ``q0`` without speed limits (the walk's start pose)."""
        return settle_by_steps(self, q0, targets, iterations)
