"""Open-loop replay in MuJoCo: a standing robot stays up, an infeasible lean falls, pushes, saturation, ZOH goals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.report import build_report
from poppy_ctrl.sim.scenarios import synthesize

G = 9.81
STAND_Z_TOL = 0.02  # [m] a standing pelvis stays within this of its start height
STAND_TILT_TOL = math.radians(5.0)  # [rad] and this upright
SLIP_TOL = 0.005  # [m] sole slip allowed while standing
WEIGHT_TOL = 0.03  # relative: soles carry the weight when nothing moves
FALLEN_Z = 0.25  # [m] a pelvis below this has certainly fallen (standing: ~0.39 m)


@pytest.fixture(scope="module")
def sm():
    return default_model()


@pytest.fixture(scope="module")
def stand(sm):
    return synthesize(sm, "stand", 5.0)


def _tilt(base: np.ndarray) -> np.ndarray:
    qx, qy = base[:, 3], base[:, 4]
    return np.arccos(np.clip(1 - 2 * (qx**2 + qy**2), -1, 1))


def test_standing_robot_stays_up_for_5_s(sm, stand):
    r = replay(sm, stand, hold=0.0)
    assert r.t[-1] == pytest.approx(5.0), "5 s of standing must be simulated"
    assert r.fall_time is None, f"standing robot reported fallen at {r.fall_time} s ({r.fall_cause})"
    z0 = stand.base[0, 2]
    assert np.all(np.abs(r.base[:, 2] - z0) < STAND_Z_TOL), f"pelvis height left {z0} +- {STAND_Z_TOL} m"
    assert np.all(_tilt(r.base) < STAND_TILT_TOL), f"pelvis tilted {math.degrees(_tilt(r.base).max()):.1f} deg"
    last = r.t >= 4.0
    weight = sm.total_mass * G
    fz = r.force[last, :, 2].sum(axis=1)
    assert np.all(np.abs(fz - weight) < WEIGHT_TOL * weight), f"soles carry {fz.min()}..{fz.max()} N of {weight} N"
    half_l = 0.145 / 2
    outer_y = abs(stand.soles[0, 0, 1]) + 0.05 / 2
    cop = r.cop[last]
    assert np.all(np.abs(cop[:, 0]) <= half_l) and np.all(np.abs(cop[:, 1]) <= outer_y), "CoP outside the soles"
    rep = build_report(r)
    assert rep["fell"] is False and rep["fall_time_s"] is None
    assert rep["max_sole_slip_m"] < SLIP_TOL, f"standing soles slipped {rep['max_sole_slip_m']} m"


def test_forward_lean_beyond_the_soles_falls_and_is_reported(sm):
    lean = synthesize(sm, "lean", 3.0)
    assert lean.com[-1, 0] > 0.145 / 2 + 0.05, "the test trajectory must put the CoM well in front of the toes"
    r = replay(sm, lean, hold=1.0)
    assert r.base[-1, 2] < FALLEN_Z, f"pelvis still at {r.base[-1, 2]} m: the lean did not throw the robot over"
    assert r.fall_time is not None and 0.5 < r.fall_time < r.t[-1], f"fall time {r.fall_time}"
    k = int(np.searchsorted(r.t, r.fall_time))
    assert not r.fallen[:k].any() and r.fallen[k:].all(), "the fallen flag must switch on once and stay on"
    rep = build_report(r)
    assert rep["fell"] is True and rep["fall_criterion"] in ("pelvis height", "pelvis tilt", "body contact")
    assert rep["fall_tilt_direction"] == "forward" and rep["fall_cause"].startswith(rep["fall_criterion"])


def test_a_hard_push_topples_the_standing_robot_and_a_light_one_does_not(sm, stand):
    light = replay(sm, stand, pushes=[Push(1.0, 1.0, 0.0, 0.1)], hold=0.0)
    assert light.fall_time is None, f"a 0.1 N s push felled the robot at {light.fall_time} s"
    hard = replay(sm, stand, pushes=[Push(1.0, 0.0, 40.0, 0.2)], hold=0.0)
    assert hard.fall_time is not None and hard.fall_time > 1.0, "an 8 N s sideways push must topple it after 1 s"
    assert hard.base[-1, 2] < FALLEN_Z


def test_a_far_goal_step_saturates_that_actuator(sm, stand):
    walk = synthesize(sm, "stand", 2.0)
    j = walk.joint_names.index("l_knee_y")
    walk.q[(walk.t >= 1.0) & (walk.t < 1.5), j] = 1.2  # a 69 deg step of the knee goal
    r = replay(sm, walk, hold=0.0)
    sat = r.saturation_time
    assert sat["l_knee_y"] > 0.05, f"the knee saturated only {sat['l_knee_y']} s"
    assert replay(sm, stand, hold=0.0).saturation_time["l_knee_y"] == 0.0, "standing must not saturate"


def test_goals_are_sampled_every_20_ms_and_held(sm):
    walk = synthesize(sm, "squat", 1.0, rate=10.0)  # rows every 100 ms
    r = replay(sm, walk, hold=0.1)
    assert np.allclose(np.diff(r.t), 0.02), "one record every 20 ms"
    assert len(r.t) == round(1.1 / 0.02) + 1
    for i in range(len(walk.joint_names)):
        expected = np.interp(r.t, walk.t, walk.q[:, i])
        assert np.allclose(r.goal[:, i], expected, atol=1e-12), f"goal of {walk.joint_names[i]} is not the file's"


def test_timestep_1_ms_and_2_ms_agree_on_standing(stand):
    for ts in (0.001, 0.002):
        sm = default_model(timestep=ts)
        r = replay(sm, stand, hold=0.0)
        assert r.timestep == ts and r.fall_time is None, f"{ts} s steps: fell at {r.fall_time}"


def test_walk_for_another_joint_set_is_refused(sm, stand):
    walk = synthesize(sm, "stand", 0.2)
    walk.joint_names = [*walk.joint_names[:-1], "r_ankle_x"]
    with pytest.raises(InvalidInput, match="r_ankle_x"):
        replay(sm, walk)


@pytest.mark.parametrize("push", [(-1.0, 1, 0, 0.1), (0.0, 1, 0, 0.0), (0.0, math.nan, 0, 0.1)])
def test_bad_push_is_refused(push):
    with pytest.raises(InvalidInput):
        Push(*push)
