"""The MuJoCo model, generated from the project's lumped URDF with MjSpec (nothing hand-written).

On top of the URDF (links, inertias, joint axes and limits, the lumped upper body): a floor, a free joint on
the pelvis, a collision box under each sole (the model variant's sole size, bottom face on the sole frame),
contact friction, the URDF's visual shapes as floor-only collision geoms (so a fallen robot lies on the
floor), and one torque (motor) actuator per revolute joint, driven every physics step by its Dynamixel's
firmware loop (:mod:`poppy_ctrl.sim.firmware`, servo models in :mod:`poppy_ctrl.sim.servo`).
Numbers and their sources: ``README.md`` in this folder.

Frames: world x forward, y left, z up, floor at z = 0; SI units.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from poppy_ctrl import arguments as arg
from poppy_ctrl.exceptions import ModelLoadError, UnknownName
from poppy_ctrl.io import atomic_write
from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.firmware import Firmware, check_gains
from poppy_ctrl.sim.servo import FIRMWARE_P_GAIN, SERVO_MODELS, SUPPLY_VOLTAGE, Servo, register_gains, servo_for_effort

TIMESTEP = 0.002  # [s] physics step (the issue asks for 1-2 ms; experiments/simulate_benchmark.py compares 1 ms)
SOLE_THICKNESS = 0.004  # [m] ASSUMED: thickness of the sole collision box (its bottom face is the sole)
FRICTION = (0.8, 0.005, 0.0001)  # ASSUMED: sliding, torsional, rolling friction of the sole on the floor
NOSLIP_ITERATIONS = 2
FLOOR_SIZE = 5.0  # [m] half size of the floor plane (visual only: a plane is infinite for collisions)
# A massless moving link (an intermediate URDF link carrying only a joint frame) gets this mass and
# inertia so that MuJoCo accepts it; the amount added is reported (SimModel.added_mass).
MASSLESS_MASS = 1e-3  # [kg]
MASSLESS_INERTIA = 1e-7  # [kg m^2]
ROOT_JOINT = "root"
FLOOR = "floor"
# Collision bits: robot geoms collide with the floor only (contype 0, conaffinity 1; the floor contype 1).
_FLOOR_BIT = 1

MODELS = P.MODELS  # "paper", "real"
MAX_TIMESTEP = 0.01  # [s] the largest physics step accepted from the API (the CLI allows 1-2 ms)
P_GAIN_MAX = 254  # the MX firmware's P gain register is one byte
SOLE_FRAMES = ("l_sole", "r_sole")


@dataclass
class SimModel:
    """A compiled MuJoCo model of the robot plus what the replay needs to know about it.

    Attributes:
        model: the compiled ``mujoco.MjModel``.
        spec: the ``mujoco.MjSpec`` it was compiled from (``to_xml`` writes the MJCF).
        joint_names: the actuated revolute joints, in URDF order; actuator ``i`` drives ``joint_names[i]``.
        servos: joint name -> :class:`Servo` (of ``servo_model``).
        gains: joint name -> the firmware registers and torque limit (:class:`MotorGains`).
        servo_model: "m1" or "m6" (BAM's friction models, :mod:`poppy_ctrl.sim.servo`).
        effort: joint name -> the URDF's effort limit [N m].
        sole_size: (length, width) [m] of the sole boxes.
        sole_geoms / sole_sites: MuJoCo ids of the sole boxes and sole-centre sites, in ``SOLE_FRAMES`` order.
        root_body: id of the free-floating pelvis body.
        urdf_mass: the URDF's total mass [kg]; added_mass: mass given to massless moving links [kg].
    """

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    joint_names: list[str]
    servos: dict[str, Servo]
    effort: dict[str, float]
    sole_size: tuple[float, float]
    source: str
    urdf_mass: float
    added_mass: float
    massless_links: list[str] = field(default_factory=list)
    gains: dict[str, MotorGains] = field(default_factory=dict)
    servo_model: str = "m1"
    voltage: float = SUPPLY_VOLTAGE
    backlash: bool = True
    quantise: bool = True

    @property
    def p_gain(self) -> int:
        """The P register if every joint has the same one, else the smallest."""
        return min(g.p for g in self.gains.values())

    def kp(self, joint: str) -> float:
        """Position gain [N m/rad] of ``joint``'s firmware P loop."""
        g = self.gains[joint]
        return register_gains(self.servos[joint], g.p, g.i, g.d, self.voltage)[0]

    def ki(self, joint: str) -> float:
        """The I register's integral gain [N m/(rad s)] of ``joint``."""
        g = self.gains[joint]
        return register_gains(self.servos[joint], g.p, g.i, g.d, self.voltage)[1]

    def kd(self, joint: str) -> float:
        """The D register's damping [N m s/rad] of ``joint``."""
        g = self.gains[joint]
        return register_gains(self.servos[joint], g.p, g.i, g.d, self.voltage)[2]

    def firmware(self, d: mujoco.MjData) -> Firmware:
        """The firmware loops of this model's servos on data ``d`` (:mod:`poppy_ctrl.sim.firmware`)."""
        return Firmware(
            self.model,
            d,
            [self.qpos_index(j) for j in self.joint_names],
            [self.dof_index(j) for j in self.joint_names],
            [self.servos[j] for j in self.joint_names],
            [self.gains[j] for j in self.joint_names],
            voltage=self.voltage,
            backlash=self.backlash,
            quantise=self.quantise,
        )

    @property
    def sole_geoms(self) -> list[int]:
        return [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"{s}_box") for s in SOLE_FRAMES]

    @property
    def sole_sites(self) -> list[int]:
        return [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, s) for s in SOLE_FRAMES]

    @property
    def root_body(self) -> int:
        return int(self.model.jnt_bodyid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, ROOT_JOINT)])

    @property
    def total_mass(self) -> float:
        return float(self.model.body_subtreemass[0])

    def qpos_index(self, joint: str) -> int:
        return int(self.model.jnt_qposadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint)])

    def dof_index(self, joint: str) -> int:
        return int(self.model.jnt_dofadr[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, joint)])

    def to_xml(self) -> str:
        """The model as MJCF text (loads with ``mujoco.MjModel.from_xml_string`` / ``from_xml_path``)."""
        return self.spec.to_xml()

    def save(self, path: str | Path) -> Path:
        """Write the MJCF atomically to ``path``."""
        text = self.to_xml()
        with atomic_write(path) as f:
            f.write(text)
        return Path(path)


