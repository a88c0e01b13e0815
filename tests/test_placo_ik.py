"""Placo backend of the chain IK: limits on every iterate, convergence, agreement with Chain.fk, any URDF."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import placo
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, ModelLoadError, SolverFailed
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.placo_ik import PlacoSolver, load_placo_robot, strip_geometry
from poppy_ctrl.kinematics.robot import RobotModel

TOL = 1e-5  # [m] the solver's default tolerance
FK_TOL = 1e-9  # [m] Placo's tip vs Pinocchio's Chain.fk
LIMIT_TOL = 1e-9  # [rad] this test's own slack on the joint limits (not the code's)

# A 4-DOF arm unlike the legs (yaw twist, then three pitch joints, a tilted shoulder, a fixed tool
# frame), whose meshes do not exist: Placo cannot load it unless the geometry is stripped.
TWIST_ARM_URDF = """<?xml version="1.0"?>
<robot name="twist_arm">
  <link name="base">
    <visual><geometry><mesh filename="package://absent_pkg/meshes/base.stl"/></geometry></visual>
    <collision><geometry><mesh filename="meshes/base_collision.dae"/></geometry></collision>
  </link>
  <link name="upper">
    <inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="package://absent_pkg/meshes/upper.stl"/></geometry></visual>
  </link>
  <link name="fore"><collision><geometry><mesh filename="absent/fore.stl"/></geometry></collision></link>
  <link name="wrist"/>
  <link name="hand"/>
  <link name="tool"/>
  <joint name="twist" type="revolute"><parent link="base"/><child link="upper"/>
    <origin xyz="0 0 0.05"/><axis xyz="0 0 1"/><limit lower="-2.0" upper="2.0" effort="1" velocity="2"/></joint>
  <joint name="shoulder" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0 0 0.1" rpy="0 0.3 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="1" velocity="2"/></joint>
  <joint name="elbow" type="revolute"><parent link="fore"/><child link="wrist"/>
    <origin xyz="0.25 0 0"/><axis xyz="0 1 0"/><limit lower="0.0" upper="2.5" effort="1" velocity="2"/></joint>
  <joint name="wrist_pitch" type="revolute"><parent link="wrist"/><child link="hand"/>
    <origin xyz="0.2 0 0"/><axis xyz="0 1 0"/><limit lower="-1.0" upper="1.0" effort="1" velocity="2"/></joint>
  <joint name="tool_mount" type="fixed"><parent link="hand"/><child link="tool"/><origin xyz="0.08 0 0.01"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def leg_solver():
    """One solver reused across examples, as the benchmark does (solves must not depend on history)."""
    return make_solver("placo", RobotModel.default("legs").chain("pelvis", "l_ankle"))


def assert_path_valid(result, chain):
    """Every iterate inside the limits, and Placo's recorded tip equal to Pinocchio's FK of it."""
    qp = result.q_path
    assert qp.shape == (result.iterations + 1, chain.n)
    lo_excess = (chain.lower - qp).max()
    hi_excess = (qp - chain.upper).max()
    assert max(lo_excess, hi_excess) <= LIMIT_TOL, f"an iterate leaves the limits by {max(lo_excess, hi_excess):.3g}"
    fk = np.array([chain.fk(q) for q in qp])
    dev = np.abs(fk - result.tip_path).max()
    assert dev <= FK_TOL, f"Placo's tip differs from Chain.fk by {dev:.3g} m: the two models disagree"
    assert np.array_equal(result.q, qp[-1]), "the returned configuration must be the last recorded iterate"


unit = st.floats(0.0, 1.0, allow_nan=False)


