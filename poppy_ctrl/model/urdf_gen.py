"""Generate the lower-body URDF(s) from :mod:`poppy_ctrl.model.params`.

The committed files in ``urdf/`` are this module's output (``python -m poppy_ctrl.model.urdf_gen``
rewrites them; ``--check`` exits 1 when they are stale, and a test does the same).

Frames (URDF convention): x forward, y left, z up, origin at the pelvis centre. At zero angles every
link frame is parallel to the pelvis frame, so each joint's ``<origin>`` is a pure translation and
its ``<axis>`` reads directly in pelvis axes:

======== ========= ============================================================
joint    axis      positive motion (left leg; right leg mirrors hip_x, hip_z)
======== ========= ============================================================
hip_x    +x        roll, foot outward (abduction)
hip_z    +z        yaw, toes outward
hip_y    +y        pitch, thigh backward
knee_y   +y        flexion (shin backward)
ankle_y  +y        toes down
======== ========= ============================================================

Both legs use the same axes; the right leg's roll/yaw ranges are negated (pypot: l = +v, r = -v),
which makes the right leg the mirror image of the left one (paper model; the real robot's ranges are
slightly asymmetric). Two models (``paper``: Table 3 geometry and Table 1 ranges; ``real``: the real robot's
geometry and ranges, :mod:`params`), each as ``legs`` (pelvis + legs) and ``lumped`` (+ the upper body on
the torso roll joint ``abs_x``).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.model import params as P

VARIANTS = ("legs", "lumped")
MODELS = P.MODELS
# Committed files, by (model, variant).
URDF_FILENAMES = {
    ("paper", "legs"): "poppy_legs.urdf",
    ("paper", "lumped"): "poppy_lumped.urdf",
    ("real", "legs"): "poppy_real_legs.urdf",
    ("real", "lumped"): "poppy_real_lumped.urdf",
}
ROBOT_NAMES = {"legs": "poppy_lower_body", "lumped": "poppy_lumped_upper_body"}

# Joint axes in the parent (= pelvis-parallel) frame, chain order; + motions follow pypot's user angles.
JOINT_AXES = {
    "hip_x": (1.0, 0.0, 0.0),
    "hip_z": (0.0, 0.0, 1.0),
    "hip_y": (0.0, 1.0, 0.0),
    "knee_y": (0.0, 1.0, 0.0),
    "ankle_y": (0.0, 1.0, 0.0),
}
# Child link of each joint (Poppy's link names).
CHILD_LINKS = {
    "hip_x": "hip",
    "hip_z": "hip_motor",
    "hip_y": "thigh",
    "knee_y": "shin",
    "ankle_y": "foot",
}


def _fmt(x: float) -> str:
    """Deterministic number formatting (12 significant digits, no '-0')."""
    s = f"{x:.12g}"
    return "0" if s == "-0" else s


def _vec(v) -> str:
    return " ".join(_fmt(float(c)) for c in v)


@dataclass(frozen=True)
class Box:
    size: tuple[float, float, float]  # [m] (x, y, z)
    centre: tuple[float, float, float]  # [m] in the link frame

    def inertia(self, mass: float) -> tuple[float, float, float]:
        """Principal inertias [kg m^2] of a solid box about its centre."""
        x, y, z = self.size
        return (mass / 12 * (y * y + z * z), mass / 12 * (x * x + z * z), mass / 12 * (x * x + y * y))


@dataclass(frozen=True)
class Cylinder:
    radius: float  # [m]
    length: float  # [m]
    centre: tuple[float, float, float]  # [m]
    rpy: tuple[float, float, float]  # orientation of the cylinder's axis (URDF: along z)


def _inertial(mass: float, box: Box) -> str:
    ixx, iyy, izz = box.inertia(mass)
    return (
        "    <inertial>\n"
        f'      <origin xyz="{_vec(box.centre)}" rpy="0 0 0"/>\n'
        f'      <mass value="{_fmt(mass)}"/>\n'
        f'      <inertia ixx="{_fmt(ixx)}" ixy="0" ixz="0" iyy="{_fmt(iyy)}" iyz="0" izz="{_fmt(izz)}"/>\n'
        "    </inertial>\n"
    )


def _visual(shape, material: str) -> str:
    if isinstance(shape, Box):
        origin = f'<origin xyz="{_vec(shape.centre)}" rpy="0 0 0"/>'
        geom = f'<box size="{_vec(shape.size)}"/>'
    else:
        origin = f'<origin xyz="{_vec(shape.centre)}" rpy="{_vec(shape.rpy)}"/>'
        geom = f'<cylinder radius="{_fmt(shape.radius)}" length="{_fmt(shape.length)}"/>'
    return (
        "    <visual>\n"
        f"      {origin}\n"
        f"      <geometry>{geom}</geometry>\n"
        f'      <material name="{material}"/>\n'
        "    </visual>\n"
    )


def _link(name: str, mass: float | None = None, box: Box | None = None, visuals=(), material="grey") -> str:
    body = ""
    if mass is not None and box is not None:
        body += _inertial(mass, box)
    for v in visuals:
        body += _visual(v, material)
    if not body:
        return f'  <link name="{name}"/>\n'
    return f'  <link name="{name}">\n{body}  </link>\n'


def _fixed(name: str, parent: str, child: str, xyz) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n'
        f'    <parent link="{parent}"/>\n'
        f'    <child link="{child}"/>\n'
        f'    <origin xyz="{_vec(xyz)}" rpy="0 0 0"/>\n'
        "  </joint>\n"
    )


def _revolute(name: str, parent: str, child: str, xyz, axis, limits_deg, motor: P.Motor, source: str) -> str:
    lo, hi = (math.radians(v) for v in limits_deg)
    return (
        f'  <joint name="{name}" type="revolute">\n'
        f'    <parent link="{parent}"/>\n'
        f'    <child link="{child}"/>\n'
        f'    <origin xyz="{_vec(xyz)}" rpy="0 0 0"/>\n'
        f'    <axis xyz="{_vec(axis)}"/>\n'
        f'    <limit lower="{_fmt(lo)}" upper="{_fmt(hi)}" effort="{_fmt(motor.stall_torque)}" '
        f'velocity="{_fmt(motor.no_load_speed)}"/>\n'
        f"    <!-- {motor.name}; {source} range {_vec(limits_deg)} deg -->\n"
        "  </joint>\n"
    )


def _leg(side: str, model: str) -> str:
    """Links and joints of one leg; y offsets are mirrored for the right leg."""
    g = P.GEOMETRIES[model]
    s = 1.0 if side == "left" else -1.0
    p = P.SIDE_PREFIX[side]
    w, d = P.LIMB_SECTION
    thigh_vec = (0.0, -s * g.femur_inset, -g.thigh_length)  # hip pitch axis -> knee
    thigh_len = math.hypot(g.femur_inset, g.thigh_length)
    thigh = Box((w, d, thigh_len), tuple(0.5 * c for c in thigh_vec))
    shin = Box((w, d, g.shin_length), (0.0, 0.0, -g.shin_length / 2))
    foot = Box(
        (g.foot_length, g.foot_width, P.FOOT_THICKNESS),
        (0.0, 0.0, -g.ankle_to_sole + P.FOOT_THICKNESS / 2),
    )
    ankle_post = Cylinder(0.012, g.ankle_to_sole, (0.0, 0.0, -g.ankle_to_sole / 2), (0.0, 0.0, 0.0))
    arm = g.hip_yaw_lateral - g.hip_roll_lateral
    hip_motor = Box(P.MX28_SIZE, (g.hip_yaw_forward / 2, s * arm / 2, 0.0))  # hip_z motor, between the axes
    pitch_motor = Box(P.MX64_SIZE, (0.0, 0.0, -g.hip_pitch_drop))  # hip_y motor, on the pitch axis
    tilt = math.atan2(g.femur_inset, g.thigh_length)
    thigh_visual = Cylinder(0.022, thigh_len, thigh.centre, (-s * tilt, 0.0, 0.0))

    out = ""
    out += _link(p + "hip", P.MX28_MASS, hip_motor, [hip_motor], material="dark")
    out += _link(p + "hip_motor", P.MX64_MASS, pitch_motor, [pitch_motor], material="dark")
    out += _link(p + "thigh", P.THIGH_LINK_MASS, thigh, [thigh_visual] if g.femur_inset else [thigh])
    out += _link(p + "shin", P.SHIN_MASS, shin, [shin])
    out += _link(p + "foot", P.FOOT_MASS, foot, [foot, ankle_post], material="blue" if s > 0 else "red")
    out += _link(p + "ankle")
    out += _link(p + "sole")
    origins = {
        "hip_x": ("pelvis", (0.0, s * g.hip_roll_lateral, 0.0)),
        "hip_z": (p + "hip", (g.hip_yaw_forward, s * arm, 0.0)),
        "hip_y": (p + "hip_motor", (0.0, 0.0, -g.hip_pitch_drop)),
        "knee_y": (p + "thigh", thigh_vec),
        "ankle_y": (p + "shin", (0.0, 0.0, -g.shin_length)),
    }
    source = "Table 1" if model == "paper" else "real robot"
    for suffix in P.JOINT_SUFFIXES:
        parent, xyz = origins[suffix]
        name = P.joint_name(side, suffix)
        out += _revolute(
            name,
            parent,
            p + CHILD_LINKS[suffix],
            xyz,
            JOINT_AXES[suffix],
            P.model_range_deg(model, name),
            P.JOINT_MOTORS[suffix],
            source,
        )
    out += _fixed(p + "ankle_frame", p + "foot", p + "ankle", (0.0, 0.0, 0.0))
    out += _fixed(p + "sole_frame", p + "foot", p + "sole", (0.0, 0.0, -g.ankle_to_sole))
    return out


def _check(model: str, variant: str) -> None:
    from poppy_ctrl.exceptions import UnknownName

    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    if variant not in VARIANTS:
        raise UnknownName("URDF variant", variant, VARIANTS)


def build_urdf(variant: str = "legs", model: str = "paper") -> str:
    """The URDF text of a variant (``"legs"``: pelvis + legs; ``"lumped"``: + the upper body on ``abs_x``)
    of a model (``"paper"`` or ``"real"``)."""
    _check(model, variant)
    pelvis = Box(P.PELVIS_SIZE, (0.0, 0.0, 0.0))
    out = (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by poppy_ctrl.model.urdf_gen from poppy_ctrl/model/params.py: do not edit. -->\n"
        f"<!-- Model: {model}. Frames: x forward, y left, z up; SI units. See urdf/README.md. -->\n"
        f'<robot name="{ROBOT_NAMES[variant]}{"" if model == "paper" else "_real"}">\n'
        '  <material name="grey"><color rgba="0.75 0.75 0.75 1"/></material>\n'
        '  <material name="dark"><color rgba="0.25 0.25 0.25 1"/></material>\n'
        '  <material name="blue"><color rgba="0.2 0.4 0.9 1"/></material>\n'
        '  <material name="red"><color rgba="0.9 0.3 0.2 1"/></material>\n'
    )
    out += _link("pelvis", P.PELVIS_LINK_MASS, pelvis, [pelvis])
    for side in P.SIDES:
        out += _leg(side, model)
    if variant == "lumped":  # after the legs: the torso joint comes last in the configuration
        com = np.array(P.UPPER_BODY_COM[model]) - np.array(P.TORSO_ORIGIN)  # in the upper_body frame
        torso = Box(P.UPPER_BODY_SIZE, tuple(com.tolist()))
        out += _link("upper_body", P.UPPER_BODY_MASS, torso, [torso])
        out += _revolute(
            P.TORSO_JOINT,
            "pelvis",
            "upper_body",
            P.TORSO_ORIGIN,
            (1.0, 0.0, 0.0),
            P.model_range_deg(model, P.TORSO_JOINT),
            P.TORSO_MOTOR,
            "robot configuration",
        )
    out += "</robot>\n"
    return out


def urdf_dir() -> Path:
    """The repository's ``urdf/`` folder."""
    return Path(__file__).resolve().parents[2] / "urdf"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write (or check) the generated URDFs in urdf/.")
    parser.add_argument("--check", action="store_true", help="exit 1 if a committed URDF is stale")
    parser.add_argument("--out-dir", type=Path, default=urdf_dir())
    args = parser.parse_args(argv)
    stale = []
    for (model, variant), filename in URDF_FILENAMES.items():
        path = args.out_dir / filename
        text = build_urdf(variant, model)
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(str(path))
        else:
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print("stale URDF(s), run `python -m poppy_ctrl.model.urdf_gen`: " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
