"""Closed-loop walking: the planned walk's joint goals corrected each control tick from the measured state.

The plan (a walk from :mod:`poppy_ctrl.walking.generator`) gives, per 20 ms tick ``k``, the joint goals
``q_k``, the CoM ``c_k`` and the support phase. Two feedbacks correct the goals sent to the servos:

1. **DCM feedback (balance).** The divergent component of motion of the linear inverted pendulum,
   ``xi = c + c_dot / omega`` with ``omega = sqrt(g / z_c)``, is the part of the CoM motion the robot has to
   catch. Its error against the plan's, ``e = xi_meas - xi_plan`` (horizontal, world), becomes a CoM shift
   relative to the stance soles, ``dc = -K_dcm e`` (clipped to ``max_com_shift``): on a position-controlled
   robot the servos then push the body back over the soles, and the reaction moves the ZMP toward the side
   the DCM diverges to (ankle pitch forward and backward; hip roll and the torso roll ``abs_x`` sideways, as
   Poppy has no ankle roll). The shift is mapped to joint displacements by a map ``M_k`` (n_joints x 2)
   precomputed on the plan: the least-squares joint motion of the floating model that moves the CoM by
   ``dc`` at constant height while every sole (stance and swing) keeps its world pose and the pelvis keeps
   its orientation (weighted), i.e. ``dq = M_k dc`` (kinematics at the planned configuration, Pinocchio).
   An integral term ``-K_i integral(e_sagittal)`` along the planned heading (``dcm_integral``) removes the slow
   lag of the CoM behind the plan that soft servos accumulate step after step (anti-windup: its part of the
   shift never exceeds the clip).
2. **Step adjustment (sagittal).** A push the ankles cannot absorb is caught by stepping: while a single
   support is under way (up to ``step_freeze`` of it), a sagittal DCM error (along the planned heading, against
   the plan shifted to the soles' actual touchdowns) larger than ``step_deadband`` moves the swing sole's
   touchdown by ``step`` times that error (clipped to ``max_step``), ramped in smoothly over the swing (with
   ``step_lag_time`` > 0 the deadband is measured from the tracking lag, the error low-passed over the double
   supports with that time constant, so a slow lag alone moves no touchdown); the rest
   of the plan is re-anchored to where the soles actually land (the estimator's anchors, i.e. measured): the
   DCM reference shifts with the stance sole in single support and with the CoM's planned share of the way
   from one sole to the other in double support, and the next swing starts from where its sole stands. The
   sole's shift is made by a joint motion precomputed per tick on the plan (``S_k``: the moving sole along the
   heading, the other fixed, the pelvis upright, the CoM moved by that share), so the robot does not have to
   catch up with a plan it was pushed away from.
   **Lateral** (``step_lateral`` > 0; off by default): the same with the lateral DCM error (to the left of the
   heading) beyond ``step_lateral_deadband``, the touchdown moved sideways by ``step_lateral`` times it, at most
   ``max_step_lateral`` outward and inward at most that and never closer to the stance sole than
   ``min_sole_gap`` (sideways, between the planned soles at touchdown); the soles are then re-anchored sideways
   too. Poppy has no ankle roll: with both soles flat the legs and the pelvis form a linkage whose stance width
   does not change to first order, so the lateral map (``S_k`` column 1) frees the moving sole's roll (weighted)
   and the sole lands rolled, about 1.4 deg per cm of shift (measured on the real forward walk). On the shipped
   walks it trades pushes rather than saving them (docs/physics.md).
3. **Servo compensation (feedforward).** A Dynamixel's P-only position loop gives the torque
   ``tau = kp (goal - q) - d q_dot`` (:mod:`poppy_ctrl.sim.servo`): a low P gain sags under load (Poppy's
   knees and ankles in single support) and lags in motion. With the plan's joint torques ``tau_k`` (inverse
   dynamics with the contact forces, the walk checker's) and velocities, the goal
   ``q_k + (tau_k + d q_dot_k) / kp`` makes the servo produce the planned torque at the planned angle. It is
   given per tick by the caller (``feedforward``), who knows the servos. Optionally (``friction_feedforward``,
   ``friction_release``, off by default) the caller adds the gearbox friction to it: in the planned direction of
   motion, so that the joint reaches the plan and comes to rest with the planned torque (not with the torque
   it took to get there, which the friction would keep), and taken off where the plan holds the joint still, so
   that the friction carries part of the load (:func:`poppy_ctrl.sim.servo.friction_torque`).

Every goal is clipped to the joint limits (the model's, intersected with the real robot's range for the
``real`` model) and moves at most ``v_max dt`` per tick from the previous goal (the motors' no-load speeds):
nothing the loop sends leaves the limits.

Frames: world (x forward, y left, z up); SI units (m, rad, s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.trajectory import FEET, PHASES, STANCE

GRAVITY = 9.81  # [m/s^2]
# The default DCM gain was tuned with the servos at this P register (pypot Kp 6). On the encoders alone the
# estimate misses the stance sole rolling on its edge, and the stiffer the servos the more of a correction they
# carry out and the more rigidly the robot rolls: the loop then drives that unseen roll. With encoders only,
# SensorFeedback scales the proportional DCM gain by min(1, DCM_REFERENCE_P / P): measured on the fifteen shipped
# walks (m1, unpushed), P 128 keeps 13 up with 0.2 x 48/128 (0.075) and none with 0.2; P 96 keeps 12 with 0.1.
DCM_REFERENCE_P = 48


def encoder_only_dcm_scale(p_register: float) -> float:
    """The factor on the proportional DCM gain when the estimate has no IMU: min(1, DCM_REFERENCE_P / P)."""
    if not (isinstance(p_register, (int, float)) and 0 < p_register <= 254):
        raise InvalidInput(f"p_register {p_register!r} must be a number in (0, 254]")
    return min(1.0, DCM_REFERENCE_P / float(p_register))


DCM_GAIN_MAX = 5.0  # [m/m] beyond this the loop is unstable on every shipped walk (0.5 already falls)
DCM_INTEGRAL_MAX = 20.0  # [1/s]
STEP_LAG_TIME_MAX = 10.0  # [s]
STEP_LATERAL_MAX = 5.0  # [m/m]
MAX_STEP_LATERAL_MAX = 0.06  # [m] beyond this the hip roll cannot carry the swing sole sideways in one swing
MIN_SOLE_GAP_MAX = 0.3  # [m] wider than any walk's stance
FRICTION_FEEDFORWARD_MAX = 2.0  # [-] twice the nominal gearbox friction


@dataclass(frozen=True)
class StabilizerGains:
    """Gains of the closed loop (see the module docstring); all finite and >= 0."""

    dcm: float = 0.2  # [m of CoM shift / m of DCM error]; 0.3 loses the quasi-static walk to 1 N lateral pushes
    max_com_shift: float = 0.03  # [m] clip of the CoM shift
    servo_feedforward: bool = True  # add the caller's servo compensation to the goals
    dcm_integral: float = 0.25  # [1/s] CoM shift per (sagittal DCM error x s): removes the slow lag behind the plan
    step: float = 1.0  # [m/m] sagittal touchdown shift per sagittal DCM error (0: no step adjustment)
    max_step: float = 0.03  # [m] clip of the touchdown shift relative to the stance sole's
    step_deadband: float = 0.02  # [m] a sagittal DCM error below this moves no touchdown
    step_freeze: float = 0.85  # fraction of the single support after which the touchdown shift is kept
    step_lag_time: float = 0.0  # [s] low-pass of the double supports' sagittal DCM error (the tracking lag) the
    # deadband is measured from (0: an absolute deadband); off by default: on the shipped walks it trades pushes
    step_lateral: float = 0.0  # [m/m] lateral touchdown shift per lateral DCM error (0: sagittal stepping only)
    max_step_lateral: float = 0.03  # [m] clip of the lateral touchdown shift (outward; inward also min_sole_gap)
    step_lateral_deadband: float = 0.02  # [m] a lateral DCM error below this moves no touchdown sideways
    min_sole_gap: float = 0.08  # [m] the soles' centres never planned closer sideways than this (sole width 50-52
    # mm, plus room for the feet's yaw): an inward lateral shift stops there
    cancel_integral: bool = True  # subtract the servos' I register's integral, estimated, from the goals
    # (poppy_ctrl.walking.servo_integral; the servo feedforward is then the P servo's); nothing at I = 0
    soft_dcm_scale: bool = True  # while an I register is cancelled, the proportional DCM gain x
    # servo_integral.soft_servo_dcm_scale(P) (min(2, 48 / P) below P 48); nothing at I = 0 or P >= 48
    friction_feedforward: float = 0.0  # [-] x the nominal gearbox friction added to the servo compensation in the
    # planned direction of motion (0: off); needs servo_feedforward
    friction_release: float = 0.0  # [-] x the nominal friction that holds a joint at rest taken off the servo
    # compensation where the plan holds it still (0: off; 1: the friction band's lower edge); needs servo_feedforward

    def __post_init__(self):
        for name, hi in (("dcm", DCM_GAIN_MAX), ("max_com_shift", 0.1), ("dcm_integral", DCM_INTEGRAL_MAX),
                         ("step", 5.0), ("max_step", 0.1), ("step_deadband", 0.1), ("step_freeze", 1.0),
                         ("step_lag_time", STEP_LAG_TIME_MAX), ("step_lateral", STEP_LATERAL_MAX),
                         ("max_step_lateral", MAX_STEP_LATERAL_MAX), ("step_lateral_deadband", 0.1),
                         ("min_sole_gap", MIN_SOLE_GAP_MAX), ("friction_feedforward", FRICTION_FEEDFORWARD_MAX),
                         ("friction_release", 1.0)):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= hi):
                raise InvalidInput(f"stabilizer {name} = {v!r} must be a number in [0, {hi}]")
        for name in ("cancel_integral", "soft_dcm_scale"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidInput(f"stabilizer {name} = {getattr(self, name)!r} must be True or False")
        if not self.servo_feedforward and (self.friction_feedforward > 0 or self.friction_release > 0):
            raise InvalidInput(
                f"stabilizer friction_feedforward = {self.friction_feedforward} and friction_release = "
                f"{self.friction_release} are part of the servo compensation: they need servo_feedforward = True"
            )


# Weights of the CoM-shift map (dimensionless trade-offs of the least-squares problem).
_W_COM = 1.0
_W_PELVIS = 1e-2  # [m^2/rad^2] pelvis orientation change (keeps the trunk upright: an ankle strategy)
_W_JOINT = 1e-5  # [m^2/rad^2] joint motion regularisation
_W_SOLE_ROLL = 1e-2  # [m^2/rad^2] the moving sole's roll in the lateral step map (no ankle roll: it has to roll)


def _null_space(A: np.ndarray) -> np.ndarray:
    """An orthonormal basis (nv, nv - rank) of the null space of the constraint Jacobian ``A`` (m, nv)."""
    _, s, vt = np.linalg.svd(A)
    rank = int((s > 1e-9 * s[0]).sum())
    return vt[rank:].T


def _constrained_displacement(A: np.ndarray, b: np.ndarray, Q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The displacement dv (nv,) with ``A dv = b`` (least squares) minimising ``1/2 dv^T Q dv - r^T dv``: the
    least-squares solution plus the null-space move ``N z`` that minimises the cost."""
    N = _null_space(A)
    dv0 = np.linalg.lstsq(A, b, rcond=None)[0]
    z = np.linalg.solve(N.T @ Q @ N, N.T @ (r - Q @ dv0))
    return dv0 + N @ z


