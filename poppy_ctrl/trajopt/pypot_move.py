"""A swing as a pypot Move: both legs at every frame, written by :mod:`poppy_ctrl.robot_io.pypot_move`.

The swing leg follows the trajectory, sampled at the Move's frames from 0 to the first multiple of
``1 / framerate`` at or after its end (past the end the final pose is held at zero speed, so the move ends at
rest on the grid; the writer holds it two frames more). The stance leg is held at the stance the swing was
planned for: the project's default stance (:func:`~poppy_ctrl.trajopt.request.default_stance_sole`, flat foot
under the hip) or a given configuration.
Named start poses for a lead-in: ``stand`` (pypot's ``stand_position``) and ``stance`` (both legs at the
default stance).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.pypot_move import (
    LEG_JOINTS,
    PYPOT_FRAMERATE,
    STAND_POSE_DEG,
    PypotMove,
    build_move,
    check_framerate,
    write_move,
)
from poppy_ctrl.trajopt.flat_ik import FlatFootIK
from poppy_ctrl.trajopt.request import default_stance_sole
from poppy_ctrl.trajopt.trajectory import JointTrajectory

LEAD_IN_POSES = ("stand", "stance")
STANCE_REACH_TOL = 1e-6  # [m] the stance IK must put the sole this close to the default stance


def stance_leg_pose(robot: RobotModel, side: str) -> dict[str, float]:
    """[rad] the ``side`` leg at the default stance (flattest pose with the sole there), by joint name."""
    chain = robot.chain("pelvis", P.SIDE_PREFIX[side] + "sole")
    target = default_stance_sole(side, robot.model_name or "paper")
    res = FlatFootIK(chain).solve(target)
    if res.position_error > STANCE_REACH_TOL:
        raise InvalidInput(
            f"the default {side} stance {np.round(target, 4).tolist()} m is out of reach of the model "
            f'"{robot.source}" (missed by {res.position_error * 1000:.1f} mm)'
        )
    return dict(zip(chain.joint_names, map(float, res.q)))


def named_pose(name: str, robot: RobotModel) -> dict[str, float]:
    """[rad] a named pose for every leg joint (and ``abs_x`` at 0): ``stand`` or ``stance``."""
    if name == "stand":
        return {j: math.radians(v) for j, v in STAND_POSE_DEG.items()}
    if name == "stance":
        return {**stance_leg_pose(robot, "left"), **stance_leg_pose(robot, "right"), P.TORSO_JOINT: 0.0}
    raise UnknownName("lead-in pose", name, LEAD_IN_POSES)


def swing_move(
    trajectory: JointTrajectory,
    framerate: int = PYPOT_FRAMERATE,
    lead_in: str | None = None,
    stance: Mapping[str, float] | None = None,
) -> PypotMove:
    """The checked Move of a one-leg swing (see the module docstring).

    Args:
        trajectory: the swing leg's trajectory (its chain runs from the pelvis to one sole).
        framerate: [Hz] frames per second.
        lead_in: ``None``, ``"stand"`` or ``"stance"``: start the file in that pose (see :func:`named_pose`).
        stance: [rad] the stance leg's angles by joint name (default: :func:`stance_leg_pose`).
    """
    framerate = check_framerate(framerate)
    robot = trajectory.chain.robot
    names = trajectory.joint_names
    side = "left" if names[0].startswith("l_") else "right"
    other = "right" if side == "left" else "left"
    hold = stance_leg_pose(robot, other) if stance is None else dict(stance)
    hold_names = P.leg_joint_names(other)
    missing = [j for j in hold_names if j not in hold]
    if missing:
        raise InvalidInput(f"the stance leg's pose has no angle for {missing}")
    T = trajectory.duration
    m = math.ceil(T * framerate - 1e-9)
    times = np.arange(m + 1) / framerate
    q, qd, _, _ = trajectory.evaluate(np.minimum(times, T))
    qd[times > T] = 0.0  # held final pose
    columns = {j: (q[:, k], qd[:, k]) for k, j in enumerate(names)}
    columns.update({j: (np.full(len(times), float(hold[j])), np.zeros(len(times))) for j in hold_names})
    order = [j for j in LEG_JOINTS if j in columns] + [j for j in columns if j not in LEG_JOINTS]
    pose = None if lead_in is None else (lead_in, named_pose(lead_in, robot))
    return build_move(
        times,
        order,
        np.column_stack([columns[j][0] for j in order]),
        robot,
        qd=np.column_stack([columns[j][1] for j in order]),
        framerate=framerate,
        lead_in=pose,
    )


def write_pypot_move(
    path: str | Path,
    trajectory: JointTrajectory,
    framerate: int = PYPOT_FRAMERATE,
    lead_in: str | None = None,
    stance: Mapping[str, float] | None = None,
) -> PypotMove:
    """Write :func:`swing_move` to ``path`` and its start pose next to it (``<move>.start.json``)."""
    move = swing_move(trajectory, framerate, lead_in, stance)
    write_move(path, move)
    return move
