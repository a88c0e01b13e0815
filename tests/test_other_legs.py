"""Placo's and our QP IK on legs nobody here modelled for: a 6-DOF biped leg with ankle roll and a 3-DOF
quadruped leg (hand-written URDFs in tests/data, unlike Poppy's). FK-generated targets are all reachable;
each solver must reach >= 99.9 % of them (here: all but at most one of 3000) at 1e-5 m without an iterate
leaving the limits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

DATA = Path(__file__).parent / "data"
N_TARGETS = 3000
SUCCESS_TOL = 1e-5  # [m]
MAX_MISSED = 1  # of 3000 (>= 99.96 %); Placo's old restart policy (10 restarts) missed 3 on the quadruped leg,
# our QP IK's old seeds (the same uniform draws for every target) missed 30 there
LIMIT_TOL = 1e-9  # [rad]


@pytest.mark.parametrize("solver", ["placo", "qp"])
@pytest.mark.parametrize(
    ("urdf", "base", "tip", "n_joints"),
    [("leg6_roll.urdf", "torso", "sole", 6), ("quad_leg3.urdf", "body", "fl_foot", 3)],
)
def test_ik_reaches_fk_targets_on_other_legs(urdf, base, tip, n_joints, solver):
    chain = RobotModel.from_urdf(DATA / urdf).chain(base, tip)
    assert chain.n == n_joints
    rng = np.random.default_rng(11)  # the seed where the old restart policy missed 3 of 3000 on the quadruped leg
    ik = make_solver(solver, chain)
    reached = 0
    for q in chain.random_q(rng, N_TARGETS):
        target = chain.fk(q)
        r = ik.solve(target)
        reached += np.linalg.norm(chain.fk(r.q) - target) <= SUCCESS_TOL
        assert np.all(r.q_path >= chain.lower - LIMIT_TOL) and np.all(r.q_path <= chain.upper + LIMIT_TOL)
    assert N_TARGETS - reached <= MAX_MISSED, f"{solver} reached {reached} of {N_TARGETS} reachable targets"
