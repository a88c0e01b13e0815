"""A walk as a pypot Move file: every joint the walk drives (the ten leg joints and ``abs_x``), checked
against the model's limits, the real robot's range and the motors' speeds at every frame."""

from __future__ import annotations

import numpy as np

from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.pypot_move import PYPOT_FRAMERATE, PypotMove, build_move
from poppy_ctrl.trajopt.pypot_move import named_pose
from poppy_ctrl.walking.trajectory import WalkTrajectory


def walk_move(traj: WalkTrajectory, robot, lead_in: str | None = None, framerate: int = PYPOT_FRAMERATE) -> PypotMove:
    """The checked Move of a walk (radians in, pypot degrees out); resampled linearly to ``framerate`` when the
    walk's control rate differs. ``lead_in``: "stand" (pypot's stand_position) or "stance" (the project's
    default stance): the file starts in that pose and reaches the walk's first frame smoothly (robot_io)."""
    names = list(traj.joint_names)
    joints = traj.q[:, 7:]
    times = np.arange(int(np.floor(traj.t[-1] * framerate + 1e-9)) + 1) / framerate
    if len(times) != len(traj.t) or np.abs(times - traj.t).max() > 1e-9:
        joints = np.column_stack([np.interp(times, traj.t, joints[:, i]) for i in range(joints.shape[1])])
    pose = None
    if lead_in is not None:
        pose = (lead_in, {P.TORSO_JOINT: 0.0, **named_pose(lead_in, robot)})
    return build_move(times, names, joints, robot, framerate=framerate, lead_in=pose)
