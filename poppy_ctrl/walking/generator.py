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
from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, offset_at, pelvis_yaw_offsets
from poppy_ctrl.walking.tracker import TickTargets, TrackerWeights, WholeBodyTracker

# Side steps: the pelvis yaws to the left (+) in the narrow double supports; the linkage closes as well with
# the mirror image (-), the hip_z ranges being symmetric (pelvis_yaw.py).
SIDE_STEP_YAW_SIGN = 1.0
CLEARANCE_MARGIN = 1e-3  # [m] the swing path clears the requested height by this much (tracking error)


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

    def generate(self, spec: WalkSpec) -> GeneratedWalk:
        t_start = time.perf_counter()
        robot, g = self.robot, self.geometry
        dt = 1.0 / spec.rate
        phases = support_sequence(spec.left, spec.right, list(spec.steps), spec.timing)
        posture = nominal_posture(robot, spec.knee)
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
        # Side steps: the pelvis yaw that closes every double support narrower than the zero-pose width
        # (None for every other walk: the pelvis keeps the feet's mean yaw).
        yaw_offsets = pelvis_yaw_offsets(ClosureSolver(robot, posture), phases, SIDE_STEP_YAW_SIGN)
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
            straight = nominal_posture(robot, knee_for_rise(spec.knee, rise, g.thigh_length + g.shin_length))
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
        # The tick targets but the CoM (and posture), the same in every pass: computed once.
        ticks = self._targets(times, phases, paths)
        if yaw_offsets is not None:
            ticks = [
                dataclasses.replace(
                    tk, pelvis_rotation=rz(offset_at(float(t), phases, yaw_offsets)) @ tk.pelvis_rotation
                )
                for t, tk in zip(times, ticks, strict=True)
            ]
        for _pass in range(spec.correction_passes + 1):
            plan = plan_com(
                phases, height, g.foot_length, g.foot_width, spec.zmp_margin, mid, c_end,
                zmp_offset=offset, zmp_inward=spec.zmp_inward,
            )  # fmt: skip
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
