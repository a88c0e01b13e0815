"""The walk generator: footsteps -> CoM/ZMP plan -> swing feet -> whole-body tracking at the control rate.

1. the support sequence of the footsteps (:mod:`footsteps`);
2. the CoM plan (:mod:`com_plan`): a jerk QP keeping the pendulum ZMP inside the support polygons shrunk
   by the margin;
3. a world-frame swing path per step (:mod:`poppy_ctrl.trajopt.world_swing`, CasADi);
4. the whole-body tracker (:mod:`tracker`) at every control tick: stance soles fixed, swing sole on its
   path, CoM on its plan (horizontal) and on the height profile (vertical: constant, or higher in single
   support), pelvis level and turning with the feet (side steps: yawed as well by the angle that closes each
   double support narrower than the zero-pose width, :mod:`pelvis_yaw`);
5. a second pass: the multibody ZMP of the first pass (the centroidal momentum rate of the tracked motion)
   minus the pendulum's is added to the pendulum model, the CoM is re-planned and re-tracked, so the ZMP the
   checker computes from the written trajectory is the one the plan kept inside the polygons.

Units: SI; world frame x forward, y left, z up, ground z = 0.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.trajopt.world_swing import FootPath, WorldSwingOptimizer
from poppy_ctrl.walking.com_plan import GRAVITY, ComPlan, HeightProfile, height_profile, plan_com
from poppy_ctrl.walking.footsteps import Footstep, Phase, SolePose, Timing, rz, support_sequence
from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, TurningClosure, offset_at, pelvis_yaw_offsets
from poppy_ctrl.walking.tracker import TickTargets, TrackerWeights, WholeBodyTracker

# Side steps: the pelvis yaws to the left (+) in the narrow double supports; the linkage closes as well with
# the mirror image (-), the hip_z ranges being symmetric (pelvis_yaw.py).
SIDE_STEP_YAW_SIGN = 1.0
CLEARANCE_MARGIN = 1e-3  # [m] the swing path clears the requested height by this much (tracking error)
# Turning double supports: the feet are fitted so that the legs close with this much lateral reach to spare
# at the double support's widest instant (0 would need a pelvis yaw rate without bound there: the two
# closing yaws meet), and no more (a narrower stance needs a larger pelvis yaw, cos(psi) ~ 1 - d / H).
TURN_SLACK = 0.5e-3  # [m]
KNEE_RANGE = (math.radians(2.0), math.radians(90.0))  # [rad] the stance knee flexions a com_height may ask for
TURN_FIT_ROUNDS = 4  # plan -> fit rounds at most (the CoM plan moves with the footsteps)
TURN_FIT_TOL = 0.05e-3  # [m] a fitted double support's spare reach within this of TURN_SLACK
PARALLEL_TOL = 1e-9  # [rad] feet at the same yaw (every walk without a turn: no fitting, mean yaw)
HIP_MARGIN = math.radians(3.0)  # [rad] hip_z range both closing yaws must leave to be chosen by continuity
WIDE_TOL = 1e-7  # [m] parallel feet this close to the zero-pose width keep the mean yaw


@dataclass(frozen=True)
class WalkSpec:
    """Everything a walk needs (a scenario file fills it).

    Attributes:
        left, right: start sole poses; steps: the footsteps in order.
        timing: phase durations [s].
        clearance: swing sole-centre height at mid-swing [m].
        com_height: CoM height above the ground in double support [m] (``None``: the nominal stance's).
        com_single_rise: the CoM this much higher in single support [m] (0: constant height; a higher CoM
            straightens the stance knee, whose torque is the walk's largest).
        com_rise_time: duration of each rise (ending at lift-off) and fall (starting at touchdown) [s].
        knee: nominal knee flexion of the stance [rad] (the posture the tracker pulls to).
        zmp_margin: the ZMP stays this far inside the support polygons [m].
        zmp_inward: single-support ZMP reference moved towards the other foot [m].
        rate: control rate [Hz] (pypot: 50).
        model: "paper" or "real".
        correction_passes: multibody-ZMP re-planning passes (0 = pendulum only).
        fit_turns: move each footstep of a turning double support (feet at different yaws) sideways, towards
            or away from the other foot, until a level pelvis closes the legs all through that double support
            (:func:`fit_turning_steps`); a walk command's footsteps (``[walk]``) are fitted, explicit
            footsteps are walked as given.
    """

    left: SolePose
    right: SolePose
    steps: tuple[Footstep, ...]
    timing: Timing
    clearance: float = 0.02
    com_height: float | None = None
    com_single_rise: float = 0.0
    com_rise_time: float = 0.15
    knee: float = math.radians(20.0)
    zmp_margin: float = 0.01
    zmp_inward: float = 0.01
    rate: float = 50.0
    model: str = "paper"
    correction_passes: int = 1
    fit_turns: bool = False


@dataclass
class GeneratedWalk:
    """The generator's output: samples at the control rate (see :mod:`poppy_ctrl.walking`)."""

    robot: RobotModel
    spec: WalkSpec
    t: np.ndarray  # (m,) [s]
    phase: np.ndarray  # (m,) "double" / "left" / "right"
    q: np.ndarray  # (m, nq) floating configurations
    zmp_plan: np.ndarray  # (m, 2) [m] the planned ZMP (the corrected pendulum's)
    com_plan: np.ndarray  # (m, 3) [m]
    phases: list[Phase]
    timings: dict[str, float] = field(default_factory=dict)


def _turning(phases: list[Phase]) -> bool:
    """Whether some double support has its feet at different yaws."""
    return any(
        abs(math.remainder(p.left.yaw - p.right.yaw, 2 * math.pi)) > PARALLEL_TOL for p in phases if p.kind == "double"
    )


def _pelvis_forward(closure: TurningClosure, phase: Phase, com_xy: np.ndarray) -> np.ndarray:
    """The pelvis position's component [m] (m,) along the phase's mean heading for planned CoM ``com_xy`` (m, 2)
    (the CoM minus its offset from the pelvis at the nominal posture)."""
    mean = closure.mean_yaw(phase.left, phase.right)
    h = np.array([math.cos(mean), math.sin(mean)])
    off = rz(mean)[:2, :2] @ closure.com_offset
    return (com_xy - off) @ h


def fit_turning_steps(
    closure: TurningClosure, phases: list[Phase], steps: list[Footstep], com_xy_of, times_of
) -> tuple[list[Footstep], float]:
    """Move each footstep that starts a turning double support along its own lateral axis so that the legs
    close (level pelvis) with ``TURN_SLACK`` of reach to spare at the double support's widest instant.

    ``com_xy_of(t)`` (m,) -> (m, 2): the planned CoM; ``times_of(phase)``: the instants checked in a phase.
    Returns (the fitted steps, the largest shift made [m]); the double supports are visited in order, so a
    foot fitted as the new one is already in place when it is the old one of the next double support.
    """
    steps = list(steps)
    shift_max = 0.0
    closing = None  # the last step's pose in the frame of the one before, when it closes to parallel feet
    if len(steps) >= 2:
        a, b = steps[-2].pose, steps[-1].pose
        if abs(math.remainder(a.yaw - b.yaw, 2 * math.pi)) <= PARALLEL_TOL:
            c, sn = math.cos(a.yaw), math.sin(a.yaw)
            dx, dy = b.x - a.x, b.y - a.y
            closing = (c * dx + sn * dy, -sn * dx + c * dy, b.yaw - a.yaw)
    k_step = 0
    feet = {"left": phases[0].left, "right": phases[0].right}
    for ph in phases[1:]:
        if ph.kind != "double":
            continue
        if k_step >= len(steps):
            break
        step = steps[k_step]
        feet[step.side] = step.pose
        left, right = feet["left"], feet["right"]
        if abs(math.remainder(left.yaw - right.yaw, 2 * math.pi)) > PARALLEL_TOL:
            t = times_of(ph)
            u = _pelvis_forward(closure, Phase("double", ph.t0, ph.t1, left, right), com_xy_of(t))
            worst = float(closure.excess_many(left, right, u).max())
            d = worst + TURN_SLACK  # > 0: move the new foot this much towards the other one
            s = 1.0 if step.side == "left" else -1.0  # the new foot's outward direction is s * its y axis
            pose = step.pose
            n = np.array([-math.sin(pose.yaw), math.cos(pose.yaw)])
            moved = SolePose(pose.x - s * d * n[0], pose.y - s * d * n[1], pose.yaw)
            steps[k_step] = Footstep(step.side, moved)
            feet[step.side] = moved
            shift_max = max(shift_max, abs(d))
        k_step += 1
    if len(steps) >= 2 and closing is not None:  # the closing step keeps its place beside the (moved) other foot
        other = steps[-2].pose
        c, sn = math.cos(other.yaw), math.sin(other.yaw)
        steps[-1] = Footstep(steps[-1].side, SolePose(other.x + c * closing[0] - sn * closing[1],
                                                      other.y + sn * closing[0] + c * closing[1],
                                                      other.yaw + closing[2]))  # fmt: skip
    return steps, shift_max


def turning_yaws(
    closure: TurningClosure, times: np.ndarray, phases: list[Phase], com_xy: np.ndarray, last_yaw: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The pelvis yaw of a turning walk per tick (m,): ``(yaw, offset)`` [rad].

    In each double support ``yaw`` is one that closes the legs with the pelvis where the CoM plan ``com_xy``
    (m, 2) puts it (of the two, the one leaving the hip_z joints the most range; where none closes, the yaw of
    the most reach; feet at the same yaw: their yaw) and ``offset`` is NaN. In each single support ``yaw`` is
    NaN and ``offset`` is the pelvis yaw's offset from the feet's mean yaw, a quintic rest-to-rest blend from
    the previous double support's last offset to the next one's first. ``last_yaw`` [rad]: the pelvis yaw
    before ``times`` (a replan's), which the first double support's choice continues."""
    k_of = np.searchsorted(np.array([p.t1 for p in phases]) + 1e-9, times, side="left")
    yaw = np.full(len(times), np.nan)
    offset = np.full(len(times), np.nan)
    for k, ph in enumerate(phases):
        idx = np.flatnonzero(k_of == k)
        if ph.kind != "double" or not len(idx):
            continue
        mean = closure.mean_yaw(ph.left, ph.right)
        parallel = abs(math.remainder(ph.left.yaw - ph.right.yaw, 2 * math.pi)) <= PARALLEL_TOL
        if parallel and closure.excess(ph.left, ph.right, 0.0) > -WIDE_TOL:  # at the zero-pose width
            yaw[idx] = mean
            continue
        u = _pelvis_forward(closure, ph, com_xy[idx])
        lo, hi = closure.roots_many(ph.left, ph.right, u)
        g = mean + closure.GRID
        best = g[np.argmax(closure.slack(ph.left, ph.right, u[:, None], g[None, :]), axis=1)]  # the most reach
        two = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
        branches = [np.where(two, lo, best).tolist(), np.where(two, hi, best).tolist()]
        margins = [min(closure.hip_margin(ph.left, ph.right, p) for p in b) for b in branches]
        choice = int(np.argmax(margins))
        done = np.flatnonzero(np.isfinite(yaw))
        last = yaw[done[-1]] if len(done) else last_yaw
        if last is not None:  # the one nearest the last yaw, if it leaves the hip_z joints some range
            near = int(np.argmin([abs(math.remainder(b[0] - last, 2 * math.pi)) for b in branches]))
            if margins[near] >= HIP_MARGIN or margins[near] >= margins[choice]:
                choice = near
        yaw[idx] = branches[choice]
    for k, ph in enumerate(phases):
        idx = np.flatnonzero(k_of == k)
        if ph.kind == "double" or not len(idx):
            continue
        ia, ib = np.flatnonzero(k_of == k - 1), np.flatnonzero(k_of == k + 1)
        prev, nxt = phases[k - 1], phases[k + 1]
        a = math.remainder(yaw[ia[-1]] - closure.mean_yaw(prev.left, prev.right), 2 * math.pi) if len(ia) else 0.0
        b = math.remainder(yaw[ib[0]] - closure.mean_yaw(nxt.left, nxt.right), 2 * math.pi) if len(ib) else 0.0
        s = np.clip((times[idx] - ph.t0) / ph.duration, 0.0, 1.0)
        offset[idx] = a + s**3 * (10 - 15 * s + 6 * s * s) * (b - a)
    return yaw, offset


def _rz_many(yaw: np.ndarray) -> np.ndarray:
    """Rotations about z (m, 3, 3) by ``yaw`` (m,) [rad]."""
    R = np.zeros((len(yaw), 3, 3))
    R[:, 0, 0] = R[:, 1, 1] = np.cos(yaw)
    R[:, 1, 0] = np.sin(yaw)
    R[:, 0, 1] = -R[:, 1, 0]
    R[:, 2, 2] = 1.0
    return R


def _mean_yaw(a: float, b: float) -> float:
    return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


def nominal_posture(robot: RobotModel, knee: float) -> np.ndarray:
    """Joint reference [rad] in the model's joint order: knees flexed by ``knee``, soles flat, torso up."""
    names = robot.model.names[2:]
    out = np.zeros(len(names))
    for i, n in enumerate(names):
        if n.endswith("knee_y"):
            out[i] = knee
        elif n.endswith("hip_y") or n.endswith("ankle_y"):
            out[i] = -knee / 2
    return out


def knee_for_rise(knee: float, rise: float, leg: float) -> float:
    """The knee flexion [rad] that lengthens a leg of thigh + shin ``leg`` [m], flexed by ``knee`` with the hip
    and the ankle at ``-knee / 2`` (thigh and shin equally inclined), by ``rise`` [m] vertically (0 if straight
    is not enough): ``leg cos(knee' / 2) = leg cos(knee / 2) + rise``."""
    return 2.0 * math.acos(min(1.0, max(-1.0, math.cos(knee / 2) + rise / leg)))


def multibody_zmp(robot: RobotModel, q: np.ndarray, dt: float) -> np.ndarray:
    """ZMP on z = 0 [m] (m, 2) from the centroidal momentum rate of sampled configurations ``q`` (m, nq).

    Velocities and accelerations are central differences on the configuration manifold (rest assumed at
    both ends). ZMP = point where the horizontal moment of the total contact wrench vanishes.
    """
    model, data = robot.model, robot.model.createData()
    m = len(q)
    v = np.zeros((m, model.nv))
    for k in range(1, m - 1):
        v[k] = pin.difference(model, q[k - 1], q[k + 1]) / (2 * dt)
    a = np.zeros((m, model.nv))
    for k in range(1, m - 1):
        a[k] = (v[k + 1] - v[k - 1]) / (2 * dt)
    mass = sum(i.mass for i in model.inertias)
    out = np.empty((m, 2))
    for k in range(m):
        pin.computeCentroidalMomentumTimeVariation(model, data, q[k], v[k], a[k])
        c = data.com[0]
        dh = data.dhg  # rate of the centroidal momentum about the CoM (linear, angular)
        f = dh.linear + mass * np.array([0.0, 0.0, GRAVITY])  # total contact force
        n = dh.angular  # total contact moment about the CoM
        # Moment about p = (px, py, 0): n + (c - p) x f; its x, y components vanish at the ZMP.
        out[k, 0] = c[0] - (c[2] * f[0] + n[1]) / f[2]
        out[k, 1] = c[1] - (c[2] * f[1] - n[0]) / f[2]
    return out


STEPPERS = ("qp", "placo")  # the whole-body tracker: the project's QP IK, or Placo's solver (placo_walk)


class WalkGenerator:
    """Generates walks on one model; the swing optimiser and the tracker are built once and re-used.

    ``stepper``: the whole-body tracker per control tick, "qp" (:class:`WholeBodyTracker`) or "placo"
    (:class:`poppy_ctrl.walking.placo_walk.PlacoTracker`, the same tasks on Placo's solver).
    """

    def __init__(self, model: str = "paper", stepper: str = "qp"):
        if model not in P.MODELS:
            raise InvalidInput(f'model "{model}" is not one of {list(P.MODELS)}')
        if stepper not in STEPPERS:
            raise UnknownName("stepper", stepper, STEPPERS)
        if stepper == "placo":
            from poppy_ctrl.walking.placo_tracker import PlacoTracker  # Placo loaded only when asked for

            self.tracker_class = PlacoTracker
        else:
            self.tracker_class = WholeBodyTracker
        self.model = model
        self.stepper = stepper
        self.robot = RobotModel.default("lumped", floating=True, model=model)
        self.geometry = P.GEOMETRIES[model]
        self.swing = WorldSwingOptimizer()

    def stance_com_height(self, knee: float) -> float:
        """The CoM height [m] of the nominal posture with knee flexion ``knee`` [rad], soles on the ground."""
        robot = self.robot
        q = robot.neutral()
        q[7:] = nominal_posture(robot, knee)
        q[2] -= float(robot.frame_placement(q, "l_sole").translation[2])
        return float(pin.centerOfMass(robot.model, robot.model.createData(), q)[2])

    def knee_for_height(self, z: float) -> float:
        """The nominal knee flexion [rad] whose stance has its CoM at ``z`` [m] (bisection on
        :meth:`stance_com_height`, which falls as the knees bend). Raises :class:`InvalidInput` outside
        ``KNEE_RANGE``'s heights."""
        lo, hi = KNEE_RANGE
        z_hi, z_lo = self.stance_com_height(lo), self.stance_com_height(hi)
        if not z_lo <= z <= z_hi:
            raise InvalidInput(
                f"com_height = {z:.3f} m: the {self.model} model's stance reaches {z_lo:.3f}-{z_hi:.3f} m "
                f"(knees {math.degrees(lo):.0f}-{math.degrees(hi):.0f} deg)"
            )
        for _ in range(60):
            mid = (lo + hi) / 2
            if self.stance_com_height(mid) > z:
                lo = mid
            else:
                hi = mid
        return (lo + hi) / 2

    @staticmethod
    def _targets(times: np.ndarray, phases: list[Phase], paths: dict[int, FootPath], com=None) -> list[TickTargets]:
        """The tick targets at ``times`` (m,): soles (the stance ones on the ground, a swinging one on its path),
        contacts, the pelvis turning with the feet's mean yaw, and ``com`` (the same for every tick)."""
        times = np.asarray(times, dtype=float)
        m = len(times)
        T = {"left": np.empty((m, 4, 4)), "right": np.empty((m, 4, 4))}
        yaws = {"left": np.empty(m), "right": np.empty(m)}
        contact = {"left": np.ones(m, dtype=bool), "right": np.ones(m, dtype=bool)}
        k_of = np.searchsorted(np.array([p.t1 for p in phases]) + 1e-9, times, side="left")  # first t <= t1
        for k in np.unique(k_of):
            ph, idx = phases[k], np.flatnonzero(k_of == k)
            for side, pose in (("left", ph.left), ("right", ph.right)):
                T[side][idx] = pose.homogeneous()
                yaws[side][idx] = pose.yaw
            if ph.kind != "double":
                side = ph.swing_side
                (x, y, zs, yaw) = paths[k].at(times[idx] - ph.t0)[0].T
                c, sn = np.cos(yaw), np.sin(yaw)
                Ts = T[side][idx]
                Ts[:, :2, :2] = np.stack([np.stack([c, -sn], -1), np.stack([sn, c], -1)], -2)
                Ts[:, :3, 3] = np.stack([x, y, zs], -1)
                T[side][idx] = Ts
                yaws[side][idx] = yaw
                contact[side][idx] = False
        mean = np.arctan2(np.sin(yaws["left"]) + np.sin(yaws["right"]), np.cos(yaws["left"]) + np.cos(yaws["right"]))
        pelvis = _rz_many(mean)
        return [
            TickTargets(T["left"][i], T["right"][i], (bool(contact["left"][i]), bool(contact["right"][i])), com,
                        pelvis[i])
            for i in range(m)
        ]  # fmt: skip

    def _fit_turns(self, spec: WalkSpec, phases, closure: TurningClosure, z: float, mid: np.ndarray):
        """The spec and phases with the turning double supports' footsteps fitted (:func:`fit_turning_steps`)
        to the CoM plan, re-planned after each fit until no step moves more than ``TURN_FIT_TOL``."""
        g = self.geometry
        height = height_profile(phases, z, spec.com_single_rise, spec.com_rise_time)
        steps = list(spec.steps)

        def times_of(ph):
            return np.arange(math.ceil(ph.t0 * spec.rate - 1e-9), math.floor(ph.t1 * spec.rate + 1e-9) + 1) / spec.rate

        for _ in range(TURN_FIT_ROUNDS):
            end = phases[-1]
            c_end = np.array([(end.left.x + end.right.x) / 2, (end.left.y + end.right.y) / 2])
            plan = plan_com(phases, height, g.foot_length, g.foot_width, spec.zmp_margin, mid, c_end,
                            zmp_inward=spec.zmp_inward)  # fmt: skip
            steps, shift = fit_turning_steps(closure, phases, steps, lambda t, p=plan: p.com(t)[:, :2], times_of)
            phases = support_sequence(spec.left, spec.right, steps, spec.timing)
            if shift <= TURN_FIT_TOL:
                break
        return dataclasses.replace(spec, steps=tuple(steps)), phases

    @staticmethod
    def _turning_ticks(
        ticks, times, phases, closure: TurningClosure, plan: ComPlan, last_yaw: float | None = None
    ) -> list[TickTargets]:
        """The ticks with the pelvis yaw of :func:`turning_yaws` (the closing yaw in each double support)."""
        com_xy = plan.com(times)[:, :2]
        yaw, offset = turning_yaws(closure, times, phases, com_xy, last_yaw)
        out = []
        for i, tk in enumerate(ticks):
            if np.isfinite(yaw[i]):
                out.append(dataclasses.replace(tk, pelvis_rotation=rz(float(yaw[i]))))
                continue
            R = rz(float(offset[i])) @ tk.pelvis_rotation
            psi = math.atan2(R[1, 0], R[0, 0])
            # The swing sole moved along its own y axis to where the legs close under this pelvis yaw (the
            # stance leg places the pelvis; at lift-off and touchdown the move is 0: the double supports'
            # yaws close the legs there).
            i_sw = 0 if not tk.contact[0] else 1
            soles = [tk.left_sole, tk.right_sole]
            st, sw = soles[1 - i_sw], soles[i_sw]
            mean = math.atan2(R[1, 0], R[0, 0]) - float(offset[i])
            h = np.array([math.cos(mean), math.sin(mean)])
            u = float((com_xy[i] - rz(mean)[:2, :2] @ closure.com_offset) @ h)
            d = closure.swing_shift(st, sw, 1 - i_sw, u, psi)
            T = sw.copy()
            T[:2, 3] += d * T[:2, 1]
            out.append(dataclasses.replace(tk, pelvis_rotation=R, **{("left_sole", "right_sole")[i_sw]: T}))
        return out

    def generate(self, spec: WalkSpec) -> GeneratedWalk:
        t_start = time.perf_counter()
        robot, g = self.robot, self.geometry
        dt = 1.0 / spec.rate
        phases = support_sequence(spec.left, spec.right, list(spec.steps), spec.timing)
        knee = spec.knee if spec.com_height is None else self.knee_for_height(float(spec.com_height))
        posture = nominal_posture(robot, knee)
        tracker = self.tracker_class(robot, dt, posture, TrackerWeights())
        # Start pose: the nominal posture, pelvis above the feet's middle, settled onto the start soles.
        q0 = robot.neutral()
        q0[7:] = posture
        mid = np.array([(spec.left.x + spec.right.x) / 2, (spec.left.y + spec.right.y) / 2])
        q0[:2] = mid
        q0[3:7] = pin.Quaternion(rz(_mean_yaw(spec.left.yaw, spec.right.yaw))).coeffs()
        q0[2] = -float(robot.frame_placement(q0, "l_sole").translation[2]) + q0[2]
        com0 = pin.centerOfMass(robot.model, robot.model.createData(), q0)
        z = float(com0[2]) if spec.com_height is None else float(spec.com_height)
        solver = ClosureSolver(robot, posture)
        closure = TurningClosure(solver) if _turning(phases) else None
        if closure is not None and spec.fit_turns:
            spec, phases = self._fit_turns(spec, phases, closure, z, mid)
        # Side steps: the pelvis yaw that closes every double support narrower than the zero-pose width
        # (None for every other walk: the pelvis keeps the feet's mean yaw). Turning walks: turning_yaws.
        yaw_offsets = None if closure is not None else pelvis_yaw_offsets(solver, phases, SIDE_STEP_YAW_SIGN)
        start_targets = self._targets(np.zeros(1), phases, {}, np.array([*mid, z]))[0]
        if yaw_offsets is not None:
            start_targets = dataclasses.replace(
                start_targets, pelvis_rotation=rz(offset_at(0.0, phases, yaw_offsets)) @ start_targets.pelvis_rotation
            )
        q0 = tracker.settle(q0, start_targets)
        end = phases[-1]
        c_end = np.array([(end.left.x + end.right.x) / 2, (end.left.y + end.right.y) / 2])
        height = height_profile(phases, z, spec.com_single_rise, spec.com_rise_time)
        # The posture reference follows the height: knees straighter as the CoM rises (else the weak posture
        # task holds the CoM below its profile).
        postures = None
        if not height.is_constant:
            rise = spec.com_single_rise
            straight = nominal_posture(robot, knee_for_rise(knee, rise, g.thigh_length + g.shin_length))
            zt = height.at(np.arange(math.floor(phases[-1].t1 * spec.rate + 1e-9) + 1) / spec.rate)[0]
            postures = posture + ((zt - z) / rise)[:, None] * (straight - posture)
        t_plan = time.perf_counter()
        paths = {}
        for k, ph in enumerate(phases):
            if ph.kind != "double":
                side = ph.swing_side
                a = ph.left if side == "left" else ph.right
                b = ph.swing_to
                paths[k] = self.swing.plan(
                    (a.x, a.y, a.yaw), (b.x, b.y, b.yaw), ph.duration, spec.clearance + CLEARANCE_MARGIN
                )
        t_swing = time.perf_counter()
        n = math.floor(phases[-1].t1 * spec.rate + 1e-9) + 1
        times = np.arange(n) * dt
        offset = None

        def plan_args(offset):
            return plan_com(
                phases, height, g.foot_length, g.foot_width, spec.zmp_margin, mid, c_end,
                zmp_offset=offset, zmp_inward=spec.zmp_inward,
            )  # fmt: skip

        # The tick targets but the CoM (and posture), the same in every pass: computed once.
        ticks = self._targets(times, phases, paths)
        if yaw_offsets is not None:
            ticks = [
                dataclasses.replace(
                    tk, pelvis_rotation=rz(offset_at(float(t), phases, yaw_offsets)) @ tk.pelvis_rotation
                )
                for t, tk in zip(times, ticks, strict=True)
            ]
        if closure is not None:
            ticks = self._turning_ticks(ticks, times, phases, closure, plan_args(None))
        for _pass in range(spec.correction_passes + 1):
            plan = plan_args(offset)
            com = plan.com(times)
            qs = tracker.track(q0, [
                TickTargets(tk.left_sole, tk.right_sole, tk.contact, com[i], tk.pelvis_rotation,
                            None if postures is None else postures[i])
                for i, tk in enumerate(ticks)
            ])  # fmt: skip
            if _pass < spec.correction_passes:
                mb = multibody_zmp(robot, qs, dt)
                diff = mb - plan.zmp(times)

                def offset(tk, diff=diff, prev=offset):
                    base = 0.0 if prev is None else prev(tk)
                    return base + np.column_stack([np.interp(tk, times, diff[:, i]) for i in range(2)])

        zmp = plan.zmp(times) + (0.0 if offset is None else offset(times))
        kinds = []
        for t in times:
            cands = [p for p in phases if p.t0 - 1e-9 <= t <= p.t1 + 1e-9]
            single = [p for p in cands if p.kind != "double" and p.t0 + 1e-9 < t < p.t1 - 1e-9]
            kinds.append(single[0].kind if single else "double")
        t_end = time.perf_counter()
        return GeneratedWalk(
            robot, spec, times, np.array(kinds), qs, zmp, com, phases,
            {"setup": t_plan - t_start, "swing": t_swing - t_plan, "track": t_end - t_swing, "total": t_end - t_start},
        )  # fmt: skip


__all__ = ["STEPPERS", "ComPlan", "GeneratedWalk", "HeightProfile", "WalkGenerator", "WalkSpec", "multibody_zmp"]
