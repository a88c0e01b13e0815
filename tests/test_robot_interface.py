"""The robot interface: MotorGains' validation (each refusal), the back ends satisfy the Robot protocol."""

from __future__ import annotations

import math

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError
from poppy_ctrl.robot_io.fake import FakeRobot
from poppy_ctrl.robot_io.interface import (
    REGISTER_MAX,
    WALK_GAINS,
    MotorGains,
    Robot,
    RobotFault,
    RobotUnavailable,
    Sensors,
)


def test_defaults_are_the_firmware_defaults():
    g = MotorGains()
    assert (g.p, g.i, g.d, g.torque_limit) == (32, 0, 0, 1.0)
    assert MotorGains(p=0, i=REGISTER_MAX, d=np.int64(3), torque_limit=0).i == REGISTER_MAX
    assert 0 < WALK_GAINS.p <= REGISTER_MAX


@pytest.mark.parametrize("register", ["p", "i", "d"])
@pytest.mark.parametrize("value", [-1, REGISTER_MAX + 1, 3.0, True, "8", None])
def test_each_register_refuses_a_non_register_value(register, value):
    with pytest.raises(InvalidInput, match=register.upper()):
        MotorGains(**{register: value})


@pytest.mark.parametrize("value", [-0.01, 1.01, math.nan, math.inf, True, "1", None])
def test_torque_limit_refuses_a_non_fraction(value):
    with pytest.raises(InvalidInput, match="torque limit"):
        MotorGains(torque_limit=value)


def test_errors_are_typed_for_the_cli():
    assert issubclass(RobotUnavailable, PoppyCtrlError) and issubclass(RobotFault, PoppyCtrlError)


def test_fake_back_end_is_a_robot():
    robot = FakeRobot(["a", "b"])
    assert isinstance(robot, Robot)
    s = robot.read()
    assert isinstance(s, Sensors) and s.position.shape == (2,) and s.fallen is None and dict(s.extra) == {}


def test_sim_back_end_is_a_robot():
    pytest.importorskip("mujoco")
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.robot_backend import ENCODER_STEP, SimRobot

    sm = default_model("paper")
    robot = SimRobot(sm, [0, 0, 0.4, 0, 0, 0, 1], dict.fromkeys(sm.joint_names, 0.0), settle=0.0)
    assert isinstance(robot, Robot)
    s = robot.read()
    assert np.isnan(s.temperature).all() and s.imu is not None and s.com is not None
    assert np.allclose(s.position / ENCODER_STEP, np.round(s.position / ENCODER_STEP))  # quantised encoders
    robot.set_gains({sm.joint_names[0]: MotorGains(p=100, torque_limit=0.5)})
    assert robot.gains()[sm.joint_names[0]].p == 100
    assert sm.model.actuator_gainprm[0, 0] == pytest.approx(sm.servos[sm.joint_names[0]].kp(100))
    assert sm.model.actuator_forcerange[0, 1] == pytest.approx(0.5 * sm.servos[sm.joint_names[0]].stall_torque)


def test_pypot_back_end_without_the_robot_extra_names_the_install(monkeypatch):
    import sys

    from poppy_ctrl.robot_io.pypot_robot import PypotRobot

    monkeypatch.setitem(sys.modules, "poppy_humanoid", None)  # import poppy_humanoid -> ImportError
    with pytest.raises(RobotUnavailable, match=r"pip install 'poppy_ctrl\[robot\]'") as e:
        PypotRobot(["l_knee_y"], simulator="dummy")
    assert "\n" not in str(e.value)
