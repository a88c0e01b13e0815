"""Placo's ``KinematicsSolver`` as a :class:`LowerBodyStepper`: one QP per control tick.

Soft tasks (weights from :class:`StepWeights`): both sole frames' position and orientation, the centre
of mass, the pelvis orientation and a joint posture. Hard constraints: joint position limits and the
motors' velocity limits over one tick (``|dq| <= v_max dt``, Placo's ``enable_velocity_limits``).
The feet are soft on purpose: with 5-DOF legs (no ankle roll) two 6-D foot tasks are rank-deficient
(rank 11 of 12), and as hard constraints they would make the QP infeasible whenever a target cannot
be met exactly (measured with placo 0.10.2 on the project's model).

Configurations are the Pinocchio free-flyer ones of :mod:`poppy_ctrl.control.api`; they are mapped
in and out of Placo's state by joint name (:class:`~poppy_ctrl.ik.placo_ik.PlacoModelMap`).
"""

from __future__ import annotations

import math
import time

import numpy as np
import placo

from poppy_ctrl.control.api import LowerBodyStepper, StepResult, StepTargets, StepWeights, check_floating_q
from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, SolverFailed
from poppy_ctrl.ik.placo_ik import CLIP_TOL, load_placo_robot
from poppy_ctrl.ik.tasks.task import is_rotation
from poppy_ctrl.kinematics.robot import RobotModel

FEET = ("l_sole", "r_sole")
PELVIS = "pelvis"


def _array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of ``shape`` (finiteness is checked by the callers)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape:
        return value  # the common case, kept cheap: this runs every control tick
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not numeric; expected an array of shape {shape}") from None
    if arr.shape != shape:
        raise InvalidInput(f"{name} has shape {arr.shape}, expected {shape}")
    return arr


def _finite(name: str, arr: np.ndarray) -> np.ndarray:
    if not all(map(math.isfinite, arr.ravel().tolist())):
        raise InvalidInput(f"{name} = {arr.tolist()} contains NaN or inf")
    return arr


def _rotation(name: str, R: np.ndarray) -> np.ndarray:
    """``R`` (3, 3) if it is a rotation matrix (orthonormal rows, det +1; NaN fails), else InvalidInput."""
    if not is_rotation(R.tolist()):
        raise InvalidInput(f"{name} {R.tolist()} is not a rotation matrix (orthonormal, det +1)")
    return R


def _pose(name: str, value) -> np.ndarray:
    T = _array(name, value, (4, 4))
    if T[3].tolist() != [0.0, 0.0, 0.0, 1.0]:
        raise InvalidInput(f"{name} last row {T[3].tolist()} must be [0, 0, 0, 1] (a homogeneous pose)")
    _rotation(name, T[:3, :3])
    _finite(name, T[:3, 3])
    return T


