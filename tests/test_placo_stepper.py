"""PlacoStepper: every step inside the joint limits and the velocity limits x dt; tracking of reachable targets."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.control.api import StepTargets, StepWeights
from poppy_ctrl.control.placo_stepper import PlacoStepper
from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, ModelLoadError, SolverFailed
from poppy_ctrl.kinematics.robot import RobotModel

TOL = 1e-9  # [rad] limit slack of the project's safety property
DT = 0.02  # [s] pypot's 50 Hz


@pytest.fixture(scope="module")
def fb_robot() -> RobotModel:
    return RobotModel.default("legs", floating=True)


@pytest.fixture(scope="module")
def stepper(fb_robot) -> PlacoStepper:
    return PlacoStepper(DT, fb_robot)


def joint_q(robot, name):
    return robot.model.joints[robot.model.getJointId(name)].idx_q


def standing(robot, hip_y=-0.3, knee=0.6, ankle=None, sole_x=None):
    """Symmetric flat-foot stance (17,): soles on z = 0 (and at x = sole_x if given), pelvis upright."""
    q = robot.neutral()
    ankle = -(hip_y + knee) if ankle is None else ankle  # pitch angles summing to 0 keep the soles flat
    for side in "lr":
        q[joint_q(robot, f"{side}_hip_y")] = hip_y
        q[joint_q(robot, f"{side}_knee_y")] = knee
        q[joint_q(robot, f"{side}_ankle_y")] = ankle
    p = robot.frame_placement(q, "l_sole").translation
    q[2] -= p[2]
    if sole_x is not None:
        q[0] += sole_x - p[0]
    return q


def com(robot, q):
    return pin.centerOfMass(robot.model, robot.model.createData(), q).copy()


def stance_targets(robot, q, com_target=None, **kw) -> StepTargets:
    return StepTargets(
        left_sole=robot.frame_placement(q, "l_sole").homogeneous,
        right_sole=robot.frame_placement(q, "r_sole").homogeneous,
        com=com(robot, q) if com_target is None else com_target,
        pelvis_rotation=np.eye(3),
        **kw,
    )


def assert_step_safe(stepper, q, result):
    """Inside the limits, inside v_max * dt, and q_next = integrate(q, v dt)."""
    m = stepper.map
    joints = result.q[m.pin_q]
    assert (joints >= stepper.lower - TOL).all() and (joints <= stepper.upper + TOL).all(), (
        f"step leaves the joint limits: {joints.tolist()}"
    )
    dq = joints - q[m.pin_q]
    excess = (np.abs(dq) - stepper.velocity_limit * stepper.dt).max()
    assert excess <= TOL, f"step exceeds the velocity limits x dt by {excess:.3g} rad"
    assert result.q.shape == (17,) and result.v.shape == (16,)
    again = pin.integrate(stepper.robot.model, q, result.v * stepper.dt)
    assert np.abs(again - result.q).max() <= 1e-9, "v must be the velocity that takes q to q_next over dt"
    assert abs(np.linalg.norm(result.q[3:7]) - 1.0) <= 1e-12


unit = st.floats(0.0, 1.0)


@given(
    st.lists(unit, min_size=10, max_size=10),
    st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
    st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
    st.lists(st.floats(-0.1, 0.1), min_size=3, max_size=3),
    st.floats(0.0, 100.0),
    st.booleans(),
)
def test_every_step_respects_position_and_velocity_limits(
    stepper, fb_robot, fractions, com_shift, rpy, foot_shift, w_com, with_posture
):
    m = stepper.map
    q = standing(fb_robot)
    q[m.pin_q] = stepper.lower + np.array(fractions) * (stepper.upper - stepper.lower)
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*(0.3 * np.array(rpy)))).coeffs()
    base = stance_targets(fb_robot, standing(fb_robot))
    left = base.left_sole.copy()
    left[:3, 3] += foot_shift
    targets = StepTargets(
        left_sole=left,
        right_sole=base.right_sole,
        com=base.com + np.array(com_shift),
        pelvis_rotation=pin.rpy.rpyToMatrix(*rpy),
        posture=np.zeros(10) if with_posture else None,
        weights=StepWeights(com=w_com),
    )
    for _ in range(3):  # a few ticks from an arbitrary in-limit start: limits may become active
        result = stepper.step(q, targets)
        assert_step_safe(stepper, q, result)
        assert result.status == "solved"
        q = result.q


def test_repeated_steps_reach_a_reachable_com_with_feet_still(fb_robot):
    """A CoM taken from a real deeper-squat stance with the same soles: it is reachable, so it is reached."""
    q = standing(fb_robot, hip_y=-0.3, knee=0.6)
    sole_x = fb_robot.frame_placement(q, "l_sole").translation[0]
    q_goal = standing(fb_robot, hip_y=-0.5, knee=1.0, sole_x=sole_x)
    targets = stance_targets(fb_robot, q, com_target=com(fb_robot, q_goal))
    assert np.linalg.norm(targets.com - com(fb_robot, q)) > 0.02, "the target must be a real move"
    for frame, T in (("l_sole", targets.left_sole), ("r_sole", targets.right_sole)):
        assert np.allclose(fb_robot.frame_placement(q_goal, frame).homogeneous, T, atol=1e-12), (
            "the goal stance must put the soles exactly on their targets (so the CoM target is reachable)"
        )
    stepper = PlacoStepper(DT, fb_robot)
    feet0 = [fb_robot.frame_placement(q, f).translation.copy() for f in ("l_sole", "r_sole")]
    worst_drift = 0.0
    for _ in range(100):  # 2 s at 50 Hz
        result = stepper.step(q, targets)
        assert_step_safe(stepper, q, result)
        q = result.q
        drift = max(
            np.linalg.norm(fb_robot.frame_placement(q, f).translation - p) for f, p in zip(("l_sole", "r_sole"), feet0)
        )
        worst_drift = max(worst_drift, drift)
    assert np.linalg.norm(com(fb_robot, q) - targets.com) < 1e-6, "a reachable CoM target must be reached"
    assert worst_drift < 1e-3, f"the feet slid by {worst_drift:.3g} m while the CoM moved"
    assert drift < 1e-6, "at rest the feet must be back on their targets"


def test_velocity_limits_bind_on_a_large_request(fb_robot):
    """A 6 cm squat in one 5 ms tick is far beyond v_max dt: the step saturates at the velocity limit."""
    stepper = PlacoStepper(0.005, fb_robot)
    q = standing(fb_robot)
    targets = stance_targets(fb_robot, q, com_target=com(fb_robot, q) - [0.0, 0.0, 0.06])
    result = stepper.step(q, targets)
    assert_step_safe(stepper, q, result)
    ratio = np.abs(result.v[stepper.map.pin_v]) / stepper.velocity_limit
    assert ratio.max() == pytest.approx(1.0, abs=1e-9), "some joint must run at its velocity limit"


def test_infeasible_and_degenerate_requests_stay_safe(fb_robot):
    """Feet 1 m apart and twisted, CoM 1 m up: nothing can meet it; each step must still be safe."""
    stepper = PlacoStepper(DT, fb_robot)
    q = standing(fb_robot)
    base = stance_targets(fb_robot, q)
    left, right = base.left_sole.copy(), base.right_sole.copy()
    left[:3, 3] += [0.5, 0.5, 0.3]
    right[:3, :3] = pin.rpy.rpyToMatrix(1.5, -1.0, 2.0)
    right[:3, 3] += [-0.5, -0.5, 0.0]
    impossible = StepTargets(left, right, base.com + np.array([0.0, 0.0, 1.0]), pin.rpy.rpyToMatrix(0.0, 1.2, 0.0))
    for _ in range(60):
        result = stepper.step(q, impossible)
        assert_step_safe(stepper, q, result)
        q = result.q
    lower_hit = (q[stepper.map.pin_q] <= stepper.lower + 1e-9).any()
    upper_hit = (q[stepper.map.pin_q] >= stepper.upper - 1e-9).any()
    assert lower_hit or upper_hit, "such a request drives some joint to its limit (where it must stop)"
    nothing = StepTargets(base.left_sole, base.right_sole, base.com, np.eye(3), weights=StepWeights(0, 0, 0, 0, 0))
    result = stepper.step(q, nothing)
    assert_step_safe(stepper, q, result)
    assert np.abs(result.v).max() < 1e-6, "with every weight at zero there is nothing to do"


def test_posture_target_is_tracked_within_velocity_limits(fb_robot):
    stepper = PlacoStepper(DT, fb_robot)
    q = standing(fb_robot)
    posture = q[stepper.map.pin_q].copy()
    posture[0] += 0.2  # l_hip_x [rad]: 0.2 rad needs > 1 tick at 5.76 rad/s x 0.02 s
    targets = stance_targets(fb_robot, q, posture=posture, weights=StepWeights(0, 0, 0, 0, 1.0))
    first = stepper.step(q, targets)
    assert_step_safe(stepper, q, first)
    assert first.v[stepper.map.pin_v][0] == pytest.approx(stepper.velocity_limit[0], abs=1e-9)
    q = first.q
    for _ in range(5):
        q = stepper.step(q, targets).q
    assert np.abs(q[stepper.map.pin_q] - posture).max() < 1e-6


def test_placo_state_matches_pinocchio_by_joint_name(stepper, fb_robot, rng):
    """The q mapping is exact: every frame Placo computes sits where Pinocchio has it."""
    for _ in range(5):
        q = fb_robot.neutral()
        q[:3] = rng.uniform(-0.2, 0.2, 3)
        q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rng.uniform(-0.5, 0.5, 3))).coeffs()
        q[stepper.map.pin_q] = rng.uniform(stepper.lower, stepper.upper)
        stepper.wrapper.state.q = stepper.map.to_placo(q)
        stepper.wrapper.update_kinematics()
        for frame in ("pelvis", "l_sole", "r_sole", "l_knee_y", "r_ankle"):
            T_placo = stepper.wrapper.get_T_world_frame(frame)
            T_pin = fb_robot.frame_placement(q, frame).homogeneous
            assert np.abs(T_placo - T_pin).max() < 1e-12, f"frame {frame}: Placo and Pinocchio disagree"
        assert np.abs(stepper.wrapper.com_world() - com(fb_robot, q)).max() < 1e-12
        back = stepper.map.from_placo(stepper.wrapper.state.q, np.zeros(17))
        assert np.array_equal(back, q)


def test_qp_failure_becomes_solver_failed(fb_robot):
    stepper = PlacoStepper(DT, fb_robot)
    impossible = stepper.solver.add_joints_task()  # hard, and beyond the knee's range: infeasible QP
    impossible.set_joints({"l_knee_y": 5.0})
    impossible.configure("impossible", "hard", 1.0)
    q = standing(fb_robot)
    with pytest.raises(SolverFailed, match="QP failed") as info:
        stepper.step(q, stance_targets(fb_robot, q))
    assert isinstance(info.value.__cause__, RuntimeError)


def test_out_of_limit_step_becomes_solver_failed(fb_robot):
    stepper = PlacoStepper(DT, fb_robot)
    stepper.solver.enable_joint_limits(False)  # Placo may now step outside: the adapter must refuse
    q = standing(fb_robot)
    q[joint_q(fb_robot, "l_knee_y")] = stepper.lower[3]
    posture = q[stepper.map.pin_q].copy()
    posture[3] -= 1.0
    targets = stance_targets(fb_robot, q, posture=posture, weights=StepWeights(0, 0, 0, 0, 1.0))
    with pytest.raises(SolverFailed, match="outside the joint limits") as info:
        stepper.step(q, targets)
    assert info.value.status == "limit_violation"


def test_bad_inputs_raise_typed_errors(stepper, fb_robot):
    q = standing(fb_robot)
    good = stance_targets(fb_robot, q)
    bad_q = {
        "shape": q[:16],
        "NaN": np.where(np.arange(17) == 9, np.nan, q),
        "unit quaternion": np.concatenate([q[:3], [0.0, 0.0, 0.0, 2.0], q[7:]]),
        "outside the limits": np.where(np.arange(17) == 10, 3.0, q),
        "not numeric": ["a"] * 17,
    }
    for word, value in bad_q.items():
        with pytest.raises(InvalidInput, match=word):
            stepper.step(value, good)
    skew = good.left_sole.copy()
    skew[:3, :3] *= 1.1
    last_row = good.left_sole.copy()
    last_row[3, 0] = 1.0
    bad_targets = {
        "rotation matrix": StepTargets(skew, good.right_sole, good.com, np.eye(3)),
        "last row": StepTargets(last_row, good.right_sole, good.com, np.eye(3)),
        "NaN": StepTargets(good.left_sole, good.right_sole, [np.nan, 0.0, 0.3], np.eye(3)),
        "shape": StepTargets(good.left_sole, good.right_sole, good.com, np.eye(3), posture=np.zeros(9)),
        "det": StepTargets(good.left_sole, good.right_sole, good.com, -np.eye(3)),
        "feet_position": StepTargets(good.left_sole, good.right_sole, good.com, np.eye(3), weights=StepWeights(-1.0)),
        "posture": StepTargets(
            good.left_sole, good.right_sole, good.com, np.eye(3), weights=StepWeights(posture=float("inf"))
        ),
    }
    for word, targets in bad_targets.items():
        with pytest.raises(InvalidInput, match=word):
            stepper.step(q, targets)
    with pytest.raises(InvalidInput, match="StepTargets"):
        stepper.step(q, {"com": good.com})
    result = stepper.step(q, good)  # the stepper is still usable after rejecting bad input
    assert_step_safe(stepper, q, result)


def test_bad_construction_raises_typed_errors(robot):
    for dt in (0.0, -0.01, float("nan"), "fast"):
        with pytest.raises(InvalidInput, match="dt"):
            PlacoStepper(dt)
    with pytest.raises(InvalidInput, match="fixed base"):
        PlacoStepper(DT, robot)
    arm = RobotModel.from_string(
        '<robot name="a"><link name="base"/><link name="l1"/><joint name="j" type="revolute"><parent link="base"/>'
        '<child link="l1"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>',
        floating=True,
    )
    with pytest.raises(FrameNotFound, match="l_sole"):
        PlacoStepper(DT, arm)
    text = RobotModel.default("legs").urdf_text
    no_speed = RobotModel.from_string(text.replace('velocity="5.75958653158"', 'velocity="0"'), floating=True)
    with pytest.raises(ModelLoadError, match="velocity limits"):
        PlacoStepper(DT, no_speed)


def test_step_benchmark_smoke_writes_data_then_report(tmp_path, capsys):
    path = Path(__file__).resolve().parents[1] / "experiments" / "step_benchmark.py"
    spec = importlib.util.spec_from_file_location("step_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    for name in ("steps.csv", "summary.csv", "step_benchmark.md"):
        assert (tmp_path / name).is_file(), f"{name} missing"
    with (tmp_path / "summary.csv").open(newline="") as f:
        summary = list(csv.DictReader(f))
    placo_rows = [r for r in summary if r["stepper"] == "placo"]
    assert sorted(float(r["dt_s"]) for r in placo_rows) == [0.005, 0.02]
    for r in summary:
        assert int(r["limit_violations"]) == 0 and int(r["velocity_violations"]) == 0, r
        assert int(r["failed_ticks"]) == 0, r
    for r in placo_rows:
        assert float(r["com_err_final_m"]) < 1e-6, "Placo must end on the (reachable) CoM target"
        assert float(r["median_step_us"]) > 0
    report = (tmp_path / "step_benchmark.md").read_text()
    assert "| placo | 0.02 |" in report and "placo" in report and "CPU" in report
    has_ours = any(r["stepper"] == "ours" for r in summary)
    assert has_ours or "QPStepper" in report, "a missing QPStepper must be reported, not silently skipped"
    if has_ours:  # the compiled tick (QPStepper's default) and its general path, both measured
        assert {r["stepper"] for r in summary} >= {"ours", "ours (general)"} or "compiled tick is not in use" in report
