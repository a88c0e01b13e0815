"""State estimation from what a Poppy measures: joint encoders and, optionally, a pelvis IMU.

Input per 20 ms tick: :class:`poppy_ctrl.robot_io.interface.Sensors` (joint positions [rad], quantised and
about one tick old on the robot; ``imu`` if the build has one) and the planned support phase of the tick.
Output: :class:`StateEstimate`, the base (pelvis) pose and velocity, the CoM and CoM velocity, world frame.

Method (stance-foot kinematics with a complementary filter):

1. **Stance anchor.** A sole in stance is flat on the floor and does not move: its world pose is the one it
   had when it touched down (its estimated position then, projected onto the floor: z = 0, roll = pitch = 0,
   the yaw kept). At the start both soles are anchored at the walk's first pose.
2. **Base orientation.** Without IMU: from the anchored stance sole(s) and the leg's forward kinematics,
   ``R_base = R_sole R_sole_in_base^T`` (double support: the mean of the two). With IMU: roll and pitch from a
   complementary filter of the IMU's angular rate (high frequencies) and orientation (low frequencies, time
   constant ``tilt_time_constant``); yaw from the kinematics (the IMU's heading drifts). Over the first
   ``calibration_ticks`` ticks, while both soles are flat on the floor (the robot standing in its first pose,
   where the kinematics' orientation is the truth), the IMU is calibrated against the kinematics: its
   orientation offset as one rotation of its world frame (``R_imu R_kin^T``, averaged; a tilt bias and a heading
   offset, whatever the pelvis's yaw) and the gyroscope's zero-rate offset (the mean of its rate minus the
   kinematics' rate). In single support the stance sole may roll on its edge, which the kinematics cannot see
   (it assumes the sole flat) but the IMU does: its roll and pitch then replace the kinematics', and the base
   and CoM follow from the stance sole's position with that orientation.
3. **Base position.** ``p_base = p_sole - R_base p_sole_in_base`` from the anchored sole(s).
4. **CoM** by Pinocchio's centre of mass of the estimated configuration; **velocities** by differences
   between ticks, low-passed (first order, ``velocity_time_constant``), and everything advanced by the
   encoders' delay (``delay`` ticks) with those velocities.

No vendor library: Pinocchio kinematics only. Frames: world x forward, y left, z up, floor z = 0;
quaternions (x, y, z, w); SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.robot_io.interface import Sensors
from poppy_ctrl.walking.trajectory import FEET, PHASES, STANCE

VELOCITY_TIME_CONSTANT = 0.03  # [s] low-pass of the differentiated CoM / base position
TILT_TIME_CONSTANT = 0.1  # [s] complementary filter: below 1/(2 pi tau) Hz the IMU's orientation is trusted
DELAY_TICKS = 1  # the encoders are read one 20 ms tick late (pypot's sync loop)
CALIBRATION_TICKS = 10  # [ticks] the IMU's orientation and rate offsets are the mean over these (both soles flat)


@dataclass(frozen=True)
class StateEstimate:
    """The estimated state at the tick's time. base: (7,) [x, y, z, qx, qy, qz, qw] (world); base_velocity:
    (6,) [m/s, rad/s] linear and angular, world axes; com, com_velocity: (3,) [m, m/s] world; soles: (2, 3) [m]
    where each sole (``FEET`` order) was anchored when it last touched down (None: not estimated)."""

    t: float
    base: np.ndarray
    base_velocity: np.ndarray
    com: np.ndarray
    com_velocity: np.ndarray
    soles: np.ndarray | None = None


def _yaw_only(R: np.ndarray) -> np.ndarray:
    yaw = math.atan2(R[1, 0], R[0, 0])
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    """The geodesic mean of one or two rotations (the midpoint of the shortest rotation between them)."""
    if len(Rs) == 1:
        return Rs[0]
    a, b = Rs
    return a @ pin.exp3(0.5 * pin.log3(a.T @ b))


def _tilt_yaw(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    rpy = pin.rpy.matrixToRpy(R)
    return float(rpy[0]), float(rpy[1]), float(rpy[2])


class StateEstimator:
    """Estimates the floating base and CoM of ``robot`` tick by tick (see the module docstring).

    Args:
        robot: the floating lumped model (Pinocchio).
        joint_names: the order of ``Sensors.position``.
        q0: the start configuration (7 + n) ``[x, y, z, qx, qy, qz, qw, joints]`` (robot's joint order): the
            soles are anchored there.
        dt: tick period [s].
        delay: ticks by which the encoders lag (compensated by prediction).
    """

    def __init__(
        self,
        robot: RobotModel,
        joint_names,
        q0: np.ndarray,
        dt: float = 0.02,
        delay: int = DELAY_TICKS,
        velocity_time_constant: float = VELOCITY_TIME_CONSTANT,
        tilt_time_constant: float = TILT_TIME_CONSTANT,
        calibration_ticks: int = CALIBRATION_TICKS,
    ):
        if not robot.floating:
            raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
        m = robot.model
        names = list(m.names[2:])
        if sorted(joint_names) != sorted(names):
            raise InvalidInput(f"joints {list(joint_names)} do not match the model's {names}")
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (m.nq,) or not np.isfinite(q0).all():
            raise InvalidInput(f"start configuration must be finite with shape ({m.nq},), got {q0.shape}")
        for name, v, lo in (("dt", dt, 0.0), ("velocity_time_constant", velocity_time_constant, 0.0)):
            if not (math.isfinite(v) and v > lo):
                raise InvalidInput(f"{name} {v} s must be > 0")
        if not (math.isfinite(tilt_time_constant) and tilt_time_constant > 0):
            raise InvalidInput(f"tilt_time_constant {tilt_time_constant} s must be > 0")
        if not (isinstance(calibration_ticks, int) and 0 <= calibration_ticks <= 1000):
            raise InvalidInput(f"calibration_ticks {calibration_ticks!r} must be an integer in [0, 1000]")
        self.calibration_ticks = calibration_ticks
        if not (isinstance(delay, int) and 0 <= delay <= 5):
            raise InvalidInput(f"delay {delay!r} must be an integer number of ticks in [0, 5]")
        self.robot, self.m, self.data = robot, m, m.createData()
        self.joint_names = list(joint_names)
        self._cols = np.array([self.joint_names.index(j) for j in names])  # robot order from sensor order
        self._feet = [m.getFrameId(f) for f in FEET]
        self.dt, self.delay = float(dt), delay
        self._alpha_v = self.dt / (velocity_time_constant + self.dt)
        self._alpha_tilt = self.dt / (tilt_time_constant + self.dt)
        self._q0 = q0.copy()
        self._q = np.zeros(m.nq)
        self._q[6] = 1.0  # the kinematics pass puts the base at the origin
        self.reset()

    def reset(self) -> None:
        """Anchor both soles at the start configuration; forget the velocities and the tilt filter."""
        pin.framesForwardKinematics(self.m, self.data, self._q0)
        self.anchor: dict[str, pin.SE3] = {}
        for f, fid in zip(FEET, self._feet, strict=True):
            M = self.data.oMf[fid]
            p = M.translation.copy()
            p[2] = 0.0
            self.anchor[f] = pin.SE3(_yaw_only(M.rotation), p)
        self.stance = set(FEET)
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # com, base pos, base rot
        self._com_vel = np.zeros(3)
        self._base_vel = np.zeros(6)
        self._tilt: tuple[float, float] | None = None
        self._bias_sum = np.zeros(3)  # sum of log3(R_imu R_kin^T) over the calibration ticks
        self._rate_sum = np.zeros(3)
        self._rate_n = 0
        self._bias_n = 0
        self._R_kin_prev: np.ndarray | None = None
        self.imu_offset = np.eye(3)  # the IMU's world frame in the estimator's (R_imu = offset R_true), calibrated
        self.gyro_bias = np.zeros(3)  # [rad/s] the gyroscope's zero-rate offset (pelvis frame), calibrated
        self._t_prev: float | None = None
        self.last_feet: dict[str, pin.SE3] = {}

    @property
    def tilt_bias(self) -> np.ndarray:
        """[rad] (roll, pitch) of the calibrated IMU orientation offset (its tilt bias, world axes)."""
        v = pin.log3(self.imu_offset)
        return np.array([v[0], v[1]])

    def update(self, sensors: Sensors, phase: str) -> StateEstimate:
        """The state estimate from this tick's ``sensors`` and the planned ``phase`` (one of ``PHASES``)."""
        if phase not in PHASES:
            raise InvalidInput(f"phase {phase!r} is not one of {PHASES}")
        pos = np.asarray(sensors.position, dtype=float)
        if pos.shape != (len(self.joint_names),) or not np.isfinite(pos).all():
            raise InvalidInput(f"joint positions must be finite with shape ({len(self.joint_names)},)")
        m, data = self.m, self.data
        q = self._q
        q[7:] = pos[self._cols]
        # One kinematics pass with the base at the origin: the CoM and the soles in the pelvis frame.
        com_b = pin.centerOfMass(m, data, q).copy()
        pin.updateFramePlacements(m, data)
        in_base = {f: data.oMf[fid].copy() for f, fid in zip(FEET, self._feet, strict=True)}
        stance = set(STANCE[phase])
        # A sole that becomes stance is anchored where the last estimate put it (projected onto the floor).
        for f in stance - self.stance:
            M = self.last_feet.get(f, self.anchor[f])
            p = M.translation.copy()
            p[2] = 0.0
            self.anchor[f] = pin.SE3(_yaw_only(M.rotation), p)
        self.stance = stance
        R_kin = _mean_rotation([self.anchor[f].rotation @ in_base[f].rotation.T for f in sorted(stance)])
        R = R_kin
        imu = sensors.imu
        if imu is not None:
            R = self._fuse_imu(R_kin, imu, sensors.t)
        ps = [self.anchor[f].translation - R @ in_base[f].translation for f in sorted(stance)]
        p = ps[0] if len(ps) == 1 else 0.5 * (ps[0] + ps[1])
        base = pin.SE3(R, p)
        self.last_feet = {f: base * M for f, M in in_base.items()}
        com = R @ com_b + p
        if self._prev is not None:
            c0, p0, R0 = self._prev
            a = self._alpha_v
            self._com_vel += a * ((com - c0) / self.dt - self._com_vel)
            w = pin.log3(R @ R0.T) / self.dt
            self._base_vel += a * (np.concatenate([(p - p0) / self.dt, w]) - self._base_vel)
        self._prev = (com, p, R)
        lag = self.delay * self.dt
        base_p = p + self._base_vel[:3] * lag
        R_pred = pin.exp3(self._base_vel[3:] * lag) @ R
        quat = pin.Quaternion(R_pred).normalized().coeffs()
        return StateEstimate(
            t=float(sensors.t) + lag,
            base=np.concatenate([base_p, quat]),
            base_velocity=self._base_vel.copy(),
            com=com + self._com_vel * lag,
            com_velocity=self._com_vel.copy(),
            soles=np.array([self.anchor[f].translation for f in FEET]),
        )

    def _fuse_imu(self, R_kin: np.ndarray, imu, t: float) -> np.ndarray:
        """Roll and pitch from the complementary filter of the calibrated IMU; yaw from the kinematics."""
        o = np.asarray(imu.orientation, dtype=float)
        w = np.asarray(imu.angular_rate, dtype=float)
        if o.shape != (4,) or w.shape != (3,) or not (np.isfinite(o).all() and np.isfinite(w).all()):
            raise InvalidInput("IMU orientation must be a finite (4,) quaternion and its rate a finite (3,) vector")
        R_imu = pin.Quaternion(o[3], o[0], o[1], o[2]).normalized().toRotationMatrix()
        R_kin_prev, self._R_kin_prev = self._R_kin_prev, R_kin
        if self._bias_n < self.calibration_ticks:
            if self.stance == set(FEET):  # both soles flat: the kinematics' orientation is the truth
                self._bias_sum += pin.log3(R_imu @ R_kin.T)
                self._bias_n += 1
                self.imu_offset = pin.exp3(self._bias_sum / self._bias_n)
                if R_kin_prev is not None:  # the rate over the last tick, as the gyroscope averages it
                    self._rate_sum += w - pin.log3(R_kin_prev.T @ R_kin) / self.dt
                    self._rate_n += 1
                    self.gyro_bias = self._rate_sum / self._rate_n
            if self._bias_n < self.calibration_ticks:
                self._tilt = None
                return R_kin
        roll_m, pitch_m, _ = _tilt_yaw(self.imu_offset.T @ R_imu)
        w = w - self.gyro_bias
        if self._tilt is None:
            roll, pitch = roll_m, pitch_m
        else:
            roll, pitch = self._tilt
            # Euler-rate of roll and pitch from the body rate (small-angle safe up to the fall threshold).
            cr, sr, tp = math.cos(roll), math.sin(roll), math.tan(pitch)
            roll_dot = w[0] + (sr * w[1] + cr * w[2]) * tp
            pitch_dot = cr * w[1] - sr * w[2]
            a = self._alpha_tilt
            roll = (1 - a) * (roll + roll_dot * self.dt) + a * roll_m
            pitch = (1 - a) * (pitch + pitch_dot * self.dt) + a * pitch_m
        self._tilt = (roll, pitch)
        _, _, yaw = _tilt_yaw(R_kin)
        return pin.rpy.rpyToMatrix(roll, pitch, yaw)