def _urdf_joints(urdf: str) -> tuple[list[str], dict[str, float], float]:
    """Revolute joint names (document order), their effort limits [N m] and the total mass [kg]."""
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError as e:
        raise ModelLoadError(f"the URDF is not valid XML: {e}") from e
    names, effort = [], {}
    for j in root.iter("joint"):
        if j.get("type") not in ("revolute", "continuous"):
            continue
        lim = j.find("limit")
        if lim is None or lim.get("effort") is None:
            raise ModelLoadError(f'URDF joint "{j.get("name")}" has no effort limit; the actuator needs one')
        names.append(j.get("name"))
        effort[j.get("name")] = float(lim.get("effort"))
    mass = sum(float(m.get("value")) for m in root.iter("mass"))
    return names, effort, mass


def _with_compiler_options(urdf: str) -> str:
    """The URDF with a ``<mujoco><compiler .../></mujoco>`` extension: keep the visuals, inertias as given."""
    ext = '<mujoco><compiler discardvisual="false" inertiafromgeom="false" fusestatic="true"/></mujoco>'
    start = urdf.find("<robot")
    end = urdf.find(">", start) if start >= 0 else -1
    if end < 0:
        raise ModelLoadError("the URDF has no <robot> element")
    return urdf[: end + 1] + ext + urdf[end + 1 :]


