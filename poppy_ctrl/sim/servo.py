"""Dynamixel MX servo models: the motor, its gearbox friction (BAM m1 or m6) and the firmware's registers.

Every number's source is in ``README.md`` here. Rhoban's BAM (Duclusaud & Passault, arXiv 2410.08650) models
an MX servo as a DC motor driven by a PWM duty cycle that the firmware computes from the position error;
at the joint (after the gearbox)

    tau_motor = kt / R * V * duty - kt^2 / R * omega,   duty = H * (P e + I_s * integral(e) + D_s * de/dt)

with ``H = 0.158`` duty per (P unit x rad) (BAM, measured with an oscilloscope), ``V`` the supply voltage and
the firmware's P, I, D registers (I_s, D_s: the I and D registers in P units per second and P units x s,
see :func:`register_gains`). The back-EMF ``kt^2 / R`` and the viscous friction act as joint damping; the
gearbox friction is either Coulomb (BAM ``m1``) or BAM's ``m6``: Stribeck friction (larger near zero speed)
that grows with the torque the gearbox transmits, both the motor's and the load's. The torque is clipped at
``torque_limit x`` the Robotis datasheet stall torque at 12 V (the project URDF's effort).

The MX-28 has no published identification: kt and R come from its datasheet (no-load speed, stall torque),
scaled for ``m6`` by m6's ratios to m1 on the MX-64; its armature and friction torques are the MX-64's scaled
by the stall-torque ratio. That is an ESTIMATE, documented as one in ``README.md``.
SI units: N m, rad, rad/s, kg m^2, ohm, A, V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from poppy_ctrl.exceptions import UnknownName

SUPPLY_VOLTAGE = 12.0  # [V] Poppy's supply; the stall torques below are Robotis' 12 V figures
FIRMWARE_P_GAIN = 32  # MX firmware default P register (pypot's motor.pid Kp 4 x 8)
ERROR_GAIN = 0.158  # [duty / (P unit * rad)] BAM, measured on MX actuators with an oscilloscope
# Robotis e-manual (MX-28 / MX-64, protocol 1 control table): Kp = P / 8, Ki = I * 1000 / 2048, Kd = D * 4 / 1000;
# in P units (x 8): I contributes 8 Ki per (rad s) and D 8 Kd per (rad/s). The e-manual gives no time unit for
# Ki and Kd; seconds are ASSUMED (pypot's conversion uses the same factors).
I_REGISTER_SCALE = 8.0 * 1000.0 / 2048.0  # [P units / (rad s) per I register unit]
D_REGISTER_SCALE = 8.0 * 4.0 / 1000.0  # [P units s per D register unit]
BACKLASH = math.radians(0.33)  # [rad] Robotis datasheet, MX-28AT and MX-64AT
ENCODER_RESOLUTION = 2.0 * math.pi / 4096  # [rad] 0.088 deg: the MX's 12-bit contactless encoder (Robotis)
SERVO_MODELS = ("m1", "m6")


@dataclass(frozen=True)
class Friction:
    """BAM's gearbox friction budget (its ``Model.compute_frictions``): a friction loss [N m] per joint that
    depends on the joint speed and, for m6, on the motor and external torques through the gearbox.
    m1 uses ``base`` and ``viscous`` only."""

    base: float  # [N m] Coulomb friction
    viscous: float  # [N m s/rad]
    stribeck: float = 0.0  # [N m] added at rest, fading with speed
    load_motor: float = 0.0  # [-] x |motor torque| (directional: from the motor side)
    load_external: float = 0.0  # [-] x |external torque|
    load_motor_stribeck: float = 0.0  # [-]
    load_external_stribeck: float = 0.0  # [-]
    quad_motor: float = 0.0  # [1/(N m)] x motor torque^2 when the load drives the gearbox
    quad_external: float = 0.0  # [1/(N m)] x external torque^2 when the motor drives it
    dtheta_stribeck: float = 1.0  # [rad/s] Stribeck speed
    alpha: float = 1.0  # [-] Stribeck curvature

    @property
    def load_dependent(self) -> bool:
        return any((self.stribeck, self.load_motor, self.load_external, self.quad_motor, self.quad_external))


@dataclass(frozen=True)
class Servo:
    """A Dynamixel servo seen at the joint (after the gearbox), for one friction model (``m1`` or ``m6``)."""

    name: str
    model: str  # "m1" or "m6"
    stall_torque: float  # [N m] Robotis datasheet at 12 V = actuator force range at torque limit 1
    kt: float  # [N m/A] torque constant at the joint
    resistance: float  # [ohm]
    armature: float  # [kg m^2] reflected rotor inertia
    friction: Friction
    source: str  # where kt, R, armature and friction come from
    backlash: float = BACKLASH
    encoder_resolution: float = ENCODER_RESOLUTION
    estimate: bool = False  # True: not identified (the MX-28)

    @property
    def friction_static(self) -> float:
        """[N m] friction loss at rest without load (m1: the Coulomb friction)."""
        return self.friction.base + self.friction.stribeck

    @property
    def friction_viscous(self) -> float:
        return self.friction.viscous

    def kp(self, p_gain: float = FIRMWARE_P_GAIN, voltage: float = SUPPLY_VOLTAGE) -> float:
        """Position gain [N m/rad] of the firmware's P loop with register value ``p_gain``."""
        return p_gain * ERROR_GAIN * voltage * self.kt / self.resistance

    @property
    def back_emf(self) -> float:
        """Back-EMF damping at the joint [N m s/rad]: ``kt^2 / R``."""
        return self.kt**2 / self.resistance

    @property
    def damping(self) -> float:
        """Joint damping [N m s/rad]: back-EMF ``kt^2 / R`` plus viscous friction."""
        return self.back_emf + self.friction.viscous

    def winding_torque(self, duty_torque, speed):
        """``kt I`` [N m] at the joint, the torque of the winding current I: the duty term ``kt / R V duty``
        (the firmware's output, what the actuator applies) minus the back-EMF ``kt^2 / R omega`` at joint
        speed ``speed`` [rad/s]. Copper loss is ``R I^2``; at stall (duty 1, omega 0) it is the stall torque."""
        return duty_torque - self.back_emf * speed


