"""The walk generator's fast paths give the results of the generic ones: the whole-body tracker's dedicated
step against the generic IK path, the CoM plan's working-set solve against the full QP, and its convex hull
against Qhull's."""

from __future__ import annotations

import functools
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial import ConvexHull

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.qp import QPProblem, solve_qp
from poppy_ctrl.walking import com_plan
from poppy_ctrl.walking.com_plan import HeightProfile, plan_com, support_polygon
from poppy_ctrl.walking.footsteps import Phase, SolePose, Timing, support_sequence, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec, nominal_posture
from poppy_ctrl.walking.tracker import TickTargets, WholeBodyTracker

# [rad or m] the two tracker paths' configurations: the same QPs, solved differently (Cholesky / DAQP); the
# normal equations' conditioning (sole weights 1e6 against the posture's 1e-2) makes rounding ~1e-8 per tick
# (measured 5e-8), and the correction pass's ZMP (second differences / dt^2) amplifies it (measured 5e-7).
Q_AGREE = 2e-6
STEP_AGREE = 1e-7  # [rad or m] one tick, one QP each
PLAN_AGREE = 1e-7  # [m/s^3] the working-set CoM plan's jerks against the full QP's (the QP is ill-conditioned)
HULL_AGREE = 1e-12  # [m] half-plane coefficients
TIMING = Timing(single=0.5, double=0.2, start=0.4, end=0.4)


def _spec(model: str, turn: float) -> WalkSpec:
    left, right, steps = walk_command(2, 0.04, 2 * P.GEOMETRIES[model].sole_lateral, turn=turn)
    return WalkSpec(left, right, tuple(steps), TIMING, model=model)


@pytest.mark.parametrize(("model", "turn"), [("paper", math.radians(15)), ("real", 0.0)])
def test_fast_tracker_path_gives_the_generic_paths_walk(model, turn):
    spec = _spec(model, turn)
    fast = WalkGenerator(model).generate(spec)
    gen = WalkGenerator(model)
    gen.tracker_class = functools.partial(WholeBodyTracker, fast=False)
    generic = gen.generate(spec)
    diff = float(np.abs(fast.q - generic.q).max())
    assert diff < Q_AGREE, f"the fast path's walk is {diff:.2e} from the generic path's"


def _tracker_and_pose(fast: bool):
    robot = RobotModel.default("lumped", floating=True)
    posture = nominal_posture(robot, math.radians(20))
    tracker = WholeBodyTracker(robot, 0.02, posture, fast=fast)
    q0 = robot.neutral()
    q0[7:] = posture
    q0[2] -= float(robot.frame_placement(q0, "l_sole").translation[2])
    d = robot.model.createData()
    pin.framesForwardKinematics(robot.model, d, q0)
    soles = [d.oMf[robot.frame_id(f)].homogeneous.copy() for f in ("l_sole", "r_sole")]
    com = pin.centerOfMass(robot.model, d, q0)
    return robot, tracker, q0, soles, com


def test_fast_tracker_step_matches_the_generic_step_when_the_speed_window_binds():
    """A far CoM target: the unconstrained step leaves the speed window, so the fast path solves the QP."""
    robot, fast, q0, soles, com = _tracker_and_pose(True)
    _, generic, _, _, _ = _tracker_and_pose(False)
    targets = TickTargets(soles[0], soles[1], (True, True), com + np.array([0.0, 0.03, 0.0]), np.eye(3))
    q_fast, q_generic = fast.step(q0, targets), generic.step(q0, targets)
    moved = np.abs(q_fast[7:] - q0[7:])
    window = robot.model.velocityLimit[6:] * 0.02
    assert np.any(moved >= window - 1e-9), "the speed window binds"
    assert np.abs(q_fast - q_generic).max() < STEP_AGREE
    settled_fast, settled_generic = fast.settle(q0, targets), generic.settle(q0, targets)
    assert np.abs(settled_fast - settled_generic).max() < STEP_AGREE


