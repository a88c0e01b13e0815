"""Placo in the walk generator: a whole-body tracker on Placo's solver, and Placo's own walk pattern generator.

:class:`PlacoTracker` (:mod:`poppy_ctrl.walking.placo_tracker`, re-exported here) is
:class:`poppy_ctrl.walking.tracker.WholeBodyTracker` with Placo's ``KinematicsSolver`` in place of the
project's IK builder and QP backend.

:func:`placo_pattern_walk` runs Placo's ``WalkPatternGenerator`` (LIPM CoM plan, cubic swing feet) on a
:class:`~poppy_ctrl.walking.generator.WalkSpec`'s footsteps and timings and tracks it with Placo's
``WalkTasks``, so the two generators' outputs can be compared by the same checks.

Placo is confined to this module and :mod:`~poppy_ctrl.walking.placo_tracker` within :mod:`poppy_ctrl.walking`.
Units: SI; world frame x forward, y left, z up, ground z = 0; configurations in the project's Pinocchio
free-flyer convention and joint order.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import placo

from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, SolverFailed, UnknownName
from poppy_ctrl.ik.placo_ik import PlacoModelMap, load_placo_robot, strip_geometry
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.checks import check_walk
from poppy_ctrl.walking.com_plan import GRAVITY
from poppy_ctrl.walking.footsteps import SolePose, support_sequence
from poppy_ctrl.walking.generator import CLEARANCE_MARGIN, GeneratedWalk, WalkGenerator, WalkSpec, nominal_posture
from poppy_ctrl.walking.placo_tracker import AXES as AXES  # re-exported: placo_walk's names before the split
from poppy_ctrl.walking.placo_tracker import PELVIS, _set_limits, _solve_error
from poppy_ctrl.walking.placo_tracker import PlacoTracker as PlacoTracker
from poppy_ctrl.walking.trajectory import WalkTrajectory

# ----------------------------------------------------------------------------- Placo's walk pattern generator
HUMANOID_FRAMES = (("left_foot", "l_sole"), ("right_foot", "r_sole"), ("trunk", PELVIS))  # Placo's name, ours
PLACO_PLAN_TIMESTEPS = 10  # Placo's default planning steps per single support
SETTLE_ITERATIONS = 200  # Placo QP steps to converge onto the start pose


def humanoid_urdf(robot: RobotModel) -> str:
    """``robot``'s URDF (geometry stripped) with the frames Placo's ``HumanoidRobot`` looks for: ``left_foot``
    and ``right_foot`` at the sole centres (``l_sole``, ``r_sole``), ``trunk`` at the pelvis; fixed joints,
    massless links, so the kinematic tree and the inertias are unchanged."""
    if not robot.urdf_text:
        raise ModelLoadError(f'robot "{robot.source}" has no URDF text; Placo needs the description it came from')
    root = ET.fromstring(strip_geometry(robot.urdf_text))
    links = {link.get("name") for link in root.iter("link")}
    for name, parent in HUMANOID_FRAMES:
        if parent not in links:
            raise ModelLoadError(f'robot "{robot.source}" has no link "{parent}" for Placo\'s "{name}" frame')
        if name in links:
            raise ModelLoadError(f'robot "{robot.source}" already has a link "{name}"')
        ET.SubElement(root, "link", name=name)
        joint = ET.SubElement(root, "joint", name=f"{name}_frame", type="fixed")
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=name)
        ET.SubElement(joint, "origin", xyz="0 0 0", rpy="0 0 0")
    return ET.tostring(root, encoding="unicode")


def _placo_footstep(side: str, pose: SolePose, length: float, width: float) -> placo.Footstep:
    fs = placo.Footstep(width, length)
    fs.side = placo.HumanoidRobot_Side.names[side]
    fs.frame = pose.homogeneous()
    return fs


def _parameters(
    spec: WalkSpec, length: float, width: float, com_height: float, timesteps: int
) -> placo.HumanoidParameters:
    """Placo's walk parameters for the spec: its timing, clearance, ZMP margin and offset, the sole size."""
    timing = spec.timing
    if timing.single <= 0 or timing.double <= 0 or timing.start <= 0 or timing.end <= 0:
        raise InvalidInput(f"timing {timing} must have positive durations for Placo's walk pattern generator")
    p = placo.HumanoidParameters()
    p.single_support_duration = timing.single
    p.single_support_timesteps = timesteps
    p.double_support_ratio = timing.double / timing.single
    p.startend_double_support_ratio = timing.start / timing.single
    if p.double_support_timesteps() < 1 or p.startend_double_support_timesteps() < 1:
        raise InvalidInput(
            f"timing {timing}: Placo plans a double support in steps of single / {timesteps}; "
            f"double and start must be at least single / {2 * timesteps}"
        )
    p.walk_com_height = com_height
    p.walk_foot_height = spec.clearance + CLEARANCE_MARGIN  # as the project generator plans its swings
    p.walk_trunk_pitch = 0.0
    p.zmp_margin = spec.zmp_margin
    p.foot_zmp_target_x = 0.0
    p.foot_zmp_target_y = -spec.zmp_inward  # Placo's "positive is outward"; the spec's moves inwards
    p.foot_length, p.foot_width = length, width
    p.feet_spacing = math.hypot(spec.left.x - spec.right.x, spec.left.y - spec.right.y)
    return p


