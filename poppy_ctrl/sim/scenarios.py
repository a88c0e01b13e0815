"""Synthetic walk-format trajectories for the simulator's tests and benchmark (walks do not exist yet).

Each is a double-support motion of the lumped floating model, kinematically consistent: the soles stay flat
and fixed on the floor, the pelvis pose follows from the joint angles by forward kinematics (of the MuJoCo
model generated from the project's URDF, the same kinematics as the URDF), the planned CoM is the model's,
and the planned ZMP is the CoM's ground projection (quasi-static plan).

- ``stand``: pypot's ``stand_position`` (every joint at 0: straight knees), nothing moves. With the firmware's
  default P gain the simulated robot does not hold a bent-knee stance (3 deg of knee flexion collapses in ~3 s,
  see ``README.md``), so the standing scenario is the robot's own standing pose.
- ``squat``: a slow squat (15 deg of hip flexion) and back up, from the standing pose.
- ``lean``: the whole body pitched forward about the ankles until the CoM is far in front of the soles
  (infeasible: the ankles cannot hold it, the robot falls).

Angles: the flexion ``theta`` puts hip_y = -theta (thigh forward), knee_y = 2 theta, ankle_y = -theta, which
keeps the foot parallel to the pelvis (the pitch angles sum to zero).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.sim.model import ROOT_JOINT, SOLE_FRAMES, SimModel
from poppy_ctrl.sim.walk_csv import PlannedWalk

SCENARIOS = ("stand", "squat", "lean")
RATE = 50.0  # [Hz] pypot's control loop: one row every 20 ms
STAND_FLEXION = 0.0  # pypot's stand_position: all joints at 0
SQUAT_FLEXION = math.radians(15.0)
LEAN_PITCH = math.radians(25.0)  # ankle-pitch lean: CoM ~0.18 m in front of the ankles


def _smooth(s: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero slope at both ends (cosine ramp), s in [0, 1]."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(s, 0.0, 1.0))


def _pitch_quat_xyzw(angle: float) -> np.ndarray:
    return np.array([0.0, math.sin(angle / 2), 0.0, math.cos(angle / 2)])


def _profiles(name: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flexion theta(t) and pelvis pitch(t) [rad] of a scenario."""
    T = t[-1] if len(t) > 1 else 1.0
    if name == "stand":
        return np.full_like(t, STAND_FLEXION), np.zeros_like(t)
    if name == "squat":  # down in the first half, up in the second
        s = np.where(t < T / 2, t / (T / 2), (T - t) / (T / 2))
        return STAND_FLEXION + (SQUAT_FLEXION - STAND_FLEXION) * _smooth(s), np.zeros_like(t)
    if name == "lean":  # stand for 0.5 s, lean over 1 s, hold
        return np.full_like(t, STAND_FLEXION), LEAN_PITCH * _smooth((t - 0.5) / 1.0)
    raise UnknownName("scenario", name, SCENARIOS)


def synthesize(sm: SimModel, name: str, duration: float = 5.0, rate: float = RATE) -> PlannedWalk:
    """The walk-format trajectory of scenario ``name`` for model ``sm``, ``duration`` [s] at ``rate`` [Hz]."""
    from poppy_ctrl import arguments as arg

    arg.instance("sm", sm, SimModel, "a SimModel (poppy_ctrl.sim.model.default_model(...))")
    arg.one_of("scenario", name, SCENARIOS)
    arg.positive("duration", duration, "s")
    arg.positive("rate", rate, "Hz")
    m = sm.model
    d = mujoco.MjData(m)
    t = np.arange(round(duration * rate) + 1) / rate
    flex, pitch = _profiles(name, t)
    names = sm.joint_names
    qadr = np.array([sm.qpos_index(j) for j in names])
    root = sm.qpos_index(ROOT_JOINT)
    sites = sm.sole_sites
    n = len(t)
    q = np.zeros((n, len(names)))
    base = np.zeros((n, 7))
    com = np.zeros((n, 3))
    soles = np.zeros((n, 2, 3))
    soles_world = None
    for k in range(n):
        for i, j in enumerate(names):
            suffix = j[2:] if j[:2] in ("l_", "r_") else j
            q[k, i] = {"hip_y": -flex[k], "knee_y": 2 * flex[k], "ankle_y": -flex[k] - pitch[k]}.get(suffix, 0.0)
        quat = _pitch_quat_xyzw(pitch[k])
        d.qpos[:] = 0.0
        d.qpos[root : root + 3] = 0.0
        d.qpos[root + 3 : root + 7] = [quat[3], quat[0], quat[1], quat[2]]
        d.qpos[qadr] = q[k]
        mujoco.mj_kinematics(m, d)
        rel = np.array([d.site_xpos[s] for s in sites])  # soles with the pelvis at the origin
        if soles_world is None:  # first row: soles on the floor, centred under the pelvis
            mid = rel.mean(axis=0)
            soles_world = rel - np.array([mid[0], mid[1], mid[2]])
        shift = soles_world[0] - rel[0]  # keep the left sole fixed (the right one follows by symmetry)
        base[k, :3] = shift
        base[k, 3:] = quat
        d.qpos[root : root + 3] = shift
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        com[k] = d.subtree_com[sm.root_body]
        soles[k] = [d.site_xpos[s] for s in sites]
    return PlannedWalk(
        t=t,
        phase=["double"] * n,
        base=base,
        joint_names=list(names),
        q=q,
        com=com,
        zmp=com[:, :2].copy(),
        soles=soles,
    )


__all__ = ["SCENARIOS", "SOLE_FRAMES", "synthesize"]
