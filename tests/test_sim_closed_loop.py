"""Closed-loop walking in MuJoCo (``poppy-ctrl simulate --loop closed``): it keeps up a walk the open loop drops,
takes larger pushes, never sends a goal outside the joint bounds or faster than the motors, and its report is
truthful (re-derived from the CSVs, tests/sim_truth.py). CLI contract as a subprocess."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sim_truth import assert_report_truthful

from poppy_ctrl.cli import main
from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError
from poppy_ctrl.model import params as P
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.robustness import largest_push, push_vector, single_support_middles
from poppy_ctrl.sim.walk_csv import read_walk
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
POPPY = str(Path(sys.executable).with_name("poppy-ctrl"))
P_GAIN = "128"  # the open loop holds most walks at this firmware P (README, Physics)
SLOW_SINGLE = 0.6  # [s] single support of the forward walk the open loop drops at P_GAIN
BOUND_TOL = 1e-9  # [rad]
# Robotis datasheets at 12 V: no-load speeds, restated by this test.
NO_LOAD_SPEED = {"MX-28AT": 55 * 2 * math.pi / 60, "MX-64AT": 63 * 2 * math.pi / 60}
MOTOR = {"hip_x": "MX-28AT", "hip_z": "MX-28AT", "hip_y": "MX-64AT", "knee_y": "MX-28AT", "ankle_y": "MX-28AT"}


def _walk(tmp_path_factory, name: str) -> Path:
    """The shipped walk ``name`` written by ``poppy-ctrl walk`` in this process (an input of these tests: a
    subprocess would add only its start-up)."""
    out = tmp_path_factory.mktemp("walk") / f"{name}.csv"
    assert main(["walk", str(ROOT / "tasks" / f"{name}.toml"), "--out", str(out)]) == 0, name
    return out


@pytest.fixture(scope="module")
def forward_real(tmp_path_factory):
    return _walk(tmp_path_factory, "walk_forward_real")


@pytest.fixture(scope="module")
def forward_real_slow(tmp_path_factory):
    """The real forward walk with its former 0.6 s single supports (the file has 0.5 s since its redesign for
    target A, docs/physics.md; at 0.5 s the open loop at P 128 no longer drops it)."""
    folder = tmp_path_factory.mktemp("slow")
    text = (ROOT / "tasks" / "walk_forward_real.toml").read_text()
    assert text.count("single = 0.5\n") == 1
    (folder / "walk_forward_real.toml").write_text(text.replace("single = 0.5\n", f"single = {SLOW_SINGLE}\n"))
    out = folder / "walk_forward_real.csv"
    assert main(["walk", str(folder / "walk_forward_real.toml"), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def in_place_paper(tmp_path_factory):
    return _walk(tmp_path_factory, "walk_in_place_paper")


def _simulate(capsys, tmp_path, walk, *extra, tag="sim"):
    out, rep = tmp_path / f"{tag}.csv", tmp_path / f"{tag}.json"
    code = main(["simulate", str(walk), "--out", str(out), "--report", str(rep), *extra])
    _, err = capsys.readouterr()
    assert code == 0, err
    return assert_report_truthful(out, walk, rep)


@pytest.mark.slow
def test_closed_loop_keeps_up_the_walk_the_open_loop_drops(capsys, tmp_path, forward_real_slow):
    """The real forward walk (0.6 s single supports) at P 128: open loop it falls after a few steps (README),
    closed loop it walks."""
    common = ("--model", "real", "--p-gain", P_GAIN)
    open_ = _simulate(capsys, tmp_path, forward_real_slow, *common, tag="open")
    exact = ("--loop", "closed", "--state", "exact")
    closed = _simulate(capsys, tmp_path, forward_real_slow, *common, *exact, tag="closed")
    assert open_["fell"] and open_["loop"] == "open"
    assert not closed["fell"] and closed["loop"] == "closed" and closed["closed_loop"]["dcm"] > 0
    assert closed["com_deviation"]["xy"]["max_m"] < open_["com_deviation"]["xy"]["max_m"]


def test_a_push_the_open_loop_does_not_survive_the_closed_loop_does(capsys, tmp_path, in_place_paper):
    walk = read_walk(in_place_paper, "paper")
    phase, t_mid = single_support_middles(walk)[1]
    fx, fy = push_vector("forward", phase, 8.0)
    push = f"{t_mid - 0.05},{fx},{fy},0.1"
    common = ("--p-gain", P_GAIN, "--push", push)
    assert not _simulate(capsys, tmp_path, in_place_paper, "--p-gain", P_GAIN, tag="unpushed")["fell"]
    assert _simulate(capsys, tmp_path, in_place_paper, *common, tag="open")["fell"]
    assert not _simulate(
        capsys, tmp_path, in_place_paper, *common, "--loop", "closed", "--state", "exact", tag="closed"
    )["fell"]


def test_largest_push_is_larger_closed_loop(in_place_paper):
    sm = default_model("paper", p_gain=int(P_GAIN))
    walk = read_walk(in_place_paper, "paper")
    open_ = largest_push(sm, walk, "forward", resolution=2.0)
    closed = largest_push(sm, walk, "forward", closed_loop=StabilizerGains(), resolution=2.0, state="exact")
    assert not open_.unpushed_fell and not closed.unpushed_fell
    assert open_.fell is not None and open_.survived < open_.fell
    assert closed.survived >= 2 * max(open_.survived, 2.0), (open_, closed)
    # the figure is what a run shows: the force survived survives, the one that fell falls
    for force, falls in ((closed.survived, False), (closed.fell, True)):
        if force is None:
            continue
        fx, fy = push_vector("forward", closed.phase, force)
        r = replay(
            sm, walk, pushes=[Push(closed.t, fx, fy, 0.1)], closed_loop=StabilizerGains(), model="paper", state="exact"
        )
        assert (r.fall_time is not None) == falls, force


def test_closed_loop_goals_stay_inside_the_bounds_and_speeds_under_a_push(forward_real):
    """Every goal sent (a push that throws the robot over, the largest DCM gain) is inside the model's limits and
    the real robot's range, and within one tick's motor travel of the previous goal."""
    sm = default_model("real", p_gain=int(P_GAIN))
    walk = read_walk(forward_real, "real")
    phase, t_mid = single_support_middles(walk)[1]
    push = Push(t_mid - 0.05, *push_vector("outward", phase, 60.0), 0.1)
    r = replay(
        sm, walk, pushes=[push], closed_loop=StabilizerGains(dcm=5.0, max_com_shift=0.1), model="real", state="exact"
    )
    assert r.fall_time is not None, "the push must throw it over (the bounds are tested at their worst)"
    m = sm.model
    for i, j in enumerate(r.joint_names):
        lo, hi = m.jnt_range[m.joint(j).id]
        if j in P.REAL_MOTOR_CONFIG:
            a, b = P.real_range_deg(j)
            lo, hi = max(lo, math.radians(a)), min(hi, math.radians(b))
        g = r.goal[:, i]
        assert np.all(g >= lo - BOUND_TOL) and np.all(g <= hi + BOUND_TOL), f"{j} goal left [{lo}, {hi}]"
        speed = NO_LOAD_SPEED["MX-64AT" if j == "abs_x" else MOTOR[j[2:]]]
        assert np.abs(np.diff(g)).max() <= speed * r.goal_period * (1 + 1e-9), f"{j} goal faster than the motor"


def _run(*argv):
    return subprocess.run([POPPY, "simulate", *argv], capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--dcm-gain", "0.2"], "--loop closed only"),
        (["--no-servo-feedforward"], "--loop closed only"),
        (["--no-integral-cancel"], "--loop closed only"),
        (["--no-step"], "--loop closed only"),
        (["--step-lateral", "1"], "--loop closed only"),
        (["--loop", "closed", "--step-lateral", "6"], "--step-lateral 6.0 is outside [0, 5]"),
        (["--loop", "closed", "--step-lateral", "nan"], "--step-lateral nan"),
        (["--loop", "closed", "--step-lateral", "-0.5"], "--step-lateral -0.5"),
        (["--friction-release", "1"], "--loop closed only"),
        (["--friction-feedforward", "1"], "--loop closed only"),
        (["--loop", "closed", "--friction-feedforward", "2.5"], "--friction-feedforward 2.5 is outside [0, 2]"),
        (["--loop", "closed", "--friction-feedforward", "nan"], "--friction-feedforward nan is outside"),
        (["--loop", "closed", "--friction-release", "1.5"], "--friction-release 1.5 is outside [0, 1]"),
        (["--loop", "closed", "--friction-release", "-0.1"], "--friction-release -0.1 is outside"),
        (["--loop", "closed", "--no-servo-feedforward", "--friction-release", "1"], "not with --no-servo-feedforward"),
        (["--loop", "closed", "--dcm-gain", "9"], "--dcm-gain 9.0 is outside [0, 5]"),
        (["--loop", "closed", "--dcm-gain", "nan"], "--dcm-gain nan"),
        (["--loop", "closed", "--dcm-gain", "-1"], "--dcm-gain -1.0"),
        (["--loop", "ajar"], "invalid choice"),
    ],
)
def test_cli_bad_closed_loop_options_exit_2_with_one_line_and_no_output(tmp_path, in_place_paper, extra, needle, cli):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    r = cli(["simulate", in_place_paper, "--out", out, "--report", rep, *extra], cwd=ROOT)  # in-process
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not out.exists() and not rep.exists()


def test_cli_closed_loop_without_feedforward_or_stepping_is_reported(tmp_path, in_place_paper):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    r = _run(str(in_place_paper), "--out", str(out), "--report", str(rep), "--loop", "closed", "--p-gain", P_GAIN)
    r2 = _run(
        str(in_place_paper), "--out", str(tmp_path / "s2.csv"), "--loop", "closed", "--no-servo-feedforward",
        "--no-step", "--dcm-gain", "0.2", "--report", str(tmp_path / "r2.json"), "--p-gain", P_GAIN,
        "--step-lateral", "0.5", "--no-integral-cancel",
    )  # fmt: skip
    assert r.returncode == 0 and r2.returncode == 0, r.stderr + r2.stderr
    assert "closed loop" in r.stdout
    a, b = json.loads(rep.read_text()), json.loads((tmp_path / "r2.json").read_text())
    assert a["closed_loop"]["servo_feedforward"] is True and b["closed_loop"]["servo_feedforward"] is False
    assert b["closed_loop"]["dcm"] == 0.2
    assert a["closed_loop"]["cancel_integral"] is True and b["closed_loop"]["cancel_integral"] is False
    assert a["closed_loop"]["step"] == StabilizerGains().step > 0 and b["closed_loop"]["step"] == 0.0  # --no-step
    assert a["closed_loop"]["step_lateral"] == 0.0 and b["closed_loop"]["step_lateral"] == 0.5  # off by default
    assert b["closed_loop"]["dcm_applied_encoders_only"] == pytest.approx(0.2 * 48 / int(P_GAIN))  # no IMU


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"direction": "up"}, "push direction"),
        ({"support": 99}, "support 99 is outside"),
        ({"push_max": 1.0}, "push_max 1.0 N"),
        ({"resolution": 0.0}, "resolution 0.0 N"),
    ],
)
def test_largest_push_refuses_bad_arguments(in_place_paper, kwargs, needle):
    sm = default_model("paper", p_gain=int(P_GAIN))
    walk = read_walk(in_place_paper, "paper")
    args = {"direction": "forward", **kwargs}
    with pytest.raises(PoppyCtrlError, match=needle):
        largest_push(sm, walk, args.pop("direction"), **args)


def test_pushes_apply_in_single_support_only():
    with pytest.raises(InvalidInput, match="single support"):
        push_vector("forward", "double", 5.0)


def test_stiff_servos_on_the_encoders_alone_keep_the_walk_up():
    """At P 128 the encoder-only closed loop, its DCM gain scaled to 0.2 x 48/128, keeps walk_in_place_real up
    (with the gain unscaled it fell at 5.3 s: the stiff robot rolls on its sole edges, unseen by the encoders)."""
    from poppy_ctrl.robot_io.interface import MotorGains
    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.sim.walk_csv import planned_walk
    from poppy_ctrl.walking.checked import checked_walk

    sc = load_walk_scenario(ROOT / "tasks" / "walk_in_place_real.toml")
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    sm = default_model("real", gains=MotorGains(p=128))
    r = replay(sm, walk, closed_loop=StabilizerGains(), model="real", state="estimated")
    assert r.fall_time is None, r.fall_time
