"""Placo in the walk generator: the Placo tracker against the project's, and Placo's walk pattern generator on
the same footsteps, both judged from their samples (forward kinematics and the independent checker)."""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.walking import WalkTrajectory, check_walk
from poppy_ctrl.walking.footsteps import Timing, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec
from poppy_ctrl.walking.placo_walk import (
    PLACO_PLAN_TIMESTEPS,
    PlacoTracker,
    compare_trackers,
    humanoid_urdf,
    placo_pattern_walk,
)
from poppy_ctrl.walking.tracker import TickTargets

SLIP = 0.5e-3  # [m] this test's bound on a stance sole's motion during a contact
COM_AGREE = 3e-3  # [m] the two trackers' CoM may differ by this much
COM_TRACK = 2.5e-3  # [m] Placo's WPG output follows its own CoM plan to this (measured 1.6 mm paper, 0.02 real)
LIMIT_TOL = 1e-12  # [rad]
SPEED_TOL = 1e-9  # [rad] per tick, on top of v_max dt
CLEARANCE = 0.02  # [m]
TIMING = Timing(single=0.6, double=0.3, start=0.6, end=0.6)
KINEMATIC_CHECKS = (
    "joint_limits",
    "joint_speed",
    "slip_position",
    "slip_rotation",
    "clearance",
    "touchdown_tilt",
    "touchdown_height",
    "ground",
)


def spec(model: str) -> WalkSpec:
    left, right, steps = walk_command(2, 0.04, 2 * P.GEOMETRIES[model].sole_lateral)
    return WalkSpec(left, right, tuple(steps), TIMING, clearance=CLEARANCE, model=model)


@lru_cache(maxsize=4)
def walk(model: str, stepper: str):
    return WalkGenerator(model, stepper=stepper).generate(spec(model))


@lru_cache(maxsize=2)
def wpg_walk(model: str):
    return placo_pattern_walk(spec(model))


def soles(w) -> dict[str, np.ndarray]:
    m, d = w.robot.model, w.robot.model.createData()
    out = {"left": [], "right": []}
    for q in w.q:
        pin.framesForwardKinematics(m, d, q)
        for side in out:
            out[side].append(d.oMf[m.getFrameId(side[0] + "_sole")].homogeneous.copy())
    return {k: np.array(v) for k, v in out.items()}


def coms(w) -> np.ndarray:
    m, d = w.robot.model, w.robot.model.createData()
    return np.array([pin.centerOfMass(m, d, q) for q in w.q])


def assert_feet_and_limits(w):
    """Stance soles on their footsteps, swing soles up to the clearance, joints inside limits and speeds."""
    s = soles(w)
    for ph in w.phases:
        idx = (w.t >= ph.t0 - 1e-9) & (w.t <= ph.t1 + 1e-9)
        for side, pose in (("left", ph.left), ("right", ph.right)):
            T = s[side][idx]
            if side == ph.swing_side:
                assert T[:, 2, 3].max() >= CLEARANCE, f"{side} swing reaches {T[:, 2, 3].max():.4f} m"
                continue
            err = np.abs(T[:, :3, 3] - [pose.x, pose.y, 0.0]).max()
            assert err < SLIP, f"{side} stance sole {err:.2e} m off its footstep in a {ph.kind} phase"
            tilt = np.abs(T[:, :3, :3] - pose.homogeneous()[:3, :3]).max()
            assert tilt < 1e-3, f"{side} stance sole turned by {tilt:.2e}"
    m = w.robot.model
    lo, hi = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
    assert np.all(w.q[:, 7:] >= lo - LIMIT_TOL) and np.all(w.q[:, 7:] <= hi + LIMIT_TOL), "joint limits"
    step = np.abs(np.diff(w.q[:, 7:], axis=0)).max(axis=0)
    reach = m.velocityLimit[6:] / w.spec.rate
    assert np.all(step <= reach + SPEED_TOL), f"joint steps {step} exceed v_max dt {reach}"


