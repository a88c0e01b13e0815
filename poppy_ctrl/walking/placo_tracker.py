"""Placo's whole-body tracker: :class:`poppy_ctrl.walking.tracker.WholeBodyTracker` on Placo's solver.

:class:`PlacoTracker` has the API of ``WholeBodyTracker`` with Placo's ``KinematicsSolver`` in place of the
project's IK builder and QP backend: the same tasks and weights (soft frame tasks for the soles, stiff in
contact, a CoM task, the pelvis orientation with a weak roll, a weak posture, a small damping), hard joint
limits, and several ``solve()`` steps per control tick until the step is below ``step_tol``. Over one tick the
joints may move ``v_max dt`` at most: the hard joint limits are narrowed to that window around the previous
tick for the tick's steps (Placo's own velocity limits, ``solver.dt`` and ``enable_velocity_limits``, bound
each step only, so they cannot bound a tick of several steps alone).

It sits below the walk generator (``WalkGenerator(stepper="placo")`` uses it) and imports nothing of it;
:mod:`poppy_ctrl.walking.placo_walk` (Placo's walk pattern generator, the comparison) re-exports it. Units: SI;
configurations in the project's Pinocchio free-flyer convention and joint order.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import placo

from poppy_ctrl.exceptions import InvalidInput, SolverFailed
from poppy_ctrl.ik.placo_ik import load_placo_robot
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.walking.tracker import FEET, TickTargets, TrackerWeights, settle_by_steps, track_by_steps

PELVIS = "pelvis"
AXES = "xyz"


def _solve_error(e: Exception) -> SolverFailed:
    return SolverFailed(f"Placo's whole-body QP failed: {e}", status=str(e))


def _set_limits(wrapper, names: tuple[str, ...], lo: np.ndarray, hi: np.ndarray) -> None:
    """Placo's hard joint limits [rad] (the tick's window: the range met with ``q_prev +- v_max dt``)."""
    for name, a, b in zip(names, lo.tolist(), hi.tolist()):
        wrapper.set_joint_limits(name, a, b)


class PlacoTracker:
    """Converged IK per control tick with Placo's ``KinematicsSolver`` (the API of ``WholeBodyTracker``).

    Args:
        robot: floating-base model with frames ``l_sole``, ``r_sole`` and ``pelvis``.
        dt: control period [s] (the joints move at most ``v_max dt`` per tick).
        posture: joint reference (n_joints,) [rad] in the model's joint order, pulled to weakly.
        weights: task weights (the same meaning and units as the project tracker's).
        max_iterations: Placo QP steps per tick at most.
        step_tol: stop when the largest step of a joint or of the base is below this [m or rad].
        backend: accepted for signature compatibility; Placo always uses its own QP solver (eiquadprog).
    """

    def __init__(
        self,
        robot: RobotModel,
        dt: float,
        posture: np.ndarray,
        weights: TrackerWeights | None = None,
        max_iterations: int = 8,
        step_tol: float = 1e-9,
        backend: str = "daqp_direct",
    ):
        if not robot.floating:
            raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
        for frame in (*FEET, PELVIS):
            robot.frame_id(frame)  # FrameNotFound names the valid frames
        self.robot = robot
        self.dt = float(dt)
        self.w = TrackerWeights() if weights is None else weights
        self.max_iterations, self.step_tol = max_iterations, step_tol
        self.backend = "placo"
        self.wrapper, self.map = load_placo_robot(robot)
        m = self.map
        model = robot.model
        self.names = m.joint_names
        self.lower = model.lowerPositionLimit[m.pin_q].copy()
        self.upper = model.upperPositionLimit[m.pin_q].copy()
        self.vmax = model.velocityLimit[m.pin_v].copy()
        posture = np.asarray(posture, dtype=float)
        if posture.shape != (len(self.names),):
            raise InvalidInput(f"posture has shape {posture.shape}, expected ({len(self.names)},)")
        for name, v in zip(self.names, self.vmax):
            self.wrapper.set_velocity_limit(name, float(v))
        solver = placo.KinematicsSolver(self.wrapper)
        solver.dt = self.dt
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        self.feet = [solver.add_frame_task(f, np.eye(4)) for f in FEET]
        self._contact: list[bool | None] = [None, None]
        # CoM: horizontal and vertical weights differ, so two masked tasks.
        self.com_xy = solver.add_com_task(np.zeros(3))
        self.com_xy.mask.set_axises("xy")
        self.com_xy.configure("com_xy", "soft", self.w.com_xy)
        self.com_z = solver.add_com_task(np.zeros(3))
        self.com_z.mask.set_axises("z")
        self.com_z.configure("com_z", "soft", self.w.com_z)
        # Pelvis orientation: one task per pelvis axis (roll, pitch, yaw), each with its own weight.
        self.pelvis = []
        for axis, wk in zip(AXES, self.w.pelvis):
            task = solver.add_orientation_task(PELVIS, np.eye(3))
            task.mask.set_axises(axis, "local")
            task.configure(f"pelvis_{axis}", "soft", float(wk))
            self.pelvis.append(task)
        self.posture = solver.add_joints_task()
        self.posture_ref = posture
        self._posture_now = posture
        self.posture.set_joints(dict(zip(self.names, posture.tolist())))
        self.posture.configure("posture", "soft", self.w.posture)
        self.damping = solver.add_regularization_task(self.w.damping)
        self.solver = solver
        self._q_placo = np.empty(m.nq_placo)

    def set_targets(self, targets: TickTargets) -> None:
        w = self.w
        for i, (task, T, contact) in enumerate(
            zip(self.feet, (targets.left_sole, targets.right_sole), targets.contact)
        ):
            task.T_world_frame = T
            if self._contact[i] != contact:
                pos, rot = (w.contact, w.contact) if contact else (w.swing_position, w.swing_orientation)
                task.configure(FEET[i], "soft", pos, rot)
                self._contact[i] = contact
        self.com_xy.target_world = targets.com
        self.com_z.target_world = targets.com
        for task in self.pelvis:
            task.R_world_frame = targets.pelvis_rotation
        posture = self.posture_ref if targets.posture is None else np.asarray(targets.posture, dtype=float)
        if posture is not self._posture_now:
            self.posture.set_joints(dict(zip(self.names, posture.tolist())))
            self._posture_now = posture

    def step(self, q_prev: np.ndarray, targets: TickTargets, speed_limited: bool = True) -> np.ndarray:
        """The configuration of the next tick (inside the joint limits, and within ``v_max dt`` of
        ``q_prev`` per joint when ``speed_limited``)."""
        self.set_targets(targets)
        m = self.map
        qj_prev = q_prev[m.pin_q]
        lo, hi = self.lower, self.upper
        if speed_limited:
            lo = np.maximum(lo, qj_prev - self.vmax * self.dt)
            hi = np.minimum(hi, qj_prev + self.vmax * self.dt)
        _set_limits(self.wrapper, self.names, lo, hi)
        self.solver.enable_velocity_limits(speed_limited)
        state = self.wrapper.state
        state.q = m.to_placo(q_prev, self._q_placo)
        update, solve = self.wrapper.update_kinematics, self.solver.solve
        try:
            for _ in range(self.max_iterations):
                update()
                dq = solve(True)
                if float(np.abs(dq).max()) < self.step_tol:
                    break
        except RuntimeError as e:  # Placo raises RuntimeError("QPError: ...") for a failed QP
            raise _solve_error(e) from e
        q = m.from_placo(state.q, q_prev.copy())
        if not np.all(np.isfinite(q)):
            raise SolverFailed("Placo returned a non-finite configuration", status="non_finite")
        q[3:7] /= np.linalg.norm(q[3:7])
        q[m.pin_q] = np.clip(q[m.pin_q], lo, hi)  # QP round-off only: the window is a hard constraint
        return q

    def track(self, q0: np.ndarray, ticks: Sequence[TickTargets], speed_limited: bool = True) -> np.ndarray:
        """The configurations (n, nq) of consecutive ticks from ``q0``, :meth:`step` tick after tick."""
        return track_by_steps(self, q0, ticks, speed_limited)

    def settle(self, q0: np.ndarray, targets: TickTargets, iterations: int = 200) -> np.ndarray:
        """A converged pose for ``targets`` from ``q0`` without speed limits (the walk's start pose)."""
        return settle_by_steps(self, q0, targets, iterations)