def joint_bounds(robot: RobotModel, joint_names: list[str], model: str) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) [rad] per joint: the model's limits, intersected with the real robot's range (pypot's
    angle limits) for the ``real`` model."""
    m = robot.model
    lo, hi = [], []
    for j in joint_names:
        iq = m.joints[m.getJointId(j)].idx_q
        a, b = float(m.lowerPositionLimit[iq]), float(m.upperPositionLimit[iq])
        if model == "real" and j in P.REAL_MOTOR_CONFIG:
            ra, rb = (math.radians(v) for v in P.real_range_deg(j))
            a, b = max(a, ra), min(b, rb)
        lo.append(a)
        hi.append(b)
    return np.array(lo), np.array(hi)


class WalkStabilizer:
    """The closed loop of one planned walk on a tick grid (see the module docstring).

    Args:
        robot: the floating lumped model the walk was planned for.
        joint_names: the order of the joint vectors this object takes and returns.
        phase: support phase per tick (M,), each one of ``PHASES``.
        q_plan: planned Pinocchio configurations per tick (M, 7 + n) ``[x, y, z, qx, qy, qz, qw, joints]``
            (joints in the robot's order).
        com_plan: planned CoM per tick (M, 3) [m, world].
        dt: tick period [s].
        model: "paper" or "real" (which joint bounds apply).
        gains: :class:`StabilizerGains`.
        feedforward: servo compensation per tick (M, n) [rad] in ``joint_names`` order, or None.
    """

    def __init__(
        self,
        robot: RobotModel,
        joint_names: list[str],
        phase,
        q_plan: np.ndarray,
        com_plan: np.ndarray,
        dt: float,
        model: str = "paper",
        gains: StabilizerGains | None = None,
        feedforward: np.ndarray | None = None,
    ):
        if not robot.floating:
            raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
        self.gains = StabilizerGains() if gains is None else gains
        m = robot.model
        names = list(m.names[2:])
        unknown = [j for j in joint_names if j not in names]
        if unknown or len(joint_names) != len(names):
            raise InvalidInput(f"joints {list(joint_names)} do not match the model's {names}")
        bad = [p for p in phase if p not in PHASES]
        if bad:
            raise InvalidInput(f"phase {bad[0]!r} is not one of {PHASES}")
        q_plan = np.asarray(q_plan, dtype=float)
        com_plan = np.asarray(com_plan, dtype=float)
        if q_plan.shape != (len(phase), m.nq) or com_plan.shape != (len(phase), 3):
            raise InvalidInput(f"plan shapes {q_plan.shape}, {com_plan.shape} do not match {len(phase)} ticks")
        if not (math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"tick period {dt} s must be > 0")
        self.dt = float(dt)
        # Column i of our joint vectors is Pinocchio joint names.index(joint_names[i]).
        self._cols = np.array([names.index(j) for j in joint_names])
        self._v_idx = np.array([m.joints[m.getJointId(j)].idx_v for j in joint_names])
        self.lower, self.upper = joint_bounds(robot, list(joint_names), model)
        vmax = np.array([m.velocityLimit[i] for i in self._v_idx])
        self.step_max = np.where(vmax > 0, vmax, np.inf) * self.dt
        self.q_goal_plan = q_plan[:, 7:][:, self._cols]
        if feedforward is not None and self.gains.servo_feedforward:
            ff = np.asarray(feedforward, dtype=float)
            if ff.shape != self.q_goal_plan.shape or not np.isfinite(ff).all():
                raise InvalidInput(f"feedforward must be finite with shape {self.q_goal_plan.shape}, got {ff.shape}")
            self.q_goal_plan = self.q_goal_plan + ff
        self.omega = math.sqrt(GRAVITY / float(np.mean(com_plan[:, 2])))
        vel = np.gradient(com_plan, self.dt, axis=0) if len(com_plan) > 1 else np.zeros_like(com_plan)
        self.dcm_plan = com_plan[:, :2] + vel[:, :2] / self.omega
        self.maps = self._com_shift_maps(robot, q_plan)
        # planned pelvis heading per tick (unit, world xy): the sagittal direction
        x, y, z, w = q_plan[:, 3], q_plan[:, 4], q_plan[:, 5], q_plan[:, 6]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        self.heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        self.lateral = np.stack([-self.heading[:, 1], self.heading[:, 0]], axis=1)  # the heading turned left
        self._step_schedule(list(phase), com_plan)
        self._stepping = self.gains.step > 0 or self.gains.step_lateral > 0
        if self._stepping:
            maps = self._step_maps(robot, q_plan, lateral=self.gains.step_lateral > 0)
            self.step_maps, self.step_maps_lateral = maps[:, :, 0], maps[:, :, 1]
        else:
            self.step_maps = self.step_maps_lateral = np.zeros_like(self.maps[:, :, 0])
        self.reset()

    def _step_schedule(self, phase: list[str], com_plan: np.ndarray) -> None:
        """Per tick: the moving sole (the swing sole in single support, the sole that last touched down in double
        support; -1 before the first step), the segment number (one per support phase) and the single support's
        progress in (0, 1]."""
        n = len(phase)
        self._moving = np.full(n, -1)
        self._seg = np.zeros(n, dtype=int)
        self._ss = np.zeros(n, dtype=bool)
        self._progress = np.zeros(n)
        self._com_plan = com_plan
        self._lam = np.zeros(n)
        self._touchdown = np.zeros(n, dtype=int)  # single support: the tick its swing sole lands (the next phase's)
        seg, start, last_swing = 0, 0, -1
        for k in range(n + 1):
            if k == n or (k > 0 and phase[k] != phase[k - 1]):
                kind, stop = phase[start], k
                if kind != "double":
                    last_swing = 1 - FEET.index(STANCE[kind][0])
                    for i in range(start, stop):
                        self._ss[i] = True
                        self._progress[i] = (i - start + 1) / (stop - start)
                        self._touchdown[i] = min(stop, n - 1)
                self._moving[start:stop] = last_swing
                self._seg[start:stop] = seg
                seg, start = seg + 1, k

    def _step_maps(self, robot: RobotModel, q_plan: np.ndarray, lateral: bool = False) -> np.ndarray:
        """S_k (M, n, 2): joint displacement per unit sagittal (planned heading; column 0) and lateral (the heading
        turned left; column 1, zero unless ``lateral``) shift of tick k's moving sole, the other sole fixed, the
        pelvis orientation kept (weighted), the CoM moved by lambda_k times the shift (its planned share of the way
        from the other sole to the moving one in double support, 0 in single support)."""
        m, d = robot.model, robot.model.createData()
        feet = [m.getFrameId(f) for f in FEET]
        pelvis = m.getFrameId("pelvis")
        out = np.zeros((len(q_plan), len(self._v_idx), 2))
        W = np.zeros(m.nv)
        W[self._v_idx] = _W_JOINT
        self.plan_soles = np.zeros((len(q_plan), 2, 2))
        for k, q in enumerate(q_plan):
            pin.framesForwardKinematics(m, d, q)
            self.plan_soles[k] = [d.oMf[fid].translation[:2] for fid in feet]
            f = int(self._moving[k])
            if f < 0:
                continue
            o = 1 - f
            pin.computeJointJacobians(m, d, q)
            if not self._ss[k]:
                pf, po = d.oMf[feet[f]].translation[:2], d.oMf[feet[o]].translation[:2]
                v = pf - po
                self._lam[k] = float(np.clip((self._com_plan[k, :2] - po) @ v / max(float(v @ v), 1e-6), 0.0, 1.0))
            Jc = pin.jacobianCenterOfMass(m, d, q, False)
            A = np.vstack([pin.getFrameJacobian(m, d, feet[f], pin.LOCAL_WORLD_ALIGNED),
                           pin.getFrameJacobian(m, d, feet[o], pin.LOCAL_WORLD_ALIGNED)])  # fmt: skip
            Jp = pin.getFrameJacobian(m, d, pelvis, pin.LOCAL_WORLD_ALIGNED)[3:]
            Q = _W_COM * Jc.T @ Jc + _W_PELVIS * Jp.T @ Jp + np.diag(W)
            h = np.array([*self.heading[k], 0.0])
            b = np.concatenate([h, np.zeros(9)])
            r = _W_COM * Jc.T @ (self._lam[k] * h)
            out[k, :, 0] = _constrained_displacement(A, b, Q, r)[self._v_idx]
            if lateral:
                out[k, :, 1] = self._lateral_map(A, Q, Jc, k)
        return out

    def _lateral_map(self, A: np.ndarray, Q: np.ndarray, Jc: np.ndarray, k: int) -> np.ndarray:
        """Column 1 of S_k: the moving sole shifted sideways (the heading turned left). Poppy has no ankle roll, so
        a flat sole cannot move sideways to first order (that map is singular): the moving sole's roll about the
        heading is freed from the constraints and weighted (``_W_SOLE_ROLL``), its pitch and yaw kept. ``A``: the
        moving and the other sole's Jacobians (12, nv), ``Q`` the cost's weight matrix of the sagittal map."""
        h = np.array([*self.heading[k], 0.0])
        lat = np.array([*self.lateral[k], 0.0])
        roll = h @ A[3:6]
        keep = np.vstack([A[:3], lat @ A[3:6], A[5:6], A[6:]])  # position, pitch, yaw (world z), the other sole
        b = np.concatenate([lat, np.zeros(8)])
        Ql = Q + _W_SOLE_ROLL * np.outer(roll, roll)
        r = _W_COM * Jc.T @ (self._lam[k] * lat)
        return _constrained_displacement(keep, b, Ql, r)[self._v_idx]

    def _com_shift_maps(self, robot: RobotModel, q_plan: np.ndarray) -> np.ndarray:
        """M_k (M, n, 2): joint displacement per unit horizontal CoM shift at each planned configuration."""
        m, d = robot.model, robot.model.createData()
        feet = [m.getFrameId(f) for f in FEET]
        pelvis = m.getFrameId("pelvis")
        nv = m.nv
        out = np.zeros((len(q_plan), len(self._v_idx), 2))
        W = np.zeros(nv)
        W[self._v_idx] = _W_JOINT
        for k, q in enumerate(q_plan):
            pin.computeJointJacobians(m, d, q)
            pin.framesForwardKinematics(m, d, q)
            Jc = pin.jacobianCenterOfMass(m, d, q, False)  # 3 rows: the CoM height is held
            A = np.vstack([pin.getFrameJacobian(m, d, f, pin.LOCAL_WORLD_ALIGNED) for f in feet])
            Jp = pin.getFrameJacobian(m, d, pelvis, pin.LOCAL_WORLD_ALIGNED)[3:]
            N = _null_space(A)  # of the sole constraints: dv = N z
            H = N.T @ (_W_COM * Jc.T @ Jc + _W_PELVIS * Jp.T @ Jp + np.diag(W)) @ N
            B = N.T @ (_W_COM * Jc[:2].T)
            dv = N @ np.linalg.solve(H, B)  # (nv, 2)
            out[k] = dv[self._v_idx]
        return out

    def reset(self) -> None:
        """Forget the previous goal (a new run)."""
        self.prev_goal: np.ndarray | None = None
        self.last_com_shift = np.zeros(2)
        self.dcm_error_integral = np.zeros(2)
        self.sole_offset = np.zeros(2)  # [m] each sole's touchdown shift along the heading (FEET order)
        self.step_shift = 0.0  # [m] the moving sole's shift relative to the other one, this tick
        self._target = 0.0  # [m] the swing sole's touchdown shift relative to the stance sole
        self._start_rel = 0.0
        self._seg_prev = -1
        self.step_lag = 0.0  # [m] the low-passed sagittal DCM error of the double supports (step_lag_time)
        self.sole_offset_lateral = np.zeros(2)  # [m] each sole's touchdown shift to the left of the heading
        self.step_shift_lateral = 0.0  # [m] the moving sole's lateral shift relative to the other one, this tick
        self._target_lateral = 0.0
        self._start_rel_lateral = 0.0

    def __len__(self) -> int:
        return len(self.q_goal_plan)

    def goal(
        self, k: int, com: np.ndarray, com_vel: np.ndarray, dcm_scale: float = 1.0, soles: np.ndarray | None = None
    ) -> np.ndarray:
        """The joint goals (n,) [rad] for tick ``k`` from the measured CoM (3,) [m] and CoM velocity (3,) [m/s]
        (world frame), in ``joint_names`` order; ``dcm_scale`` in [0, 1] multiplies the proportional DCM gain.
        ``soles`` (2, >= 2) [m, world]: where the soles stand (``FEET`` order, the estimator's anchors), read at
        each touchdown by the step adjustment; None: a sole is taken to land where it was sent."""
        k = min(max(int(k), 0), len(self) - 1)
        g = self.gains
        com, com_vel = np.asarray(com, float), np.asarray(com_vel, float)
        if com.shape != (3,) or com_vel.shape != (3,) or not (np.isfinite(com).all() and np.isfinite(com_vel).all()):
            raise InvalidInput(f"measured CoM {com} and CoM velocity {com_vel} must be finite 3-vectors")
        if not (isinstance(dcm_scale, (int, float)) and 0.0 <= dcm_scale <= 1.0):
            raise InvalidInput(f"dcm_scale {dcm_scale!r} must be a number in [0, 1]")
        if soles is not None:
            soles = np.asarray(soles, dtype=float)
            if soles.ndim != 2 or soles.shape[0] != 2 or soles.shape[1] < 2 or not np.isfinite(soles).all():
                raise InvalidInput(f"soles must be finite with shape (2, 2) or (2, 3) [m], got {soles.shape}")
        err = com[:2] + com_vel[:2] / self.omega - self.dcm_plan[k]
        rel = rel_lat = 0.0
        if self._stepping:
            rel, ref_shift, rel_lat, ref_lat = self._step_update(k, err, soles)
            err = err - self.heading[k] * ref_shift - self.lateral[k] * ref_lat
        dc = -g.dcm * dcm_scale * err
        if g.dcm_integral > 0:
            h = self.heading[k]
            self.dcm_error_integral += h * float(h @ err) * self.dt  # the sagittal part only
            # anti-windup: the integral alone never asks for more than the clip
            lim = g.max_com_shift / g.dcm_integral
            n_i = float(np.linalg.norm(self.dcm_error_integral))
            if n_i > lim:
                self.dcm_error_integral *= lim / n_i
            dc -= g.dcm_integral * self.dcm_error_integral
        norm = float(np.linalg.norm(dc))
        if norm > g.max_com_shift:
            dc *= g.max_com_shift / norm
        self.last_com_shift = dc
        goal = self.q_goal_plan[k] + self.maps[k] @ dc + self.step_maps[k] * rel
        if rel_lat != 0.0:
            goal = goal + self.step_maps_lateral[k] * rel_lat
        goal = np.clip(goal, self.lower, self.upper)
        if self.prev_goal is not None:
            goal = np.clip(goal, self.prev_goal - self.step_max, self.prev_goal + self.step_max)
            goal = np.clip(goal, self.lower, self.upper)
        self.prev_goal = goal
        return goal.copy()

    def _step_update(self, k: int, err: np.ndarray, soles) -> tuple[float, float, float, float]:
        """Step adjustment: (the moving sole's shift relative to the other [m], the DCM reference's shift along
        the heading [m], the same two to the left of the heading [m]) at tick k, from the DCM error ``err``
        against the unshifted plan. The lateral pair stays 0 unless ``step_lateral`` > 0."""
        g, f = self.gains, int(self._moving[k])
        if f < 0:
            self._learn_lag(k, err, 0.0)
            return 0.0, 0.0, 0.0, 0.0
        o = 1 - f
        lateral = g.step_lateral > 0
        seg = int(self._seg[k])
        if seg != self._seg_prev:
            if self._seg_prev >= 0 and not self._ss[k]:  # touchdown: the swing sole lands where it was sent
                if soles is None:
                    self.sole_offset[f] = self.sole_offset[o] + self.step_shift
                    if lateral:
                        self.sole_offset_lateral[f] = self.sole_offset_lateral[o] + self.step_shift_lateral
                else:  # where the estimator anchored it
                    d = np.asarray(soles)[f, :2] - self.plan_soles[k, f]
                    self.sole_offset[f] = float(self.heading[k] @ d)
                    if lateral:
                        self.sole_offset_lateral[f] = float(self.lateral[k] @ d)
            if self._ss[k]:  # lift-off: the swing sole starts from where it stood
                self._start_rel = float(self.sole_offset[f] - self.sole_offset[o])
                self._target = 0.0
                self._start_rel_lateral = float(self.sole_offset_lateral[f] - self.sole_offset_lateral[o])
                self._target_lateral = 0.0
            self._seg_prev = seg
        if self._ss[k]:
            e = float(self.heading[k] @ err) - self.sole_offset[o]
            s = self._progress[k]
            if s <= g.step_freeze:
                e = e if abs(e - self.step_lag) > g.step_deadband else 0.0
                self._target = float(np.clip(g.step * e, -g.max_step, g.max_step))
                if lateral:
                    self._target_lateral = self._lateral_target(k, f, err)
            b = s * s * (3 - 2 * s)
            self.step_shift = (1 - b) * self._start_rel + b * self._target
            self.step_shift_lateral = (1 - b) * self._start_rel_lateral + b * self._target_lateral
            return (
                self.step_shift,
                float(self.sole_offset[o]),
                self.step_shift_lateral,
                float(self.sole_offset_lateral[o]),
            )
        self.step_shift = float(self.sole_offset[f] - self.sole_offset[o])
        self.step_shift_lateral = float(self.sole_offset_lateral[f] - self.sole_offset_lateral[o])
        ref = float(self.sole_offset[o] + self._lam[k] * self.step_shift)
        ref_lat = float(self.sole_offset_lateral[o] + self._lam[k] * self.step_shift_lateral)
        self._learn_lag(k, err, ref)
        return self.step_shift, ref, self.step_shift_lateral, ref_lat

    def _lateral_target(self, k: int, f: int, err: np.ndarray) -> float:
        """The swing sole ``f``'s lateral touchdown shift [m] (to the left of the heading, relative to the stance
        sole's) at single-support tick k: ``step_lateral`` times the lateral DCM error beyond the deadband, at
        most ``max_step_lateral`` outward, and inward at most that and no closer to the stance sole than
        ``min_sole_gap`` (measured sideways between the planned soles at the touchdown)."""
        g, o = self.gains, 1 - f
        e = float(self.lateral[k] @ err) - self.sole_offset_lateral[o]
        if abs(e) <= g.step_lateral_deadband:
            return 0.0
        out = 1.0 if f == 0 else -1.0  # l_sole: outward is to the left
        td = int(self._touchdown[k])
        gap = out * float(self.lateral[k] @ (self.plan_soles[td, f] - self.plan_soles[td, o]))
        inward = min(g.max_step_lateral, max(0.0, gap - g.min_sole_gap))
        return out * float(np.clip(out * g.step_lateral * e, -inward, g.max_step_lateral))

    def _learn_lag(self, k: int, err: np.ndarray, ref: float) -> None:
        """Low-pass the sagittal DCM error against the reference shifted by ``ref`` [m] into ``step_lag`` (double
        support only: the tracking lag a single support's push is measured from)."""
        if self.gains.step_lag_time > 0:
            a = self.dt / (self.gains.step_lag_time + self.dt)
            self.step_lag += a * (float(self.heading[k] @ err) - ref - self.step_lag)


class SensorFeedback:
    """The closed loop on what the robot measures: a :class:`StateEstimator` feeding a :class:`WalkStabilizer`.

    ``goal(k, sensors)`` takes the tick's :class:`poppy_ctrl.robot_io.interface.Sensors` (encoders, IMU if
    any) and returns the joint goals; the estimator uses the stabiliser's planned support phase of tick ``k``.
    ``p_register``: the servos' P register (the legs'); on a tick without IMU reading the proportional DCM gain
    is scaled by ``min(1, DCM_REFERENCE_P / p_register)`` (see ``DCM_REFERENCE_P``); None: no scaling.
    The same object runs in the simulator and on the robot (no vendor library).
    """

    def __init__(self, stabilizer: WalkStabilizer, estimator, phase, p_register: float | None = None):
        if len(phase) != len(stabilizer):
            raise InvalidInput(f"{len(phase)} phases for a plan of {len(stabilizer)} ticks")
        self.encoder_only_scale = 1.0 if p_register is None else encoder_only_dcm_scale(p_register)
        self.stabilizer, self.estimator, self.phase = stabilizer, estimator, list(phase)
        self.last_estimate = None

    def reset(self) -> None:
        self.stabilizer.reset()
        self.estimator.reset()
        self.last_estimate = None

    def goal(self, k: int, sensors) -> np.ndarray:
        k = min(max(int(k), 0), len(self.phase) - 1)
        est = self.estimator.update(sensors, self.phase[k])
        self.last_estimate = est
        scale = 1.0 if sensors.imu is not None else self.encoder_only_scale
        return self.stabilizer.goal(k, est.com, est.com_velocity, dcm_scale=scale, soles=est.soles)


class ExactFeedback:
    """The closed loop on the state a back end measures itself (``Sensors.com`` / ``com_velocity`` / ``soles``: the
    simulator's exact state; a real robot has none and needs :class:`SensorFeedback`). Same ``goal(k, sensors)``."""

    def __init__(self, stabilizer: WalkStabilizer):
        self.stabilizer = stabilizer
        self.last_estimate = None

    def reset(self) -> None:
        self.stabilizer.reset()

    def goal(self, k: int, sensors) -> np.ndarray:
        if sensors.com is None or sensors.com_velocity is None:
            raise InvalidInput("the exact state needs a robot that measures its CoM state (the simulator)")
        k = min(max(int(k), 0), len(self.stabilizer) - 1)
        return self.stabilizer.goal(k, sensors.com, sensors.com_velocity, soles=sensors.soles)
