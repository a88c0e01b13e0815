"""Model integrity: the generated URDFs follow the paper's parameters and the project's conventions."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, ModelLoadError
from poppy_ctrl.kinematics.dh import dh_ankle, dh_frames
from poppy_ctrl.kinematics.frames import paper_to_pelvis, pelvis_to_paper
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.model.urdf_gen import MODELS, URDF_FILENAMES, VARIANTS, build_urdf, main, urdf_dir

LEG_JOINTS = [P.joint_name(side, s) for side in P.SIDES for s in P.JOINT_SUFFIXES]
ALL = [(m, v) for m in MODELS for v in VARIANTS]


@pytest.mark.parametrize(("model", "variant"), ALL)
def test_committed_urdf_is_current(model, variant):
    path = urdf_dir() / URDF_FILENAMES[(model, variant)]
    assert path.read_text() == build_urdf(variant, model), f"{path} is stale: run `make urdf`"


def test_generator_check_mode_flags_stale_file(tmp_path):
    assert main(["--out-dir", str(tmp_path)]) == 0
    assert main(["--check", "--out-dir", str(tmp_path)]) == 0
    (tmp_path / URDF_FILENAMES[("real", "legs")]).write_text("<robot/>")
    assert main(["--check", "--out-dir", str(tmp_path)]) == 1, "a modified URDF must be reported stale"


@pytest.mark.parametrize(("model", "variant"), ALL)
def test_joints_names_order_and_limits(model, variant):
    robot = RobotModel.default(variant, model=model)
    torso = ["abs_x"] if variant == "lumped" else []
    assert robot.joint_names == torso + LEG_JOINTS, "Poppy's joint names, left leg then right, chain order"
    for side in P.SIDES:
        for suffix in P.JOINT_SUFFIXES:
            jid = robot.model.getJointId(P.joint_name(side, suffix))
            iq = robot.model.joints[jid].idx_q
            lo, hi = (
                P.joint_range_deg(side, suffix) if model == "paper" else REAL_USER_RANGE[P.joint_name(side, suffix)]
            )
            assert math.degrees(robot.model.lowerPositionLimit[iq]) == pytest.approx(lo, abs=1e-9)
            assert math.degrees(robot.model.upperPositionLimit[iq]) == pytest.approx(hi, abs=1e-9)
            motor = P.JOINT_MOTORS[suffix]
            assert robot.model.effortLimit[iq] == pytest.approx(motor.stall_torque)
            assert robot.model.velocityLimit[iq] == pytest.approx(motor.no_load_speed)


def test_table1_ranges_and_mirroring():
    assert P.joint_range_deg("left", "hip_y") == (-60.0, 100.0)
    assert P.joint_range_deg("right", "hip_x") == (-45.0, 25.0), "roll mirrors: r = -l"
    assert P.joint_range_deg("left", "hip_z") == (-60.0, 40.0), "Table 1: 60 deg toes in, 40 deg toes out"
    assert P.joint_range_deg("right", "hip_z") == (-40.0, 60.0), "yaw mirrors: r = -l"
    assert P.joint_range_deg("right", "knee_y") == P.joint_range_deg("left", "knee_y"), "pitch keeps its sign"


def test_motor_speeds_match_datasheets():
    assert math.degrees(P.MX28.no_load_speed) == pytest.approx(330.0)
    assert math.degrees(P.MX64.no_load_speed) == pytest.approx(378.0)
    assert P.JOINT_MOTORS["hip_y"] is P.MX64


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize(("variant", "total"), [("legs", 1.14), ("lumped", 3.5)])
def test_masses(variant, total, model):
    robot = RobotModel.default(variant, model=model)
    masses = {robot.model.names[i]: robot.model.inertias[i].mass for i in range(robot.model.njoints)}
    assert sum(masses.values()) == pytest.approx(total, abs=1e-12)
    assert P.PELVIS_MASS == pytest.approx(0.352, abs=1e-12), "pelvis = 1.14 - 2 (thigh + shin + foot)"
    # Table 2 segments: hip motors (MX-28AT 72 g on *_hip, MX-64AT 126 g on *_hip_motor) come out of the
    # pelvis and the thigh, every moving body has mass (physics engines refuse massless ones).
    assert masses["universe"] == pytest.approx(P.PELVIS_MASS - 2 * 0.072), "pelvis link without the hip_z motors"
    assert masses["l_hip_x"] == pytest.approx(0.072) and masses["r_hip_z"] == pytest.approx(0.126)
    assert masses["l_hip_y"] + masses["l_hip_z"] == pytest.approx(P.THIGH_MASS), "thigh + its hip_y motor"
    assert masses["l_knee_y"] == pytest.approx(P.SHIN_MASS)
    assert masses["r_ankle_y"] == pytest.approx(P.FOOT_MASS)
    if variant == "lumped":
        assert masses["abs_x"] == pytest.approx(P.UPPER_BODY_MASS)


@pytest.mark.parametrize(("model", "variant"), ALL)
def test_inertias_are_physical(model, variant):
    root = ET.fromstring(build_urdf(variant, model))
    n = 0
    for inertia in root.iter("inertia"):
        assert all(float(inertia.get(k)) == 0.0 for k in ("ixy", "ixz", "iyz")), "principal axes = link axes"
        d = np.array([float(inertia.get(k)) for k in ("ixx", "iyy", "izz")])
        assert np.all(d > 0), "positive principal inertias"
        assert d[0] + d[1] >= d[2] and d[1] + d[2] >= d[0] and d[0] + d[2] >= d[1], "triangle inequality"
        n += 1
    assert n == (11 if variant == "legs" else 12)


def test_frames_and_sole_geometry(robot):
    for side in P.SIDES:
        for frame in ("ankle", "sole", "foot", "thigh", "shin"):
            robot.frame_id(P.SIDE_PREFIX[side] + frame)
    q = robot.neutral()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        sole = robot.frame_placement(q, P.SIDE_PREFIX[side] + "sole")
        np.testing.assert_allclose(sole.translation, [0.0, sign * 0.071, -(0.181 + 0.177 + 0.035)], atol=1e-12)
        np.testing.assert_allclose(sole.rotation, np.eye(3), atol=1e-12, err_msg="sole flat at the zero pose")
    root = ET.fromstring(build_urdf("legs"))
    foot_boxes = [
        v.find("geometry/box").get("size")
        for link in root.iter("link")
        if link.get("name") == "l_foot"
        for v in link.iter("visual")
        if v.find("geometry/box") is not None
    ]
    assert foot_boxes and foot_boxes[0].split()[:2] == ["0.145", "0.05"], "Table 2 foot: 145 x 50 mm"


def test_zero_pose_ankle_in_paper_frame(left_leg):
    np.testing.assert_allclose(pelvis_to_paper(left_leg.fk(left_leg.neutral())), [7.1, 0.0, -35.8], atol=1e-9)
    np.testing.assert_allclose(dh_ankle(np.zeros(5)) * 100, [7.1, 0.0, -35.8], atol=1e-9)


def test_paper_frame_round_trip_and_handedness(rng):
    p = rng.normal(size=(20, 3))
    np.testing.assert_allclose(paper_to_pelvis(pelvis_to_paper(p)), p, atol=1e-12)
    np.testing.assert_allclose(pelvis_to_paper([0.0, 0.01, 0.0]), [1.0, 0.0, 0.0], err_msg="X lateral (left)")
    np.testing.assert_allclose(pelvis_to_paper([-0.01, 0.0, 0.0]), [0.0, 1.0, 0.0], err_msg="Y backward")


@given(st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
def test_dh_matches_pinocchio(u):
    """The paper's modified-DH chain and Pinocchio on the URDF agree on every joint origin, to 1e-9 m."""
    leg = RobotModel.default().chain("pelvis", "l_ankle")
    q = leg.lower + np.array(u) * (leg.upper - leg.lower)
    np.testing.assert_allclose(pelvis_to_paper(leg.fk(q)) / 100, dh_ankle(q), atol=1e-9)
    origins, axes, _ = leg.joint_axes(q)
    for k, T in enumerate(dh_frames(q)):
        np.testing.assert_allclose(pelvis_to_paper(origins[k]) / 100, T[:3, 3], atol=1e-9, err_msg=f"joint {k}")
        # DH z_i is joint i's axis (the yaw joint's points the other way: DH_SIGNS).
        dh_axis = P.DH_SIGNS[k] * T[:3, 2]
        np.testing.assert_allclose(pelvis_to_paper(axes[k]) / 100, dh_axis, atol=1e-9, err_msg=f"axis {k}")


