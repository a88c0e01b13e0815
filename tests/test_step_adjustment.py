"""Step adjustment in the closed loop (poppy_ctrl.walking.stabilizer), end to end in MuJoCo: the shipped real
forward walk with single supports of 0.6 s (the file now has 0.5 s, which takes this push without stepping) at
the recommended gains (P 48, BAM's m1 servos), estimated state with the pelvis IMU, pushed forward with target
A's 5 N for 0.1 s at mid single support. Without stepping it falls (the knees at stall as the robot catches up
with the plan); with the touchdowns moved by the DCM error and the plan re-anchored to them, it stays up."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from poppy_ctrl.scenarios.walk import walk_scenario_from_dict
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.robustness import PUSH_DURATION, TARGET_PUSH, push_vector, single_support_middles
from poppy_ctrl.sim.sensors import ImuSpec
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
WALK = "walk_forward_real"
DIRECTION = "forward"
SINGLE = 0.6  # [s] the walk before its redesign for target A (docs/physics.md)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def pushed():
    path = ROOT / "tasks" / f"{WALK}.toml"
    data = tomllib.loads(path.read_text())
    data["timing"]["single"] = SINGLE
    sc = walk_scenario_from_dict(data, path)
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    model = sc.spec.model
    sm = default_model(model, servo_model="m1", gains=recommended_gains(model))
    phase, t_mid = single_support_middles(walk)[1]
    push = Push(t_mid - PUSH_DURATION / 2, *push_vector(DIRECTION, phase, TARGET_PUSH), PUSH_DURATION)

    def run(gains):
        return replay(sm, walk, pushes=[push], closed_loop=gains, model=model, imu=ImuSpec())

    return run


def test_the_pushed_walk_stays_up_by_stepping(pushed):
    r = pushed(StabilizerGains())
    assert r.fall_time is None, f"fell at {r.fall_time} s ({r.fall_cause})"


def test_without_stepping_the_same_push_brings_it_down(pushed):
    r = pushed(replace(StabilizerGains(), step=0.0))
    assert r.fall_time is not None, "the walk no longer needs stepping: pick a push the ankles cannot absorb"
