"""A synthetic trajectory in the walk CSV format: the lumped robot marching on the spot (FK-consistent).

Until the project plans real walks, this is the viewer's walk-format sample (tests, export benchmark). The
pitch joints of each leg keep the sole parallel to the pelvis (hip_y = ankle_y = -knee_y / 2, so the sole
stays under the hip); in single support the swing knee bends further (``lift``) and that sole rises. The
pelvis pose follows from the support sole, which stays fixed on the ground (z = 0); the CoM and the soles
come from Pinocchio's FK, and the "planned ZMP" column is the CoM's ground projection (a quasi-static plan).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import write_csv
from poppy_ctrl.viewer.trajectory import WALK_BASE, default_robot

DOUBLE_TIME = 0.3  # [s] double support between steps
SINGLE_TIME = 0.5  # [s] single support (one sole lifted)
KNEE = math.radians(46.0)  # [rad] stance knee flexion (the project's crouched stance)
LIFT = math.radians(16.0)  # [rad] extra knee flexion of the swing leg at mid-step (~2 cm of lift)
SWAY = math.radians(3.0)  # [rad] stance knee oscillation (the pelvis bobs)


def _phase(t: float) -> tuple[str, float]:
    """("double" | "left" | "right", progress 0..1 within a single support) at time t [s]."""
    period = 2 * (DOUBLE_TIME + SINGLE_TIME)
    u = t % period
    for name, start in (("left", DOUBLE_TIME), ("right", 2 * DOUBLE_TIME + SINGLE_TIME)):
        if start <= u < start + SINGLE_TIME:
            return name, (u - start) / SINGLE_TIME
    return "double", 0.0


def marching_walk(duration: float = 10.0, rate: float = 50.0, model: str = "paper") -> tuple[list[str], list[list]]:
    """(header, rows) of a walk CSV (see WALK_CSV format): ``duration`` [s] sampled at ``rate`` [Hz]."""
    if not (duration > 0 and rate > 0 and math.isfinite(duration) and math.isfinite(rate)):
        raise InvalidInput(f"duration {duration!r} s and rate {rate!r} Hz must be positive and finite")
    robot = default_robot("lumped", True, model)
    m, d = robot.model, robot.model.createData()
    joints = [n for n in robot.joint_names if m.joints[m.getJointId(n)].nq == 1]
    need = [f"{s}_{j}" for s in "lr" for j in ("hip_y", "knee_y", "ankle_y")]
    if not set(need) <= set(joints):
        raise InvalidInput(f"the {model} lumped model lacks the pitch joints {sorted(set(need) - set(joints))}")
    fid = {s: robot.frame_id(f"{s}_sole") for s in "lr"}
    anchor = {}  # world placement of each sole while it supports
    header = ["t", "phase", *WALK_BASE, *joints, "com_x", "com_y", "com_z", "zmp_x", "zmp_y"]
    header += [f"{s}_sole_{a}" for s in "lr" for a in "xyz"]
    rows = []
    for k in range(math.floor(duration * rate + 1e-9) + 1):
        t = k / rate
        phase, u = _phase(t)
        knee = {s: KNEE + SWAY * math.sin(2 * math.pi * t / (DOUBLE_TIME + SINGLE_TIME)) for s in "lr"}
        swing = {"left": "r", "right": "l"}.get(phase)
        if swing:
            knee[swing] += LIFT * math.sin(math.pi * u)
        q = robot.neutral()
        q[:7] = [0, 0, 0, 0, 0, 0, 1]
        for s in "lr":
            for j, v in (("hip_y", -knee[s] / 2), ("knee_y", knee[s]), ("ankle_y", -knee[s] / 2)):
                q[m.joints[m.getJointId(f"{s}_{j}")].idx_q] = v
        pin.framesForwardKinematics(m, d, q)
        support = "l" if phase in ("double", "left") else "r"
        pMs = d.oMf[fid[support]].copy()  # support sole in the pelvis frame
        if not anchor:
            for s in "lr":  # both soles start on the ground, below their hips
                p = d.oMf[fid[s]].copy()
                anchor[s] = pin.SE3(np.eye(3), np.array([p.translation[0], p.translation[1], 0.0]))
        wMp = anchor[support] * pMs.inverse()  # pelvis in the world: the support sole stays put
        q[:7] = pin.SE3ToXYZQUAT(wMp)
        pin.framesForwardKinematics(m, d, q)
        com = pin.centerOfMass(m, d, q)
        soles = {s: d.oMf[fid[s]].translation.copy() for s in "lr"}
        if phase == "double":
            for s in "lr":
                anchor[s] = pin.SE3(d.oMf[fid[s]].rotation.copy(), soles[s].copy())
        angles = [q[m.joints[m.getJointId(n)].idx_q] for n in joints]
        rows.append([t, phase, *map(float, q[:7]), *map(float, angles), *map(float, com), float(com[0]),
                     float(com[1]), *map(float, soles["l"]), *map(float, soles["r"])])  # fmt: skip
    return header, rows


def write_marching_walk(path: str | Path, duration: float = 10.0, rate: float = 50.0, model: str = "paper") -> None:
    """Write :func:`marching_walk` as a walk CSV (atomically)."""
    header, rows = marching_walk(duration, rate, model)
    write_csv(path, header, rows)