def test_right_leg_mirrors_left(robot, rng):
    left, right = robot.chain("pelvis", "l_ankle"), robot.chain("pelvis", "r_ankle")
    for q in left.random_q(rng, 50):
        qr = q.copy()
        qr[:2] *= -1  # pypot: roll and yaw mirrored
        assert right.within_limits(qr)
        mirrored = left.fk(q) * np.array([1.0, -1.0, 1.0])
        np.testing.assert_allclose(right.fk(qr), mirrored, atol=1e-12)


def test_jacobian_matches_finite_differences(left_leg, rng):
    h = 1e-7
    for q in left_leg.random_q(rng, 30):
        J = left_leg.jacobian6(q)
        R0 = left_leg.placement(q).rotation
        for k in range(left_leg.n):
            dq = np.zeros(left_leg.n)
            dq[k] = h
            p1, p0 = left_leg.fk(q + dq), left_leg.fk(q - dq)
            np.testing.assert_allclose(J[:3, k], (p1 - p0) / (2 * h), atol=1e-6)
            R1 = left_leg.placement(q + dq).rotation
            w = pin.log3(R1 @ R0.T) / h  # angular velocity in base axes
            np.testing.assert_allclose(J[3:, k], w, atol=1e-5)


# A tree whose second branch's joint comes after the first branch's in Pinocchio's velocity order: the chain
# base -> l3 has velocity columns [0, 3], not consecutive (Chain selects them by index, not by a slice).
BRANCHED_URDF = """<robot name="branched">
<link name="base"/><link name="l1"/><link name="l2"/><link name="l2b"/><link name="l3"/>
<joint name="a" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
<limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
<joint name="b" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
<limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
<joint name="b2" type="revolute"><parent link="l2"/><child link="l2b"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
<limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
<joint name="c" type="prismatic"><parent link="l1"/><child link="l3"/><origin xyz="0 0.1 0.05"/><axis xyz="1 0 1"/>
<limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
</robot>"""


