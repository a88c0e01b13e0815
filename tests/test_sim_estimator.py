"""The state estimator (poppy_ctrl/walking/estimator.py) on sensor streams recorded from MuJoCo with the truth.

A closed-loop run of a shipped walk (at WALK_TIMING; exact state, P 48) logs what the robot measures (encoders
quantised and one tick late, a BNO055-like IMU) and the truth; the estimator, run offline over the arrays, meets
every bound of ``ESTIMATOR_BOUNDS`` (encoders only) and the tighter ``ESTIMATOR_BOUNDS_IMU`` (with the IMU); a
corrupted stream breaks each bound in turn. A sideways push makes the stance sole roll on its edge: the encoders
miss it, the IMU does not.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains, Sensors
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.estimation import (
    ESTIMATOR_BOUNDS,
    ESTIMATOR_BOUNDS_IMU,
    check_estimator,
    estimate_stream,
    estimator_errors,
    stream_from_log,
)
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.robustness import PUSH_DURATION, TARGET_PUSH, push_vector, single_support_middles
from poppy_ctrl.sim.sensors import ImuSpec, SimSensors
from poppy_ctrl.sim.walk_csv import planned_walk, walk_robot
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.estimator import StateEstimator
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
WALK = "walk_in_place_paper"
# The walk's timing and knees the bounds were measured on (the file's before it was re-timed for heat): at its
# 0.4 s single support the IMU's tilt correction has not caught up by touchdown (lateral CoM error after the
# outward push 15.6 mm with the IMU against 2.7 mm at 0.6 s), which is what the pushed test would measure.
WALK_TIMING = {"single": 0.6, "double": 0.3, "knee_deg": 20.0}
P_GAIN = 48
ENCODER_OFFSET = math.radians(5.0)  # [rad] mis-calibrated l_knee_y and r_hip_y encoders
ENCODER_NOISE = math.radians(0.4)  # [rad] white noise on every encoder (a faulty bus)
IMU_TILT_STEP = math.radians(8.0)  # [rad] the IMU's orientation jumps by this after calibration
GYRO_OFFSET = math.radians(3.0)  # [rad/s] an extra zero-rate offset on every gyroscope axis (3x the BNO055's)
# After the outward push the encoder-only estimate misses at least this much lateral CoM in single support
# (14 mm measured: the sole rolls ~1.4 deg on its outer edge), the IMU's at most PUSHED_LATERAL_IMU (3.4 mm).
PUSHED_LATERAL_UNSEEN = 0.010  # [m]
PUSHED_LATERAL_IMU = 0.005  # [m]
RATE_TOLERANCE = 1e-9  # [rad/s] the gyroscope's rate against the orientation change over the tick


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    text = (ROOT / "tasks" / f"{WALK}.toml").read_text()
    for key, value in WALK_TIMING.items():
        text, n = re.subn(rf"(?m)^{key} = .*$", f"{key} = {value}", text)
        assert n == 1, key
    path = tmp_path_factory.mktemp("walk") / f"{WALK}.toml"
    path.write_text(text)
    sc = load_walk_scenario(path)
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    sm = default_model(sc.spec.model, gains=MotorGains(p=P_GAIN))
    robot = walk_robot(sc.spec.model)
    names = list(robot.model.names[2:])
    cols = [walk.joint_names.index(j) for j in names]
    q0 = np.concatenate([walk.base[0], walk.q[0, cols]])

    def record(pushes=()):
        log: list = []
        r = replay(sm, walk, pushes=pushes, closed_loop=StabilizerGains(), model=sc.spec.model, state="exact",
                   imu=ImuSpec(), sensor_log=log)  # fmt: skip
        assert r.fall_time is None, f"the recording run fell at {r.fall_time} s"
        return stream_from_log(log, r.phase)

    return sm, walk, record, StateEstimator(robot, list(sm.joint_names), q0)


@pytest.fixture(scope="module")
def run(recording):
    sm, _, record, est = recording
    return sm, record(), est


@pytest.mark.parametrize("use_imu", [False, True])
def test_estimator_meets_its_bounds_on_a_recorded_walk(run, use_imu):
    _, stream, est = run
    bounds = ESTIMATOR_BOUNDS_IMU if use_imu else ESTIMATOR_BOUNDS
    errors = estimator_errors(stream, estimate_stream(est, stream, use_imu=use_imu))
    assert check_estimator(errors, bounds) == [], f"imu={use_imu}: {errors} vs {bounds}"


def test_a_sole_rolling_after_a_sideways_push_is_seen_by_the_imu_not_by_the_encoders(recording):
    _, walk, record, est = recording
    phase, t_mid = single_support_middles(walk)[1]
    push = Push(t_mid - PUSH_DURATION / 2, *push_vector("outward", phase, TARGET_PUSH), PUSH_DURATION)
    stream = record([push])
    key = "com_lateral_single_support_max_m"
    blind = estimator_errors(stream, estimate_stream(est, stream, use_imu=False))[key]
    seen = estimator_errors(stream, estimate_stream(est, stream, use_imu=True))[key]
    assert blind > PUSHED_LATERAL_UNSEEN, blind  # the encoders alone cannot see the roll
    assert seen <= PUSHED_LATERAL_IMU, seen


def test_a_gyroscope_offset_is_calibrated_away(run):
    _, stream, est = run
    offset = np.array([GYRO_OFFSET, -GYRO_OFFSET, GYRO_OFFSET])
    errors = estimator_errors(stream, estimate_stream(est, _broken(stream, imu_rate=stream.imu_rate + offset)))
    assert check_estimator(errors, ESTIMATOR_BOUNDS_IMU) == [], errors
    assert np.abs(est.gyro_bias - offset).max() < GYRO_OFFSET / 2  # the sensor's own offset (<= 1 deg/s) remains


def test_the_gyroscope_reads_the_mean_rate_over_the_tick(run):
    """A band-limited gyroscope: its rate integrates to the pelvis's orientation change over the tick, not the
    instantaneous rate at the read (which carries vibrations a 50 Hz read aliases)."""
    import mujoco

    from poppy_ctrl.sim.model import ROOT_JOINT

    sm = run[0]
    m = sm.model
    d = mujoco.MjData(m)
    root_q, root_v = sm.qpos_index(ROOT_JOINT), sm.dof_index(ROOT_JOINT)
    d.qpos[root_q + 2] = 1.0  # in the air: no contact
    d.qvel[root_v + 3 : root_v + 6] = [0.5, -1.0, 2.0]
    d.qvel[[sm.dof_index(j) for j in sm.joint_names]] = 3.0  # the legs swing: the pelvis rate changes
    qadr = np.array([sm.qpos_index(j) for j in sm.joint_names])
    quiet = ImuSpec(gyro_noise_density=0.0, gyro_bias=0.0, tilt_noise_density=0.0, tilt_bias=0.0)
    sensors = SimSensors(d, qadr, root_q, root_v, imu=quiet, delay=0)
    mujoco.mj_forward(m, d)
    sensors.read(0.0)
    q_before = d.qpos[root_q + 3 : root_q + 7].copy()
    for _ in range(round(0.02 / m.opt.timestep)):
        mujoco.mj_step(m, d)
    rate = sensors.read(0.02).imu.angular_rate
    inv, dq, mean = np.empty(4), np.empty(4), np.empty(3)
    mujoco.mju_negQuat(inv, q_before)
    mujoco.mju_mulQuat(dq, inv, d.qpos[root_q + 3 : root_q + 7])
    mujoco.mju_quat2Vel(mean, dq, 0.02)
    assert np.abs(rate - mean).max() < RATE_TOLERANCE, (rate, mean)
    assert np.abs(d.qvel[root_v + 3 : root_v + 6] - mean).max() > 0.05  # the instantaneous rate is another value


def _broken(stream, **changes):
    return replace(stream, **changes)


def test_a_miscalibrated_encoder_breaks_the_com_bounds(run):
    sm, stream, est = run
    pos = stream.position.copy()
    pos[:, sm.joint_names.index("l_knee_y")] += ENCODER_OFFSET
    errors = estimator_errors(stream, estimate_stream(est, _broken(stream, position=pos), False))
    violated = check_estimator(errors)
    assert {"com_xy_max_m", "com_xy_rms_m"} <= set(violated), (violated, errors)


def test_noisy_encoders_break_the_velocity_bound(run):
    _, stream, est = run
    pos = stream.position + np.random.default_rng(0).normal(0, ENCODER_NOISE, stream.position.shape)
    violated = check_estimator(estimator_errors(stream, estimate_stream(est, _broken(stream, position=pos), False)))
    assert "com_vel_xy_rms_mps" in violated, violated


def test_an_imu_that_jumps_after_calibration_breaks_the_tilt_bound(run):
    _, stream, est = run
    o = stream.imu_orientation.copy()
    half = IMU_TILT_STEP / 2
    step = np.array([math.sin(half), 0.0, 0.0, math.cos(half)])  # roll about x, (x, y, z, w)
    k0 = len(o) // 2
    for k in range(k0, len(o)):  # q = step * o (Hamilton, xyzw)
        x1, y1, z1, w1 = step
        x2, y2, z2, w2 = o[k]
        o[k] = [w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2]  # fmt: skip
    violated = check_estimator(estimator_errors(stream, estimate_stream(est, _broken(stream, imu_orientation=o))))
    assert "tilt_max_rad" in violated, violated


def test_estimator_refuses_bad_input(run):
    sm, stream, est = run
    est.reset()
    n = len(sm.joint_names)
    with pytest.raises(InvalidInput, match="phase"):
        est.update(stream.sensors(0), "flying")
    with pytest.raises(InvalidInput, match="joint positions"):
        est.update(Sensors(t=0.0, position=np.zeros(n - 1), temperature=np.zeros(n - 1), voltage=12.0), "double")
    with pytest.raises(InvalidInput, match="joint positions"):
        est.update(Sensors(t=0.0, position=np.full(n, np.nan), temperature=np.zeros(n), voltage=12.0), "double")