class PlacoStepper(LowerBodyStepper):
    """One Placo QP step per call for the floating-base lower body.

    Args:
        dt: control period [s] (> 0); the velocity limits allow ``v_max * dt`` per joint per step.
        robot: a floating-base model (default ``RobotModel.default("legs", floating=True)``) with
            frames ``l_sole``, ``r_sole`` and ``pelvis``.
    """

    name = "placo"

    def __init__(self, dt: float, robot: RobotModel | None = None):
        try:
            dt_f = float(dt)
        except (TypeError, ValueError):
            raise InvalidInput(f"dt = {dt!r} is not a number; it must be a positive period in seconds") from None
        if not np.isfinite(dt_f) or dt_f <= 0:
            raise InvalidInput(f"dt = {dt!r} is not allowed; it must be a positive finite period in seconds")
        super().__init__(dt_f)
        self.robot = RobotModel.default("legs", floating=True) if robot is None else robot
        if not self.robot.floating:
            raise InvalidInput(f'robot "{self.robot.source}" has a fixed base; the stepper needs floating=True')
        for frame in (*FEET, PELVIS):
            self.robot.frame_id(frame)  # FrameNotFound names the valid frames
        model = self.robot.model
        self.nq, self.nv = model.nq, model.nv
        self.wrapper, self.map = load_placo_robot(self.robot)
        self.joint_names = self.map.joint_names
        self.lower = model.lowerPositionLimit[self.map.pin_q].copy()  # [rad], joints in model order
        self.upper = model.upperPositionLimit[self.map.pin_q].copy()
        self.velocity_limit = model.velocityLimit[self.map.pin_v].copy()  # [rad/s]
        if not (np.isfinite(self.lower).all() and np.isfinite(self.upper).all()):
            raise ModelLoadError(f'robot "{self.robot.source}" has joints without finite position limits')
        if not (np.isfinite(self.velocity_limit).all() and (self.velocity_limit > 0).all()):
            raise ModelLoadError(
                f'robot "{self.robot.source}" lacks positive velocity limits {self.velocity_limit.tolist()}: '
                "the stepper enforces them"
            )
        for name, v in zip(self.joint_names, self.velocity_limit):
            self.wrapper.set_velocity_limit(name, float(v))  # Placo reads the URDF's; make it explicit

        solver = placo.KinematicsSolver(self.wrapper)
        solver.dt = self.dt
        solver.enable_joint_limits(True)
        solver.enable_velocity_limits(True)
        eye = np.eye(3)
        self._feet_pos = [solver.add_position_task(f, np.zeros(3)) for f in FEET]
        self._feet_rot = [solver.add_orientation_task(f, eye) for f in FEET]
        self._com = solver.add_com_task(np.zeros(3))
        self._pelvis = solver.add_orientation_task(PELVIS, eye)
        self._posture = solver.add_joints_task()
        self._posture.set_joints({n: 0.0 for n in self.joint_names})
        # Without a posture target the posture task pulls toward the current joints, i.e. it is
        # w |dq_joints|^2: Placo's RegularizationTask, which needs no per-tick target update.
        self._damping = solver.add_regularization_task(0.0)
        self.solver = solver
        self._config: tuple[StepWeights, bool] | None = None
        self._configure(StepWeights(), False)
        self._q_placo = np.empty(self.map.nq_placo)

    # ----------------------------------------------------------------- helpers
    def _configure(self, w: StepWeights, has_posture: bool) -> None:
        """(Re)weight the soft tasks; skipped when nothing changed since the last tick."""
        if self._config is not None and self._config[1] == has_posture and self._config[0] == w:
            return
        for name in ("feet_position", "feet_orientation", "com", "pelvis_orientation", "posture"):
            v = getattr(w, name)
            ok = not isinstance(v, bool) and isinstance(v, int | float | np.floating | np.integer)
            if not ok or not math.isfinite(v) or v < 0:
                raise InvalidInput(f"weight {name} = {v!r} is not allowed; it must be a finite number >= 0")
        for side, task in zip(FEET, self._feet_pos):
            task.configure(f"{side}_position", "soft", float(w.feet_position))
        for side, task in zip(FEET, self._feet_rot):
            task.configure(f"{side}_orientation", "soft", float(w.feet_orientation))
        self._com.configure("com", "soft", float(w.com))
        self._pelvis.configure("pelvis_orientation", "soft", float(w.pelvis_orientation))
        self._posture.configure("posture", "soft", float(w.posture) if has_posture else 0.0)
        self._damping.configure("posture_damping", "soft", 0.0 if has_posture else float(w.posture))
        self._config = (w, has_posture)

    def _check_q(self, q) -> np.ndarray:
        return check_floating_q(q, self.nq, self.map.pin_q, self.lower, self.upper)

    def _set_targets(self, targets: StepTargets) -> None:
        if not isinstance(targets, StepTargets):
            raise InvalidInput(f"targets must be a StepTargets, got {type(targets).__name__}")
        if not isinstance(targets.weights, StepWeights):
            raise InvalidInput(f"targets.weights must be a StepWeights, got {type(targets.weights).__name__}")
        T = _pose("left_sole", targets.left_sole)
        self._feet_pos[0].target_world = T[:3, 3]
        self._feet_rot[0].R_world_frame = T[:3, :3]
        T = _pose("right_sole", targets.right_sole)
        self._feet_pos[1].target_world = T[:3, 3]
        self._feet_rot[1].R_world_frame = T[:3, :3]
        self._com.target_world = _finite("com", _array("com", targets.com, (3,)))
        self._pelvis.R_world_frame = _rotation(
            "pelvis_rotation", _array("pelvis_rotation", targets.pelvis_rotation, (3, 3))
        )
        has_posture = targets.posture is not None
        if has_posture:
            posture = _finite("posture", _array("posture", targets.posture, (len(self.joint_names),)))
            self._posture.set_joints(dict(zip(self.joint_names, posture.tolist())))
        self._configure(targets.weights, has_posture)

    # ----------------------------------------------------------------- stepping
    def step(self, q: np.ndarray, targets: StepTargets) -> StepResult:
        """Next configuration (17,) and velocity (16,) after one QP step of ``dt`` from ``q``."""
        t0 = time.perf_counter()
        q = self._check_q(q)
        self._set_targets(targets)
        m = self.map
        self.wrapper.state.q = m.to_placo(q, self._q_placo)
        try:
            self.wrapper.update_kinematics()
            dq = self.solver.solve(True)  # (nv_placo,) displacement over dt, Pinocchio's tangent convention
        except Exception as e:  # Placo raises RuntimeError("QPError: ...") for a failed QP
            raise SolverFailed(f"Placo's QP failed at this step: {e}", status=str(e)) from e
        q_next = m.from_placo(self.wrapper.state.q, q.copy())
        if not (math.isfinite(q_next.sum()) and math.isfinite(dq.sum())):  # one reduction each
            raise SolverFailed("Placo returned a non-finite step", status="non_finite")
        v = np.empty(self.nv)
        v[:6] = dq[:6] / self.dt  # free-flyer twist [m/s, rad/s], the same convention in both models
        joints = q_next[m.pin_q]
        excess = float(np.maximum(self.lower - joints, joints - self.upper).max())
        if excess > 0.0:
            if excess > CLIP_TOL:
                raise SolverFailed(
                    f"Placo stepped outside the joint limits by {excess:.3g} rad: {joints.tolist()}",
                    status="limit_violation",
                )
            joints = np.clip(joints, self.lower, self.upper)
            q_next[m.pin_q] = joints
        step = joints - q[m.pin_q]  # revolute joints integrate additively
        over = float((np.abs(step) - self.velocity_limit * self.dt).max())
        if over > CLIP_TOL:
            raise SolverFailed(
                f"Placo's step {step.tolist()} exceeds the velocity limits x dt by {over:.3g} rad",
                status="velocity_violation",
            )
        v[m.pin_v] = step / self.dt
        return StepResult(q=q_next, v=v, time_s=time.perf_counter() - t0, status="solved")


__all__ = ["PlacoStepper"]
