"""solve_batch: one result per target as arrays, what solve gives each target, bad input typed, chunking."""

from __future__ import annotations

import numpy as np
import pytest
from ik_targets import fk_targets

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

SUCCESS_TOL = 1e-5  # [m]
LIMIT_TOL = 1e-9  # [rad]
NEAREST_MEDIAN_MAX = 0.02  # [m] median distance of the nearest table pose's tip (measured: 8 mm)


@pytest.fixture(scope="module")
def leg():
    return RobotModel.default("legs").chain("pelvis", "l_ankle")


@pytest.mark.parametrize("options", [{}, {"compiled": False, "backend": "daqp_direct"}])
def test_batch_equals_serial_reachable_far_and_unreachable(leg, options):
    s = make_solver("qp", leg, **options)
    targets = np.vstack([fk_targets(leg, 80 if not options else 15, seed=4), [[0.0, 0.0, -3.0], [1e6, 0, 0]]])
    q0 = np.array([0.1, -0.2, -0.4, 0.8, 0.2])
    b = s.solve_batch(targets, q0=q0)
    assert b.q.shape == (len(targets), leg.n) and b.converged.shape == b.error_m.shape == (len(targets),)
    assert b.iterations.dtype.kind == "i" and len(b) == len(targets)
    for i, t in enumerate(targets):
        r = s.solve(t, q0)
        assert np.array_equal(b.q[i], r.q), f"target {i}"
        assert (b.converged[i], b.iterations[i], b.restarts[i]) == (r.converged, r.iterations, r.restarts)
        assert b.error_m[i] == pytest.approx(r.error_m, rel=1e-9, abs=1e-15)
    assert not b.converged[-2:].any(), "the unreachable and the far target are not converged"


def test_batch_success_limits_and_pinocchio_check(leg):
    s = make_solver("qp", leg)
    targets = fk_targets(leg, 3000, seed=12)
    b = s.solve_batch(targets, chunk=700)  # several chunks, the last one partial
    err = np.linalg.norm(np.array([leg.fk(q) for q in b.q]) - targets, axis=1)
    assert np.all(err <= SUCCESS_TOL) and b.converged.all(), f"{(err > SUCCESS_TOL).sum()} targets missed"
    assert np.all(b.q >= leg.lower - LIMIT_TOL) and np.all(b.q <= leg.upper + LIMIT_TOL)
    assert np.all(b.time_s > 0)


def test_batch_of_other_solvers_loops_over_solve(leg):
    s = make_solver("ccd", leg, max_iter=50)
    targets = fk_targets(leg, 3, seed=1)
    b = s.solve_batch(targets)
    for i, t in enumerate(targets):
        assert np.array_equal(b.q[i], s.solve(t).q)


@pytest.mark.parametrize(
    "targets, match",
    [
        ([1.0, 2.0, 3.0], "shape"),
        (np.zeros((4, 2)), "shape"),
        ("abc", "shape"),
        ([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]], "NaN"),
        ([[0.0, 0.0, 1e101]], "out of range"),
    ],
)
def test_bad_targets_are_typed(leg, targets, match):
    with pytest.raises(InvalidInput, match=match):
        make_solver("qp", leg).solve_batch(targets)


def test_bad_start_and_chunk_are_typed(leg):
    s = make_solver("qp", leg)
    with pytest.raises(InvalidInput, match="outside the joint limits"):
        s.solve_batch(np.zeros((2, 3)), q0=leg.upper + 0.1)
    with pytest.raises(InvalidInput, match="chunk"):
        s.solve_batch(np.zeros((2, 3)), chunk=0)


def test_empty_batch(leg):
    b = make_solver("qp", leg).solve_batch(np.zeros((0, 3)))
    assert b.q.shape == (0, leg.n) and len(b) == 0


