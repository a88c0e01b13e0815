"""What ``poppy-ctrl play`` plays, read into a :class:`~poppy_ctrl.robot_io.player.Motion`: a walk CSV or a pypot
Move (with its ``.start.json`` when it is beside it), every frame checked against the real robot's range.

- A **walk CSV** (``poppy-ctrl walk``) is read and validated by the project's reader for the floating lumped model
  of ``model``; its phases and planned pelvis poses go into the log.
- A **Move** (pypot's ``{"framerate": F, "positions": {"<t>": {motor: [deg, deg/s]}}}``) is read as pypot reads it
  (degrees, string time keys; the speeds are ignored, as pypot ignores them). Its ``.start.json``
  (:func:`poppy_ctrl.robot_io.pypot_move.companion_path`) gives the start tolerance, the lead-in speed and the
  recommended gains.

A frame outside a joint's allowed range (the real robot's, intersected with the model's limits) is refused with
:class:`~poppy_ctrl.exceptions.UnsafeMove`: pypot does not clamp goals, so nothing out of range may be sent.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName, UnsafeMove
from poppy_ctrl.io import read_text
from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.robot_io.player import LEAD_IN_SPEED, START_TOLERANCE, Motion
from poppy_ctrl.robot_io.pypot_move import (
    GOTO_SPEED_DPS,
    ROBOT_JOINTS,
    START_TOLERANCE_DEG,
    allowed_range_deg,
    companion_path,
)

RANGE_TOL_DEG = 1e-6  # [deg] a frame this close outside a bound is on it (the writer's round-off)


def read_start_info(move_path: str | Path) -> dict | None:
    """The ``.start.json`` beside a Move, or None when there is none."""
    start = companion_path(move_path)
    if not start.is_file():
        return None
    try:
        info = json.loads(read_text(start, "Move start file"))
    except json.JSONDecodeError as e:
        raise InvalidInput(f'Move start file "{start}" is not JSON: {e}') from None
    if not isinstance(info, dict):
        raise InvalidInput(f'Move start file "{start}" must hold a JSON object')
    return info


def gains_from_start_info(info: dict | None, joints) -> dict[str, MotorGains] | None:
    """The ``recommended_gains`` of a ``.start.json`` (one entry for every motor), or None."""
    rec = None if info is None else info.get("recommended_gains")
    if rec is None:
        return None
    try:
        g = MotorGains(p=rec["p"], i=rec.get("i", 0), d=rec.get("d", 0), torque_limit=rec.get("torque_limit", 1.0))
    except (KeyError, TypeError, AttributeError):
        raise InvalidInput(f"recommended_gains {rec!r} must be an object with p, i, d, torque_limit") from None
    return dict.fromkeys(joints, g)


def read_move(path: str | Path, model: str = "paper") -> Motion:
    """A pypot Move file as a :class:`Motion` (see the module docstring)."""
    path = Path(path)
    try:
        data = json.loads(read_text(path, "Move file"))
    except json.JSONDecodeError as e:
        raise InvalidInput(f'Move file "{path}" is not JSON: {e}') from None
    positions = data.get("positions") if isinstance(data, dict) else None
    if not isinstance(positions, dict) or not positions:
        raise InvalidInput(f'Move file "{path}" has no "positions" (pypot\'s {{"framerate", "positions"}} format)')
    try:
        keys = sorted(positions, key=float)
        t = np.array([float(k) for k in keys])
        joints = tuple(positions[keys[0]])
        q = np.array([[float(positions[k][j][0]) for j in joints] for k in keys])
    except (ValueError, TypeError, KeyError, IndexError):
        raise InvalidInput(
            f'Move file "{path}": every key must be a time and every frame [deg, deg/s] per motor'
        ) from None
    if not np.isfinite(q).all() or not np.isfinite(t).all():
        raise InvalidInput(f'Move file "{path}" contains NaN or inf')
    for j in joints:
        if j not in ROBOT_JOINTS:
            raise UnknownName("robot joint", j, ROBOT_JOINTS)
    _check_range(path, joints, t, q, model)
    info = read_start_info(path)
    tol = START_TOLERANCE if info is None else math.radians(float(info.get("start_tolerance_deg", START_TOLERANCE_DEG)))
    return Motion(
        t=t - t[0],
        joint_names=joints,
        q=np.radians(q),
        gains=gains_from_start_info(info, joints),
        start_tolerance=tol,
        lead_in_speed=LEAD_IN_SPEED
        if info is None
        else math.radians(float(info.get("goto_speed_dps", GOTO_SPEED_DPS))),
        source=str(path),
    )


def read_walk_motion(path: str | Path, model: str = "paper", units: str = "rad"):
    """A walk CSV as a :class:`Motion` and the :class:`~poppy_ctrl.walking.trajectory.WalkTrajectory` itself."""
    from poppy_ctrl.kinematics.robot import RobotModel
    from poppy_ctrl.walking.trajectory import WalkTrajectory

    robot = RobotModel.default("lumped", floating=True, model=model)
    walk = WalkTrajectory.read_csv(path, robot, units)
    joints = tuple(walk.joint_names)
    q = np.asarray(walk.q)[:, 7:]
    t = np.asarray(walk.t, float)
    _check_range(Path(path), joints, t - t[0], np.degrees(q), model)
    motion = Motion(
        t=t - t[0], joint_names=joints, q=q, phase=tuple(walk.phase), base=np.asarray(walk.q)[:, :7], source=str(path)
    )
    return motion, walk


def _check_range(path: Path, joints, t: np.ndarray, q_deg: np.ndarray, model: str) -> None:
    from poppy_ctrl.kinematics.robot import RobotModel

    robot = RobotModel.default("lumped", floating=True, model=model)
    for k, j in enumerate(joints):
        lo, hi = allowed_range_deg(robot, j) if robot.model.existJointName(j) else P.real_range_deg(j)
        bad = np.flatnonzero((q_deg[:, k] < lo - RANGE_TOL_DEG) | (q_deg[:, k] > hi + RANGE_TOL_DEG))
        if bad.size:
            i = int(bad[0])
            raise UnsafeMove(
                f"{path}: {j} = {q_deg[i, k]:.3f} deg at t = {t[i]:.3f} s is outside its allowed range "
                f"[{lo:g}, {hi:g}] deg (the {model} model's limits and the real robot's range); nothing is played",
                j,
                float(t[i]),
                float(q_deg[i, k]),
                (lo, hi),
            )