def _humanoid(robot: RobotModel) -> tuple[placo.HumanoidRobot, PlacoModelMap]:
    """Placo's HumanoidRobot for ``robot`` and the joint map (checked against Placo's own loader's)."""
    text = humanoid_urdf(robot)
    _, m = load_placo_robot(robot)
    try:
        humanoid = placo.HumanoidRobot("", placo.Flags.ignore_collisions, text)
    except Exception as e:  # Boost.Python maps C++ errors to RuntimeError/ValueError
        raise ModelLoadError(f'Placo cannot load "{robot.source}" as a humanoid: {e}') from e
    pm = humanoid.model
    for name, iq in zip(m.joint_names, m.placo_q):
        if not pm.existJointName(name) or pm.joints[pm.getJointId(name)].idx_q != iq:
            raise ModelLoadError(f'joint "{name}" is not where Placo\'s loader put it in the humanoid model')
    if pm.nq != m.nq_placo:
        raise ModelLoadError(f"Placo's humanoid has nq = {pm.nq}, its loader's model {m.nq_placo}")
    model = robot.model
    for name, iq, iv in zip(m.joint_names, m.pin_q, m.pin_v):
        humanoid.set_joint_limits(name, float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq]))
        humanoid.set_velocity_limit(name, float(model.velocityLimit[iv]))
    return humanoid, m


def _support_kind(traj, t: float) -> str:
    """The sample's phase from Placo's trajectory: single support strictly inside a single-support part (at a
    part boundary the swing foot is still on the ground, as in the project's convention), else "double"."""
    eps = 1e-6  # [s]
    if all(not traj.support_is_both(min(max(t + d, 0.0), traj.t_end)) for d in (-eps, eps)):
        return str(traj.support_side(t))
    return "double"