@pytest.mark.parametrize("model", P.MODELS)
def test_placo_tracker_walks_like_the_qp_tracker(model):
    w = walk(model, "placo")
    assert w.q.shape == walk(model, "qp").q.shape
    assert_feet_and_limits(w)
    diff = np.linalg.norm(coms(w) - coms(walk(model, "qp")), axis=1).max()
    assert diff < COM_AGREE, f"the Placo tracker's CoM is {diff:.2e} m from the QP tracker's"
    assert np.linalg.norm(coms(w) - w.com_plan, axis=1).max() < COM_AGREE, "CoM on its plan"


def test_placo_tracker_step_respects_the_speed_window():
    """One tick towards a far CoM target moves no joint further than v_max dt; settle() reaches it."""
    robot = RobotModel.default("lumped", floating=True)
    posture = np.zeros(robot.model.nq - 7)
    dt = 0.02
    tracker = PlacoTracker(robot, dt, posture)
    gen = walk("paper", "placo")
    q0 = gen.q[0]
    ph = gen.phases[0]
    targets = TickTargets(
        ph.left.homogeneous(), ph.right.homogeneous(), (True, True), coms(gen)[0] + [0.0, 0.03, 0.0], np.eye(3)
    )
    q1 = tracker.step(q0, targets)
    step = np.abs(q1[7:] - q0[7:])
    assert np.all(step <= robot.model.velocityLimit[6:] * dt + SPEED_TOL)
    assert step.max() == pytest.approx(robot.model.velocityLimit[6:][step.argmax()] * dt), "the window is used"
    q = tracker.settle(q0, targets)
    c = pin.centerOfMass(robot.model, robot.model.createData(), q)
    assert abs(c[1] - targets.com[1]) < 1e-4, f"settled CoM y {c[1]:.5f} vs {targets.com[1]:.5f}"


def test_unknown_stepper_is_rejected():
    with pytest.raises(UnknownName, match=r'stepper "ik" is not one of \[.placo., .qp.\]'):
        WalkGenerator("paper", stepper="ik")


def test_placo_tracker_needs_a_floating_base():
    robot = RobotModel.default("lumped")
    with pytest.raises(InvalidInput, match="floating=True"):
        PlacoTracker(robot, 0.02, np.zeros(robot.model.nq))


@pytest.mark.parametrize("model", P.MODELS)
def test_placo_wpg_on_the_same_footsteps(model):
    """Placo's WPG output: the spec's sampling and phases, feet on the footsteps, the kinematic checks pass;
    the real model passes every check. On the paper model Placo's LIPM plan (no torso angular momentum, no
    swing-leg mass, no multibody correction) leaves the multibody ZMP outside the sole around lift-off and
    loads a knee above the torque bound: that is reported by compare_trackers, not asserted here."""
    w = wpg_walk(model)
    ref = walk(model, "qp")
    n = len(ref.t)
    assert w.t.shape == (n,) and w.q.shape == ref.q.shape
    assert w.zmp_plan.shape == (n, 2) and w.com_plan.shape == (n, 3)
    np.testing.assert_allclose(w.t, ref.t)
    assert list(w.phase) == list(ref.phase), "Placo's supports have the spec's timings"
    assert_feet_and_limits(w)
    err = np.linalg.norm(coms(w) - w.com_plan, axis=1).max()
    assert err < COM_TRACK, f"CoM {err:.2e} m off Placo's plan"
    assert np.allclose(w.com_plan[:, 2], w.com_plan[0, 2]), "Placo plans the CoM at a constant height"
    assert np.linalg.norm(w.q[:, 3:7], axis=1) == pytest.approx(1.0)
    traj = WalkTrajectory(w.t, w.phase, w.q, tuple(w.robot.model.names[2:]), w.zmp_plan, CLEARANCE)
    report = check_walk(traj, w.robot)
    for name in KINEMATIC_CHECKS:
        assert report.check(name).passed, report.check(name).message()
    if model == "real":
        assert report.passed, [c.message() for c in report.failed]


