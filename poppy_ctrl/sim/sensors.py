"""What the simulated robot measures: joint encoders (quantised, one tick late) and a pelvis IMU (noisy, biased).

Returns :class:`poppy_ctrl.robot_io.interface.Sensors`, the type the robot's back ends return, so the
controller that reads it (:class:`poppy_ctrl.walking.stabilizer.SensorFeedback`) is the robot's.

- **Encoders**: the MX's 12-bit contactless encoder, 0.088 deg steps (Robotis e-manual), read by pypot's
  50 Hz loop: the value the controller gets at tick ``k`` is the one sampled at tick ``k - delay``. The IMU is
  read in the same loop and arrives with the same delay (ASSUMED).
- **IMU** (``ImuSpec``): a cheap MEMS part, the Bosch BNO055 (datasheet BST-BNO055-DS000): gyroscope noise
  density 0.014 deg/s/sqrt(Hz), zero-rate offset up to +-1 deg/s; its fused orientation is modelled as the true
  pelvis orientation tilted by a constant bias (``tilt_bias``, ASSUMED 1 deg after calibration: the
  accelerometer's zero-g offset, up to +-80 mg = 4.6 deg uncalibrated, sets it) plus white noise of the
  accelerometer's noise density (150 ug/sqrt(Hz)) over the 50 Hz sample band. Biases are drawn once per run
  with the given seed; the same seed gives the same stream. The angular rate is the gyroscope's band-limited
  output: the pelvis's mean body rate over the last tick (its rotation between two reads / 20 ms), not the
  simulator's instantaneous rate, which carries contact and servo vibrations far above the 25 Hz a 50 Hz read
  can represent and which a real gyroscope's on-chip low-pass filter removes (the BNO055's is configurable from
  12 to 523 Hz; a boxcar over the 20 ms tick, ASSUMED here, passes about 22 Hz). Sampled instantaneously, those
  vibrations alias into a drift of 1-2 deg per single support when the rate is integrated.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import Imu, Sensors
from poppy_ctrl.sim.servo import ENCODER_RESOLUTION

SAMPLE_RATE = 50.0  # [Hz] pypot's loop


@dataclass(frozen=True)
class ImuSpec:
    """Noise and bias of the pelvis IMU (defaults: Bosch BNO055 datasheet figures, see the module docstring)."""

    gyro_noise_density: float = math.radians(0.014)  # [rad/s/sqrt(Hz)]
    gyro_bias: float = math.radians(1.0)  # [rad/s] largest zero-rate offset per axis
    tilt_noise_density: float = 150e-6  # [g/sqrt(Hz)] accelerometer noise -> tilt noise [rad/sqrt(Hz)]
    tilt_bias: float = math.radians(1.0)  # [rad] largest orientation bias per axis (ASSUMED, calibrated)

    def __post_init__(self):
        for name in ("gyro_noise_density", "gyro_bias", "tilt_noise_density", "tilt_bias"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InvalidInput(f"IMU {name} {v!r} must be a finite number >= 0")


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (w, x, y, z) quaternions."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, a, b)
    return out


class SimSensors:
    """Reads :class:`Sensors` from MuJoCo data ``d`` once per tick (see the module docstring)."""

    def __init__(
        self,
        d: mujoco.MjData,
        qadr,
        root_qadr: int,
        root_dofadr: int,
        imu: ImuSpec | None = None,
        delay: int = 1,
        seed: int = 0,
        resolution: float = ENCODER_RESOLUTION,
    ):
        if not (isinstance(delay, int) and 0 <= delay <= 5):
            raise InvalidInput(f"encoder delay {delay!r} must be an integer number of ticks in [0, 5]")
        self.d, self.qadr, self.root_q, self.root_v = d, np.asarray(qadr), root_qadr, root_dofadr
        self.imu, self.delay, self.res = imu, delay, resolution
        self.rng = np.random.default_rng(seed)
        self._buf: deque = deque(maxlen=delay + 1)
        if imu is not None:
            self._gyro_bias = self.rng.uniform(-imu.gyro_bias, imu.gyro_bias, 3)
            self._tilt_bias = self.rng.uniform(-imu.tilt_bias, imu.tilt_bias, 2)
            band = math.sqrt(SAMPLE_RATE / 2)
            self._gyro_sigma = imu.gyro_noise_density * band
            self._tilt_sigma = imu.tilt_noise_density * band  # [g] ~ [rad] for small tilts
        self.nj = len(self.qadr)
        self._prev_wxyz: np.ndarray | None = None  # the pelvis orientation at the previous read (gyro band limit)
        self._prev_t: float | None = None

    def read(self, t: float) -> Sensors:
        """The sensors at time ``t`` [s]: call once per tick, in order."""
        d = self.d
        q = d.qpos[self.qadr]
        enc = np.round(q / self.res) * self.res if self.res > 0 else q.copy()
        imu = None
        if self.imu is not None:
            wxyz = d.qpos[self.root_q + 3 : self.root_q + 7].copy()
            tilt = self._tilt_bias + self.rng.normal(0.0, self._tilt_sigma, 2)
            err = np.empty(4)
            mujoco.mju_axisAngle2Quat(
                err, np.array([tilt[0], tilt[1], 0.0]) / max(np.linalg.norm(tilt), 1e-12), float(np.linalg.norm(tilt))
            )
            o = _quat_mul(err, wxyz)  # a world-frame tilt error
            rate = self._band_limited_rate(wxyz, float(t)) + self._gyro_bias + self.rng.normal(0.0, self._gyro_sigma, 3)
            imu = Imu(orientation=np.array([o[1], o[2], o[3], o[0]]), angular_rate=rate.copy())
        self._buf.append((enc, imu))
        position, imu = self._buf[0]  # the sample ``delay`` ticks ago (the first one until the buffer fills)
        return Sensors(
            t=float(t), position=np.array(position), temperature=np.full(self.nj, np.nan), voltage=math.nan, imu=imu
        )

    def _band_limited_rate(self, wxyz: np.ndarray, t: float) -> np.ndarray:
        """The pelvis's mean angular rate [rad/s] in its own frame since the previous read (the instantaneous
        rate at the first read)."""
        prev, t_prev = self._prev_wxyz, self._prev_t
        self._prev_wxyz, self._prev_t = wxyz, t
        if prev is None or t_prev is None or not t > t_prev:
            return self.d.qvel[self.root_v + 3 : self.root_v + 6].copy()
        inv = np.empty(4)
        mujoco.mju_negQuat(inv, prev)
        dq = _quat_mul(inv, wxyz)  # the rotation from the previous orientation to this one, in the body frame
        w = np.empty(3)
        mujoco.mju_quat2Vel(w, dq, t - t_prev)
        return w
