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

Why the torso joint: with both soles flat the legs and the pelvis form a locked linkage (no lateral CoM
motion at all); the CoM shifts sideways by rolling the upper body on ``abs_x``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, SolverFailed
from poppy_ctrl.ik.qp import IKProblemBuilder
from poppy_ctrl.ik.tasks import ComTask, FloatingState, FramePoseTask, OrientationTask, PostureTask
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.qp import make_backend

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


class WholeBodyTracker:
    """Converged IK per control tick for a floating-base model with ``l_sole``, ``r_sole`` and ``pelvis``.

    Args:
        robot: floating-base model (the lumped model with ``abs_x``).
        dt: control period [s] (the velocity limits allow ``v_max dt`` per tick).
        posture: joint reference (n_joints,) [rad] the weak posture task pulls to.
        weights: task weights.
        max_iterations: Gauss-Newton steps per tick at most.
        step_tol: stop when the largest tangent step is below this [m or rad].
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

    def set_targets(self, targets: TickTargets) -> None:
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

    def settle(self, q0: np.ndarray, targets: TickTargets, iterations: int = 200) -> np.ndarray:
        """A converged pose for ``targets`` from ``q0`` without speed limits (the walk's start pose)."""
        q = q0.copy()
        for _ in range(iterations):
            q_next = self.step(q, targets, speed_limited=False)
            moved = float(np.abs(q_next - q).max())
            q = q_next
            if moved < 1e-10:
                break
        return q
