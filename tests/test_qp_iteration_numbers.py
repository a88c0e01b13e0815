"""The general QP path's lean iteration gives the numbers of the plain one: the unit-weight cost shortcut, the
stacked tasks in kept buffers, the position limits written as the box, the fused position/Jacobian query."""

from __future__ import annotations

import numpy as np
import pytest
from ik_targets import fk_targets

from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.limits import ConfigurationLimit, VelocityLimit, limit_box
from poppy_ctrl.ik.qp import IKProblemBuilder
from poppy_ctrl.ik.tasks import ChainState, OrientationTask, PositionTask, PostureTask
from poppy_ctrl.kinematics.robot import RobotModel


@pytest.fixture(scope="module")
def leg():
    return RobotModel.default("legs").chain("pelvis", "l_ankle")


def test_unit_weight_shortcut_gives_the_weighted_products_numbers(leg):
    fast = make_solver("qp", leg, backend="daqp_direct")
    plain = make_solver("qp", leg, backend="daqp_direct")
    assert fast._unit_weight is fast.position_task.weight
    plain._unit_weight = None  # the weighted products J^T w J, J^T w r, r.(w r)
    for t in fk_targets(leg, 40, seed=51):
        a, b = fast.solve(t), plain.solve(t)
        assert np.array_equal(a.q_path, b.q_path) and np.array_equal(a.tip_path, b.tip_path)
    assert make_solver("qp", leg, backend="daqp_direct", weight=2.0)._unit_weight is None


def test_stacked_model_equals_concatenated_products(leg):
    st = ChainState(leg)
    tasks = [
        PositionTask(leg.tip, [0.05, 0.06, -0.3], [1.0, 2.0, 0.5]),
        OrientationTask(leg.tip, np.eye(3), 0.1),
        PostureTask(np.zeros(leg.n), 1e-2),
    ]
    b = IKProblemBuilder(leg.n)
    for k, q in enumerate(leg.random_q(np.random.default_rng(52), 20)):
        st.update(q)
        scales = None if k % 2 else np.array([1.0, 0.0 if k % 4 else 1.0, 0.5])
        H, g, cost, res = b.linearise(st, tasks, scales)
        parts = [t.compute(st) for t in tasks]
        w = np.concatenate([t.weight * (1.0 if scales is None else scales[i]) for i, t in enumerate(tasks)])
        e, J = np.concatenate([p[0] for p in parts]), np.vstack([p[1] for p in parts])
        Jw = J.T * w
        assert np.array_equal(H, Jw @ J) and np.array_equal(g, Jw @ e) and cost == float(e @ (w * e))
        assert all(np.array_equal(r, p[0]) for r, p in zip(res, parts))


@pytest.mark.parametrize("dt", [None, 0.01])
def test_position_limits_written_as_the_box_equal_the_intersection(leg, dt):
    st = ChainState(leg)
    for q in leg.random_q(np.random.default_rng(53), 20):
        st.update(q)
        lb, ub = limit_box(st, [ConfigurationLimit(), VelocityLimit()], dt)
        # The other order takes the general intersection from the unbounded box.
        lb2, ub2 = limit_box(st, [VelocityLimit(), ConfigurationLimit()], dt)
        assert np.array_equal(lb, lb2) and np.array_equal(ub, ub2)
        assert np.array_equal(lb, np.maximum(leg.lower - q, -np.inf if dt is None else -st.joint_velocity_limit * dt))


def test_fused_position_and_jacobian_equal_the_separate_queries(leg):
    robot = RobotModel.default("legs")
    for chain in (leg, robot.chain("l_hip", "l_ankle")):  # base frame at the origin, and not
        st = ChainState(chain)
        fid = st.frame_id(chain.tip)
        for q in chain.random_q(np.random.default_rng(54), 10):
            st.update(q)
            p, J = st.position_and_jacobian(fid)
            assert np.array_equal(p, st.position(fid)) and np.array_equal(J, st.jacobian(fid)[:3])


@pytest.mark.parametrize("dt", [None, 0.01])
def test_builder_box_equals_limit_box(leg, dt):
    """IKProblemBuilder.fill's one-subtraction box (position limits alone) is limit_box's; with a period the
    velocity limit is intersected as before."""
    st = ChainState(leg)
    for limits in (None, [ConfigurationLimit()], [ConfigurationLimit(), VelocityLimit()]):
        b = IKProblemBuilder(leg.n, limits)
        for q in leg.random_q(np.random.default_rng(55), 10):
            st.update(q)
            p = b.fill(st, np.eye(leg.n), np.zeros(leg.n), 1e-3, dt)
            lb, ub = limit_box(st, b.limits, dt)
            assert np.array_equal(p.lb, lb) and np.array_equal(p.ub, ub), (limits, dt)
            assert np.array_equal(p.P, np.eye(leg.n) + 1e-3 * np.eye(leg.n))


def test_builder_decides_the_box_per_state_and_period(leg):
    """fill decides once per state and period whether the position limits alone act: alternating two states and
    two periods on one builder still gives limit_box's numbers each time, and redamp keeps fill's g and box."""
    other = RobotModel.default("legs").chain("pelvis", "r_ankle")
    states = [ChainState(leg), ChainState(other)]
    b = IKProblemBuilder(leg.n)
    rng = np.random.default_rng(56)
    for k in range(12):
        st, dt = states[k % 2], (None, 0.01)[(k // 2) % 2]
        st.update(st.chain.random_q(rng))
        H, g = np.eye(leg.n) * (k + 1), rng.normal(size=leg.n)
        p = b.fill(st, H, g, 1e-3, dt)
        lb, ub = limit_box(st, b.limits, dt)
        assert np.array_equal(p.lb, lb) and np.array_equal(p.ub, ub), (k, dt)
        r = b.redamp(H, 0.5)
        assert r is p and np.array_equal(r.P, H + 0.5 * np.eye(leg.n)) and np.array_equal(r.q, g)
        assert np.array_equal(r.lb, lb) and np.array_equal(r.ub, ub)


def test_posture_jacobian_follows_the_state(leg):
    from poppy_ctrl.exceptions import InvalidInput
    from poppy_ctrl.ik.tasks import FloatingState

    task = PostureTask(np.zeros(leg.n))
    chain_state = ChainState(leg)
    floating = FloatingState(RobotModel.default("legs", floating=True))
    for _ in range(2):  # alternating: each state gets its own Jacobian
        _, J = task.compute(chain_state)
        assert np.array_equal(J, np.eye(leg.n))
        with pytest.raises(InvalidInput, match="PostureTask target has 5 joints"):
            task.compute(floating)
    wide = PostureTask(np.zeros(len(floating.joint_names)))
    _, J = wide.compute(floating)
    assert J.shape == (10, floating.nv) and np.array_equal(J[:, floating.joint_v_idx], np.eye(10))


def test_builder_box_follows_replaced_bounds(leg):
    """A problem whose bounds were replaced by other arrays gets limit_box's numbers in those arrays (the one
    subtraction only writes the builder's own buffer)."""
    st = ChainState(leg)
    b = IKProblemBuilder(leg.n)
    st.update(leg.neutral())
    b.fill(st, np.eye(leg.n), np.zeros(leg.n), 1e-3, None)  # decides: the position limits alone act
    b.problem.lb, b.problem.ub = np.zeros(leg.n), np.zeros(leg.n)
    q = leg.random_q(np.random.default_rng(57))
    st.update(q)
    p = b.fill(st, np.eye(leg.n), np.zeros(leg.n), 1e-3, None)
    assert np.array_equal(p.lb, leg.lower - q) and np.array_equal(p.ub, leg.upper - q)