def test_one_start_per_target(leg):
    s = make_solver("qp", leg)
    targets = fk_targets(leg, 20, seed=21)
    q0s = leg.random_q(np.random.default_rng(22), 20)
    b = s.solve_batch(targets, q0=q0s)
    for i, t in enumerate(targets):
        r = s.solve(t, q0s[i])
        assert np.array_equal(b.q[i], r.q) and b.iterations[i] == r.iterations
    with pytest.raises(InvalidInput, match="one per target"):
        s.solve_batch(targets, q0=q0s[:5])


def test_nearest_start_is_an_in_limit_table_pose_near_each_target(leg):
    s = make_solver("qp", leg)
    targets = fk_targets(leg, 500, seed=31)
    q0 = s.nearest_start(targets)
    assert q0.shape == (500, leg.n)
    assert np.all(q0 >= leg.lower) and np.all(q0 <= leg.upper)
    tips = np.array([leg.fk(q) for q in q0])
    d = np.linalg.norm(tips - targets, axis=1)
    zero = np.linalg.norm(leg.fk(leg.neutral()) - targets, axis=1)
    assert np.median(d) < NEAREST_MEDIAN_MAX and np.all(d <= zero + 1e-12), "nearer than the zero pose"
    assert np.array_equal(q0, make_solver("qp", leg).nearest_start(targets)), "a fixed, seeded table"
    assert make_solver("qp", leg).nearest_start(np.zeros((0, 3))).shape == (0, leg.n)


@pytest.mark.parametrize("options", [{}, {"compiled": False, "backend": "daqp_direct"}])
def test_batch_from_the_nearest_start_equals_serial_from_it(leg, options):
    s = make_solver("qp", leg, **options)
    targets = np.vstack([fk_targets(leg, 200 if not options else 15, seed=32), [[0.0, 0.0, -3.0], [1e6, 0, 0]]])
    b = s.solve_batch(targets, q0="nearest")
    q0 = s.nearest_start(targets)
    for i, t in enumerate(targets):
        r = s.solve(t, q0[i])
        assert np.array_equal(b.q[i], r.q), f"target {i}"
        assert (b.converged[i], b.iterations[i], b.restarts[i]) == (r.converged, r.iterations, r.restarts)
    assert b.converged[:-2].all() and not b.converged[-2:].any()


def test_nearest_start_keeps_the_quality_with_fewer_iterations(leg):
    s = make_solver("qp", leg)
    targets = fk_targets(leg, 3000, seed=33)
    near, zero = s.solve_batch(targets, q0="nearest"), s.solve_batch(targets)
    err = np.linalg.norm(np.array([leg.fk(q) for q in near.q]) - targets, axis=1)
    assert np.all(err <= SUCCESS_TOL) and near.converged.all()
    assert np.all(near.q >= leg.lower - LIMIT_TOL) and np.all(near.q <= leg.upper + LIMIT_TOL)
    assert near.iterations.mean() < 0.6 * zero.iterations.mean()
    assert np.mean(near.restarts > 0) < np.mean(zero.restarts > 0)


def test_nearest_start_for_a_solver_without_a_vectorised_batch(leg):
    s = make_solver("jacobian", leg, max_iter=300)
    targets = fk_targets(leg, 5, seed=34)
    b = s.solve_batch(targets, q0="nearest")
    for i, q in enumerate(s.nearest_start(targets)):
        assert np.array_equal(b.q[i], s.solve(targets[i], q).q)


def test_a_bad_row_of_starts_is_named(leg):
    s = make_solver("qp", leg)
    q0s = np.zeros((3, leg.n))
    q0s[1, 2] = leg.upper[2] + 0.1
    with pytest.raises(InvalidInput, match="outside the joint limits"):
        s.solve_batch(np.zeros((3, 3)), q0=q0s)
    q0s[1, 2] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        s.solve_batch(np.zeros((3, 3)), q0=q0s)
    for solver in (s, make_solver("jacobian", leg)):  # the compiled batch and the generic loop
        with pytest.raises(InvalidInput, match=r"'middle' is not allowed.*nearest"):
            solver.solve_batch(np.zeros((3, 3)), q0="middle")