def build_model(
    urdf: str,
    sole_size: tuple[float, float],
    source: str = "<urdf>",
    timestep: float = TIMESTEP,
    p_gain: int = FIRMWARE_P_GAIN,
    voltage: float = SUPPLY_VOLTAGE,
    servo_model: str = "m1",
    gains: dict[str, MotorGains] | MotorGains | None = None,
    backlash: bool = True,
    quantise: bool = True,
) -> SimModel:
    """Generate the MuJoCo model from URDF text (a floating-base robot with ``l_sole``/``r_sole`` frames).

    ``gains``: per joint (or one for all) firmware registers and torque limit; None = ``MotorGains(p=p_gain)``.
    ``servo_model``: one of ``SERVO_MODELS``. ``backlash`` / ``quantise``: model the gear play and encoder steps."""
    if servo_model not in SERVO_MODELS:
        raise UnknownName("servo model", servo_model, SERVO_MODELS)
    arg.instance("urdf", urdf, str, "the URDF's text (a str)")
    if not (isinstance(sole_size, tuple | list) and len(sole_size) == 2):
        raise arg.InvalidInput(f"sole_size = {sole_size!r} must be (length, width) [m]")
    for name, v in zip(("sole length", "sole width"), sole_size):
        arg.positive(name, v, "m")
    arg.real("timestep", timestep, 0.0, MAX_TIMESTEP, lo_open=True, unit="s")
    arg.real("p_gain", p_gain, 1.0, P_GAIN_MAX)
    arg.positive("voltage", voltage, "V")
    names, effort, urdf_mass = _urdf_joints(urdf)
    gains = check_gains(names, MotorGains(p=p_gain) if gains is None else gains)
    try:
        spec = mujoco.MjSpec.from_string(_with_compiler_options(urdf))
    except Exception as e:  # mujoco raises ValueError with the parser's message
        raise ModelLoadError(f'"{source}" cannot be read by MuJoCo: {str(e).strip().splitlines()[0]}') from e
    spec.modelname = "poppy_ctrl_sim"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST  # stable with the servos' damping
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    # MuJoCo's soft friction lets a loaded sole creep (~1 mm/s under the legs' splay force while standing); the
    # noslip post-solver removes that creep so slip in the report is real sliding.
    spec.option.noslip_iterations = NOSLIP_ITERATIONS

    roots = list(spec.worldbody.bodies)
    if len(roots) != 1:
        raise ModelLoadError(f'"{source}" must have one root link (the pelvis), found {[b.name for b in roots]}')
    pelvis = roots[0]
    pelvis.add_freejoint(name=ROOT_JOINT)

    # Frame links (no joint, no mass, no child: l_ankle, l_sole, ...) become sites of their parent body.
    frames = {}
    for b in list(spec.bodies):
        if b.name in ("world", pelvis.name) or b.joints or b.bodies or b.mass > 0:
            continue
        parent = b.parent
        pos, quat = np.array(b.pos, dtype=float), np.array(b.quat, dtype=float)
        frames[b.name] = (parent, pos, quat)
        spec.delete(b)
        parent.add_site(name=b.name, pos=pos, quat=quat, size=[0.005, 0.005, 0.005])
    missing = [s for s in SOLE_FRAMES if s not in frames]
    if missing:
        raise ModelLoadError(f'"{source}" has no frame link(s) {missing}: the sole boxes need them')

    # Massless moving links (an intermediate link of a multi-axis hip): MuJoCo's compiler bounds their mass and
    # inertia from below (boundmass/boundinertia); every other link is far heavier than the bound.
    jointed = {j.parent.name for j in spec.joints}
    massless = [b.name for b in spec.bodies if b.name in jointed and b.mass < MASSLESS_MASS]
    spec.compiler.boundmass = MASSLESS_MASS
    spec.compiler.boundinertia = MASSLESS_INERTIA

    # Visual shapes collide with the floor only; the feet's shapes stay visual (the sole boxes carry contact).
    feet = {frames[s][0].name for s in SOLE_FRAMES}
    for g in spec.geoms:
        g.contype = 0
        g.conaffinity = 0 if g.parent.name in feet else _FLOOR_BIT
        g.group = 1

    length, width = sole_size
    for s in SOLE_FRAMES:
        parent, pos, quat = frames[s]
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat)
        parent.add_geom(
            name=f"{s}_box",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[length / 2, width / 2, SOLE_THICKNESS / 2],
            pos=pos + rot.reshape(3, 3) @ np.array([0.0, 0.0, SOLE_THICKNESS / 2]),
            quat=quat,
            contype=0,
            conaffinity=_FLOOR_BIT,
            condim=3,
            friction=list(FRICTION),
            group=0,
            rgba=[0.2, 0.6, 0.2, 1],
        )
    spec.worldbody.add_geom(
        name=FLOOR,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[FLOOR_SIZE, FLOOR_SIZE, 0.1],
        contype=_FLOOR_BIT,
        conaffinity=0,
        friction=list(FRICTION),
        rgba=[0.8, 0.8, 0.8, 1],
    )
    spec.worldbody.add_light(pos=[0, 0, 3], dir=[0, 0, -1])

    servos: dict[str, Servo] = {}
    spec_joints = {j.name: j for j in spec.joints}
    for name in names:
        servo = servo_for_effort(effort[name], servo_model)
        if servo is None:
            raise ModelLoadError(
                f'URDF joint "{name}" has effort {effort[name]} N m, which is no known servo\'s 12 V stall torque'
            )
        servos[name] = servo
        j = spec_joints[name]
        j.damping = [servo.damping, 0.0, 0.0]  # MuJoCo 4: linear coefficient first
        j.armature = servo.armature
        j.frictionloss = servo.friction_static
        a = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_motor()  # torque from the firmware law (sim/firmware.py), clipped at the torque limit
        tmax = servo.stall_torque * gains[name].torque_limit
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-tmax, tmax]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    try:
        model = spec.compile()
    except Exception as e:
        raise ModelLoadError(f'"{source}": MuJoCo refused the generated model: {str(e).strip().splitlines()[0]}') from e
    return SimModel(
        model=model,
        spec=spec,
        joint_names=names,
        servos=servos,
        effort=effort,
        sole_size=(float(length), float(width)),
        source=source,
        urdf_mass=urdf_mass,
        added_mass=float(model.body_subtreemass[0]) - urdf_mass,
        massless_links=massless,
        gains=gains,
        servo_model=servo_model,
        voltage=voltage,
        backlash=backlash,
        quantise=quantise,
    )


