"""The generated MuJoCo model: loads from the project's URDFs, actuators equal the motors, MJCF round trip."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import mujoco
import numpy as np
import pytest

from poppy_ctrl.exceptions import ModelLoadError, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.sim.model import build_model, default_model, project_urdf

REPO = Path(__file__).resolve().parents[1]
# Robotis datasheets, 12 V stall torques [N m].
STALL = {"MX-28AT": 2.5, "MX-64AT": 6.0}
MASS_TOL = 0.005  # [kg] what the massless-link bound may add to the whole robot
POS_TOL = 1e-9  # [m] MuJoCo vs Pinocchio forward kinematics
AVAILABLE = ("paper", "real")


def _urdf_efforts(text: str) -> dict[str, float]:
    root = ET.fromstring(text)
    return {
        j.get("name"): float(j.find("limit").get("effort"))
        for j in root.iter("joint")
        if j.get("type") in ("revolute", "continuous")
    }


@pytest.mark.parametrize("model", AVAILABLE)
def test_generated_model_loads_with_a_free_pelvis_and_one_actuator_per_joint(model):
    sm = default_model(model)
    m = sm.model
    efforts = _urdf_efforts(project_urdf(model))
    assert m.nu == len(efforts), f"{m.nu} actuators for {len(efforts)} URDF joints"
    assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE, "the first joint must be the pelvis free joint"
    assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.jnt_bodyid[0]) == "pelvis"
    for s in ("l_sole", "r_sole"):
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) >= 0, f"site {s} missing"
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_box")
        assert g >= 0, f"sole box of {s} missing"
        length, width = 2 * m.geom_size[g, 0], 2 * m.geom_size[g, 1]
        expected = {"paper": (0.145, 0.050), "real": (0.144, 0.052)}[model]
        assert (length, width) == pytest.approx(expected, abs=1e-12), f"{s} sole is {length} x {width} m"
    assert abs(sm.total_mass - 3.5) <= MASS_TOL, f"model mass {sm.total_mass} kg, the paper's robot is 3.5 kg"


@pytest.mark.parametrize("model", AVAILABLE)
def test_actuator_force_ranges_equal_the_urdf_efforts_and_the_stall_torques(model):
    sm = default_model(model)
    m = sm.model
    efforts = _urdf_efforts(project_urdf(model))
    for name, effort in efforts.items():
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert a >= 0, f"no actuator for {name}"
        assert m.actuator_forcelimited[a], f"{name}: force range not enforced"
        assert tuple(m.actuator_forcerange[a]) == (-effort, effort), f"{name}: {m.actuator_forcerange[a]} vs {effort}"
        servo = sm.servos[name]
        assert effort == STALL[servo.name], f"{name}: effort {effort} N m is not the {servo.name}'s stall torque"
        assert m.actuator_trnid[a, 0] == m.joint(name).id, f"actuator {name} drives another joint"
    names = set(efforts)
    # Poppy: MX-64AT on the hip pitch joints and the torso roll abs_x, MX-28AT everywhere else.
    mx64 = {n for n in names if n.endswith("hip_y") or n == "abs_x"}
    assert mx64 == {n for n in names if sm.servos[n].name == "MX-64AT"}


def test_mx64_gain_is_the_firmware_p_loop_of_the_identified_motor():
    # Rhoban's BAM, MX-64 model m1: kt 1.6225 N m/A, R 3.9494 ohm; duty = 0.158 * P * error; P = 32; 12 V.
    expected = 32 * 0.158 * 12.0 * 1.6224667906987444 / 3.949433673232461
    sm = default_model()
    assert sm.kp("l_hip_y") == pytest.approx(expected, rel=1e-12)
    m = sm.model
    a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "l_hip_y")
    assert m.actuator_gainprm[a, 0] == 1.0 and m.actuator_biastype[a] == 0, "a torque motor: the firmware law drives it"
    dof = m.jnt_dofadr[m.joint("l_hip_y").id]
    assert m.dof_damping[dof] == pytest.approx(1.6224667906987444**2 / 3.949433673232461 + 0.011691602145974832)


def test_saved_mjcf_reloads_with_the_same_dynamics(tmp_path):
    sm = default_model()
    path = sm.save(tmp_path / "model.xml")
    m2 = mujoco.MjModel.from_xml_path(str(path))
    m = sm.model
    assert (m2.nu, m2.nbody, m2.njnt, m2.ngeom) == (m.nu, m.nbody, m.njnt, m.ngeom)
    assert np.array_equal(m2.actuator_forcerange, m.actuator_forcerange)
    assert np.allclose(m2.actuator_gainprm[:, 0], m.actuator_gainprm[:, 0], rtol=1e-5)
    assert np.allclose(m2.body_mass, m.body_mass, rtol=1e-5)
    assert m2.opt.timestep == m.opt.timestep


@pytest.mark.parametrize("name", ["poppy_lumped.urdf", "poppy_real_lumped.urdf"])
def test_committed_urdf_files_load_too(name):
    text = (REPO / "urdf" / name).read_text()
    sm = build_model(text, (0.145, 0.05), source=f"urdf/{name}")
    assert sm.model.nu == len(_urdf_efforts(text))
    assert sm.massless_links == [], f"{name} has massless moving links {sm.massless_links}"


def test_mujoco_kinematics_equal_pinocchio_on_the_same_urdf(rng):
    sm = default_model()
    m, d = sm.model, mujoco.MjData(sm.model)
    robot = RobotModel.default("lumped", floating=True)
    for _ in range(20):
        q = robot.neutral()
        d.qpos[:] = 0.0
        d.qpos[3] = 1.0  # identity quaternion (w first in MuJoCo)
        for name in sm.joint_names:
            jid = robot.model.getJointId(name)
            lo, hi = (
                robot.model.lowerPositionLimit[robot.model.joints[jid].idx_q],
                robot.model.upperPositionLimit[robot.model.joints[jid].idx_q],
            )
            v = rng.uniform(lo, hi)
            q[robot.model.joints[jid].idx_q] = v
            d.qpos[sm.qpos_index(name)] = v
        mujoco.mj_kinematics(m, d)
        for s in ("l_sole", "r_sole"):
            p_pin = robot.frame_placement(q, s).translation
            p_mj = d.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s)]
            assert np.allclose(p_pin, p_mj, atol=POS_TOL), f"{s}: pinocchio {p_pin} vs mujoco {p_mj}"


def test_massless_moving_links_get_a_bounded_mass_and_are_reported():
    sm = default_model()
    text = project_urdf()
    root = ET.fromstring(text)
    massless = {lk.get("name") for lk in root.iter("link") if lk.find("inertial") is None}
    moving = {j.find("child").get("link") for j in root.iter("joint") if j.get("type") == "revolute"}
    assert set(sm.massless_links) == massless & moving
    assert 0 <= sm.added_mass <= MASS_TOL
    assert sm.total_mass == pytest.approx(sm.urdf_mass + sm.added_mass, abs=1e-9)


def test_urdf_without_sole_frames_is_refused():
    text = project_urdf().replace('name="l_sole"', 'name="l_toe"').replace('link="l_sole"', 'link="l_toe"')
    with pytest.raises(ModelLoadError, match="l_sole"):
        build_model(text, (0.145, 0.05))


def test_joint_effort_of_no_known_servo_is_refused():
    text = project_urdf().replace('effort="6"', 'effort="7.3"', 1)
    with pytest.raises(ModelLoadError, match=r"7\.3"):
        build_model(text, (0.145, 0.05))


def test_unknown_model_variant_is_refused():
    with pytest.raises(UnknownName, match="nope"):
        default_model("nope")
