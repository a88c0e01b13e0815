"""The paper's parameters: the single source of truth for the leg model.

Every number the URDF, the DH model and the docs use is defined here, once, with where it comes from.
Units are SI (metres, radians, kilograms, newton-metres, rad/s) unless a name ends in ``_deg``/``_mm``.

Sources
-------
- "Kinematyka i symulacja nóg humanoida Poppy" (the paper): Table 1 joint ranges, Table 2 masses and
  sizes, Table 3 Denavit-Hartenberg rows, the femur tilt (text), whole robot 80 cm / 3.5 kg (text).
- Robotis datasheets for the Dynamixel MX-28AT / MX-64AT at 12 V (stall torque, no-load speed).
- The real Poppy URDF, only where the paper is silent: the ankle-to-sole height (35 mm).
- Our own assumptions, marked ``ASSUMED``: cross-sections used only for inertias and visuals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SIDES = ("left", "right")
SIDE_PREFIX = {"left": "l_", "right": "r_"}

# Poppy's leg joint names in chain order, pelvis -> foot (roll, yaw, pitch, knee, ankle).
JOINT_SUFFIXES = ("hip_x", "hip_z", "hip_y", "knee_y", "ankle_y")


@dataclass(frozen=True)
class DHRow:
    """One row of Table 3 in Craig's modified DH convention.

    T_i = Rot_x(alpha_prev) Trans_x(a_prev) Rot_z(theta_i + theta_offset) Trans_z(d).
    """

    theta_offset: float  # [rad]
    d: float  # [m]
    a_prev: float  # [m]
    alpha_prev: float  # [rad]


# Table 3 (mm, rad) converted to metres. Base frame: centre of the pelvis, the paper's axes.
DH_ROWS: tuple[DHRow, ...] = (
    DHRow(theta_offset=0.0, d=0.0, a_prev=0.019, alpha_prev=math.pi / 2),  # l0 = 19 mm
    DHRow(theta_offset=math.pi / 2, d=0.0, a_prev=0.052, alpha_prev=math.pi / 2),  # l1 = 52 mm
    DHRow(theta_offset=math.pi / 2, d=0.0, a_prev=0.0, alpha_prev=math.pi / 2),  # l2 = 0 mm
    DHRow(theta_offset=0.0, d=0.0, a_prev=0.181, alpha_prev=0.0),  # l3 = 181 mm (thigh)
    DHRow(theta_offset=0.0, d=0.0, a_prev=0.177, alpha_prev=0.0),  # l4 = 177 mm (shin)
)

HIP_ROLL_LATERAL = DH_ROWS[0].a_prev  # [m] pelvis centre -> hip roll axis (l0)
HIP_YAW_LATERAL = DH_ROWS[0].a_prev + DH_ROWS[1].a_prev  # [m] pelvis centre -> yaw/pitch axes
THIGH_LENGTH = DH_ROWS[3].a_prev  # [m] hip pitch axis -> knee axis (l3)
SHIN_LENGTH = DH_ROWS[4].a_prev  # [m] knee axis -> ankle axis (l4)

# Table 1: joint ranges in degrees for the LEFT leg, in Poppy joint names (paper names in comments).
# The right leg mirrors roll and yaw (pypot's rule: symmetric pose l = +v, r = -v).
LEFT_RANGES_DEG: dict[str, tuple[float, float]] = {
    "hip_x": (-25.0, 45.0),  # paper "Hip Y": roll, + = abduction (foot outward)
    "hip_z": (-40.0, 60.0),  # paper "Hip Z": yaw, + = toes inward
    "hip_y": (-60.0, 100.0),  # paper "Hip X": pitch, + = thigh backward (pypot: < 0 thigh forward)
    "knee_y": (-6.0, 112.0),  # paper "Knee X": + = flexion
    "ankle_y": (-35.0, 30.0),  # paper "Ankle X": + = toes down
}
MIRRORED_JOINTS = ("hip_x", "hip_z")

# Femur tilt, paper text: "6 to 7 degrees" inward. Table 3 has no term for it (its zero-pose ankle
# sits straight below the hip at 71 mm lateral), so the kinematic model follows Table 3 and the tilt
# is kept here as data only (see urdf/README.md).
FEMUR_TILT_DEG_RANGE = (6.0, 7.0)

# Table 2: masses [kg] and sizes [m].
THIGH_MASS = 0.239
SHIN_MASS = 0.108
FOOT_MASS = 0.047
LOWER_BODY_MASS = 1.14
PELVIS_MASS = LOWER_BODY_MASS - 2 * (THIGH_MASS + SHIN_MASS + FOOT_MASS)  # = 0.352 kg, the remainder
THIGH_SIZE_MM = 181.0
SHIN_SIZE_MM = 177.0
FOOT_LENGTH = 0.145  # [m] along x (forward)
FOOT_WIDTH = 0.050  # [m] along y
LOWER_BODY_SIZE = (0.145, 0.187, 0.495)  # [m] depth (x), width (y), height (z)

# Whole robot (paper text): about 80 cm tall, 3.5 kg.
ROBOT_MASS = 3.5
ROBOT_HEIGHT = 0.80
UPPER_BODY_MASS = ROBOT_MASS - LOWER_BODY_MASS  # = 2.36 kg, lumped on the pelvis

# Where the paper is silent.
ANKLE_TO_SOLE = 0.035  # [m] from the real Poppy URDF
FOOT_THICKNESS = 0.010  # [m] ASSUMED: sole plate thickness, for the foot's inertia/visual
LIMB_SECTION = (0.050, 0.040)  # [m] ASSUMED: thigh/shin cross-section (x, y) for inertia/visual

# Derived heights (pelvis centre frame, z up).
SOLE_DEPTH = THIGH_LENGTH + SHIN_LENGTH + ANKLE_TO_SOLE  # [m] pelvis centre -> sole at zero pose
# The pelvis box is centred on the pelvis frame and sized so that pelvis + legs span Table 2's 495 mm.
PELVIS_SIZE = (LOWER_BODY_SIZE[0], LOWER_BODY_SIZE[1], 2 * (LOWER_BODY_SIZE[2] - SOLE_DEPTH))
# The lumped upper body sits on top of the pelvis and reaches the robot's 80 cm.
UPPER_BODY_BOTTOM = PELVIS_SIZE[2] / 2  # [m] above the pelvis centre
UPPER_BODY_TOP = ROBOT_HEIGHT - SOLE_DEPTH  # [m] above the pelvis centre
UPPER_BODY_SIZE = (0.10, LOWER_BODY_SIZE[1], UPPER_BODY_TOP - UPPER_BODY_BOTTOM)  # ASSUMED depth

# Motors at 12 V (FACTS.md section 2). Effort = stall torque, velocity = no-load speed.
RPM_TO_RAD_S = 2 * math.pi / 60


@dataclass(frozen=True)
class Motor:
    name: str
    stall_torque: float  # [N m]
    no_load_speed: float  # [rad/s]


MX28 = Motor("MX-28AT", stall_torque=2.5, no_load_speed=55 * RPM_TO_RAD_S)  # 330 deg/s
MX64 = Motor("MX-64AT", stall_torque=6.0, no_load_speed=63 * RPM_TO_RAD_S)  # 378 deg/s
JOINT_MOTORS: dict[str, Motor] = {
    "hip_x": MX28,
    "hip_z": MX28,
    "hip_y": MX64,
    "knee_y": MX28,
    "ankle_y": MX28,
}
SUSTAINED_TORQUE_FRACTION = 0.2  # Robotis: sustained load at most 1/5 of stall torque


def joint_name(side: str, suffix: str) -> str:
    """Poppy's joint name, e.g. ``joint_name("left", "knee_y") == "l_knee_y"``."""
    return SIDE_PREFIX[side] + suffix


def leg_joint_names(side: str) -> tuple[str, ...]:
    """The five joint names of one leg, in chain order pelvis -> foot."""
    return tuple(joint_name(side, s) for s in JOINT_SUFFIXES)


def joint_range_deg(side: str, suffix: str) -> tuple[float, float]:
    """Table 1 range of a joint in degrees, mirrored for the right leg's roll and yaw."""
    lo, hi = LEFT_RANGES_DEG[suffix]
    if side == "right" and suffix in MIRRORED_JOINTS:
        return (-hi, -lo)
    return (lo, hi)


def joint_range(side: str, suffix: str) -> tuple[float, float]:
    """Table 1 range of a joint in radians (mirrored for the right leg's roll and yaw)."""
    lo, hi = joint_range_deg(side, suffix)
    return (math.radians(lo), math.radians(hi))
