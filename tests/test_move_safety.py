"""The Move writer refuses what the real robot cannot play: angles outside the model's limits or the robot's
range, steps faster than a motor, files that leave a leg joint uncommanded; lead-ins and start files."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput, UnknownName, UnsafeMove
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.params import JOINT_MOTORS, model_range_deg, real_range_deg
from poppy_ctrl.robot_io.pypot_move import LEG_JOINTS, STAND_POSE_DEG, build_move, companion_path, write_move
from poppy_ctrl.trajopt import SwingPlanner, SwingRequest
from poppy_ctrl.trajopt.pypot_move import named_pose, swing_move, write_pypot_move

FPS = 50
DEG_TOL = 1e-9  # [deg] exactness of values the writer copies
SPEED_MARGIN = 0.5  # a lead-in's peak speed / the motor's no-load speed, at most
# A swing the paper model allows and the real robot does not: the left toes turned out 30 deg at the end
# (paper l_hip_z -60 .. 40 deg, real -90 .. 25 deg), ending under the hip so that the yaw keeps the sole flat.
TOE_OUT = ("--from=-0.05,0.071,-0.365", "--to=0,0.071,-0.365", "--to-yaw", "30")


@pytest.fixture(scope="module")
def paper():
    return RobotModel.default()


@pytest.fixture(scope="module")
def planner(paper):
    return SwingPlanner(paper)


def stand_samples(m: int = 5):
    """``m`` frames of pypot's stand pose, both legs [rad]."""
    q = np.radians([STAND_POSE_DEG[j] for j in LEG_JOINTS])
    return np.arange(m) / FPS, list(LEG_JOINTS), np.tile(q, (m, 1))


def test_the_allowed_range_is_the_intersection_of_the_model_and_the_robot(paper):
    from poppy_ctrl.robot_io.pypot_move import allowed_range_deg

    for j in LEG_JOINTS:
        lo, hi = allowed_range_deg(paper, j)
        (plo, phi), (rlo, rhi) = model_range_deg("paper", j), real_range_deg(j)
        assert lo == pytest.approx(max(plo, rlo), abs=1e-6) and hi == pytest.approx(min(phi, rhi), abs=1e-6), j
    assert allowed_range_deg(paper, "l_hip_z") == pytest.approx((-60.0, 25.0)), "toe-out capped by the robot"


def test_a_frame_inside_the_paper_limits_but_outside_the_robot_is_refused(paper):
    t, names, q = stand_samples()
    k = names.index("l_hip_z")
    q[3, k] = math.radians(30.0)  # paper allows up to 40 deg, the robot 25 deg
    q[2, k] = math.radians(20.0)
    with pytest.raises(UnsafeMove, match=r"l_hip_z = 30\.000 deg at t = 0\.060 s .*\[-60, 25\] deg") as e:
        build_move(t, names, q, paper)
    assert (e.value.joint, e.value.time, e.value.allowed) == ("l_hip_z", pytest.approx(0.06), (-60.0, 25.0))


def test_a_frame_outside_the_model_limits_is_refused_even_if_the_robot_reaches_it(paper):
    t, names, q = stand_samples()
    q[1:, names.index("l_knee_y")] = math.radians(120.0)  # paper knee 112 deg, robot 134 deg
    with pytest.raises(UnsafeMove, match=r"l_knee_y = 120\.000 deg at t = 0\.020 s"):
        build_move(t, names, q, paper)
    # the same frames on the real model (knee up to 134 deg) are accepted, if slow enough: 120 deg in one frame
    # is a 6000 deg/s step
    with pytest.raises(UnsafeMove, match=r"l_knee_y moves at 6000\.0 deg/s between t = 0\.000 and 0\.020 s"):
        build_move(t, names, q, RobotModel.default(model="real"))


def test_a_step_faster_than_the_motor_is_refused_and_one_just_below_is_written(paper):
    t, names, q = stand_samples()
    v = JOINT_MOTORS["knee_y"].no_load_speed  # [rad/s]
    k = names.index("r_knee_y")
    q[:, k] = np.arange(len(t)) * 1.01 * v / FPS
    with pytest.raises(UnsafeMove, match=r"r_knee_y moves at 333\.3 deg/s"):
        build_move(t, names, q, paper)
    q[:, k] = np.arange(len(t)) * 0.99 * v / FPS
    move = build_move(t, names, q, paper)
    assert move.q_deg[-1, k] == pytest.approx(math.degrees(q[-1, k]), abs=DEG_TOL)


def test_a_move_must_command_every_leg_joint_and_only_robot_joints(paper):
    t, names, q = stand_samples()
    with pytest.raises(InvalidInput, match=r"all ten leg joints .*missing \['r_ankle_y'\]"):
        build_move(t, names[:-1], q[:, :-1], paper)
    with pytest.raises(UnknownName, match='robot joint "r_toe"'):
        build_move(t, [*names[:-1], "r_toe"], q, paper)
    with pytest.raises(InvalidInput, match=r"abs_x.* not in the model"):
        build_move(t, [*names, "abs_x"], np.hstack([q, np.zeros((len(t), 1))]), paper)
    with pytest.raises(InvalidInput, match="times must be 0, 1/50"):
        build_move(t * 1.5, names, q, paper)