def test_placo_wpg_walks_a_right_foot_first_walk_where_its_soles_stand():
    """A walk that starts with the right foot: Placo's robot starts with the left foot as its support, anchored
    at the world's origin, so the adapter must re-anchor it on the stance sole (it once shifted the whole robot
    by half the stance width in the first step: a 36 mm stance slip on the real model)."""
    s = spec("real")
    left, right, steps = walk_command(2, 0.04, 2 * P.GEOMETRIES["real"].sole_lateral, first="right")
    w = placo_pattern_walk(WalkSpec(left, right, tuple(steps), s.timing, clearance=CLEARANCE, model="real"))
    assert steps[0].side == "right"
    assert_feet_and_limits(w)
    traj = WalkTrajectory(w.t, w.phase, w.q, tuple(w.robot.model.names[2:]), w.zmp_plan, CLEARANCE)
    report = check_walk(traj, w.robot)
    assert report.passed, [c.message() for c in report.failed]


def planned_zmp_excess(w) -> float:
    """Largest distance [m] of the planned ZMP beyond the stance sole shrunk by the margin (sole axes), over
    the samples strictly inside single supports (<= 0: always inside)."""
    g = P.GEOMETRIES[w.spec.model]
    half = np.array([g.foot_length, g.foot_width]) / 2 - w.spec.zmp_margin
    worst = -np.inf
    for ph in w.phases:
        if ph.kind == "double":
            continue
        sole = ph.stance()[0]
        idx = (w.t > ph.t0 + 1e-9) & (w.t < ph.t1 - 1e-9)
        c, s = math.cos(sole.yaw), math.sin(sole.yaw)
        local = (w.zmp_plan[idx] - [sole.x, sole.y]) @ np.array([[c, -s], [s, c]])
        worst = max(worst, float((np.abs(local) - half).max()))
    return worst


def test_placo_wpg_planned_zmp_stays_in_the_soles():
    """Placo's planned ZMP (zmp_plan) is inside the shrunk stance sole at every control sample of a single
    support when its planning knots are the control ticks (the default); with Placo's default 10 knots per
    single support it is constrained at the knots only and leaves the sole after lift-off (measured: 18 mm
    beyond the shrunk sole on the real model, 36 mm on the paper one)."""
    assert planned_zmp_excess(wpg_walk("real")) <= 1e-4
    coarse = placo_pattern_walk(spec("real"), plan_timesteps=PLACO_PLAN_TIMESTEPS)
    assert planned_zmp_excess(coarse) > 5e-3


def test_placo_wpg_rejects_bad_planning_input():
    s = spec("paper")
    with pytest.raises(InvalidInput, match="plan_timesteps = 0"):
        placo_pattern_walk(s, plan_timesteps=0)
    short = WalkSpec(s.left, s.right, s.steps, Timing(single=0.6, double=0.01, start=0.6, end=0.6))
    with pytest.raises(InvalidInput, match="double and start must be at least"):
        placo_pattern_walk(short, plan_timesteps=10)


def test_humanoid_urdf_adds_placo_frames_and_needs_the_soles():
    robot = RobotModel.default("lumped", floating=True)
    text = humanoid_urdf(robot)
    augmented = RobotModel.from_string(text, floating=True)
    q = robot.neutral()
    for ours, placos in (("l_sole", "left_foot"), ("r_sole", "right_foot"), ("pelvis", "trunk")):
        a, b = robot.frame_placement(q, ours), augmented.frame_placement(q, placos)
        assert np.allclose(a.homogeneous, b.homogeneous), placos
    broken = RobotModel(robot.model, "no-soles", robot.urdf_text.replace('"l_sole"', '"l_toe"'), floating=True)
    with pytest.raises(ModelLoadError, match='no link "l_sole"'):
        humanoid_urdf(broken)


def test_compare_trackers_reports_every_generator():
    out = compare_trackers(spec("real"))
    assert set(out) == {"qp", "placo", "placo_wpg"}
    for name, fig in out.items():
        assert fig["slip_m"] < SLIP, name
        assert fig["failed"] == [], (name, fig["failed"])
        assert fig["time_s"] > 0 and fig["com_error_m"] < COM_AGREE
    assert out["qp"]["com_vs_qp_m"] == 0.0 and out["placo"]["com_vs_qp_m"] < COM_AGREE
    with pytest.raises(UnknownName, match='generator "x"'):
        compare_trackers(spec("real"), generators=("x",))