def _pinocchio_jacobian6(chain, q):
    """The tip Jacobian in base axes written out from Pinocchio's calls: the reference for Chain's."""
    pin.computeJointJacobians(chain.model, chain.data, chain.full_q(q))
    pin.updateFramePlacements(chain.model, chain.data)
    J = pin.getFrameJacobian(chain.model, chain.data, chain.tip_id, pin.LOCAL_WORLD_ALIGNED)[:, chain.v_idx]
    R = chain.data.oMf[chain.base_id].rotation
    return np.vstack((R.T @ J[:3], R.T @ J[3:]))


def test_jacobians_are_pinocchio_s_in_base_axes_bit_for_bit(robot, tmp_path, rng):
    """Chain.jacobian6 and Chain.jacobian (its first three rows, computed alone) are exactly the Pinocchio
    reference, on chains whose velocity columns are consecutive (the legs) and not (a branched tree)."""
    path = tmp_path / "branched.urdf"
    path.write_text(BRANCHED_URDF)
    branched = RobotModel.from_urdf(path).chain("base", "l3")
    assert branched.v_idx.tolist() == [0, 3]
    for chain in (robot.chain("pelvis", "l_ankle"), robot.chain("r_hip", "r_sole"), branched):
        for q in chain.random_q(rng, 40):
            ref = _pinocchio_jacobian6(chain, q)
            J6, J3 = chain.jacobian6(q), chain.jacobian(q)
            assert J6.shape == (6, chain.n) and J3.shape == (3, chain.n)
            assert J6.tobytes() == ref.tobytes() and J3.tobytes() == ref[:3].tobytes(), (chain.tip, q)


