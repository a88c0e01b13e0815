"""Dynamixel MX servo models for the MuJoCo position actuators (every number's source: ``README.md`` here).

The firmware's position loop (P only, D = I = 0 as pypot leaves them) drives the motor with a PWM duty
cycle proportional to the position error; a DC motor under a voltage ``V`` gives the joint torque
``tau = kt V / R - kt^2 / R * omega`` (Rhoban's BAM model, arXiv 2410.08650). With
``V = vin * clip(P * H * error, +-max_duty)`` this is a position actuator

    tau = clip(kp * (goal - q), +-tau_max) - (kt^2 / R + f_v) * omega - f_s * sign(omega)

with ``kp = P * H * vin * kt / R`` [N m/rad]; the back-EMF and viscous terms become the joint damping,
the Coulomb friction the joint friction loss, the rotor's reflected inertia the joint armature.
``tau_max`` is the Robotis datasheet stall torque at 12 V (the project's URDF effort).
SI units: N m, rad, rad/s, kg m^2, ohm, A, V.
"""

from __future__ import annotations

from dataclasses import dataclass

SUPPLY_VOLTAGE = 12.0  # [V] Poppy's supply; the stall torques below are Robotis' 12 V figures
FIRMWARE_P_GAIN = 32.0  # MX firmware default P register (pypot's motor.pid Kp 4 x 8)
ERROR_GAIN = 0.158  # [duty / (P unit * rad)] BAM, measured on MX actuators with an oscilloscope


@dataclass(frozen=True)
class Servo:
    """A Dynamixel servo seen at the joint (after the gearbox)."""

    name: str
    stall_torque: float  # [N m] Robotis datasheet at 12 V = actuator force range
    kt: float  # [N m/A] torque constant at the joint
    resistance: float  # [ohm]
    armature: float  # [kg m^2] reflected rotor inertia
    friction_static: float  # [N m] Coulomb friction
    friction_viscous: float  # [N m s/rad]
    source: str  # where kt, R, armature and friction come from

    def kp(self, p_gain: float = FIRMWARE_P_GAIN, voltage: float = SUPPLY_VOLTAGE) -> float:
        """Position gain [N m/rad] of the firmware's P loop with register value ``p_gain``."""
        return p_gain * ERROR_GAIN * voltage * self.kt / self.resistance

    @property
    def damping(self) -> float:
        """Joint damping [N m s/rad]: back-EMF ``kt^2 / R`` plus viscous friction."""
        return self.kt**2 / self.resistance + self.friction_viscous


# MX-64: BAM's identified model "m1" (Coulomb + viscous friction), params/mx64/m1.json of Rhoban's bam.
MX64 = Servo(
    name="MX-64AT",
    stall_torque=6.0,
    kt=1.6224667906987444,
    resistance=3.949433673232461,
    armature=0.011951238325312509,
    friction_static=0.09038677246291783,
    friction_viscous=0.011691602145974832,
    source="identified (BAM, arXiv 2410.08650, model m1)",
)

# MX-28: no identification published; kt and R from the Robotis datasheet at 12 V with the DC motor model
# (no-load speed 55 rpm: kt = V / omega_0; stall torque 2.5 N m: R = kt V / tau_stall). Armature and friction:
# MX-64's identified values scaled by the stall-torque ratio 2.5 / 6.0 (ASSUMED, same motor family).
_MX28_NO_LOAD_SPEED = 55.0 * 2.0 * 3.141592653589793 / 60.0  # [rad/s]
_MX28_KT = SUPPLY_VOLTAGE / _MX28_NO_LOAD_SPEED
_MX28_SCALE = 2.5 / MX64.stall_torque
MX28 = Servo(
    name="MX-28AT",
    stall_torque=2.5,
    kt=_MX28_KT,
    resistance=_MX28_KT * SUPPLY_VOLTAGE / 2.5,
    armature=MX64.armature * _MX28_SCALE,
    friction_static=MX64.friction_static * _MX28_SCALE,
    friction_viscous=MX64.friction_viscous * _MX28_SCALE,
    source="derived from the Robotis datasheet (kt, R); armature and friction scaled from MX-64 (ASSUMED)",
)

SERVOS = (MX28, MX64)


def servo_for_effort(effort: float) -> Servo | None:
    """The servo whose 12 V stall torque equals a URDF joint's ``effort`` [N m], or None."""
    for s in SERVOS:
        if abs(s.stall_torque - effort) < 1e-9:
            return s
    return None
