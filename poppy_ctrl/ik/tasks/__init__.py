"""IK tasks (one per file) and the kinematic state they read.

Each task gives a residual ``r(q)`` (zero when met), its Jacobian and non-negative weights; the QP IK
(:mod:`poppy_ctrl.ik.qp`) sums them into a least-squares cost.
"""

from poppy_ctrl.ik.tasks.com_task import ComTask
from poppy_ctrl.ik.tasks.frame_pose_task import FramePoseTask
from poppy_ctrl.ik.tasks.orientation_task import OrientationTask
from poppy_ctrl.ik.tasks.position_task import PositionTask
from poppy_ctrl.ik.tasks.posture_task import PostureTask
from poppy_ctrl.ik.tasks.state import ChainState, FloatingState, KinematicState
from poppy_ctrl.ik.tasks.task import Task

__all__ = [
    "ChainState",
    "ComTask",
    "FloatingState",
    "FramePoseTask",
    "KinematicState",
    "OrientationTask",
    "PositionTask",
    "PostureTask",
    "Task",
]