def test_lead_in_starts_in_the_named_pose_reaches_the_motion_and_stays_under_half_speed(planner, paper):
    stance = named_pose("stance", paper)
    req = SwingRequest("left", np.array([-0.05, 0.071, -0.365]), np.array([0.05, 0.071, -0.365]), 0.5, 0.03)
    plan = planner.plan(req)
    plain = swing_move(plan.trajectory)
    for name in ("stand", "stance"):
        move = swing_move(plan.trajectory, lead_in=name)
        pose = STAND_POSE_DEG if name == "stand" else {j: math.degrees(v) for j, v in stance.items()}
        for j, v in move.start_pose_deg.items():
            assert v == pytest.approx(pose[j], abs=DEG_TOL), f"{name}: the first frame is the {name} pose ({j})"
        k = round(move.lead_in_s * FPS)
        np.testing.assert_allclose(move.q_deg[k:], plain.q_deg, atol=DEG_TOL, err_msg="the motion after the lead-in")
        steps = np.abs(np.diff(move.q_deg[: k + 1], axis=0)) * FPS  # [deg/s] the lead-in's frame-to-frame speeds
        limit = np.degrees([JOINT_MOTORS[j[2:]].no_load_speed for j in move.joint_names])
        assert np.all(steps <= SPEED_MARGIN * limit + 1e-9), f"{name}: lead-in above half the no-load speed"
        assert move.lead_in_s >= 1.0, "a lead-in lasts at least 1 s"
    with pytest.raises(UnknownName, match='lead-in pose "sit"'):
        swing_move(plan.trajectory, lead_in="sit")


def test_a_lead_in_from_a_pose_outside_the_range_is_refused(paper):
    t, names, q = stand_samples()
    pose = {j: math.radians(v) for j, v in STAND_POSE_DEG.items()}
    pose["r_hip_x"] = math.radians(29.0)  # robot 30, paper 25 (right hip roll mirrored)
    with pytest.raises(UnsafeMove, match=r"r_hip_x = 29\.000 deg at t = 0\.000 s"):
        build_move(t, names, q, paper, lead_in=("odd", pose))


def test_start_file_names_the_pose_and_the_5_deg_rule(paper, tmp_path):
    t, names, q = stand_samples()
    path = tmp_path / "stand.json"
    move_path, start_path = write_move(path, build_move(t, names, q, paper))
    assert (move_path, start_path) == (path, tmp_path / "stand.start.json") == (path, companion_path(path))
    info = json.loads(start_path.read_text())
    assert info["start_pose_deg"] == pytest.approx({j: STAND_POSE_DEG[j] for j in LEG_JOINTS})
    assert "within 5 deg" in info["how_to_start"] and "power_up" in info["how_to_start"]
    assert sorted(info["commanded_joints"]) == sorted(LEG_JOINTS)
    assert json.loads(path.read_text())["positions"]["0.04"]["l_ankle_y"][0] == pytest.approx(-3.0)


def test_toe_out_swing_is_planned_on_the_paper_model_but_no_move_is_written(planner, tmp_path):
    req = SwingRequest("left", np.array([-0.05, 0.071, -0.365]), np.array([0.0, 0.071, -0.365]), 0.5, 0.03)
    req = SwingRequest(req.side, req.start, req.end, req.duration, req.clearance, end_yaw=math.radians(30))
    plan = planner.plan(req)
    assert math.degrees(plan.q_end[1]) > 25.0, "the swing must end beyond the robot's toe-out for this test"
    path = tmp_path / "toe_out.json"
    with pytest.raises(UnsafeMove, match=r"l_hip_z = 2\d\.\d{3} deg at t = 0\.\d{3} s") as e:
        write_pypot_move(path, plan.trajectory)
    assert e.value.joint == "l_hip_z" and e.value.value > 25.0
    assert list(tmp_path.iterdir()) == [], "nothing written"


def test_cli_refuses_the_toe_out_swing_exit_2_one_line_no_files(tmp_path):
    out, move = tmp_path / "s.csv", tmp_path / "m.json"
    r = subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", "swing", *TOE_OUT, "--out", str(out), "--pypot", str(move)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "l_hip_z = " in lines[0] and " deg at t = " in lines[0] and "[-60, 25] deg" in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == [], "no CSV, Move or start file may be left"


def test_cli_lead_in_without_a_move_file_is_refused(capsys, tmp_path):
    from poppy_ctrl.cli import main

    code = main(["swing", "--out", str(tmp_path / "s.csv"), "--lead-in", "stand"])
    err = capsys.readouterr().err
    assert code == 2 and "--lead-in stand" in err and "--pypot" in err, err
    assert list(tmp_path.iterdir()) == [], "nothing written"