def project_urdf(model: str = "paper") -> str:
    """The project's generated lumped URDF of model variant ``model`` (``paper`` or ``real``)."""
    from poppy_ctrl.model.urdf_gen import build_urdf

    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    return build_urdf("lumped", model=model)


def default_model(
    model: str = "paper",
    timestep: float = TIMESTEP,
    p_gain: int = FIRMWARE_P_GAIN,
    servo_model: str = "m1",
    gains: dict[str, MotorGains] | MotorGains | None = None,
    backlash: bool = True,
    quantise: bool = True,
) -> SimModel:
    """The MuJoCo model generated from the project's lumped URDF of ``model``; ``p_gain`` = the servos' firmware
    P register (pypot's ``motor.pid`` Kp x 8) when ``gains`` (per joint registers and torque limit) is None."""
    arg.one_of("model", model, MODELS)
    return build_model(
        project_urdf(model),
        sole_size(model),
        source=f"poppy_ctrl:lumped:{model}",
        timestep=timestep,
        p_gain=p_gain,
        servo_model=servo_model,
        gains=gains,
        backlash=backlash,
        quantise=quantise,
    )


def sole_size(model: str = "paper") -> tuple[float, float]:
    """(length along x, width along y) [m] of the soles of ``model``: the paper's Table 2 foot (145 x 50 mm) or
    the real Poppy URDF's sole (144 x 52 mm), from :mod:`poppy_ctrl.model.params`."""
    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    g = P.GEOMETRIES[model]
    return (g.foot_length, g.foot_width)
