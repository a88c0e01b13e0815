"""The whole play sequence on pypot's dummy robot (``PoppyHumanoid(simulator='dummy')``), and pypot with no robot.

What is compared: the goals pypot holds on its motors, read back through pypot's ``goal_position`` (user
degrees) right after each tick's write, against the Move file interpolated at the tick (GOAL_TOL); the lead-in
from the dummy's zero pose; the pid and torque limit on pypot's motors during the walk (the walk's) and after it
(what they were before).
"""

from __future__ import annotations

import subprocess
import sys
import time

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
STARVE_S = 0.1  # [s] longer than 10 deg at the dummy's 360 deg/s
CORRECTION_MIN = np.radians(0.1)  # [rad] the closed loop's goals differ from the plan by more than this somewhere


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


def test_the_dummys_positions_follow_their_goals_even_when_pypots_thread_starves():
    """pypot's dummy moves its motors in its own loop thread; a loaded host can starve it for 100 ms and more
    (a CI run froze the positions for 6 ticks, and the tracking monitor aborted a closed-loop walk). Starved
    here for good: its loop stopped. Each reading still moves the motors toward their goals at the dummy's
    360 deg/s."""
    from pypot.robot.controller import DummyController

    names = ("l_knee_y", "r_knee_y")
    robot = PypotRobot(names, simulator="dummy")
    try:
        loops = [c for c in robot.robot._controllers if isinstance(c, DummyController)]
        assert loops
        for c in loops:
            c.stop()  # pypot's thread no longer updates anything
        start = robot.read().position
        goal = start + np.radians([10.0, -10.0])
        robot.write_goals(goal)
        time.sleep(STARVE_S)
        np.testing.assert_allclose(robot.read().position, goal, atol=np.radians(GOAL_TOL))
    finally:
        robot.close()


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
    out = capsys.readouterr().out
    assert "deadline miss" in out and "(open loop, P 128," in out  # open loop's default gains (docs/robot.md)
    from poppy_ctrl.exceptions import InvalidInput

    with pytest.raises(InvalidInput, match="not a trajectory the viewer reads"):  # no pelvis pose of its own
        read_trajectory(log)
    assert main(["view", str(log), "--plan", str(walk), "--html", str(html)]) == 0
    assert "pelvis drawn where the plan has it" in capsys.readouterr().out and html.stat().st_size > 0


def test_closed_loop_on_the_dummy_runs_the_estimator_from_its_encoders_at_the_recommended_gains(move, tmp_path, capsys):
    """pypot's robot measures no CoM state: the closed loop is simulate's, on the state estimated from the
    encoders (the dummy has no IMU), with the recommended closed-loop gains; the goals it sends are the plan's
    corrected (servo feedforward, CoM shift), not the plan itself; --state exact is refused, naming why."""
    import csv

    from poppy_ctrl.walking.gains import recommended_gains

    walk = move.with_name("walk.csv")
    log = tmp_path / "run.csv"
    assert main(["play", str(walk), "--robot", "dummy", "--loop", "closed", "--log", str(log)]) == 0
    p = recommended_gains("paper")["l_knee_y"].p
    assert f"closed loop, estimated state, P {p}," in capsys.readouterr().out
    with open(log, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["stage"] == "play"]
    assert {r["p_l_knee_y"] for r in rows} == {str(p)}
    with open(walk, newline="") as f:  # the metadata line after the header is a comment (docs/cli.md)
        plan = list(csv.DictReader(line for line in f if not line.startswith("#")))
    t_plan = np.array([float(r["t"]) for r in plan]) - float(plan[0]["t"])
    plan_knee = np.interp([float(r["t"]) for r in rows], t_plan, [float(r["l_knee_y"]) for r in plan])
    sent = np.array([float(r["goal_l_knee_y"]) for r in rows])
    assert np.max(np.abs(sent - plan_knee)) > CORRECTION_MIN
    assert main(["play", str(walk), "--robot", "dummy", "--loop", "closed", "--state", "exact"]) == 2
    assert "--state exact" in capsys.readouterr().err
