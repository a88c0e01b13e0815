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
from poppy_ctrl.model.urdf_gen import URDF_FILENAMES, VARIANTS, build_urdf, main, urdf_dir

LEG_JOINTS = [P.joint_name(side, s) for side in P.SIDES for s in P.JOINT_SUFFIXES]


@pytest.mark.parametrize("variant", VARIANTS)
def test_committed_urdf_is_current(variant):
    path = urdf_dir() / URDF_FILENAMES[variant]
    assert path.read_text() == build_urdf(variant), f"{path} is stale: run `make urdf`"


def test_generator_check_mode_flags_stale_file(tmp_path):
    assert main(["--out-dir", str(tmp_path)]) == 0
    assert main(["--check", "--out-dir", str(tmp_path)]) == 0
    (tmp_path / URDF_FILENAMES["legs"]).write_text("<robot/>")
    assert main(["--check", "--out-dir", str(tmp_path)]) == 1, "a modified URDF must be reported stale"


@pytest.mark.parametrize("variant", VARIANTS)
def test_joints_names_order_and_limits(variant):
    robot = RobotModel.default(variant)
    assert robot.joint_names == LEG_JOINTS, "Poppy's joint names, left leg then right, chain order"
    for side in P.SIDES:
        for suffix in P.JOINT_SUFFIXES:
            jid = robot.model.getJointId(P.joint_name(side, suffix))
            iq = robot.model.joints[jid].idx_q
            lo, hi = P.joint_range_deg(side, suffix)
            assert math.degrees(robot.model.lowerPositionLimit[iq]) == pytest.approx(lo, abs=1e-9)
            assert math.degrees(robot.model.upperPositionLimit[iq]) == pytest.approx(hi, abs=1e-9)
            motor = P.JOINT_MOTORS[suffix]
            assert robot.model.effortLimit[iq] == pytest.approx(motor.stall_torque)
            assert robot.model.velocityLimit[iq] == pytest.approx(motor.no_load_speed)


def test_table1_ranges_and_mirroring():
    assert P.joint_range_deg("left", "hip_y") == (-60.0, 100.0)
    assert P.joint_range_deg("right", "hip_x") == (-45.0, 25.0), "roll mirrors: r = -l"
    assert P.joint_range_deg("right", "hip_z") == (-60.0, 40.0), "yaw mirrors: r = -l"
    assert P.joint_range_deg("right", "knee_y") == P.joint_range_deg("left", "knee_y"), "pitch keeps its sign"


def test_motor_speeds_match_datasheets():
    assert math.degrees(P.MX28.no_load_speed) == pytest.approx(330.0)
    assert math.degrees(P.MX64.no_load_speed) == pytest.approx(378.0)
    assert P.JOINT_MOTORS["hip_y"] is P.MX64


@pytest.mark.parametrize(("variant", "total"), [("legs", 1.14), ("lumped", 3.5)])
def test_masses(variant, total):
    robot = RobotModel.default(variant)
    masses = {robot.model.names[i]: robot.model.inertias[i].mass for i in range(robot.model.njoints)}
    assert sum(masses.values()) == pytest.approx(total, abs=1e-12)
    assert P.PELVIS_MASS == pytest.approx(0.352, abs=1e-12), "pelvis = 1.14 - 2 (thigh + shin + foot)"
    # Link masses straight from Table 2 (the joint's body is the link it moves).
    assert masses["l_hip_y"] == pytest.approx(P.THIGH_MASS)
    assert masses["l_knee_y"] == pytest.approx(P.SHIN_MASS)
    assert masses["r_ankle_y"] == pytest.approx(P.FOOT_MASS)


@pytest.mark.parametrize("variant", VARIANTS)
def test_inertias_are_physical(variant):
    root = ET.fromstring(build_urdf(variant))
    n = 0
    for inertia in root.iter("inertia"):
        assert all(float(inertia.get(k)) == 0.0 for k in ("ixy", "ixz", "iyz")), "principal axes = link axes"
        d = np.array([float(inertia.get(k)) for k in ("ixx", "iyy", "izz")])
        assert np.all(d > 0), "positive principal inertias"
        assert d[0] + d[1] >= d[2] and d[1] + d[2] >= d[0] and d[0] + d[2] >= d[1], "triangle inequality"
        n += 1
    assert n == (7 if variant == "legs" else 8)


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
        # DH z_i is joint i's axis.
        np.testing.assert_allclose(pelvis_to_paper(axes[k]) / 100, T[:3, 2], atol=1e-9, err_msg=f"axis {k}")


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


def test_floating_variant_has_free_flyer():
    robot = RobotModel.default(floating=True)
    assert robot.model.nq == 17 and robot.model.nv == 16
    assert robot.joint_names[0] == "root_joint" and robot.joint_names[1:] == LEG_JOINTS
