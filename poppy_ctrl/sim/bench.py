"""A servo test bench in MuJoCo: one servo swinging a point mass on an arm under gravity (BAM's pendulum bench).

``step_response`` holds the arm horizontal (the largest gravity load, ``m g L``) on goal 0, then steps the goal
by ``step`` and records the position error ``goal - q`` [rad] every physics step. Used to pin each servo
model's behaviour (tests/test_sim_servo.py) and to compare the models (README.md here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.firmware import Firmware
from poppy_ctrl.sim.servo import Servo

SETTLE = 1.0  # [s] on goal 0 before the step


@dataclass(frozen=True)
class StepResponse:
    """t (M,) [s] from the step, error (M,) [rad] = goal - q, torque (M,) [N m] applied by the servo."""

    t: np.ndarray
    error: np.ndarray
    torque: np.ndarray


def pendulum(servo: Servo, mass: float, length: float, timestep: float = 0.001) -> mujoco.MjModel:
    """A horizontal arm (``length`` [m], point ``mass`` [kg] at its end) on a y-axis hinge driven by ``servo``."""
    for name, v in (("mass", mass), ("length", length), ("timestep", timestep)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidInput(f"pendulum {name} {v} must be > 0")
    spec = mujoco.MjSpec()
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    body = spec.worldbody.add_body(name="arm", pos=[0, 0, 0.5])
    body.add_joint(name="servo", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
    # q = 0: the arm along +x (horizontal); positive q (about +y) lowers it.
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.01], pos=[length, 0, 0], mass=mass)
    a = spec.add_actuator(name="servo", target="servo", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    a.set_to_motor()
    return spec.compile()


def step_response(
    servo: Servo,
    gains: MotorGains,
    mass: float = 0.5,
    length: float = 0.15,
    step: float = math.radians(10.0),
    duration: float = 0.5,
    timestep: float = 0.001,
    backlash: bool = True,
    quantise: bool = True,
) -> StepResponse:
    """The position error after a goal step of ``step`` [rad] (upward, against gravity) with the arm loaded."""
    m = pendulum(servo, mass, length, timestep)
    d = mujoco.MjData(m)
    fw = Firmware(m, d, [0], [0], [servo], [gains], backlash=backlash, quantise=quantise)
    fw.reset([0.0])
    for _ in range(round(SETTLE / timestep)):
        fw.apply()
        mujoco.mj_step(m, d)
    goal = -step  # lift the arm
    fw.set_goal([goal])
    n = round(duration / timestep) + 1
    err, tau = np.zeros(n), np.zeros(n)
    for k in range(n):
        err[k] = goal - d.qpos[0]
        tau[k] = d.actuator_force[0]
        fw.apply()
        mujoco.mj_step(m, d)
    return StepResponse(t=np.arange(n) * timestep, error=err, torque=tau)
