"""The servo compensation's gearbox friction (StabilizerGains.friction_feedforward / friction_release): BAM's
nominal friction budget, the compensation's fixed points, its effect on a servo bench, and that the closed loop
the robot runner builds carries it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_sim_servo import _bam_friction

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.bench import move_and_hold
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import (
    _interp,
    closed_loop_controller,
    nominal_servo,
    planned_servo_torques,
    servo_feedforward,
)
from poppy_ctrl.sim.servo import (
    FRICTION_SIGN_SPEED,
    friction_compensation,
    friction_torque,
    gearbox_friction,
    rest_weight,
    resting_friction,
    servos,
)
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
BUDGET_TOL = 1e-12  # [N m] the vectorised budget against BAM's formula written out
FIXED_POINT_TOL = 1e-9  # [N m] the compensation solves its own fixed point
P48 = MotorGains(p=48)  # the recommended gains
HOLD_WINDOW = 0.3  # [s] the last part of the hold, where the arm rests
# m6 bench (an MX-28 lifting 0.5 kg at 0.15 m by 10 deg in 0.3 s, P 48), measured 2026-12-20: the held winding
# torque / the gravity torque and the distance from the plan at rest: without compensation 1.16 x, 0.49 deg (it
# stops short and the friction keeps the excess); friction_feedforward 1: 0.91 x, 0.09 deg; friction_release 1:
# 1.08 x, 0.85 deg (it slips below the plan and settles near gravity again).
HELD_EXCESS = 1.1  # without compensation the motor holds at least this share of gravity
HELD_AT_GRAVITY = 0.12  # with the feedforward the held torque is within this share of gravity
PLAN_REACHED = math.radians(0.2)  # [rad] with the feedforward the arm rests this close to the plan
RELEASE_SAG = math.radians(0.5)  # [rad] with the release the arm rests at least this far below the plan


def test_the_vectorised_budget_is_bams():
    rng = np.random.default_rng(5)
    for servo in (*servos("m6"), *servos("m1")):
        f = servo.friction
        mot, ext, dq = rng.uniform(-3, 3, 200), rng.uniform(-3, 3, 200), rng.uniform(-4, 4, 200)
        got = gearbox_friction(f, mot, ext, dq)
        want = [_bam_friction(f, a, b, c) for a, b, c in zip(mot, ext, dq, strict=True)]
        assert np.allclose(got, want, rtol=0, atol=BUDGET_TOL), servo.name


def test_the_compensation_solves_its_fixed_points_and_follows_the_planned_motion():
    f = servos("m6")[0].friction  # the MX-28 (knees)
    tau = np.array([-0.8, -0.8, 0.5, 0.5, 0.0])
    speed = np.array([-0.5, 0.5, 0.3, 0.0, 1.0])
    u = tau + 0.7 * speed
    c = friction_compensation(f, tau, u, speed)
    sigma = np.tanh(speed / FRICTION_SIGN_SPEED)
    moving = speed != 0
    F = c[moving] / sigma[moving]
    assert np.allclose(F, gearbox_friction(f, u + c, -tau, speed)[moving], atol=FIXED_POINT_TOL)
    assert np.all(np.sign(c[speed != 0]) == np.sign(speed[speed != 0])), "in the planned direction of motion"
    assert c[3] == 0.0, "nothing at rest"
    R = resting_friction(f, tau, u)
    low = np.sign(u) * (np.abs(u) - R)
    assert np.allclose(R, np.minimum(gearbox_friction(f, low, -tau, 0.0), np.abs(u)), atol=FIXED_POINT_TOL)
    assert np.all(R <= np.abs(u)) and R[4] <= abs(u[4])
    both = friction_torque(f, tau, u, speed, 0.5, 1.0)
    assert np.allclose(both, 0.5 * c - rest_weight(speed) * np.sign(u) * R)
    assert np.array_equal(friction_torque(f, tau, u, speed), np.zeros(5)), "off by default"


@pytest.fixture(scope="module")
def bench():
    servo = servos("m6")[0]
    return {
        name: move_and_hold(servo, P48, friction_feedforward=ff, friction_release=rel)
        for name, ff, rel in (("none", 0.0, 0.0), ("feedforward", 1.0, 0.0), ("release", 0.0, 1.0))
    }


def _held(r):
    rest = r.t >= r.t[-1] - HOLD_WINDOW
    return float(np.mean(np.abs(r.winding[rest]))) / r.gravity, float(np.max(np.abs(r.q[rest] - r.plan[rest])))


def test_on_the_bench_m6_friction_holds_a_lifted_arm_short_of_the_plan_with_more_than_gravity_needs(bench):
    held, off = _held(bench["none"])
    assert held >= HELD_EXCESS, f"held with {held:.2f} x gravity"
    assert off > PLAN_REACHED, f"{math.degrees(off):.2f} deg from the plan"


def test_on_the_bench_the_friction_feedforward_brings_the_arm_to_the_plan_held_at_gravity(bench):
    held, off = _held(bench["feedforward"])
    assert abs(held - 1.0) <= HELD_AT_GRAVITY, f"held with {held:.2f} x gravity"
    assert held < _held(bench["none"])[0] - HELD_AT_GRAVITY, "less than without it"
    assert off <= PLAN_REACHED, f"{math.degrees(off):.2f} deg from the plan"


def test_on_the_bench_the_friction_release_rests_the_arm_below_the_plan_for_little_torque(bench):
    """What the release does on the bench: the joint slips below the plan (the nominal band's lower edge is not
    where the simulated gearbox stops it once it moves) and settles at nearly the same torque."""
    held, off = _held(bench["release"])
    assert off >= RELEASE_SAG, f"{math.degrees(off):.2f} deg from the plan"
    assert held < _held(bench["none"])[0], f"held with {held:.2f} x gravity"


def test_the_bench_refuses_a_move_that_is_not_positive():
    with pytest.raises(InvalidInput, match="move"):
        move_and_hold(servos("m6")[0], P48, move=0.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [("friction_feedforward", -0.1), ("friction_feedforward", 2.5), ("friction_feedforward", math.nan),
     ("friction_feedforward", "1"), ("friction_release", -0.1), ("friction_release", 1.5),
     ("friction_release", math.inf)],
)  # fmt: skip
def test_the_gains_refuse_friction_out_of_range(field, value):
    with pytest.raises(InvalidInput, match=field):
        StabilizerGains(**{field: value})


@pytest.mark.parametrize("field", ["friction_feedforward", "friction_release"])
def test_the_friction_is_part_of_the_servo_compensation(field):
    with pytest.raises(InvalidInput, match="need servo_feedforward"):
        StabilizerGains(servo_feedforward=False, **{field: 0.5})
    StabilizerGains(servo_feedforward=False, **{field: 0.0})  # off is fine


@pytest.fixture(scope="module")
def short_walk():
    import dataclasses

    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.sim.walk_csv import planned_walk
    from poppy_ctrl.walking.checked import checked_walk

    sc = load_walk_scenario(ROOT / "tasks" / "walk_in_place_real.toml")
    cw = checked_walk(dataclasses.replace(sc.spec, steps=sc.spec.steps[:2]))
    return planned_walk(cw.trajectory, cw.walk.robot)


@pytest.mark.parametrize("servo_model", ["m1", "m6"])
def test_the_robot_runners_closed_loop_sends_the_compensation_with_the_nominal_friction(short_walk, servo_model):
    """closed_loop_controller (simulate --loop closed and play --loop closed) puts the friction terms into its goals,
    computed with BAM's nominal m6 friction whatever servo model is simulated."""
    sm = default_model("real", servo_model=servo_model, gains=P48)
    gains = StabilizerGains(friction_feedforward=0.5, friction_release=1.0)
    plain = closed_loop_controller(sm, short_walk, StabilizerGains(), "real").stabilizer.q_goal_plan
    with_f = closed_loop_controller(sm, short_walk, gains, "real").stabilizer.q_goal_plan
    tau, u, qd = planned_servo_torques(sm, short_walk, "real")
    want = np.stack(
        [
            friction_torque(nominal_servo(sm.servos[j]).friction, tau[:, c], u[:, c], qd[:, c], 0.5, 1.0) / sm.kp(j)
            for c, j in enumerate(sm.joint_names)
        ],
        axis=1,
    )
    offsets = servo_feedforward(sm, short_walk, "real", friction=0.5, release=1.0) - servo_feedforward(
        sm, short_walk, "real"
    )
    assert np.allclose(offsets, want) and np.abs(want).max() > 0
    t_file = short_walk.t - short_walk.t[0]
    ticks = np.arange(len(plain)) * 0.02
    assert np.allclose(with_f - plain, _interp(ticks, t_file, want)), "the runner's goals carry it"
    assert nominal_servo(sm.servos["l_knee_y"]).model == "m6"


@pytest.mark.parametrize("flag", ["--friction-feedforward", "--friction-release"])
def test_a_goal_stream_refuses_the_friction_options(capsys, tmp_path, flag):
    """simulate --goals replays goals as given: no closed loop, so no servo compensation to add friction to."""
    from test_sim_goal_stream import run_cli, squat_columns, write_goals

    t, cols = squat_columns(0.1, 0.1)
    goals, out = tmp_path / "goals.csv", tmp_path / "sim.csv"
    write_goals(goals, t, cols)
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), flag, "0.5")
    assert code == 2 and err.count("\n") == 1 and f"{flag} apply to a walk" in err, err
    assert not out.exists()