def register_gains(servo: Servo, p: int, i: int, d: int, voltage: float = SUPPLY_VOLTAGE) -> tuple[float, float, float]:
    """(kp [N m/rad], ki [N m/(rad s)], kd [N m s/rad]) of the firmware PID with registers ``p, i, d``."""
    unit = ERROR_GAIN * voltage * servo.kt / servo.resistance  # [N m/rad per P unit]
    return p * unit, i * I_REGISTER_SCALE * unit, d * D_REGISTER_SCALE * unit


# MX-64: BAM's identified models (Rhoban/bam params/mx64/m1.json and m6.json).
_MX64_M1 = Servo(
    name="MX-64AT",
    model="m1",
    stall_torque=6.0,
    kt=1.6224667906987444,
    resistance=3.949433673232461,
    armature=0.011951238325312509,
    friction=Friction(base=0.09038677246291783, viscous=0.011691602145974832),
    source="identified (BAM, arXiv 2410.08650, MX-64 model m1)",
)
_MX64_M6 = Servo(
    name="MX-64AT",
    model="m6",
    stall_torque=6.0,
    kt=1.6016832750318712,
    resistance=2.3164043271967447,
    armature=0.012265893049213158,
    friction=Friction(
        base=6.217919698787649e-07,
        viscous=0.02533701181690149,
        stribeck=0.12269525980968875,
        load_motor=0.3114720375111298,
        load_external=2.0462014258729542e-08,
        load_motor_stribeck=0.18774381222411038,
        load_external_stribeck=0.014065853481003015,
        quad_motor=0.006908512882777861,
        quad_external=0.009999980627672081,
        dtheta_stribeck=2.575277366960116,
        alpha=0.8409018066017007,
    ),
    source="identified (BAM, arXiv 2410.08650, MX-64 model m6)",
)

