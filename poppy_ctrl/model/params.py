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

The ``real`` model (:data:`REAL_GEOMETRY`, :data:`REAL_RAW_LIMITS`) takes the real robot's geometry from the
official Poppy Humanoid URDF (poppy-project/poppy-humanoid, ``hardware/URDF``) and its ranges from the robot's
configuration (``poppy_humanoid/configuration/poppy_humanoid.json``: orientation, offset, raw
``angle_limit``), read with pypot's rule raw = s (user + offset). Both models keep the paper's masses.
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
    # paper "Hip Z" -40 .. 60 on the DH axis -Z: 60 deg toes inward, 40 deg outward. pypot's (and the real
    # robot's) + l_hip_z turns the left toes outward, so in Poppy's convention the range reads -60 .. 40.
    "hip_z": (-60.0, 40.0),  # yaw, + = toes outward (left leg)
    "hip_y": (-60.0, 100.0),  # paper "Hip X": pitch, + = thigh backward (pypot: < 0 thigh forward)
    "knee_y": (-6.0, 112.0),  # paper "Knee X": + = flexion
    "ankle_y": (-35.0, 30.0),  # paper "Ankle X": + = toes down
}
MIRRORED_JOINTS = ("hip_x", "hip_z")

# The DH angle of the yaw joint (its axis is -Z in the paper's frame) is minus Poppy's hip_z.
DH_SIGNS = (1.0, -1.0, 1.0, 1.0, 1.0)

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

# Motors at 12 V (Robotis MX-28AT / MX-64AT datasheets). Effort = stall torque, velocity = no-load speed.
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


# ============================================================================ model variants: paper / real
MODELS = ("paper", "real")


@dataclass(frozen=True)
class Geometry:
    """Leg geometry of one model variant (left leg; the right one mirrors y). Metres, radians.

    Joint origins at zero angles, in pelvis axes (x forward, y left, z up): hip roll axis at
    ``(0, hip_roll_lateral, 0)``; yaw axis at ``(hip_yaw_forward, hip_yaw_lateral, 0)``; pitch axis
    ``hip_pitch_drop`` below it; the knee ``thigh_length`` below the pitch axis and ``femur_inset`` towards the
    body (the femur tilt); the ankle ``shin_length`` below the knee; the sole centre ``ankle_to_sole`` below.
    """

    name: str
    hip_roll_lateral: float
    hip_yaw_lateral: float
    hip_yaw_forward: float
    hip_pitch_drop: float
    thigh_length: float  # vertical hip pitch axis -> knee axis at zero angles
    femur_inset: float  # lateral knee offset towards the body (femur tilt)
    shin_length: float
    ankle_to_sole: float
    foot_length: float  # sole size along x
    foot_width: float  # sole size along y

    @property
    def femur_tilt(self) -> float:
        """[rad] inward tilt of the hip -> knee line."""
        return math.atan2(self.femur_inset, self.thigh_length)

    @property
    def sole_lateral(self) -> float:
        """[m] sole centre to the pelvis centre at zero angles (half the distance between the soles)."""
        return self.hip_yaw_lateral - self.femur_inset

    @property
    def sole_depth(self) -> float:
        """[m] pelvis centre -> sole at zero angles."""
        return self.hip_pitch_drop + self.thigh_length + self.shin_length + self.ankle_to_sole


# The paper: Table 3 (no femur tilt term, no yaw-pitch offset) and Table 2's 145 x 50 mm foot.
PAPER_GEOMETRY = Geometry(
    name="paper",
    hip_roll_lateral=HIP_ROLL_LATERAL,
    hip_yaw_lateral=HIP_YAW_LATERAL,
    hip_yaw_forward=0.0,
    hip_pitch_drop=0.0,
    thigh_length=THIGH_LENGTH,
    femur_inset=0.0,
    shin_length=SHIN_LENGTH,
    ankle_to_sole=ANKLE_TO_SOLE,
    foot_length=FOOT_LENGTH,
    foot_width=FOOT_WIDTH,
)

# The real robot (official Poppy Humanoid URDF joint origins): hip roll axis 22.5 mm lateral, yaw axis 44 mm
# further out and 5 mm forward, pitch axis 24 mm below it, knee 182 mm and ankle 180 mm lower, sole 35 mm
# below the ankle, sole 144 x 52 mm. The official URDF's joints put the knee straight under the hip, but its
# thigh mesh is 66.6 mm lateral at the hip and 45.3 mm at the knee: the femur is tilted ~6.4 deg inward and
# the robot's soles stand 89-94.5 mm apart at the zero pose. We follow the robot: the knee is set inward by
# 182 mm x tan(6.4 deg) = 20.4 mm, parallel pitch axes (the sagittal chain stays planar).
REAL_FEMUR_TILT_DEG = 6.4
REAL_GEOMETRY = Geometry(
    name="real",
    hip_roll_lateral=0.0225,
    hip_yaw_lateral=0.0665,
    hip_yaw_forward=0.005,
    hip_pitch_drop=0.024,
    thigh_length=0.182,
    femur_inset=0.182 * math.tan(math.radians(REAL_FEMUR_TILT_DEG)),
    shin_length=0.180,
    ankle_to_sole=0.035,
    foot_length=0.144,
    foot_width=0.052,
)
GEOMETRIES = {"paper": PAPER_GEOMETRY, "real": REAL_GEOMETRY}