def placo_pattern_walk(
    spec: WalkSpec,
    robot: RobotModel | None = None,
    foot_weight: float = 1.0,
    trunk_weight: float = 1.0,
    iterations: int = 10,
    step_tol: float = 1e-9,
    posture_weight: float = 1e-6,
    plan_timesteps: int | None = None,
) -> GeneratedWalk:
    """Placo's ``WalkPatternGenerator`` on the spec's footsteps and timings, tracked by Placo's ``WalkTasks``.

    Start pose: the project generator's guess (nominal posture, pelvis above the feet's middle), converged
    onto the start soles by Placo's solver. Footsteps: the spec's (sole centres; Placo's ``left_foot`` and
    ``right_foot`` frames sit on ``l_sole``/``r_sole``), made into supports by Placo's ``make_supports``
    (start, single, double, ..., end), each support's ``time_ratio`` set so its duration is the spec's.
    Placo plans the CoM (LIPM at the CoM height; ZMP in the soles shrunk by ``zmp_margin`` at its planning
    knots, ``plan_timesteps`` per single support, default one per control tick; Placo's own default is
    ``PLACO_PLAN_TIMESTEPS``, whose 60 ms knots leave the planned ZMP off the sole right after lift-off) and
    the swing feet (cubic, up to ``clearance + CLEARANCE_MARGIN`` as the project generator plans). Every
    control tick ``1 / spec.rate`` updates ``WalkTasks`` from the trajectory and runs up to ``iterations``
    Placo QP steps (until a step is below ``step_tol``) with the joints held within ``v_max dt`` of the
    previous tick (hard limits), then puts the support foot back on the floor (``update_support_side``,
    ``ensure_on_floor``) as Placo's examples do.

    Weights: ``WalkTasks``' soft tasks (feet ``foot_weight``, trunk = pelvis orientation ``trunk_weight``, CoM
    1: Placo's defaults) and a joints task to the nominal posture (``posture_weight``; 1e-2 already pulls the
    torso roll back enough to leave the CoM 15-20 mm off its plan). Phases: single support strictly inside
    Placo's single-support parts, "double" elsewhere (the project's convention at the boundaries).

    Returns a :class:`GeneratedWalk` with Placo's planned ZMP and CoM; ``timings`` has "setup", "plan",
    "track", "total" [s]. Raises :class:`InvalidInput` for timings Placo cannot plan, :class:`SolverFailed`
    if Placo's planner or QP fails.
    """
    t_start = time.perf_counter()
    if spec.com_single_rise != 0.0:
        raise InvalidInput(
            f"com_single_rise = {spec.com_single_rise} m: Placo's pattern generator plans the CoM at a constant "
            "height (0 only); the project's generator follows a height profile"
        )
    robot = RobotModel.default("lumped", floating=True, model=spec.model) if robot is None else robot
    if not robot.floating:
        raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
    g = P.GEOMETRIES[spec.model]
    humanoid, m = _humanoid(robot)
    dt = 1.0 / spec.rate
    phases = support_sequence(spec.left, spec.right, list(spec.steps), spec.timing)
    posture = nominal_posture(robot, spec.knee)
    # The project generator's start guess: the nominal posture, pelvis above the feet's middle, soles on z = 0.
    yaw0 = math.atan2(
        math.sin(spec.left.yaw) + math.sin(spec.right.yaw), math.cos(spec.left.yaw) + math.cos(spec.right.yaw)
    )
    R0 = pin.utils.rpyToMatrix(0.0, 0.0, yaw0)
    q0 = robot.neutral()
    q0[m.pin_q] = posture
    q0[:2] = [(spec.left.x + spec.right.x) / 2, (spec.left.y + spec.right.y) / 2]
    q0[3:7] = pin.Quaternion(R0).coeffs()
    q0[2] -= float(robot.frame_placement(q0, "l_sole").translation[2])
    data = robot.model.createData()
    z = float(pin.centerOfMass(robot.model, data, q0)[2]) if spec.com_height is None else float(spec.com_height)
    for name, v in (("foot_weight", foot_weight), ("trunk_weight", trunk_weight), ("posture_weight", posture_weight)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
            raise InvalidInput(f"{name} = {v!r} must be a finite number >= 0")
    if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 1:
        raise InvalidInput(f"iterations = {iterations!r} must be an integer >= 1")
    if plan_timesteps is None:
        plan_timesteps = max(1, round(spec.timing.single * spec.rate))
    if isinstance(plan_timesteps, bool) or not isinstance(plan_timesteps, int) or plan_timesteps < 1:
        raise InvalidInput(f"plan_timesteps = {plan_timesteps!r} must be an integer >= 1")
    params = _parameters(spec, g.foot_length, g.foot_width, z, plan_timesteps)

    solver = placo.KinematicsSolver(humanoid)
    solver.dt = dt
    solver.enable_joint_limits(True)
    solver.enable_velocity_limits(True)
    tasks = placo.WalkTasks()
    tasks.initialize_tasks(solver, humanoid)
    for name, task in (("left_foot", tasks.left_foot_task), ("right_foot", tasks.right_foot_task)):
        task.configure(name, "soft", float(foot_weight), float(foot_weight))
    tasks.trunk_orientation_task.configure("trunk", "soft", float(trunk_weight))
    joints = solver.add_joints_task()
    joints.set_joints(dict(zip(m.joint_names, posture.tolist())))
    joints.configure("posture", "soft", posture_weight)

    # Start pose: converge onto the start soles, CoM above their middle at height z.
    mid = np.array([*q0[:2], z])
    humanoid.state.q = m.to_placo(q0)
    tasks.update_tasks(spec.left.homogeneous(), spec.right.homogeneous(), mid, R0)
    try:
        for _ in range(SETTLE_ITERATIONS):
            humanoid.update_kinematics()
            solver.solve(True)
        humanoid.update_kinematics()
    except RuntimeError as e:
        raise _solve_error(e) from e

    # Footsteps: the first swinging foot's start, the other's, then the steps.
    first = spec.steps[0].side
    other = "right" if first == "left" else "left"
    start = {"left": spec.left, "right": spec.right}
    footsteps = placo.Footsteps()
    for side, pose in [(first, start[first]), (other, start[other])] + [(s.side, s.pose) for s in spec.steps]:
        footsteps.append(_placo_footstep(side, pose, g.foot_length, g.foot_width))
    supports = placo.FootstepsPlanner.make_supports(footsteps, 0.0, True, True, True)
    wpg = placo.WalkPatternGenerator(humanoid, params)
    ours = [ph.duration for ph in phases]
    if len(supports) != len(ours):
        raise SolverFailed(f"Placo made {len(supports)} supports of the footsteps, the spec has {len(ours)} phases")
    for support, duration in zip(supports, ours):
        support.time_ratio = duration / wpg.support_default_duration(support)
    # The first swing's stance foot carries the robot first. Placo re-anchors the floating base on
    # T_world_support, which update_support_side recomputes only when the support frame changes: the robot is
    # built with the left foot as support at the identity, so a right-first walk (support "left" already)
    # would keep that stale anchor and shift the whole robot onto the world origin. Selecting the other foot
    # first makes the anchor the stance sole's present placement, whichever foot starts.
    humanoid.update_support_side(first)
    humanoid.update_support_side(other)
    humanoid.ensure_on_floor()
    t_plan = time.perf_counter()
    try:
        traj = wpg.plan(supports, humanoid.com_world(), 0.0)
    except RuntimeError as e:
        raise SolverFailed(f"Placo's walk pattern generator failed: {e}", status=str(e)) from e
    if not traj.replan_success:
        raise SolverFailed("Placo's walk pattern generator reports a failed plan", status="replan_success")

    n = math.floor(phases[-1].t1 * spec.rate + 1e-9) + 1
    times = np.arange(n) * dt
    omega = math.sqrt(GRAVITY / z)
    qs = np.empty((n, robot.model.nq))
    zmp = np.empty((n, 2))
    com = np.empty((n, 3))
    kinds = []
    t_track = time.perf_counter()
    q = q0.copy()
    model = robot.model
    lower, upper = model.lowerPositionLimit[m.pin_q], model.upperPositionLimit[m.pin_q]
    reach = model.velocityLimit[m.pin_v] * dt
    for i, t in enumerate(times):
        tt = min(float(t), traj.t_end)
        tasks.update_tasks_from_trajectory(traj, tt)
        qj = humanoid.state.q[m.placo_q]
        lo, hi = np.maximum(lower, qj - reach), np.minimum(upper, qj + reach)
        _set_limits(humanoid, m.joint_names, lo, hi)
        try:
            for _ in range(iterations):
                humanoid.update_kinematics()
                if float(np.abs(solver.solve(True)).max()) < step_tol:
                    break
        except RuntimeError as e:
            raise _solve_error(e) from e
        if not traj.support_is_both(tt):
            humanoid.update_support_side(str(traj.support_side(tt)))
            humanoid.ensure_on_floor()
        q = m.from_placo(humanoid.state.q, q.copy())
        q[m.pin_q] = np.clip(q[m.pin_q], lo, hi)  # QP round-off only: the window is a hard constraint
        q[3:7] /= np.linalg.norm(q[3:7])
        qs[i] = q
        zmp[i] = traj.get_p_world_ZMP(tt, omega)
        com[i] = traj.get_p_world_CoM(tt)
        kinds.append(_support_kind(traj, tt))
    t_end = time.perf_counter()
    return GeneratedWalk(
        robot, spec, times, np.array(kinds), qs, zmp, com, phases,
        {"setup": t_plan - t_start, "plan": t_track - t_plan, "track": t_end - t_track, "total": t_end - t_start},
    )  # fmt: skip


# ----------------------------------------------------------------------------- comparison
GENERATORS = ("qp", "placo", "placo_wpg")  # the project generator with either tracker, Placo's WPG


def walk_figures(walk: GeneratedWalk) -> dict:
    """Figures of a generated walk from its samples: the independent checks (:func:`check_walk`), the CoM
    tracking error against the walk's own plan [m] and the largest stance-sole slip [m]."""
    robot = walk.robot
    model, data = robot.model, robot.model.createData()
    com = np.array([pin.centerOfMass(model, data, q) for q in walk.q])
    traj = WalkTrajectory(walk.t, walk.phase, walk.q, tuple(model.names[2:]), walk.zmp_plan, walk.spec.clearance)
    report = check_walk(traj, robot)
    return {
        "time_s": walk.timings["total"],
        "com_error_m": float(np.linalg.norm(com - walk.com_plan, axis=1).max()),
        "slip_m": max(s.position for s in report.phase_slip),
        "zmp_plan_error_m": report.zmp_plan_error,
        "min_zmp_margin_m": report.min_zmp_margin,
        "failed": [c.name for c in report.failed],
        "report": report,
    }


def compare_trackers(spec: WalkSpec, generators: tuple[str, ...] = GENERATORS) -> dict[str, dict]:
    """The same walk by the project generator with its QP tracker ("qp") and with :class:`PlacoTracker`
    ("placo"), and by Placo's walk pattern generator ("placo_wpg"): per generator, :func:`walk_figures`
    (``time_s``: the generate() call for "qp"/"placo", whose swing optimiser is built before; the whole
    function, Placo's model load included, for "placo_wpg"; CoM error [m], stance slip [m], failed checks)
    plus the largest CoM distance to the "qp" walk [m] ("com_vs_qp_m") when "qp" is among them."""
    out: dict[str, dict] = {}
    walks: dict[str, GeneratedWalk] = {}
    for name in generators:
        if name == "placo_wpg":
            walks[name] = placo_pattern_walk(spec)
        elif name in ("qp", "placo"):
            walks[name] = WalkGenerator(spec.model, stepper=name).generate(spec)
        else:
            raise UnknownName("generator", name, GENERATORS)
        out[name] = walk_figures(walks[name])
    if "qp" in walks:
        robot = walks["qp"].robot
        model, data = robot.model, robot.model.createData()
        ref = np.array([pin.centerOfMass(model, data, q) for q in walks["qp"].q])
        for name, w in walks.items():
            com = np.array([pin.centerOfMass(model, data, q) for q in w.q])
            out[name]["com_vs_qp_m"] = float(np.linalg.norm(com - ref, axis=1).max()) if len(com) == len(ref) else None
    return out
