"""The state estimator (poppy_ctrl/walking/estimator.py) on sensor streams recorded from MuJoCo with the truth.

A closed-loop run of a shipped walk (exact state, P 48) logs what the robot measures (encoders quantised and
one tick late, a BNO055-like IMU) and the truth; the estimator, run offline over the arrays, meets every bound of
``ESTIMATOR_BOUNDS``; a corrupted stream breaks each bound in turn.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains, Sensors
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.estimation import (
    ESTIMATOR_BOUNDS,
    check_estimator,
    estimate_stream,
    estimator_errors,
    stream_from_log,
)
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import replay
from poppy_ctrl.sim.sensors import ImuSpec
from poppy_ctrl.sim.walk_csv import planned_walk, walk_robot
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.estimator import StateEstimator
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
WALK = "walk_in_place_paper"
P_GAIN = 48
ENCODER_OFFSET = math.radians(5.0)  # [rad] mis-calibrated l_knee_y and r_hip_y encoders
ENCODER_NOISE = math.radians(0.4)  # [rad] white noise on every encoder (a faulty bus)
IMU_TILT_STEP = math.radians(8.0)  # [rad] the IMU's orientation jumps by this after calibration


@pytest.fixture(scope="module")
def run():
    sc = load_walk_scenario(ROOT / "tasks" / f"{WALK}.toml")
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    sm = default_model(sc.spec.model, gains=MotorGains(p=P_GAIN))
    log: list = []
    r = replay(
        sm, walk, closed_loop=StabilizerGains(), model=sc.spec.model, state="exact", imu=ImuSpec(), sensor_log=log
    )
    assert r.fall_time is None, f"the recording run fell at {r.fall_time} s"
    stream = stream_from_log(log, r.phase)
    robot = walk_robot(sc.spec.model)
    names = list(robot.model.names[2:])
    cols = [walk.joint_names.index(j) for j in names]
    q0 = np.concatenate([walk.base[0], walk.q[0, cols]])
    return sm, stream, StateEstimator(robot, list(sm.joint_names), q0)


@pytest.mark.parametrize("use_imu", [False, True])
def test_estimator_meets_its_bounds_on_a_recorded_walk(run, use_imu):
    _, stream, est = run
    errors = estimator_errors(stream, estimate_stream(est, stream, use_imu=use_imu))
    assert check_estimator(errors) == [], f"imu={use_imu}: {errors} vs {ESTIMATOR_BOUNDS}"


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
