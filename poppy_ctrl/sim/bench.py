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


@dataclass(frozen=True)
class HoldResponse:
    """t (M,) [s] from the move's start, the planned angle ``plan`` (M,) and the joint's ``q`` (M,) [rad], the
    winding torque ``kt I`` (M,) [N m] every physics step, and ``gravity`` [N m]: the torque the arm's weight
    needs at the end of the move."""

    t: np.ndarray
    plan: np.ndarray
    q: np.ndarray
    winding: np.ndarray
    gravity: float


GOAL_PERIOD = 0.02  # [s] pypot's loop: the goals are held between two updates


def move_and_hold(
    servo: Servo,
    gains: MotorGains,
    mass: float = 0.5,
    length: float = 0.15,
    step: float = math.radians(10.0),
    move: float = 0.3,
    hold: float = 0.7,
    timestep: float = 0.001,
    friction_feedforward: float = 0.0,
    friction_release: float = 0.0,
) -> HoldResponse:
    """The arm held horizontal, then lifted by ``step`` [rad] along a smooth plan over ``move`` [s] and held
    ``hold`` [s], with the goals a controller sends every 20 ms: the plan plus the servo compensation
    ``(tau + d q_dot + friction) / kp`` (tau: the arm's inverse dynamics, the rotor's armature left out as in a
    walk's; friction: :func:`poppy_ctrl.sim.servo.friction_torque` with the nominal friction of the servo's type,
    as ``StabilizerGains.friction_feedforward`` / ``friction_release`` add it to a walk's goals)."""
    from poppy_ctrl.sim.replay import nominal_servo
    from poppy_ctrl.sim.servo import friction_torque, register_gains

    for name, v in (("move", move), ("hold", hold)):
        if not (math.isfinite(v) and v > 0):
            raise InvalidInput(f"move_and_hold {name} {v} must be > 0 s")
    m = pendulum(servo, mass, length, timestep)
    d = mujoco.MjData(m)
    fw = Firmware(m, d, [0], [0], [servo], [gains])
    kp, _, kd = register_gains(servo, gains.p, gains.i, gains.d)
    nominal = nominal_servo(servo).friction
    g = 9.81

    def plan(t):  # [rad], [rad/s], [rad/s^2]: a cubic from 0 to -step over `move`, then held
        s = min(max(t / move, 0.0), 1.0)
        inside = 0.0 < t < move
        return (-step * s * s * (3 - 2 * s), -step * 6 * s * (1 - s) / move * inside,
                -step * (6 - 12 * s) / move**2 * inside)  # fmt: skip

    def goal(t):
        q, qd, qdd = plan(t)
        tau = mass * length**2 * qdd - mass * g * length * math.cos(q)  # the motor torque the plan needs
        u = tau + (servo.damping + kd) * qd
        u += float(friction_torque(nominal, tau, u, qd, friction_feedforward, friction_release))
        return q + u / kp

    fw.reset([goal(0.0)])
    for _ in range(round(SETTLE / timestep)):  # settle on the first goal
        fw.apply()
        mujoco.mj_step(m, d)
    n = round((move + hold) / timestep) + 1
    per_goal = round(GOAL_PERIOD / timestep)
    t = np.arange(n) * timestep
    q, winding = np.zeros(n), np.zeros(n)
    for k in range(n):
        if k % per_goal == 0:
            fw.set_goal([goal(t[k])])
        q[k] = d.qpos[0]
        winding[k] = servo.winding_torque(d.actuator_force[0], d.qvel[0])
        fw.apply()
        mujoco.mj_step(m, d)
    return HoldResponse(
        t=t, plan=np.array([plan(x)[0] for x in t]), q=q, winding=winding, gravity=mass * g * length * math.cos(step)
    )
