"""Replay of a walk in MuJoCo, streamed the way pypot streams goals: open loop, or closed loop.

The joint goals are the walk's joint angles sampled every ``goal_period`` (20 ms, pypot's 50 Hz loop;
linear interpolation between the file's rows as pypot's Move player does) and held in between (zero-order
hold); the physics runs at the model's timestep (1-2 ms). The robot is placed at rest in the walk's first
pose and settles on its soles for ``settle`` seconds holding the first goal; that instant is t = 0. After the walk
the last goal is held for ``hold`` seconds. One record per goal tick.

Open loop (``closed_loop=None``) sends the plan's joints. Closed loop (``closed_loop=StabilizerGains(...)``)
sends the goals of :class:`poppy_ctrl.walking.stabilizer.WalkStabilizer`, fed every tick with the simulated
CoM and CoM velocity (DCM feedback and servo compensation, inside the joint limits).

A fall is declared (and latched) at the first tick where the pelvis is more than ``FALL_HEIGHT_DROP`` below
its planned height, or its z axis is more than ``FALL_TILT`` away from the planned pelvis z axis, or a body
part other than a sole touches the floor.

Frames: world (x forward, y left, z up, floor z = 0); SI units; quaternions in the walk CSV's order (x, y, z, w).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np

from poppy_ctrl import arguments as arg
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model.params import TORSO_JOINT
from poppy_ctrl.robot_io.interface import Sensors
from poppy_ctrl.sim.model import FLOOR, ROOT_JOINT, SimModel
from poppy_ctrl.sim.sensors import ImuSpec, SimSensors
from poppy_ctrl.sim.servo import NOMINAL_FRICTION_MODEL, Servo, friction_torque, servo_for_effort
from poppy_ctrl.sim.walk_csv import PlannedWalk, walk_robot
from poppy_ctrl.walking import WalkTrajectory, check_walk
from poppy_ctrl.walking.estimator import StateEstimator
from poppy_ctrl.walking.servo_integral import IntegralCanceller, IntegralCancelling, soft_servo_dcm_scale
from poppy_ctrl.walking.stabilizer import ExactFeedback, SensorFeedback, StabilizerGains, WalkStabilizer

GOAL_PERIOD = 0.02  # [s] pypot's control loop (50 Hz)
HOLD = 1.0  # [s] the last goal is held this long after the walk
SETTLE = 0.2  # [s] before t = 0 the robot settles on its soles holding the first goal
FALL_HEIGHT_DROP = 0.10  # [m] pelvis this far below its planned height = fallen
FALL_TILT = math.radians(30.0)  # [rad] pelvis z axis this far from the planned one = fallen
MIN_CONTACT_FORCE = 1e-6  # [N] below this total normal force there is no CoP
STATES = ("estimated", "exact")  # the closed loop's state source
ENCODER_DELAY = 1  # [ticks] the encoder reading's age (SimSensors' default; pypot's about one tick)
FALL_SATURATION_WINDOW = 0.5  # [s] a joint saturated this long before the fall is named in its cause


@dataclass(frozen=True)
class Push:
    """A horizontal force [N] on the pelvis (at its body's centre of mass), world axes, from ``t`` for ``duration``."""

    t: float
    fx: float
    fy: float
    duration: float

    def __post_init__(self):
        vals = (self.t, self.fx, self.fy, self.duration)
        for name, v in zip(("t", "fx", "fy", "duration"), vals):
            arg.real(f"Push.{name}", v)
        if not all(math.isfinite(v) for v in vals):
            raise InvalidInput(f"push {vals} contains NaN or inf")
        if self.t < 0 or self.duration <= 0:
            raise InvalidInput(f"push {vals}: T must be >= 0 s and DURATION > 0 s")


@dataclass
class SimResult:
    """The simulated run: M ticks. Shapes: t (M,), base (M, 7) [x, y, z, qx, qy, qz, qw], q (M, n) [rad],
    goal (M, n) [rad] (the goal in force during the tick), com (M, 3), cop (M, 2) (NaN without contact),
    soles (M, 2, 3) sole-centre positions, force (M, 2, 3) contact force on each sole [N, world], fallen (M,)."""

    walk: PlannedWalk
    joint_names: list[str]
    t: np.ndarray
    phase: list[str]
    base: np.ndarray
    q: np.ndarray
    goal: np.ndarray
    plan_q: np.ndarray
    plan_base: np.ndarray
    plan_com: np.ndarray
    plan_zmp: np.ndarray
    com: np.ndarray
    cop: np.ndarray
    soles: np.ndarray
    force: np.ndarray
    fallen: np.ndarray
    fall_time: float | None
    fall_cause: str | None
    saturation_time: dict[str, float]
    timestep: float
    goal_period: float
    wall_time: float
    pushes: list[Push] = field(default_factory=list)
    gains: StabilizerGains | None = None  # the closed loop's gains; None = open loop
    state: str | None = None  # the closed loop's state source ("estimated" or "exact"), None open loop
    imu: bool = False
    est_com: np.ndarray | None = None  # (M, 3) the estimator's CoM at each tick (NaN where none)
    fall_tilt_direction: str | None = None  # forward / backward / left / right: where the pelvis tipped
    fall_saturated: list[str] = field(default_factory=list)  # joints saturated within 0.5 s before the fall
    saturated: np.ndarray | None = None  # (M, n) bool: the joint's torque reached its limit during the tick
    torque: np.ndarray | None = None  # (M, n) [N m] the servos' torque at each tick
    # (M, n) [N^2 m^2] per tick, the mean over its physics steps of the squared winding torque kt I (the duty
    # torque minus the back-EMF, Servo.winding_torque): what heats the motor (R I^2); 0 on the last tick
    winding_torque_sq: np.ndarray | None = None
    servo_model: str = "m1"
    motor_gains: dict = field(default_factory=dict)  # joint -> MotorGains

    @property
    def loop(self) -> str:
        return "open" if self.gains is None else "closed"

    @property
    def real_time_factor(self) -> float:
        return float(self.t[-1] / self.wall_time) if self.wall_time > 0 else math.inf


def _interp(t_new: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise linear interpolation of y (N, k) at t_new, held at both ends."""
    return np.stack([np.interp(t_new, t, y[:, c]) for c in range(y.shape[1])], axis=1)


def _plan_quat(t_new: np.ndarray, t: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """The planned pelvis quaternion at each tick: the file's row at or before the tick (no slerp needed for
    the fall test, which compares z axes with a 30 deg threshold)."""
    idx = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 1)
    return quat[idx]


def _z_axis_xyzw(q: np.ndarray) -> np.ndarray:
    """Third column of the rotation matrix of unit quaternions (..., 4) in (x, y, z, w) order."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def check_replay_args(sm: object, walk: object, closed_loop: object, model: object) -> None:
    """Typed errors for the arguments :func:`replay` and the push search share."""
    arg.instance("sm", sm, SimModel, "a SimModel (poppy_ctrl.sim.model.default_model(...))")
    if isinstance(walk, str | Path):
        raise InvalidInput(
            f'walk must be a PlannedWalk; "{walk}" is a file name: read it with poppy_ctrl.sim.walk_csv.read_walk'
        )
    arg.instance("walk", walk, PlannedWalk, "a PlannedWalk (poppy_ctrl.sim.walk_csv.read_walk or planned_walk)")
    if closed_loop is not None:
        arg.instance("closed_loop", closed_loop, StabilizerGains, "StabilizerGains or None (open loop)")
    arg.one_of("model", model, ("paper", "real"))


def replay(
    sm: SimModel,
    walk: PlannedWalk,
    pushes: list[Push] | tuple[Push, ...] = (),
    hold: float = HOLD,
    goal_period: float = GOAL_PERIOD,
    settle: float = SETTLE,
    closed_loop: StabilizerGains | None = None,
    model: str = "paper",
    state: str = "estimated",
    imu: ImuSpec | None = None,
    seed: int = 0,
    sensor_log: list | None = None,
) -> SimResult:
    """Replay ``walk`` on ``sm``, open loop or (with ``closed_loop`` gains) closed loop; ``model`` names the
    walk's model variant (the closed loop's kinematics and joint bounds). ``state``: the closed loop reads
    ``"estimated"`` (the estimator on simulated encoders and, with ``imu``, a pelvis IMU; ``seed`` draws the
    IMU's noise) or ``"exact"`` (MuJoCo's CoM and CoM velocity). ``sensor_log``: a list that receives, per
    tick, ``(Sensors, com, com_velocity, base)`` (what the robot measured and the truth; ``imu`` allowed then).
    See the module docstring."""
    check_replay_args(sm, walk, closed_loop, model)
    pushes = tuple(pushes)
    arg.positive("goal_period", goal_period, "s")
    arg.non_negative("settle", settle, "s")
    arg.real("hold", hold, unit="s")
    m = sm.model
    if state not in STATES:
        raise InvalidInput(f'state "{state}" is not one of {list(STATES)}')
    if imu is not None and sensor_log is None and (closed_loop is None or state != "estimated"):
        raise InvalidInput("an IMU is read only by the closed loop with the estimated state")
    missing = [j for j in sm.joint_names if j not in walk.joint_names]
    extra = [j for j in walk.joint_names if j not in sm.joint_names]
    if missing or extra:
        raise InvalidInput(
            f"the walk's joints {walk.joint_names} do not match the model's {sm.joint_names}"
            f" (missing {missing}, unknown {extra}); was it made for another model?"
        )
    if not (math.isfinite(hold) and hold >= 0):
        raise InvalidInput(f"hold {hold} s must be a finite number >= 0")
    bad = [p for p in pushes if not isinstance(p, Push)]
    if bad:
        raise InvalidInput(f"pushes must be Push(t, fx, fy, duration) values; got {bad[0]!r}")
    end = float(walk.t[-1] - walk.t[0]) + hold
    late = [p for p in pushes if p.t >= end]
    if late:
        raise InvalidInput(f"push at t = {late[0].t} s starts after the run ends ({end:g} s = walk + hold)")
    substeps = round(goal_period / m.opt.timestep)
    if substeps < 1 or abs(substeps * m.opt.timestep - goal_period) > 1e-9:
        raise InvalidInput(f"goal period {goal_period} s is not a multiple of the timestep {m.opt.timestep} s")
    cols = [walk.joint_names.index(j) for j in sm.joint_names]
    plan_q_file = walk.q[:, cols]
    t0 = walk.t[0]
    t_file = walk.t - t0
    n_ticks = math.floor((t_file[-1] + hold) / goal_period + 1e-9) + 1
    t = np.arange(n_ticks) * goal_period
    plan_q = _interp(t, t_file, plan_q_file)
    plan_base = _interp(t, t_file, walk.base[:, :3])
    plan_quat = _plan_quat(t, t_file, walk.base[:, 3:])
    plan_com = _interp(t, t_file, walk.com)
    plan_zmp = _interp(t, t_file, walk.zmp)
    phase_idx = np.clip(np.searchsorted(t_file, t + 1e-9, side="right") - 1, 0, len(t_file) - 1)
    phase = [walk.phase[i] for i in phase_idx]
    plan_z_axis = _z_axis_xyzw(plan_quat)
    stabilizer = feedback = exact_canceller = None
    if closed_loop is not None:
        controller = closed_loop_controller(sm, walk, closed_loop, model, state, goal_period, hold)
        stabilizer = controller.stabilizer
        if state == "estimated":
            feedback = controller
        elif isinstance(controller, IntegralCancelling):  # the exact state's loop, its goals through the encoders
            exact_canceller = controller.canceller

    d = mujoco.MjData(m)
    root_q = sm.qpos_index(ROOT_JOINT)
    qadr = np.array([sm.qpos_index(j) for j in sm.joint_names])
    bx = walk.base[0]
    d.qpos[root_q : root_q + 7] = [*bx[:3], bx[6], bx[3], bx[4], bx[5]]
    d.qpos[qadr] = plan_q_file[0]
    mujoco.mj_forward(m, d)
    fw = sm.firmware(d)  # the servos' firmware loops, run before every physics step
    fw.reset(plan_q_file[0])
    # Settle on the soles holding the first goal (the robot stands in the walk's first pose before it starts,
    # as pypot's Move player sends it there first); t = 0 is the end of the settling.
    for _ in range(round(settle / m.opt.timestep)):
        fw.apply()
        mujoco.mj_step(m, d)

    sensors = None
    if feedback is not None or sensor_log is not None or exact_canceller is not None:
        sensors = SimSensors(d, qadr, root_q, sm.dof_index(ROOT_JOINT), imu=imu, seed=seed)
    est_com = np.full((n_ticks, 3), np.nan) if feedback is not None else None
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
    sole_geoms = sm.sole_geoms
    sole_sites = sm.sole_sites
    root_body = sm.root_body
    sat_steps = np.zeros(m.nu)
    sat = np.zeros(m.nu, dtype=bool)
    sat_tick = np.zeros((n_ticks, m.nu), dtype=bool)
    xfrc = d.xfrc_applied[root_body]  # a view: writes reach MuJoCo
    pushes = list(pushes)

    nj = len(sm.joint_names)
    base = np.zeros((n_ticks, 7))
    q = np.zeros((n_ticks, nj))
    goal = np.zeros((n_ticks, nj))
    torque = np.zeros((n_ticks, nj))
    winding_sq = np.zeros((n_ticks, nj))
    step_force = np.zeros((substeps, nj))  # one tick's physics steps: duty torque and joint speed
    step_speed = np.zeros((substeps, nj))
    back_emf = np.array([sm.servos[j].back_emf for j in sm.joint_names])
    joint_dofs = np.array([sm.dof_index(j) for j in sm.joint_names])
    if np.array_equal(joint_dofs, np.arange(joint_dofs[0], joint_dofs[0] + nj)):
        joint_dofs = slice(int(joint_dofs[0]), int(joint_dofs[0]) + nj)  # a view of d.qvel, no copy per step
    qvel_view = d.qvel[joint_dofs] if isinstance(joint_dofs, slice) else None  # MjData's buffers never move
    com = np.zeros((n_ticks, 3))
    cop = np.full((n_ticks, 2), np.nan)
    soles = np.zeros((n_ticks, 2, 3))
    force = np.zeros((n_ticks, 2, 3))
    fallen = np.zeros(n_ticks, dtype=bool)
    fall_time = fall_cause = fall_dir = None
    f6 = np.zeros(6)
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        # ---------------------------------------------------------------- record the state at t[k]
        pos = d.qpos[root_q : root_q + 3]
        qw, qx, qy, qz = d.qpos[root_q + 3 : root_q + 7]
        base[k] = [*pos, qx, qy, qz, qw]
        q[k] = d.qpos[qadr]
        torque[k] = d.actuator_force
        com[k] = d.subtree_com[root_body]
        for s, site in enumerate(sole_sites):
            soles[k, s] = d.site_xpos[site]
        fz_sum, cop_acc, body_contact = 0.0, np.zeros(2), False
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom[0], c.geom[1]
            other = g2 if g1 == floor else g1 if g2 == floor else -1
            if other < 0:
                continue
            if other not in sole_geoms:
                body_contact = True
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            f_world = c.frame.reshape(3, 3).T @ f6[:3]  # force of geom1 on geom2
            if other == g1:
                f_world = -f_world
            force[k, sole_geoms.index(other)] += f_world
            fz_sum += f_world[2]
            cop_acc += f_world[2] * c.pos[:2]
        if fz_sum > MIN_CONTACT_FORCE:
            cop[k] = cop_acc / fz_sum
        if fall_time is None:
            tilt = math.acos(max(-1.0, min(1.0, float(_z_axis_xyzw(base[k, 3:]) @ plan_z_axis[k]))))
            cause = None
            if base[k, 2] < plan_base[k, 2] - FALL_HEIGHT_DROP:
                cause = "pelvis height"
            elif tilt > FALL_TILT:
                cause = "pelvis tilt"
            elif body_contact:
                cause = "body contact"
            if cause is not None:
                fall_time, fall_cause = float(t[k]), cause
                fall_dir = _tilt_direction(_z_axis_xyzw(base[k, 3:]) - plan_z_axis[k], plan_quat[k])
        fallen[k] = fall_time is not None
        if k == n_ticks - 1:
            break
        # ---------------------------------------------------------------- hold goal k for one period
        reading = None if sensors is None else sensors.read(t[k])
        if sensor_log is not None:
            mujoco.mj_subtreeVel(m, d)
            sensor_log.append((reading, com[k].copy(), d.subtree_linvel[root_body].copy(), base[k].copy()))
        if feedback is not None:
            goal[k] = control_tick(k, feedback, reading)
            est_com[k] = feedback.last_estimate.com
        elif stabilizer is not None:
            mujoco.mj_subtreeVel(m, d)
            goal[k] = stabilizer.goal(k, com[k], d.subtree_linvel[root_body], soles=soles[k])
            if exact_canceller is not None:
                goal[k] = exact_canceller.goal(goal[k], reading.position)
        else:
            goal[k] = plan_q[k]
        fw.set_goal(goal[k])
        pushed = [p for p in pushes if p.t < t[k + 1] and p.t + p.duration > t[k]]
        for step in range(substeps):
            if pushed:
                ts = t[k] + step * m.opt.timestep
                xfrc[:] = 0.0
                for p in pushed:
                    if p.t <= ts < p.t + p.duration:
                        xfrc[0] += p.fx
                        xfrc[1] += p.fy
            fw.apply()
            mujoco.mj_step(m, d)
            sat_steps += fw.saturated(sat)
            sat_tick[k] |= sat
            step_force[step] = d.actuator_force
            step_speed[step] = d.qvel[joint_dofs] if qvel_view is None else qvel_view
        # the winding torque kt I = duty torque - back-EMF (Servo.winding_torque), mean square over the tick
        winding_sq[k] = np.mean((step_force - back_emf * step_speed) ** 2, axis=0)
        if pushed:
            xfrc[:] = 0.0
    goal[-1] = goal[-2] if n_ticks > 1 else plan_q[-1]
    wall = time.perf_counter() - wall0
    fall_saturated = []
    if fall_time is not None:
        window = (t >= fall_time - FALL_SATURATION_WINDOW) & (t <= fall_time)
        fall_saturated = [j for i, j in enumerate(sm.joint_names) if sat_tick[window, i].any()]
    return SimResult(
        walk=walk,
        joint_names=list(sm.joint_names),
        t=t,
        phase=phase,
        base=base,
        q=q,
        goal=goal,
        plan_q=plan_q,
        plan_base=np.hstack([plan_base, plan_quat]),
        plan_com=plan_com,
        plan_zmp=plan_zmp,
        com=com,
        cop=cop,
        soles=soles,
        force=force,
        fallen=fallen,
        fall_time=fall_time,
        fall_cause=fall_cause,
        saturation_time={j: float(sat_steps[i] * m.opt.timestep) for i, j in enumerate(sm.joint_names)},
        timestep=float(m.opt.timestep),
        goal_period=goal_period,
        wall_time=wall,
        pushes=pushes,
        gains=closed_loop,
        state=None if closed_loop is None else state,
        imu=imu is not None,
        est_com=est_com,
        fall_tilt_direction=fall_dir,
        fall_saturated=fall_saturated,
        saturated=sat_tick,
        torque=torque,
        winding_torque_sq=winding_sq,
        servo_model=sm.servo_model,
        motor_gains=dict(sm.gains),
    )


def closed_loop_controller(
    sm: SimModel,
    walk: PlannedWalk,
    gains: StabilizerGains,
    model: str = "paper",
    state: str = "estimated",
    goal_period: float = GOAL_PERIOD,
    hold: float = HOLD,
) -> SensorFeedback | ExactFeedback:
    """The closed loop of ``walk`` on the tick grid (``goal_period`` ticks from t = 0 to the walk's end +
    ``hold``), as ``simulate --loop closed`` and ``play --loop closed`` both run it: ``goal(k, sensors)`` on the
    tick's :class:`~poppy_ctrl.robot_io.interface.Sensors`. ``state`` "estimated": the state estimator on the
    encoders (and IMU if the sensors have one), :class:`SensorFeedback`; "exact": the CoM state the back end
    measures (the simulator's), :class:`ExactFeedback`. ``sm`` gives the servo model (the servo feedforward is
    computed for its gains) and the joint order; nothing of MuJoCo runs in the controller. With an I register and
    ``gains.cancel_integral`` the loop's goals go through :func:`integral_canceller` (an
    :class:`~poppy_ctrl.walking.servo_integral.IntegralCancelling` loop) and, with ``gains.soft_dcm_scale``, its
    DCM gain is scaled by :func:`~poppy_ctrl.walking.servo_integral.soft_servo_dcm_scale` of the legs' P."""
    if state not in STATES:
        raise InvalidInput(f'state "{state}" is not one of {list(STATES)}')
    cancelling = gains.cancel_integral and any(sm.ki(j) > 0 for j in sm.joint_names)
    if cancelling and gains.soft_dcm_scale:  # the servos are P servos then: soft ones get a stronger DCM gain
        gains = replace(gains, dcm=gains.dcm * soft_servo_dcm_scale(legs_p_register(sm)))
    t_file = walk.t - walk.t[0]
    n_ticks = math.floor((t_file[-1] + hold) / goal_period + 1e-9) + 1
    t = np.arange(n_ticks) * goal_period
    phase_idx = np.clip(np.searchsorted(t_file, t + 1e-9, side="right") - 1, 0, len(t_file) - 1)
    phase = [walk.phase[i] for i in phase_idx]
    stabilizer = _stabilizer(
        sm,
        walk,
        model,
        goal_period,
        t,
        t_file,
        _interp(t, t_file, walk.base[:, :3]),
        _plan_quat(t, t_file, walk.base[:, 3:]),
        _interp(t, t_file, walk.com),
        phase,
        gains,
    )
    if state == "exact":
        loop = ExactFeedback(stabilizer)
    else:
        estimator = StateEstimator(walk_robot(model), list(sm.joint_names), stabilizer.q_plan0, dt=goal_period)
        loop = SensorFeedback(stabilizer, estimator, phase, p_register=legs_p_register(sm))
    canceller = integral_canceller(sm, stabilizer, goal_period) if cancelling else None
    return loop if canceller is None else IntegralCancelling(loop, canceller)


def integral_canceller(sm: SimModel, stabilizer: WalkStabilizer, goal_period: float) -> IntegralCanceller | None:
    """The cancellation of ``sm``'s I registers (:mod:`poppy_ctrl.walking.servo_integral`) for the closed loop
    ``stabilizer`` on ticks of ``goal_period`` with the encoders one tick late; None where no joint has an I
    register (the recommended gains): the loop is then exactly the P servos' one."""
    kp = np.array([sm.kp(j) for j in sm.joint_names])
    ki = np.array([sm.ki(j) for j in sm.joint_names])
    if not np.any(ki > 0):
        return None
    tmax = np.array([sm.servos[j].stall_torque * sm.gains[j].torque_limit for j in sm.joint_names])
    return IntegralCanceller(
        ki / kp, goal_period, stabilizer.lower, stabilizer.upper, delay=ENCODER_DELAY, clamp=tmax / kp
    )


def legs_p_register(sm: SimModel) -> float:
    """The legs' median P register (at least 1): what the encoder-only DCM gain schedule reads."""
    return max(float(np.median([sm.gains[j].p for j in sm.joint_names if j != TORSO_JOINT])), 1.0)


def control_tick(k: int, controller: SensorFeedback, sensors: Sensors) -> np.ndarray:
    """One control period of the closed loop as the robot runs it: sensors in, joint goals (n,) [rad] out."""
    return controller.goal(k, sensors)


def _tilt_direction(dz: np.ndarray, plan_quat_xyzw: np.ndarray) -> str:
    """Where the pelvis z axis moved, in the planned pelvis heading's frame: forward/backward/left/right."""
    x, y, z, w = plan_quat_xyzw
    heading = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    c, s_ = math.cos(heading), math.sin(heading)
    fwd, left = c * dz[0] + s_ * dz[1], -s_ * dz[0] + c * dz[1]
    if abs(fwd) >= abs(left):
        return "forward" if fwd > 0 else "backward"
    return "left" if left > 0 else "right"


def _stabilizer(sm, walk, model, period, t, t_file, plan_base, plan_quat, plan_com, phase, gains) -> WalkStabilizer:
    """The closed loop on the replay's tick grid (the plan interpolated at the ticks, in the model's order)."""
    robot = walk_robot(model)
    names = list(robot.model.names[2:])  # the replay checked that the walk has exactly these joints
    q_joints = _interp(t, t_file, walk.q[:, [walk.joint_names.index(j) for j in names]])
    quat = plan_quat / np.linalg.norm(plan_quat, axis=1, keepdims=True)
    q_plan = np.hstack([plan_base, quat, q_joints])
    integral = not (gains.cancel_integral and any(sm.ki(j) > 0 for j in sm.joint_names))  # the I register acts
    ff = None
    if gains.servo_feedforward:
        offsets = servo_feedforward(
            sm, walk, model, integral, friction=gains.friction_feedforward, release=gains.friction_release
        )
        ff = _interp(t, t_file, offsets)
    st = WalkStabilizer(
        robot, list(sm.joint_names), phase, q_plan, plan_com, period, model=model, gains=gains, feedforward=ff
    )
    st.q_plan0 = q_plan[0].copy()
    return st


def servo_feedforward(
    sm: SimModel,
    walk: PlannedWalk,
    model: str = "paper",
    integral: bool = True,
    friction: float = 0.0,
    release: float = 0.0,
) -> np.ndarray:
    """Per walk row (N, n) [rad], ``sm.joint_names`` order: the goal offset ``(tau + d q_dot) / kp`` that makes
    each P-only servo produce the plan's joint torque ``tau`` (inverse dynamics with the contact forces, from the
    walk checker on the walk's samples) at the plan's velocity ``q_dot`` (d: the servo's damping, kp: its
    position gain at its firmware P register, plus its D register's damping).

    With an I register (ki > 0) the firmware's integral z of the position error carries part of that torque,
    ``kp e + ki z``: the offset is ``(u - ki z) / kp`` with ``u = tau + d q_dot`` and ``z' = e`` (the joint
    following the plan, the error is the offset), so the static part hands over to the integral with time
    constant ``kp / ki`` (about 2 s at P 32 / I 4) instead of being added on top of it (which, held, drove the
    joints ``tau / kp`` past the plan: the P 32 / I 4 stance fell forward at 3 s in closed loop). z starts
    empty at the walk's first row. ``integral`` False: the controller cancels the I register
    (:mod:`poppy_ctrl.walking.servo_integral`), so the servos act as P servos: ``u / kp``.

    ``friction`` / ``release`` > 0 (``StabilizerGains.friction_feedforward`` / ``friction_release``) add the
    gearbox friction compensation :func:`poppy_ctrl.sim.servo.friction_torque` to ``u``: the friction in the
    planned direction of motion, and the friction that holds a joint the plan keeps still taken off. It uses
    BAM's nominal friction (``NOMINAL_FRICTION_MODEL``) of each joint's servo type whatever servo model ``sm``
    simulates (a controller knows its servos' type, not the state of their gearboxes), so the goals are the
    same in the simulator and on the robot."""
    tau, u, qd = planned_servo_torques(sm, walk, model)
    kp = np.array([sm.kp(j) for j in sm.joint_names])
    if friction > 0 or release > 0:
        for c, j in enumerate(sm.joint_names):
            f = nominal_servo(sm.servos[j]).friction
            u[:, c] += friction_torque(f, tau[:, c], u[:, c], qd[:, c], friction, release)
    ki = np.array([sm.ki(j) for j in sm.joint_names])
    if not integral or not np.any(ki > 0):
        return u / kp
    return integral_handover(u, walk.t, kp, ki)


def planned_servo_torques(sm: SimModel, walk: PlannedWalk, model: str = "paper"):
    """Per walk row, ``sm.joint_names`` order, (N, n) each: the plan's joint torque ``tau`` [N m] (inverse dynamics
    with the contact forces, the walk checker's; 0 where no double-support split exists), ``u = tau + d q_dot``
    [N m] (d: the servo's damping plus its D register's) and the plan's joint speed ``q_dot`` [rad/s]."""
    robot = walk_robot(model)
    names = list(robot.model.names[2:])
    q = np.hstack([walk.base, walk.q[:, [walk.joint_names.index(j) for j in names]]])
    traj = WalkTrajectory(t=walk.t, phase=walk.phase, q=q, joint_names=names, zmp_plan=walk.zmp)
    rep = check_walk(traj, robot)
    tau = np.nan_to_num(rep.torque)  # NaN only where no double-support split exists: no compensation there
    cols = [list(rep.joint_names).index(j) for j in sm.joint_names]
    qd = np.gradient(walk.q[:, [walk.joint_names.index(j) for j in sm.joint_names]], walk.t, axis=0)
    damping = np.array([sm.servos[j].damping + sm.kd(j) for j in sm.joint_names])
    tau = tau[:, cols]
    return tau, tau + damping * qd, qd


def nominal_servo(servo: Servo) -> Servo:
    """The servo of ``servo``'s type (its stall torque: MX-28 or MX-64) in ``NOMINAL_FRICTION_MODEL``: what the
    friction feedforward assumes."""
    nominal = servo_for_effort(servo.stall_torque, NOMINAL_FRICTION_MODEL)
    if nominal is None:
        raise InvalidInput(
            f"no {NOMINAL_FRICTION_MODEL} servo has the stall torque {servo.stall_torque} N m of {servo.name}"
        )
    return nominal


def integral_handover(u: np.ndarray, t: np.ndarray, kp: np.ndarray, ki: np.ndarray) -> np.ndarray:
    """Goal offsets (N, n) [rad] that make PI servos (gains ``kp`` [N m/rad], ``ki`` [N m/(rad s)], (n,)) give
    the torques ``u`` (N, n) [N m] at times ``t`` (N,) [s]: ``e = (u - ki z) / kp``, ``z' = e``, z(t0) = 0,
    each row's u held to the next (exact for the held u: z relaxes to ``u / ki`` with time constant kp / ki)."""
    e = np.zeros_like(u)
    z = np.zeros(u.shape[1])
    on = ki > 0
    rate = np.where(on, ki / kp, 0.0)
    z_held = u / np.where(on, ki, 1.0)  # (N, n) where each row's held u drives z
    decay = np.exp(-rate * np.diff(t)[:, None])  # (N - 1, n)
    for r in range(len(t)):
        e[r] = (u[r] - ki * z) / kp
        if r + 1 < len(t):
            z = np.where(on, z_held[r] + (z - z_held[r]) * decay[r], 0.0)
    return e