@given(st.lists(unit, min_size=5, max_size=5))
def test_converges_on_fk_targets(leg_solver, fractions):
    chain = leg_solver.chain
    q_true = chain.lower + np.array(fractions) * (chain.upper - chain.lower)
    target = chain.fk(q_true)
    result = leg_solver.solve(target)
    assert_path_valid(result, chain)
    assert result.converged, f"reachable target {target} not reached: error {result.error_m:.3g} m ({result.status})"
    assert result.error_m <= TOL
    assert result.status == "converged"
    assert np.linalg.norm(chain.fk(result.q) - target) <= TOL, "the returned q must itself reach the target"
    assert result.restarts <= leg_solver.restarts
    assert result.iterations <= leg_solver.max_iter


@given(
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(0.45, 3.0),
    st.lists(unit, min_size=5, max_size=5),
)
def test_unreachable_targets_give_best_in_limit_configuration(leg_solver, ux, uy, uz, radius, fractions):
    chain = leg_solver.chain
    direction = np.array([ux, uy, uz])
    if np.linalg.norm(direction) < 1e-3:
        direction = np.array([0.0, 0.0, -1.0])
    # Every point the ankle reaches is within 0.45 m of the pelvis centre (19 + 52 + 181 + 177 mm = 0.429 m).
    target = radius * direction / np.linalg.norm(direction)
    q0 = chain.lower + np.array(fractions) * (chain.upper - chain.lower)
    result = leg_solver.solve(target, q0)
    assert_path_valid(result, chain)
    assert not result.converged and result.status in ("stalled", "max_iter", "best_confirmed")
    errors = np.linalg.norm(result.tip_path - target, axis=1)
    assert result.error_m == pytest.approx(errors.min(), abs=1e-15), "the best iterate must be returned"
    assert result.error_m >= radius - 0.43, "an unreachable target cannot be approached closer than the reach allows"


@given(st.lists(st.floats(-0.6, 0.6), min_size=3, max_size=3))
def test_any_target_keeps_every_iterate_in_limits(leg_solver, xyz):
    result = leg_solver.solve(np.array(xyz))
    assert_path_valid(result, leg_solver.chain)


def test_registry_builds_the_placo_solver(left_leg):
    solver = make_solver("placo", left_leg, tol=1e-6, max_iter=50)
    assert isinstance(solver, PlacoSolver)
    assert solver.name == "placo" and solver.tol == 1e-6 and solver.max_iter == 50


def test_solves_are_deterministic_and_independent_of_history(leg_solver, rng):
    chain = leg_solver.chain
    targets = [chain.fk(q) for q in chain.random_q(rng, 6)]
    first = [leg_solver.solve(t) for t in targets]
    second = [leg_solver.solve(t) for t in reversed(targets)][::-1]
    for a, b in zip(first, second):
        assert np.array_equal(a.q_path, b.q_path), "same target, same start: the same iterates, whatever came before"


def test_restarts_rescue_stalled_attempts(left_leg, rng):
    """From the zero pose some targets stall (knee pinned at its lower limit); restarts reach them."""
    no_restart = make_solver("placo", left_leg, restarts=0)
    with_restart = make_solver("placo", left_leg)
    rescued = 0
    for q in left_leg.random_q(rng, 40):
        target = left_leg.fk(q)
        a, b = no_restart.solve(target), with_restart.solve(target)
        assert b.converged, f"target {target} not reached even with restarts"
        if not a.converged:
            assert a.status == "stalled" and a.restarts == 0
            assert b.restarts >= 1
            rescued += 1
    assert rescued >= 1, "no target needed a restart: this test no longer exercises them"


def test_budget_caps_the_iterations(left_leg):
    solver = make_solver("placo", left_leg, max_iter=3)
    result = solver.solve(np.array([0.3, 0.3, 0.3]))  # unreachable: would iterate on
    assert result.iterations <= 3 and not result.converged
    assert result.status == "max_iter"
    assert_path_valid(result, left_leg)


