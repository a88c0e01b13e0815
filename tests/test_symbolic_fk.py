"""The CasADi forward kinematics rebuilt from the Pinocchio model agrees with Pinocchio itself."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import ModelLoadError
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.trajopt.symbolic_fk import fk_function, joint_kind

FK_TOL = 1e-9

# A test chain that is not Poppy: rotated joint origins (rpy), an unaligned revolute axis, a prismatic
# joint, a fixed tip frame with its own rotation, and a base frame that is not the root.
ODD_URDF = """<?xml version="1.0"?>
<robot name="odd">
  <link name="root"/>
  <link name="a"/><link name="b"/><link name="c"/><link name="d"/><link name="tip"/>
  <joint name="j0" type="revolute"><parent link="root"/><child link="a"/>
    <origin xyz="0.1 0.0 0.2" rpy="0.3 -0.2 0.5"/><axis xyz="0 0 1"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0.0 0.05 0.3" rpy="0.0 0.4 0.0"/><axis xyz="0.6 0.0 0.8"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/>
    <origin xyz="0.2 0.0 0.0" rpy="0.1 0.2 0.3"/><axis xyz="0 1 0"/>
    <limit lower="-0.1" upper="0.2" effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="c"/><child link="d"/>
    <origin xyz="0.0 0.0 -0.15" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="tip_fixed" type="fixed"><parent link="d"/><child link="tip"/>
    <origin xyz="0.03 -0.02 0.04" rpy="-0.5 0.1 0.7"/></joint>
</robot>
"""


def _check(chain, q, fk):
    p, R = fk(q)
    M = chain.placement(q)
    dp = np.abs(np.asarray(p).ravel() - M.translation).max()
    dR = np.abs(np.asarray(R) - M.rotation).max()
    assert dp <= FK_TOL and dR <= FK_TOL, f"symbolic FK differs from Pinocchio at q={q}: |dp|={dp:.2e}, |dR|={dR:.2e}"
    assert np.allclose(np.asarray(p).ravel(), chain.fk(q), atol=FK_TOL), "position differs from Chain.fk"


@pytest.mark.parametrize(
    ("base", "tip"),
    [("pelvis", "l_sole"), ("pelvis", "r_sole"), ("pelvis", "l_ankle"), ("l_thigh", "l_sole"), ("l_hip", "l_foot")],
)
def test_poppy_chains_match_pinocchio_on_random_configurations(robot, rng, base, tip):
    chain = robot.chain(base, tip)
    fk = fk_function(chain)
    for q in chain.random_q(rng, size=200):
        _check(chain, q, fk)


@given(st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=5, max_size=5))
def test_left_sole_matches_pinocchio_anywhere_in_the_limits(robot, u):
    chain = robot.chain("pelvis", "l_sole")
    q = chain.lower + (np.asarray(u) + 1.0) / 2.0 * (chain.upper - chain.lower)
    _check(chain, q, fk_function(chain))


def test_generic_chain_with_rotated_origins_unaligned_axis_and_prismatic_joint(rng):
    model = RobotModel.from_string(ODD_URDF)
    chain = model.chain("a", "tip")
    kinds = [joint_kind(chain, j)[0] for j in chain.joint_ids]
    assert kinds == ["revolute", "prismatic", "revolute"], f"joint kinds read as {kinds}"
    axis = joint_kind(chain, chain.joint_ids[0])[1]
    assert np.allclose(axis, [0.6, 0.0, 0.8]), f"unaligned axis read as {axis}"
    fk = fk_function(chain)
    for q in chain.random_q(rng, size=200):
        _check(chain, q, fk)
    full = model.chain("root", "tip")
    fk_full = fk_function(full)
    for q in full.random_q(rng, size=100):
        _check(full, q, fk_full)


def test_symbolic_configuration_of_the_wrong_size_is_rejected(robot):
    import casadi as ca

    from poppy_ctrl.trajopt.symbolic_fk import symbolic_placement

    with pytest.raises(ModelLoadError, match=r"\(5, 1\)"):
        symbolic_placement(robot.chain("pelvis", "l_sole"), ca.SX.sym("q", 4))