def test_bad_names_and_descriptions(robot, tmp_path):
    with pytest.raises(FrameNotFound, match='"nope" is not one of'):
        robot.chain("pelvis", "nope")
    with pytest.raises(ModelLoadError, match="not an ancestor"):
        robot.chain("l_ankle", "r_ankle")
    with pytest.raises(ModelLoadError, match="does not exist"):
        RobotModel.from_urdf(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/>")
    with pytest.raises(ModelLoadError, match="not a valid URDF"):
        RobotModel.from_urdf(bad)
    with pytest.raises(InvalidInput, match="variant"):
        RobotModel.default("arms")
    with pytest.raises(InvalidInput, match="model"):
        RobotModel.default("legs", model="sim")


# The real robot's reachable range per joint (user degrees), as tabulated from its configuration
# (orientation, offset, raw angle_limit) for Poppy owners; typed here independently of params.py.
REAL_USER_RANGE = {
    "l_hip_x": (-30, 28.5), "r_hip_x": (-28.5, 30), "l_hip_z": (-90, 25), "r_hip_z": (-25, 90),
    "l_hip_y": (-106, 82), "r_hip_y": (-105, 85), "l_knee_y": (-3.5, 134), "r_knee_y": (-3.5, 134),
    "l_ankle_y": (-45, 45), "r_ankle_y": (-45, 45), "abs_x": (-45, 45),
}  # fmt: skip


def test_real_ranges_follow_pypots_rule():
    for joint, rng in REAL_USER_RANGE.items():
        assert P.real_range_deg(joint) == pytest.approx(rng), joint


def test_real_geometry_puts_the_soles_where_the_robot_has_them():
    robot = RobotModel.default("legs", model="real")
    q = robot.neutral()
    left, right = (robot.frame_placement(q, f).translation for f in ("l_sole", "r_sole"))
    assert 0.089 <= left[1] - right[1] <= 0.0945, f"real soles {left[1] - right[1]:.4f} m apart (robot: 89-94.5 mm)"
    assert left[2] == pytest.approx(-(0.024 + 0.182 + 0.180 + 0.035)), "hip pitch drop + thigh + shin + sole"
    paper = RobotModel.default("legs")
    pl = paper.frame_placement(paper.neutral(), "l_sole").translation
    assert pl[1] * 2 == pytest.approx(0.142), "the paper's soles are 142 mm apart"


# Direction of +10 deg on each joint from a bent pose (hip_y -20, knee 40, ankle -20 deg), as measured on
# the real robot: (moved frame, axis of the displacement in (forward, left, up), expected sign).
# hip_x moves the foot sideways; hip_z turns the toes (toe point moves sideways); hip_y + moves the ankle
# backward; knee_y + flexes (ankle backward and up); ankle_y + puts the toes down; abs_x + rolls the torso right.
DIRECTIONS = {
    "l_hip_x": ("l_sole", 1, +1), "r_hip_x": ("r_sole", 1, +1),
    "l_hip_z": ("l_toe", 1, +1), "r_hip_z": ("r_toe", 1, +1),
    "l_hip_y": ("l_ankle", 0, -1), "r_hip_y": ("r_ankle", 0, -1),
    "l_knee_y": ("l_ankle", 0, -1), "r_knee_y": ("r_ankle", 0, -1),
    "l_ankle_y": ("l_toe", 2, -1), "r_ankle_y": ("r_toe", 2, -1),
    "abs_x": ("upper_body_top", 1, -1),
}  # fmt: skip


def _point(robot, q, which: str) -> np.ndarray:
    if which.endswith("_toe"):  # the toe tip: 7 cm ahead of the sole centre, in the foot's axes
        M = robot.frame_placement(q, which[:2] + "sole")
        return M.translation + M.rotation @ np.array([0.07, 0.0, 0.0])
    if which == "upper_body_top":
        M = robot.frame_placement(q, "upper_body")
        return M.translation + M.rotation @ np.array([0.0, 0.0, 0.3])
    return robot.frame_placement(q, which).translation


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("joint", sorted(DIRECTIONS))
def test_joint_directions_match_the_real_robot(model, joint):
    robot = RobotModel.default("lumped", model=model)
    q = robot.neutral()
    for side in "lr":
        for name, deg in (("hip_y", -20.0), ("knee_y", 40.0), ("ankle_y", -20.0)):
            q[robot.model.joints[robot.model.getJointId(f"{side}_{name}")].idx_q] = math.radians(deg)
    frame, axis, sign = DIRECTIONS[joint]
    before = _point(robot, q, frame)
    q2 = q.copy()
    q2[robot.model.joints[robot.model.getJointId(joint)].idx_q] += math.radians(10.0)
    moved = _point(robot, q2, frame) - before
    assert sign * moved[axis] > 0.005, f"+10 deg on {joint} moved {frame} by {np.round(moved, 4)} (forward, left, up)"
    others = [abs(moved[k]) for k in range(3) if k != axis and joint.endswith(("hip_x", "hip_z"))]
    assert all(o < abs(moved[axis]) for o in others), f"{joint}: the main displacement must be along axis {axis}"


def test_floating_variant_has_free_flyer():
    robot = RobotModel.default(floating=True)
    assert robot.model.nq == 17 and robot.model.nv == 16
    assert robot.joint_names[0] == "root_joint" and robot.joint_names[1:] == LEG_JOINTS