@pytest.mark.parametrize(
    ("base", "tip"), [("pelvis", "r_sole"), ("l_hip", "l_ankle"), ("l_thigh", "l_sole"), ("r_hip_motor", "r_foot")]
)
def test_agrees_with_chain_fk_on_other_chains(robot, rng, base, tip):
    q_ref = robot.neutral()
    q_ref[robot.chain("pelvis", "l_ankle").q_idx] = [0.3, -0.2, -0.4, 0.8, 0.1]  # joints outside some chains
    chain = robot.chain(base, tip, q_ref=q_ref)
    solver = make_solver("placo", chain)
    for q in chain.random_q(rng, 8):
        result = solver.solve(chain.fk(q))
        assert_path_valid(result, chain)
        assert result.converged, f"{base}->{tip}: error {result.error_m:.3g} m"


def test_floating_model_with_rotated_root(rng):
    """The chain's base frame is where Pinocchio has it, even when the root is moved and rotated."""
    robot = RobotModel.default("legs", floating=True)
    q_ref = robot.neutral()
    q_ref[:3] = [0.1, -0.2, 0.5]
    q_ref[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.3, 0.7)).coeffs()
    for base, tip in [("pelvis", "l_ankle"), ("r_hip", "r_sole")]:
        chain = robot.chain(base, tip, q_ref=q_ref)
        solver = make_solver("placo", chain)
        for q in chain.random_q(rng, 5):
            result = solver.solve(chain.fk(q))
            assert_path_valid(result, chain)
            assert result.converged


def test_non_generated_urdf_with_absent_meshes_loads_and_converges(rng):
    with pytest.raises(ValueError, match="could not be found"):
        placo.RobotWrapper("", placo.Flags.ignore_collisions, TWIST_ARM_URDF)  # why stripping is needed
    stripped = strip_geometry(TWIST_ARM_URDF)
    assert "<mesh" not in stripped and "<visual" not in stripped and "<collision" not in stripped
    assert "<inertial" in stripped, "inertias must survive the stripping (the CoM task needs them)"
    robot = RobotModel.from_string(TWIST_ARM_URDF, source="twist_arm")
    chain = robot.chain("base", "tool")
    assert chain.joint_names == ["twist", "shoulder", "elbow", "wrist_pitch"]
    solver = make_solver("placo", chain, restarts=20)
    results = [solver.solve(chain.fk(q)) for q in chain.random_q(rng, 25)]
    for result in results:
        assert_path_valid(result, chain)
    n_conv = sum(r.converged for r in results)
    assert n_conv == len(results), f"only {n_conv}/{len(results)} reachable targets reached on the twist arm"


def test_posture_task_sets_the_redundant_joint(left_leg):
    """ankle_y does not move the ankle point: with a posture task it goes to the posture's value."""
    posture = left_leg.neutral()
    posture[4] = 0.3  # l_ankle_y [rad]
    solver = make_solver("placo", left_leg, posture_weight=1e-7, posture=posture)
    q0 = np.array([0.0, 0.0, -0.3, 0.6, 0.0])  # knee bent: the first attempt converges, no restart
    target = left_leg.fk(np.array([0.1, 0.2, -0.5, 0.9, 0.0]))
    result = solver.solve(target, q0)
    assert result.converged and result.restarts == 0
    # Placo's built-in L2 regularisation (~1e-8) shares each step with the posture task: 91 % per step.
    assert result.q[4] == pytest.approx(0.3, abs=1e-3), "the posture task must drive the null-space joint"
    plain = make_solver("placo", left_leg).solve(target, q0)
    assert plain.converged and plain.restarts == 0
    assert plain.q[4] == pytest.approx(0.0, abs=1e-9), "without a posture task the null-space joint stays put"


def test_qp_failure_becomes_solver_failed(left_leg):
    solver = make_solver("placo", left_leg)
    impossible = solver.solver.add_joints_task()  # a hard task against the hard limits: infeasible QP
    impossible.set_joints({"l_knee_y": 5.0})
    impossible.configure("impossible", "hard", 1.0)
    with pytest.raises(SolverFailed, match="QP failed") as info:
        solver.solve(np.array([0.07, 0.0, -0.3]))
    assert isinstance(info.value.__cause__, RuntimeError), "the vendor error must be chained (raise ... from e)"


