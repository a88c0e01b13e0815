"""The player on the fake back end: the normal sequence and every fault ending in the safe sequence."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.fake import FakeRobot
from poppy_ctrl.robot_io.interface import MotorGains, RobotFault
from poppy_ctrl.robot_io.player import (
    ABORTED,
    COMPLETED,
    INTERRUPTED,
    SETTLE_SPEED,
    Limits,
    Motion,
    play,
    quintic,
    sigint_noted,
)
from poppy_ctrl.robot_io.run_log import write_run_log

NAMES = ("a", "b", "c")
GOAL_TOL = 1e-12  # [rad] goals sent vs the motion (the same interpolation)
STAND_TOL = 1e-9  # [rad] the last settle goal is the stand pose
WALK_GAINS = MotorGains(p=128)
BEFORE = MotorGains(p=32, i=4, torque_limit=0.7)


def _motion(duration=1.0, gains=True) -> Motion:
    t = np.arange(0, duration + 1e-9, 0.02)
    q = np.stack([0.3 * np.sin(2 * np.pi * t), 0.2 * t, -0.1 * np.ones_like(t)], axis=1)
    return Motion(t=t, joint_names=NAMES, q=q, gains=dict.fromkeys(NAMES, WALK_GAINS) if gains else None)


def _robot(**kw) -> FakeRobot:
    kw.setdefault("initial", _motion().q[0])
    return FakeRobot(NAMES, lag=1.0, gains=dict.fromkeys(NAMES, BEFORE), **kw)


STAND = np.array([0.05, -0.05, 0.0])


def _assert_safe_sequence(robot: FakeRobot, result):
    stages = result.log.stage
    assert "abort_hold" in stages and "settle" in stages
    assert stages.index("abort_hold") < stages.index("settle")
    assert np.max(np.abs(robot.goals_sent[-1] - STAND)) < STAND_TOL  # settled in the stand pose
    assert result.gains_restored and robot.gains() == dict.fromkeys(NAMES, BEFORE)
    assert robot.gains_log[0] == dict.fromkeys(NAMES, WALK_GAINS)  # the walk's gains were in force first
    settle = np.array([g for g, s in zip(result.log.goal, stages) if s == "settle"])
    assert np.max(np.abs(np.diff(settle, axis=0))) <= SETTLE_SPEED * 0.02 * 1.001  # slowly


def test_completed_run_streams_the_motion_and_restores_the_gains():
    robot, motion = _robot(), _motion()
    result = play(robot, motion, STAND)
    assert result.status == COMPLETED and result.exit_code == 0 and result.cause is None
    assert result.lead_in_s == 0.0  # the robot starts in the first frame
    play_goals = [g for g, s in zip(result.log.goal, result.log.stage) if s == "play"]
    expected = [motion.at(k * 0.02) for k in range(len(play_goals))]
    assert len(play_goals) == len(motion.t)
    assert np.max(np.abs(np.array(play_goals) - np.array(expected))) < GOAL_TOL
    assert robot.gains_log == [dict.fromkeys(NAMES, WALK_GAINS), dict.fromkeys(NAMES, BEFORE)]
    assert result.gains_restored and result.deadline_misses == 0


def test_lead_in_from_a_distant_pose_at_a_safe_speed():
    motion = _motion()
    robot = _robot(initial=motion.q[0] + np.array([0.5, 0, 0]))
    result = play(robot, motion, STAND)
    assert result.status == COMPLETED and result.start_error == pytest.approx(0.5)
    lead = np.array([g for g, s in zip(result.log.goal, result.log.stage) if s == "lead_in"])
    assert len(lead) > 0 and np.allclose(lead[-1], motion.q[0])
    assert np.max(np.abs(np.diff(lead, axis=0))) / 0.02 <= motion.lead_in_speed * 1.001
    assert all(t < 0 for t, s in zip(result.log.t, result.log.stage) if s == "lead_in")


def test_no_lead_in_within_the_start_tolerance():
    motion = _motion()
    robot = _robot(initial=motion.q[0] + math.radians(4))
    assert play(robot, motion, STAND).lead_in_s == 0.0


def test_temperature_past_the_limit_aborts_safely(tmp_path):
    robot = _robot(heat={"b": (0.2, 100.0)})  # 35 C + 100 C/s from t = 0.2 s: past 65 C at 0.5 s
    result = play(robot, _motion(), STAND, Limits(max_temp=65))
    assert result.status == ABORTED and result.exit_code == 3
    assert "motor b" in result.cause and "65" in result.cause
    _assert_safe_sequence(robot, result)
    path = write_run_log(tmp_path / "run.csv", result.log)
    rows = list(csv.DictReader(path.open()))
    assert rows[-1]["stage"] == "settle" and float(rows[-1]["temp_b"]) > 65
    assert rows[0]["p_a"] == "128" and rows[-1]["p_a"] == "128"  # gains in force while logged


def test_a_lost_motor_aborts_safely(tmp_path):
    robot = _robot(lose={"c": 0.4})
    result = play(robot, _motion(), STAND)
    assert result.status == ABORTED and "motor c stopped answering" in result.cause
    _assert_safe_sequence(robot, result)
    rows = list(csv.DictReader(write_run_log(tmp_path / "run.csv", result.log).open()))
    assert rows[-1]["c"] == "" and rows[0]["c"] != ""  # not answering: no value


def test_a_voltage_drop_aborts_safely():
    robot = _robot(voltage_drop=(0.3, 9.0))
    result = play(robot, _motion(), STAND)
    assert result.status == ABORTED and "9.0 V" in result.cause
    _assert_safe_sequence(robot, result)


def test_tracking_error_beyond_the_bound_aborts_safely():
    robot = FakeRobot(NAMES, initial=_motion().q[0], lag=0.02, gains=dict.fromkeys(NAMES, BEFORE))  # sluggish
    result = play(robot, _motion(), STAND, Limits(max_tracking_error=math.radians(5)))
    assert result.status == ABORTED and "from its goal" in result.cause
    _assert_safe_sequence(robot, result)


def test_ctrl_c_mid_walk_ends_in_the_safe_sequence(tmp_path):
    robot = _robot(sigint_at=0.5)
    with sigint_noted() as stop:
        result = play(robot, _motion(), STAND, stop=stop)
    assert result.status == INTERRUPTED and result.exit_code == 130 and "Ctrl-C" in result.cause
    _assert_safe_sequence(robot, result)
    assert write_run_log(tmp_path / "run.csv", result.log).is_file()


def test_a_failing_back_end_still_gets_its_gains_back():
    class Failing(FakeRobot):
        def read(self):
            if self.tick >= 10:
                raise RobotFault("the bus went away (motor b)")
            return super().read()

    robot = Failing(NAMES, initial=_motion().q[0], lag=1.0, gains=dict.fromkeys(NAMES, BEFORE))
    result = play(robot, _motion(), STAND)
    assert result.status == ABORTED and "bus went away" in result.cause
    assert result.gains_restored and robot.gains() == dict.fromkeys(NAMES, BEFORE)


def test_deadline_misses_are_counted():
    robot = _robot(late_ticks=[3, 7, 8])
    result = play(robot, _motion(), STAND)
    assert result.deadline_misses == 3 and sum(result.log.missed) == 3


def test_closed_loop_controller_replaces_the_goals():
    robot, motion = _robot(), _motion()
    seen = []

    def controller(k, t, sensors):
        seen.append(k)
        return motion.at(t) + 0.01

    result = play(robot, motion, STAND, controller=controller)
    assert result.status == COMPLETED and seen[:3] == [0, 1, 2]
    assert np.allclose(robot.goals_sent[0], motion.q[0] + 0.01)


def test_refusals():
    with pytest.raises(InvalidInput, match="not the robot's"):
        play(FakeRobot(["x", "y", "z"]), _motion(), STAND)
    with pytest.raises(InvalidInput, match="max temperature"):
        Limits(max_temp=200)
    with pytest.raises(InvalidInput, match="increasing"):
        Motion(t=np.array([0.0, 0.0]), joint_names=("a",), q=np.zeros((2, 1)))


def test_quintic_ends_on_target_within_speed():
    g = quintic(np.zeros(2), np.array([1.0, -0.5]), 0.5, 1.0, 0.02)
    assert np.allclose(g[-1], [1.0, -0.5])
    assert np.max(np.abs(np.diff(g, axis=0))) / 0.02 <= 0.5 * 1.001


@pytest.mark.parametrize("answer, confirmed", [("y\n", True), ("yes\n", True), ("\n", False), ("n\n", False)])
def test_the_real_robot_prompt_needs_a_yes(monkeypatch, capsys, answer, confirmed):
    import io

    from poppy_ctrl.cli.play import _confirm
    from poppy_ctrl.robot_io.player import StopFlag

    monkeypatch.setattr("sys.stdin", io.StringIO(answer))
    motion = _motion()
    robot = _robot(initial=motion.q[0] + np.array([0.2, 0, 0]))
    assert _confirm(None, robot, motion, StopFlag()) is confirmed
    out = capsys.readouterr().out
    assert "11.5 deg (a)" in out and "[y/N]" in out
    assert robot.goals_sent == []  # nothing moved while asking
