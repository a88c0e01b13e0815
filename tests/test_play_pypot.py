"""The whole play sequence on pypot's dummy robot (``PoppyHumanoid(simulator='dummy')``), and pypot with no robot.

What is compared: the goals pypot holds on its motors, read back through pypot's ``goal_position`` (user
degrees) right after each tick's write, against the Move file interpolated at the tick (GOAL_TOL); the lead-in
from the dummy's zero pose; the pid and torque limit on pypot's motors during the walk (the walk's) and after it
(what they were before).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

REASON = "pypot / poppy-humanoid not installed: they come with the `robot` extra"
pytest.importorskip("pypot", reason=REASON)
pytest.importorskip("poppy_humanoid", reason=REASON)

from poppy_ctrl.cli import main  # noqa: E402
from poppy_ctrl.robot_io.interface import MotorGains, RobotUnavailable  # noqa: E402
from poppy_ctrl.robot_io.motion_file import read_move  # noqa: E402
from poppy_ctrl.robot_io.player import COMPLETED, play  # noqa: E402
from poppy_ctrl.robot_io.pypot_move import STAND_POSE_DEG  # noqa: E402
from poppy_ctrl.robot_io.pypot_robot import PypotRobot  # noqa: E402

GOAL_TOL = 0.05  # [deg] goals on pypot's motors vs the file's, interpolated
TIMEOUT = 120  # [s] a subprocess


@pytest.fixture(scope="module")
def move(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk")
    path = out / "walk.json"
    assert main(["walk", "tasks/walk_in_place_paper.toml", "--out", str(out / "walk.csv"), "--move", str(path)]) == 0
    return path


class Recording(PypotRobot):
    """Reads back, after each write, the goals pypot holds on the motors (user degrees) and their gains."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.held: list[np.ndarray] = []
        self.pids: list[tuple] = []

    def write_goals(self, goals):
        super().write_goals(goals)
        self.held.append(np.array([m.goal_position for m in self._motors]))
        self.pids.append((self._motors[0].pid, self._motors[0].torque_limit))


def test_whole_sequence_on_pypots_dummy(move):
    motion = read_move(move)
    assert motion.gains is not None  # the .start.json's recommended gains
    robot = Recording(motion.joint_names, simulator="dummy")
    try:
        for m in robot._motors:  # the gains the user had before (poppy-humanoid's stand_position writes these)
            m.pid, m.torque_limit = (4, 2, 0), 70.0
        before = robot.gains()
        stand = np.radians([STAND_POSE_DEG.get(j, 0.0) for j in motion.joint_names])
        result = play(robot, motion, stand)
        after = robot.gains()
        pids_after = [(m.pid, m.torque_limit) for m in robot._motors]
    finally:
        robot.close()
    assert result.status == COMPLETED, result.cause
    assert result.lead_in_s > 0 and result.start_error > np.radians(5)  # the dummy starts at 0, the walk bent
    stages = np.array(result.log.stage)
    held = np.array(robot.held)
    sent_stage = stages[: len(held)]
    lead = held[sent_stage == "lead_in"]
    assert np.allclose(lead[-1], np.degrees(motion.q[0]), atol=GOAL_TOL)
    t = np.array(result.log.t[: len(held)])[sent_stage == "play"]
    expected = np.array([np.degrees(motion.at(x)) for x in t])
    assert np.max(np.abs(held[sent_stage == "play"] - expected)) < GOAL_TOL
    assert len(t) == len(motion.t)
    g = motion.gains[motion.joint_names[0]]
    assert robot.pids[-1] == ((g.p / 8, 0.0, 0.0), 100.0 * g.torque_limit)  # the walk's gains in force
    assert after == before and result.gains_restored
    assert pids_after[0][1] == 70.0 and before[motion.joint_names[0]] == MotorGains(p=32, i=4, torque_limit=0.7)


def test_pypot_without_a_robot_is_one_typed_line():
    with pytest.raises(RobotUnavailable, match="no Poppy answered") as e:
        PypotRobot(["l_knee_y"])
    assert "\n" not in str(e.value)


def test_cli_pypot_without_a_robot_exits_2_with_one_line(move, tmp_path):
    log = tmp_path / "run.csv"
    p = subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", "play", str(move), "--robot", "pypot", "--yes", "--log", str(log)],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "no Poppy answered" in lines[0] and "Traceback" not in p.stderr, p.stderr
    assert p.stdout == "" and not log.exists()


def test_a_dummy_run_log_overlays_its_plan_in_the_viewer(move, tmp_path, capsys):
    from poppy_ctrl.viewer import read_trajectory

    walk = move.with_name("walk.csv")
    log, html = tmp_path / "run.csv", tmp_path / "run.html"
    assert main(["play", str(walk), "--robot", "dummy", "--log", str(log)]) == 0
    assert "deadline miss" in capsys.readouterr().out
    from poppy_ctrl.exceptions import InvalidInput

    with pytest.raises(InvalidInput, match="not a trajectory the viewer reads"):  # no pelvis pose of its own
        read_trajectory(log)
    assert main(["view", str(log), "--plan", str(walk), "--html", str(html)]) == 0
    assert "pelvis drawn where the plan has it" in capsys.readouterr().out and html.stat().st_size > 0