# MX-28: no identification published. m1: kt and R from the Robotis datasheet at 12 V with the DC motor model
# (no-load speed 55 rpm: kt = V / omega_0; stall torque 2.5 N m: R = kt V / tau_stall). m6: those scaled by m6's
# ratios to m1 on the MX-64 (kt x 0.987, R x 0.587). Armature and friction torques: the MX-64's scaled by the
# stall-torque ratio 2.5 / 6.0; the dimensionless load-friction factors kept; the quadratic ones [1/(N m)] divided
# by the ratio (ESTIMATE, same motor family).
_MX28_NO_LOAD_SPEED = 55.0 * 2.0 * math.pi / 60.0  # [rad/s]
_MX28_KT = SUPPLY_VOLTAGE / _MX28_NO_LOAD_SPEED
_MX28_STALL = 2.5
_MX28_SCALE = _MX28_STALL / 6.0


def _scaled_mx28(mx64: Servo, kt: float, resistance: float) -> Servo:
    f, s = mx64.friction, _MX28_SCALE
    return Servo(
        name="MX-28AT",
        model=mx64.model,
        stall_torque=_MX28_STALL,
        kt=kt,
        resistance=resistance,
        armature=mx64.armature * s,
        friction=replace(
            f,
            base=f.base * s,
            viscous=f.viscous * s,
            stribeck=f.stribeck * s,
            quad_motor=f.quad_motor / s,
            quad_external=f.quad_external / s,
        ),
        source=f"ESTIMATE: kt, R from the Robotis datasheet; armature, friction scaled from BAM's MX-64 {mx64.model}",
        estimate=True,
    )


_MX28_M1 = _scaled_mx28(_MX64_M1, _MX28_KT, _MX28_KT * SUPPLY_VOLTAGE / _MX28_STALL)
_MX28_M6 = _scaled_mx28(
    _MX64_M6,
    _MX28_M1.kt * _MX64_M6.kt / _MX64_M1.kt,
    _MX28_M1.resistance * _MX64_M6.resistance / _MX64_M1.resistance,
)

SERVO_TABLE = {"m1": (_MX28_M1, _MX64_M1), "m6": (_MX28_M6, _MX64_M6)}
MX64 = _MX64_M1
MX28 = _MX28_M1
SERVOS = SERVO_TABLE["m1"]


def servos(model: str = "m1") -> tuple[Servo, Servo]:
    """(MX-28AT, MX-64AT) of servo model ``model`` (one of ``SERVO_MODELS``)."""
    if model not in SERVO_TABLE:
        raise UnknownName("servo model", model, SERVO_MODELS)
    return SERVO_TABLE[model]


def servo_for_effort(effort: float, model: str = "m1") -> Servo | None:
    """The servo whose 12 V stall torque equals a URDF joint's ``effort`` [N m], or None."""
    for s in servos(model):
        if abs(s.stall_torque - effort) < 1e-9:
            return s
    return None


# The servo model the friction feedforward (StabilizerGains.friction_feedforward) assumes, whatever servo model is
# simulated: BAM's load-dependent m6 (the richer identification; m1's Coulomb figure is a fit of the same
# MX-64 that ignores the load), so the goals a controller sends are the same in the simulator and on the robot.
NOMINAL_FRICTION_MODEL = "m6"
FRICTION_SIGN_SPEED = 0.1  # [rad/s] the planned speed where the smoothed sign tanh(q_dot / this) reaches 0.76
_FRICTION_ITERATIONS = 40  # fixed-point iterations of the motor torque through the load-dependent budget


