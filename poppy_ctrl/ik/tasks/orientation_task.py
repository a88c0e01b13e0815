"""Orient a frame, with one weight per axis of the target frame.

The 5-DOF Poppy leg cannot hold an arbitrary 6-D pose, so orientation is a soft task whose axes can be
weighted separately: keeping a sole flat weights roll and pitch (target x, y) and leaves yaw (z) free.
"""

from __future__ import annotations

import numpy as np

from poppy_ctrl.ik.tasks.state import KinematicState, jlog3, log3
from poppy_ctrl.ik.tasks.task import FrameTaskMixin, Task, check_rotation


class OrientationTask(FrameTaskMixin, Task):
    """Residual ``log3(R_target^T R(q))`` [rad]: the frame's rotation relative to the target, in the
    target frame's axes (roll about x, pitch about y, yaw about z for a flat target).

    Args:
        frame: frame to orient (e.g. ``"l_sole"`` or ``"pelvis"``).
        target_rotation: shape (3, 3), in the reference frame.
        weight: scalar or (3,) per target axis, >= 0 [cost / rad^2].
    """

    def __init__(self, frame: str, target_rotation, weight=1.0):
        super().__init__(weight, 3)
        self.frame = frame
        self.set_target(target_rotation)

    def set_target(self, target_rotation) -> None:
        self.target = check_rotation(f"OrientationTask({self.frame}) target", target_rotation)

    def compute(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        fid = self.frame_index(state)
        R, _ = state.placement(fid)
        Y = self.target.T @ R  # current frame in the target frame
        # R(q + dq) = R exp(w_local): log3(Y exp(w)) ~ log3(Y) + Jlog3(Y) w, with w = R^T J_angular dq.
        J_local = R.T @ state.jacobian(fid)[3:]
        return log3(Y), jlog3(Y) @ J_local

    def error(self, state: KinematicState) -> np.ndarray:
        R, _ = state.placement(self.frame_index(state))
        return log3(self.target.T @ R)

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return self.compute(state)[1]