@pytest.mark.parametrize("fast", [True, False])
@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("pelvis_rotation", np.diag([1.0, 1.0, -1.0]), "is not a rotation matrix"),
        ("com", np.array([0.0, np.nan, 0.3]), "contains NaN or inf"),
        ("left_sole", np.zeros((3, 4)), "expected (4, 4)"),
        ("posture", np.zeros(3), "PostureTask target"),
    ],
)
def test_both_tracker_paths_reject_bad_targets(fast, field, value, message):
    _, tracker, q0, soles, com = _tracker_and_pose(fast)
    good = {"left_sole": soles[0], "right_sole": soles[1], "contact": (True, True), "com": com,
            "pelvis_rotation": np.eye(3), "posture": None}  # fmt: skip
    with pytest.raises(InvalidInput, match=message.replace("(", r"\(").replace(")", r"\)")):
        tracker.step(q0, TickTargets(**{**good, field: value}))


def _plan_inputs():
    left, right, steps = walk_command(3, 0.04, 0.142, turn=math.radians(10))
    phases = support_sequence(left, right, steps, Timing(single=0.6, double=0.3, start=0.6, end=0.6))
    end = phases[-1]
    c_end = np.array([(end.left.x + end.right.x) / 2, (end.left.y + end.right.y) / 2])
    return phases, (0.145, 0.05, 0.01, np.zeros(2), c_end)


def _offset(t):
    return np.column_stack([0.004 * np.sin(3 * t), 0.003 * np.cos(2 * t)])


def test_working_set_plan_is_the_full_qps_solution():
    phases, geometry = _plan_inputs()
    height = HeightProfile.constant(0.5)
    com_plan._LAST[0] = None
    plans = [plan_com(phases, height, *geometry, zmp_inward=0.01, zmp_offset=off) for off in (None, _offset)]
    args = (phases, height, *geometry, 0.08, 0.01, 1e-6, 1.0)
    st = com_plan._structure(*args)
    N = len(st.tk) - 1
    for plan, off in zip(plans, (None, _offset)):
        o = np.zeros((len(st.t_all), 2)) if off is None else off(st.t_all)
        q = np.concatenate([st.Zu_cost.T @ (st.r_base[i] + o[: N + 1, i]) for i in range(2)])
        h = st.h_base - st.normal[:, 0] * o[st.instant, 0] - st.normal[:, 1] * o[st.instant, 1]
        full = solve_qp(QPProblem(st.P, q, G=st.G, h=h, A=st.A, b=st.b), "daqp_direct").x
        diff = float(np.abs(plan.jerks - full.reshape(2, N).T).max())
        assert diff < PLAN_AGREE, f"working-set plan {diff:.2e} from the full QP's"
    # The second call re-used the first's structure and working set; a cold call gives the same plan.
    com_plan._LAST[0] = None
    cold = plan_com(phases, height, *geometry, zmp_inward=0.01, zmp_offset=_offset)
    assert np.abs(cold.jerks - plans[1].jerks).max() < PLAN_AGREE


def test_support_polygon_is_qhulls():
    rng = np.random.default_rng(3)
    for k in range(300):
        yaw = 0.0 if k % 3 == 0 else rng.uniform(-0.6, 0.6)  # yaw 0: collinear sole edges in double support
        left = SolePose(*rng.uniform(-0.1, 0.1, 2), yaw)
        right = SolePose(left.x + rng.uniform(-0.05, 0.15), left.y - rng.uniform(0.05, 0.2), yaw * rng.uniform(0, 1))
        for kind in ("double", "left", "right"):
            A, b = support_polygon(Phase(kind, 0.0, 1.0, left, right), 0.145, 0.05, 0.01)
            pts = np.vstack([s.corners(0.145, 0.05) for s in Phase(kind, 0.0, 1.0, left, right).stance()])
            eq = ConvexHull(pts).equations
            ref = np.column_stack([eq[:, :2], -eq[:, 2] - 0.01])
            assert len(A) == len(ref), f"{len(A)} half-planes, Qhull {len(ref)}"
            for row in np.column_stack([A, b]):
                assert np.abs(ref - row).sum(axis=1).min() < HULL_AGREE
