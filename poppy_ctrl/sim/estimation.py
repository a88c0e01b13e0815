"""The estimator checked against the simulator's truth: sensor streams recorded from MuJoCo, errors, bounds.

A :class:`SensorStream` is what a robot run gives the estimator (per tick: time, encoder positions, IMU
orientation and rate if any, the planned support phase) next to the truth (MuJoCo's CoM, CoM velocity and
pelvis pose). :func:`estimate_stream` runs :class:`poppy_ctrl.walking.estimator.StateEstimator` over it,
:func:`estimator_errors` measures it and :func:`check_estimator` names each bound of ``ESTIMATOR_BOUNDS`` (encoders
only) or ``ESTIMATOR_BOUNDS_IMU`` it breaks. Plain arrays, so a stream can be saved (``np.savez``) and replayed offline.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import Imu, Sensors
from poppy_ctrl.walking.estimator import StateEstimate, StateEstimator

# Bounds the estimator meets on a recorded shipped walk while the robot is up (tests/test_sim_estimator.py).
# Encoders only: a stance sole rolling on its edge is invisible (the kinematics assume it flat), so the CoM's
# lateral error in single support reaches 5-6 mm unpushed and 14-32 mm after a 5 N, 0.1 s sideways push.
ESTIMATOR_BOUNDS = {
    "com_xy_max_m": 0.025,  # CoM horizontal error, worst tick
    "com_xy_rms_m": 0.006,
    "com_vel_xy_rms_mps": 0.06,  # CoM horizontal velocity error, RMS
    "tilt_max_rad": math.radians(3.0),  # pelvis z axis vs the truth's
    "com_lateral_single_support_max_m": 0.010,  # CoM error across the pelvis heading, worst single-support tick
}
# With the pelvis IMU (its orientation offset and gyroscope offset calibrated, roll and pitch from it): the
# rolling sole is seen. On the recorded walk the estimate is within 1.5 mm (0.7 mm RMS) and 0.2 deg; the
# estimator before the IMU calibration and the band-limited gyroscope model broke these bounds (3.6 mm,
# 2.5 mm RMS, 0.37 deg) and, with a 3 deg/s gyroscope offset, missed the lateral CoM by 15-21 mm.
ESTIMATOR_BOUNDS_IMU = {
    "com_xy_max_m": 0.003,
    "com_xy_rms_m": 0.0015,
    "com_vel_xy_rms_mps": 0.03,
    "tilt_max_rad": math.radians(0.3),
    "com_lateral_single_support_max_m": 0.003,
}


@dataclass
class SensorStream:
    """M ticks: t (M,), position (M, n) [rad], imu_orientation (M, 4) xyzw / imu_rate (M, 3) or None, phase (M,);
    truth: com (M, 3), com_velocity (M, 3), base (M, 7) [x, y, z, qx, qy, qz, qw]."""

    t: np.ndarray
    position: np.ndarray
    imu_orientation: np.ndarray | None
    imu_rate: np.ndarray | None
    phase: list[str]
    com: np.ndarray
    com_velocity: np.ndarray
    base: np.ndarray

    def sensors(self, k: int) -> Sensors:
        n = self.position.shape[1]
        imu = None
        if self.imu_orientation is not None:
            imu = Imu(orientation=self.imu_orientation[k], angular_rate=self.imu_rate[k])
        return Sensors(
            t=float(self.t[k]), position=self.position[k], temperature=np.full(n, np.nan), voltage=math.nan, imu=imu
        )


def stream_from_log(log: list, phase: list[str]) -> SensorStream:
    """A stream from the replay's ``sensor_log`` (one entry per tick) and the ticks' planned phases."""
    if not log:
        raise InvalidInput("the sensor log is empty")
    sens = [e[0] for e in log]
    has_imu = sens[0].imu is not None
    return SensorStream(
        t=np.array([s.t for s in sens]),
        position=np.array([s.position for s in sens]),
        imu_orientation=np.array([s.imu.orientation for s in sens]) if has_imu else None,
        imu_rate=np.array([s.imu.angular_rate for s in sens]) if has_imu else None,
        phase=list(phase[: len(log)]),
        com=np.array([e[1] for e in log]),
        com_velocity=np.array([e[2] for e in log]),
        base=np.array([e[3] for e in log]),
    )


def estimate_stream(estimator: StateEstimator, stream: SensorStream, use_imu: bool = True) -> list[StateEstimate]:
    """The estimator run over every tick of ``stream`` (reset first); ``use_imu`` False ignores the IMU."""
    estimator.reset()
    out = []
    for k in range(len(stream.t)):
        s = stream.sensors(k)
        if not use_imu and s.imu is not None:
            s = Sensors(t=s.t, position=s.position, temperature=s.temperature, voltage=s.voltage)
        out.append(estimator.update(s, stream.phase[k]))
    return out


def _z_axis(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def estimator_errors(stream: SensorStream, estimates: list[StateEstimate], skip: int = 2) -> dict:
    """Errors of ``estimates`` against the stream's truth, over ticks ``skip`` and later (the first ticks
    have no velocity yet): keys of ``ESTIMATOR_BOUNDS``."""
    if len(estimates) != len(stream.t):
        raise InvalidInput(f"{len(estimates)} estimates for {len(stream.t)} ticks")
    sl = slice(skip, None)
    com = np.array([e.com for e in estimates])[sl]
    vel = np.array([e.com_velocity for e in estimates])[sl]
    base = np.array([e.base for e in estimates])[sl]
    d_com = com[:, :2] - stream.com[sl, :2]
    e_com = np.linalg.norm(d_com, axis=1)
    e_vel = np.linalg.norm(vel[:, :2] - stream.com_velocity[sl, :2], axis=1)
    cos = np.clip(np.sum(_z_axis(base[:, 3:]) * _z_axis(stream.base[sl, 3:]), axis=1), -1, 1)
    x, y, z, w = (stream.base[sl, i] for i in (3, 4, 5, 6))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))  # the true pelvis heading
    lateral = np.abs(-np.sin(yaw) * d_com[:, 0] + np.cos(yaw) * d_com[:, 1])
    single = np.array([p in ("left", "right") for p in stream.phase[sl]], dtype=bool)
    return {
        "com_xy_max_m": float(e_com.max()),
        "com_xy_rms_m": float(math.sqrt(np.mean(e_com**2))),
        "com_vel_xy_rms_mps": float(math.sqrt(np.mean(e_vel**2))),
        "tilt_max_rad": float(np.arccos(cos).max()),
        "com_lateral_single_support_max_m": float(lateral[single].max()) if single.any() else 0.0,
    }


def check_estimator(errors: dict, bounds: dict | None = None) -> list[str]:
    """The names of the bounds ``errors`` exceeds (empty: every bound met)."""
    bounds = ESTIMATOR_BOUNDS if bounds is None else bounds
    return [k for k, b in bounds.items() if not errors[k] <= b]