def gearbox_friction(f: Friction, motor, external, speed):
    """BAM's friction budget [N m] (its ``Model.compute_frictions``; what :class:`~poppy_ctrl.sim.firmware.Firmware`
    writes as the joint's friction loss every step) for arrays of the motor torque ``kt I`` [N m], the external
    torque on the joint [N m] and the joint speed [rad/s], broadcast together (numpy)."""
    motor, external = np.asarray(motor, dtype=float), np.asarray(external, dtype=float)
    s = np.exp(-((np.abs(np.asarray(speed, dtype=float)) / f.dtheta_stribeck) ** f.alpha))
    value = (
        f.base
        + np.abs(external * f.load_external - motor * f.load_motor)
        + s * (f.stribeck + np.abs(external * f.load_external_stribeck - motor * f.load_motor_stribeck))
    )
    ae, am = np.abs(external), np.abs(motor)
    opposed = external * motor < 0
    value = value + s * np.where(opposed & (ae < am), f.quad_external * ae**2, 0.0)
    return value + s * np.where(opposed & (ae > am), f.quad_motor * am**2, 0.0)


def friction_compensation(f: Friction, tau, u, speed, scale: float = 1.0):
    """The motor torque [N m] (arrays, numpy) to add to ``u`` (the planned torque ``tau`` plus the damping's
    ``d q_dot``) so that a servo with gearbox friction ``f`` follows a plan moving at ``speed`` [rad/s] under the
    planned joint torque ``tau`` [N m] (its external load taken as ``-tau``, quasi-static): ``scale`` x sigma F,
    sigma = tanh(speed / FRICTION_SIGN_SPEED) the smoothed sign of the planned motion, F the budget at the motor
    torque ``u + sigma F`` the servo must give to move (load-dependent: solved by fixed-point iteration, which
    converges since BAM's load factors sum to < 1). At rest (sigma 0) it is 0: a joint that followed the plan
    comes to rest with the planned torque, not with the torque it took to get there."""
    tau, u, speed = (np.asarray(a, dtype=float) for a in (tau, u, speed))
    sigma = np.tanh(speed / FRICTION_SIGN_SPEED)
    F = np.zeros(np.broadcast(tau, u, speed).shape)
    for _ in range(_FRICTION_ITERATIONS):
        F = gearbox_friction(f, u + sigma * F, -tau, speed)
    return scale * sigma * F


def resting_friction(f: Friction, tau, u):
    """R [N m] (arrays): the friction that holds a resting joint under the load ``-tau`` [N m] when its motor
    gives only ``|u| - R`` (the lower edge of the band of motor torques the gearbox holds it with; at most
    ``|u|``), solved by fixed-point iteration through BAM's budget at zero speed."""
    tau, u = np.asarray(tau, dtype=float), np.asarray(u, dtype=float)
    R = np.zeros(np.broadcast(tau, u).shape)
    for _ in range(_FRICTION_ITERATIONS):
        R = np.minimum(gearbox_friction(f, np.sign(u) * (np.abs(u) - R), -tau, 0.0), np.abs(u))
    return R


def rest_weight(speed):
    """1 - |tanh(speed / FRICTION_SIGN_SPEED)| (arrays): 1 where the plan holds the joint still, 0 in motion."""
    return 1.0 - np.abs(np.tanh(np.asarray(speed, dtype=float) / FRICTION_SIGN_SPEED))


def friction_torque(f: Friction, tau, u, speed, feedforward: float = 0.0, release: float = 0.0):
    """The friction compensation [N m] (arrays) a controller adds to the servo torque ``u`` it asks for (the
    planned joint torque ``tau`` plus the damping's ``d q_dot``, at the planned speed ``speed`` [rad/s]):
    ``feedforward`` x :func:`friction_compensation` (the friction in the planned direction of motion) minus
    ``release`` x the rest weight x ``sign(u)`` :func:`resting_friction` (where the plan holds the joint still,
    the friction carries up to R of the load: with ``release`` 1 the motor gives the lower edge of the band).
    What ``StabilizerGains.friction_feedforward`` and ``friction_release`` add (``replay.servo_feedforward``)."""
    out = np.zeros(np.broadcast(np.asarray(tau), np.asarray(u), np.asarray(speed)).shape)
    if feedforward > 0:
        out = out + friction_compensation(f, tau, u, speed, feedforward)
    if release > 0:
        out = out - release * rest_weight(speed) * np.sign(u) * resting_friction(f, tau, u)
    return out