def test_out_of_limit_step_becomes_solver_failed(left_leg):
    solver = make_solver("placo", left_leg)
    solver.solver.enable_joint_limits(False)  # Placo now steps outside; the adapter must refuse the iterate
    with pytest.raises(SolverFailed, match="outside") as info:
        solver.solve(left_leg.fk(np.array([0.0, 0.0, 0.0, -0.8, 0.0])))  # knee hyperextended beyond -6 deg
    assert info.value.status == "limit_violation"


def test_round_off_is_clipped_and_larger_excess_refused(left_leg):
    solver = make_solver("placo", left_leg)
    q = left_leg.upper.copy()
    q[2] += 1e-13  # [rad] QP round-off (this test's own figure)
    clipped = solver._checked_q(q)
    assert np.array_equal(clipped, left_leg.upper)
    q[2] = left_leg.upper[2] + 1e-10
    with pytest.raises(SolverFailed, match="outside"):
        solver._checked_q(q)
    q[2] = np.nan
    with pytest.raises(SolverFailed, match="non-finite"):
        solver._checked_q(q)


@pytest.mark.parametrize(
    "target", [[np.nan, 0.0, -0.3], [0.0, np.inf, -0.3], [0.1, 0.2], [[0.1, 0.2, 0.3]], "abc", None, [0.1, "x", 0.2]]
)
def test_bad_targets_raise_invalid_input(leg_solver, target):
    with pytest.raises(InvalidInput):
        leg_solver.solve(target)


def test_bad_start_and_options_raise_invalid_input(left_leg, leg_solver):
    with pytest.raises(InvalidInput, match="outside the joint limits"):
        leg_solver.solve([0.07, 0.0, -0.3], q0=left_leg.upper + 0.1)
    with pytest.raises(InvalidInput, match="shape"):
        leg_solver.solve([0.07, 0.0, -0.3], q0=np.zeros(4))
    for kwargs, word in [
        ({"restarts": -1}, "restarts"),
        ({"restarts": 1.5}, "restarts"),
        ({"posture_weight": np.nan}, "posture_weight"),
        ({"posture_weight": -1.0}, "posture_weight"),
        ({"posture": np.zeros(3)}, "shape"),
        ({"seed": -2}, "seed"),
        ({"tol": 0.0}, "tol"),
        ({"max_iter": 0}, "max_iter"),
    ]:
        with pytest.raises(InvalidInput, match=word):
            make_solver("placo", left_leg, **kwargs)


def test_unknown_frame_raises_frame_not_found(robot):
    with pytest.raises(FrameNotFound, match="no_such_frame"):
        robot.chain("pelvis", "no_such_frame")


def test_bad_descriptions_raise_model_load_error(robot):
    with pytest.raises(ModelLoadError, match="not valid XML"):
        strip_geometry("<robot><link name='a'></robot>")
    no_text = RobotModel(robot.model, "in-memory", urdf_text=None)
    with pytest.raises(ModelLoadError, match="no URDF text"):
        load_placo_robot(no_text)
    continuous = TWIST_ARM_URDF.replace('name="twist" type="revolute"', 'name="twist" type="continuous"')
    with pytest.raises(ModelLoadError, match="1-DOF"):
        load_placo_robot(RobotModel.from_string(continuous, source="continuous_arm"))


def test_joint_map_matches_by_name(robot):
    wrapper, mapping = load_placo_robot(robot)
    q = robot.neutral()
    q[:] = np.linspace(-0.1, 0.3, robot.model.nq)
    q_placo = mapping.to_placo(q)
    for name in robot.joint_names:
        assert q_placo[wrapper.get_joint_offset(name)] == q[robot.model.joints[robot.model.getJointId(name)].idx_q]
    assert np.array_equal(q_placo[:7], [0, 0, 0, 0, 0, 0, 1]), "a fixed-base root sits at the origin"
    assert np.array_equal(mapping.from_placo(q_placo, np.zeros(robot.model.nq)), q)