@dataclass(frozen=True)
class MotorConfig:
    """One motor's entry in the robot's configuration (pypot): raw = s (user + offset), s = +1 direct."""

    orientation: str  # "direct" or "indirect"
    offset: float  # [deg]
    angle_limit: tuple[float, float]  # raw motor degrees, written to the motor at start-up

    def user_range_deg(self) -> tuple[float, float]:
        """The reachable range in pypot's user degrees."""
        lo, hi = self.angle_limit
        if self.orientation == "direct":
            return (lo - self.offset, hi - self.offset)
        return (-hi - self.offset, -lo - self.offset)


# poppy_humanoid.json (the poppy-humanoid package's robot configuration), leg joints and the torso roll.
REAL_MOTOR_CONFIG: dict[str, MotorConfig] = {
    "l_hip_x": MotorConfig("direct", 0.0, (-30.0, 28.5)),
    "l_hip_z": MotorConfig("indirect", 0.0, (-25.0, 90.0)),
    "l_hip_y": MotorConfig("direct", 2.0, (-104.0, 84.0)),
    "l_knee_y": MotorConfig("direct", 0.0, (-3.5, 134.0)),
    "l_ankle_y": MotorConfig("direct", 0.0, (-45.0, 45.0)),
    "r_hip_x": MotorConfig("direct", 0.0, (-28.5, 30.0)),
    "r_hip_z": MotorConfig("indirect", 0.0, (-90.0, 25.0)),
    "r_hip_y": MotorConfig("indirect", 0.0, (-85.0, 105.0)),
    "r_knee_y": MotorConfig("indirect", 0.0, (-134.0, 3.5)),
    "r_ankle_y": MotorConfig("indirect", 0.0, (-45.0, 45.0)),
    "abs_x": MotorConfig("indirect", 0.0, (-45.0, 45.0)),
}


def real_range_deg(joint: str) -> tuple[float, float]:
    """The real robot's reachable range of ``joint`` in user degrees (from its configuration)."""
    return REAL_MOTOR_CONFIG[joint].user_range_deg()


def model_range_deg(model: str, joint: str) -> tuple[float, float]:
    """The range of ``joint`` in the ``model`` variant, degrees: Table 1 (paper) or the robot's (real)."""
    if model == "real":
        return real_range_deg(joint)
    if joint == TORSO_JOINT:
        return TORSO_RANGE_DEG
    side = "left" if joint.startswith("l_") else "right"
    return joint_range_deg(side, joint[2:])


# Hip motors carried by the intermediate links (Robotis datasheets: MX-28AT 72 g, 35.6 x 50.6 x 35.5 mm;
# MX-64AT 126 g, 40.2 x 61.1 x 41 mm). Table 2 does not say where it counts them: the hip_z motor (on *_hip)
# is taken out of the pelvis and the hip_y motor (on *_hip_motor) out of the thigh, so every total stays the
# paper's (and the model loads in physics engines, which refuse massless moving bodies).
MX28_MASS, MX28_SIZE = 0.072, (0.0355, 0.0506, 0.0356)
MX64_MASS, MX64_SIZE = 0.126, (0.041, 0.0611, 0.0402)
PELVIS_LINK_MASS = PELVIS_MASS - 2 * MX28_MASS  # [kg] 0.208
THIGH_LINK_MASS = THIGH_MASS - MX64_MASS  # [kg] 0.113

# The torso roll joint of the lumped model (Poppy's abs_x, an MX-64AT): the upper body rolls on it, which is
# how a 5-DOF-legged Poppy shifts its weight sideways (with both soles flat the legs cannot: the two legs and
# the pelvis form a locked linkage). Axis and location from the official URDF (17 mm forward, 61 mm above the
# hip roll axes); + rolls the upper body to the robot's right, as in the robot-checked URDF of
# garrettkatz/poppy-muffin (the official URDF with the orientation rule gives the opposite, as it does for
# hip_x, whose official axis is known to be reversed). Range: the robot's configuration (+-45 deg).
TORSO_JOINT = "abs_x"
TORSO_ORIGIN = (0.017, 0.0, 0.061)  # [m] in the pelvis frame
TORSO_RANGE_DEG = (-45.0, 45.0)
TORSO_MOTOR = MX64
# Upper-body centre of mass above the pelvis centre: paper model, the lumped box's centre (0.2545 m);
# real model, the official URDF's upper-body links (11 mm forward, 217 mm up).
UPPER_BODY_COM = {"paper": (0.0, 0.0, (UPPER_BODY_BOTTOM + UPPER_BODY_TOP) / 2), "real": (0.011, 0.0, 0.217)}
