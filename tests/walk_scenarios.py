"""Synthetic walks for the walk checker's tests and benchmark, built by whole-body IK on the samples.

Each scenario is a :class:`~poppy_ctrl.walking.WalkTrajectory` sampled at 50 Hz whose configurations are
solved (Gauss-Newton, minimum-norm steps from the previous sample, so the motion is smooth) for world
targets: sole poses, CoM position. Knobs let a test break exactly one requirement. Nothing here is shared
with the checker: the checker sees only the samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.walking import WalkTrajectory

RATE = 50.0  # [Hz]
IK_TOL = 1e-11  # residual [m, rad] the IK must reach, else the scenario is not what it claims
CROUCH = math.radians(15.0)  # [rad] thigh angle of the standing pose (knee = 2x)


MODELS = ("paper", "real")


@lru_cache(maxsize=2)
def robot(model: str = "paper") -> RobotModel:
    """The floating lumped model (legs + the upper body on the torso roll joint ``abs_x``)."""
    return RobotModel.default("lumped", floating=True, model=model)


def joint_range(r: RobotModel, joint: str) -> tuple[float, float]:
    """(lower, upper) [rad] of a joint of the model."""
    j = 7 + list(r.model.names[2:]).index(joint)
    return float(r.model.lowerPositionLimit[j]), float(r.model.upperPositionLimit[j])


def crouch(r: RobotModel, angle: float = CROUCH) -> np.ndarray:
    """Both legs bent (hip_y = -a, knee = 2a, ankle = -a), soles flat on z = 0."""
    names = list(r.model.names[2:])
    q = r.neutral()
    for side in "lr":
        q[7 + names.index(f"{side}_hip_y")] = -angle
        q[7 + names.index(f"{side}_knee_y")] = 2 * angle
        q[7 + names.index(f"{side}_ankle_y")] = -angle
    pin.framesForwardKinematics(r.model, r.data, q)
    q[2] -= min(r.data.oMf[r.model.getFrameId(f)].translation[2] for f in ("l_sole", "r_sole"))
    return q


@dataclass
class Task:
    """A target: ``frame`` pose rows (``rows`` of the LOCAL 6-D error) or the CoM (``frame=None``, world axes)."""

    frame: str | None
    target: pin.SE3 | np.ndarray
    rows: tuple[int, ...] | None = None  # default: all (6 for a frame, 3 for the CoM)


def solve(r: RobotModel, q: np.ndarray, tasks: list[Task], iters: int = 60) -> np.ndarray:
    """Gauss-Newton on the stacked task errors; minimum-norm steps (lstsq) keep the other DOF still."""
    model, data = r.model, r.data
    q = q.copy()
    for _ in range(iters):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        errs, jacs = [], []
        for task in tasks:
            rows = list(task.rows) if task.rows is not None else list(range(3 if task.frame is None else 6))
            if task.frame is None:
                c = pin.centerOfMass(model, data, q)
                Jc = pin.jacobianCenterOfMass(model, data, q)
                errs.append((task.target - c)[rows])
                jacs.append(Jc[rows])
            else:
                fid = model.getFrameId(task.frame)
                M = data.oMf[fid]
                errs.append(pin.log6(M.actInv(task.target)).vector[rows])
                jacs.append(pin.getFrameJacobian(model, data, fid, pin.LOCAL)[rows])
        e = np.concatenate(errs)
        if np.abs(e).max() < IK_TOL:
            return q
        dq = np.linalg.lstsq(np.vstack(jacs), e, rcond=1e-9)[0]
        q = pin.integrate(model, q, dq)
    raise AssertionError(f"scenario IK did not converge: residual {np.abs(e).max():.3g}")


def smoothstep(s: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero velocity and acceleration at both ends (quintic)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def hump(s: np.ndarray) -> np.ndarray:
    """0 -> 1 -> 0 with zero velocity and acceleration at both ends (two smoothsteps)."""
    s = np.clip(s, 0.0, 1.0)
    return smoothstep(np.minimum(2 * s, 2 - 2 * s))


def bump(s: np.ndarray) -> np.ndarray:
    """0 -> 1 -> 0 with zero velocity at both ends ((1 - cos 2 pi s) / 2)."""
    s = np.clip(s, 0.0, 1.0)
    return 0.5 * (1 - np.cos(2 * np.pi * s))


def walk(r: RobotModel, phase, q, clearance: float | None = None) -> WalkTrajectory:
    """A WalkTrajectory of configurations (m, nq) at RATE; the planned ZMP = the CoM ground projection."""
    q = np.asarray(q)
    com = np.array([pin.centerOfMass(r.model, r.data, qk) for qk in q])
    t = np.arange(len(q)) / RATE
    return WalkTrajectory(t, tuple(phase), q, tuple(r.model.names[2:]), zmp_plan=com[:, :2], clearance=clearance)


def standing(r: RobotModel, seconds: float = 1.0) -> WalkTrajectory:
    n = round(seconds * RATE) + 1
    return walk(r, ["double"] * n, np.tile(crouch(r), (n, 1)))


def sway(r: RobotModel, amplitude: float = 0.01, period: float = 2.0, cycles: int = 2) -> WalkTrajectory:
    """Double support, both soles fixed: the CoM moves forward/back (x) by ``amplitude`` sinusoidally."""
    q = crouch(r)
    feet = [Task(f, r.frame_placement(q, f)) for f in ("l_sole", "r_sole")]
    c0 = pin.centerOfMass(r.model, r.data, q).copy()
    t = np.arange(round(cycles * period * RATE) + 1) / RATE
    qs = []
    for tk in t:
        target = c0 + np.array([amplitude * math.sin(2 * math.pi * tk / period), 0, 0])
        q = solve(r, q, [*feet, Task(None, target)])
        qs.append(q)
    return walk(r, ["double"] * len(t), qs)


def one_leg(
    r: RobotModel,
    *,
    stance: str = "l_sole",
    swing_s: float = 2.0,
    tail_s: float = 0.4,
    lift: float = 0.02,
    hover: float = 0.0,
    touchdown_pitch: float = 0.0,
    stance_drift: float = 0.0,
    stance_yaw: float = 0.0,
    com_offset: tuple[float, float] = (0.0, 0.012),
    com_height: float | None = None,
    com_sway: tuple[float, float] = (0.0, 1.0),
    swing_yaw: tuple[float, float, float] = (0.0, 0.5, 0.0),
    clearance: float | None = 0.015,
    knee: float = math.radians(10.0),
) -> WalkTrajectory:
    """Single support on ``stance`` (CoM held over it) while the other sole lifts by ``lift`` and sets down,
    then ``tail_s`` of double support holding the last pose.

    Knobs: ``hover`` [m] (the swing sole ends above the ground), ``touchdown_pitch`` [rad] (it ends pitched,
    its lowest corner on the ground), ``stance_drift`` [m] (the stance sole slides along x), ``stance_yaw``
    [rad] (it turns), ``com_offset`` = (forward, inward) [m] (CoM target from the stance sole centre; inward =
    towards the swing foot, less hip roll torque than over the centre), ``com_height`` [m] (CoM height target,
    default the settled pose's), ``com_sway`` = (amplitude [m], period [s]) of a sagittal CoM excursion
    repeated during the single support (out and back each period, zero acceleration at the ends),
    ``swing_yaw`` = (angle [rad], duration [s], start [s]) of a swing hip_z excursion added after the IK (a
    bump: out and back), ``knee`` [rad] the starting crouch (thigh angle, :func:`crouch`).
    """
    swing = "r_sole" if stance == "l_sole" else "l_sole"
    kind = "left" if stance == "l_sole" else "right"
    q = crouch(r, knee)
    stance0 = r.frame_placement(q, stance)
    # Settle: CoM over the stance sole (lateral shift by pelvis roll), swing sole flat on the ground.
    inward = -1.0 if stance == "l_sole" else 1.0
    com_target = stance0.act(np.array([com_offset[0], inward * com_offset[1], 0.0]))
    level = Task("pelvis", pin.SE3.Identity(), rows=(3, 4, 5))  # pelvis level while settling: the torso rolls
    c = pin.centerOfMass(r.model, r.data, q)
    height = c[2] if com_height is None else com_height
    flat_swing = Task(swing, r.frame_placement(q, swing), rows=(2, 3, 4))
    for k in range(1, 21):  # in small steps: the IK follows a continuous path
        s = k / 20
        goal = np.array([*(c[:2] + s * (com_target[:2] - c[:2])), c[2] + s * (height - c[2])])
        com_rows = (0, 1) if com_height is None else (0, 1, 2)
        q = solve(r, q, [Task(stance, stance0), Task(None, goal, com_rows), flat_swing, level])
        flat_swing = Task(swing, pin.SE3(np.eye(3), r.frame_placement(q, swing).translation * [1, 1, 0]), (2, 3, 4))
    height = pin.centerOfMass(r.model, r.data, q)[2] if com_height is None else com_height
    swing0 = r.frame_placement(q, swing)
    swing0 = pin.SE3(np.eye(3), swing0.translation * [1, 1, 0])
    n_swing = round(swing_s * RATE)
    n_tail = round(tail_s * RATE)
    t = np.arange(n_swing + n_tail + 1) / RATE
    s = np.minimum(t / swing_s, 1.0)
    qs = []
    half_length = 0.0725
    for k, tk in enumerate(t):
        st = pin.SE3(pin.rpy.rpyToMatrix(0, 0, stance_yaw * smoothstep(s[k])), stance0.translation)
        st.translation = stance0.translation + np.array([stance_drift * smoothstep(s[k]), 0, 0])
        pitch = touchdown_pitch * smoothstep(s[k])
        z = lift * bump(s[k]) + hover * smoothstep(s[k]) + half_length * abs(math.sin(pitch))
        sw = pin.SE3(pin.rpy.rpyToMatrix(0, pitch, 0), swing0.translation + np.array([0, 0, z]))
        sway_x = com_sway[0] * hump(np.array(tk / com_sway[1] % 1.0)) if tk < swing_s else 0.0
        goal = np.array([com_target[0] + sway_x, com_target[1], height])
        q = solve(r, q, [Task(stance, st), Task(swing, sw), Task(None, goal)])
        qs.append(q)
    qs = np.array(qs)
    angle, duration, start = swing_yaw
    if angle:
        j = 7 + list(r.model.names[2:]).index(f"{swing[0]}_hip_z")
        qs[:, j] += angle * bump((t - start) / duration)
    phase = [kind] * (n_swing) + ["double"] * (n_tail + 1)
    return walk(r, phase, qs, clearance=clearance)
