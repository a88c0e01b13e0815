"""The QP IK on a robot unlike Poppy: a hand-written 7-DOF arm URDF (mixed axes, a prismatic joint,
a fixed joint inside the chain, a side branch) whose mesh files do not exist."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import FrameNotFound, ModelLoadError
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.tasks import ChainState, OrientationTask, PositionTask
from poppy_ctrl.kinematics.robot import RobotModel

LIMIT_TOL = 1e-9  # [rad] this test's own slack on the joint limits (not the code's)
URDF = Path(__file__).parent / "data" / "arm7_mixed.urdf"
JOINTS = ["shoulder_yaw", "shoulder_pitch", "upper_roll", "telescope", "elbow", "wrist_yaw", "wrist_pitch"]


@pytest.fixture(scope="module")
def arm():
    return RobotModel.from_urdf(URDF)


def test_loads_although_meshes_are_absent(arm):
    text = URDF.read_text()
    meshes = [part.split('"')[1] for part in text.split("filename=")[1:]]
    assert meshes, "the test URDF references mesh files"
    for m in meshes:
        path = URDF.parent / m.replace("package://arm7_mixed/", "")
        assert not path.exists(), f"{m} must be absent for this test to mean anything"
    assert arm.joint_names == JOINTS


@pytest.mark.parametrize("base, tip", [("base_link", "tool"), ("world", "tool"), ("link2", "tool")])
def test_qp_converges_on_fk_targets(arm, base, tip):
    chain = arm.chain(base, tip)
    assert chain.joint_names == JOINTS[len(JOINTS) - chain.n :], "the chain is the joints between base and tip"
    assert "telescope" in chain.joint_names, "the chain includes the prismatic joint"
    solver = make_solver("qp", chain)
    rng = np.random.default_rng(17)
    for q in chain.random_q(rng, 40):
        target = chain.fk(q)
        r = solver.solve(target)
        assert r.converged and r.error_m <= 1e-5, f"{base}->{tip}: {r.status} at {r.error_m} m for {target}"
        assert np.all(r.q_path >= chain.lower - LIMIT_TOL) and np.all(r.q_path <= chain.upper + LIMIT_TOL)


@given(st.tuples(*[st.floats(-1.5, 1.5, allow_nan=False)] * 3))
def test_arbitrary_targets_stay_in_limits(arm, target):
    chain = arm.chain("base_link", "tool")
    r = make_solver("qp", chain, max_iter=300).solve(np.array(target))
    assert np.all(r.q_path >= chain.lower - LIMIT_TOL) and np.all(r.q_path <= chain.upper + LIMIT_TOL), (
        "every iterate, prismatic joint included, stays within its limits"
    )
    assert r.converged == (r.error_m <= 1e-5)


def test_base_frame_transform_is_applied(arm):
    """The world -> base_link mount is offset and rotated: tasks read positions in the chain's base frame."""
    chain = arm.chain("world", "tool")
    state = ChainState(chain)
    q = np.array([0.3, -0.4, 0.5, 0.07, -0.6, 0.2, 0.4])
    state.update(q)
    fid = arm.frame_id("tool")
    assert np.allclose(state.position(fid), chain.fk(q), atol=1e-12), "state and Chain agree on the tip position"
    R, _ = state.placement(fid)
    assert np.allclose(R, chain.placement(q).rotation, atol=1e-12)
    assert np.allclose(state.jacobian(fid), chain.jacobian6(q), atol=1e-12), "state and Chain agree on J"


def test_orientation_task_on_a_redundant_arm(arm):
    """7 DOF: position and orientation of the tool can both be met; a weighted orientation task does."""
    chain = arm.chain("base_link", "tool")
    q_goal = np.array([0.4, -0.3, 0.6, 0.05, -0.8, 0.3, 0.5])
    state = ChainState(chain)
    state.update(q_goal)
    R_goal, _ = state.placement(arm.frame_id("tool"))
    task = OrientationTask("tool", R_goal, weight=1.0)
    r = make_solver("qp", chain, tasks=[task], max_iter=2000).solve(chain.fk(q_goal))
    assert r.converged
    state.update(r.q)
    assert np.linalg.norm(task.error(state)) < 1e-3, "a compatible orientation is met along with the position"


def test_bad_frames_and_chains(arm):
    with pytest.raises(FrameNotFound) as e:
        arm.chain("base_link", "gripper_tip")
    assert "tool" in str(e.value), "the error lists the valid frames"
    with pytest.raises(ModelLoadError):
        arm.chain("tool", "camera")  # the tool is not an ancestor of the camera: no serial chain
    with pytest.raises(FrameNotFound):
        make_solver("qp", arm.chain("base_link", "tool"), tasks=[PositionTask("nowhere", np.zeros(3))])
