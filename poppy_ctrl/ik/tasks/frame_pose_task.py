"""Place a frame (position and orientation), e.g. a sole on the ground, with separate weights."""

from __future__ import annotations

import math

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.tasks.state import KinematicState, jlog3, log3
from poppy_ctrl.ik.tasks.task import FrameTaskMixin, Task, check_weight, float_array, is_rotation


def check_pose(name: str, value) -> np.ndarray:
    """A homogeneous transform (4, 4) (a copy): a rotation block, finite translation, last row (0, 0, 0, 1)."""
    T = float_array(name, value, (4, 4), "a 4x4 homogeneous transform")
    r0, r1, r2, last = T.tolist()  # plain floats: this runs for every sole target of every control tick
    if last != [0.0, 0.0, 0.0, 1.0]:
        raise InvalidInput(f"{name} last row {last} must be [0, 0, 0, 1]")
    if not all(map(math.isfinite, (r0[3], r1[3], r2[3]))):
        raise InvalidInput(f"{name} translation {[r0[3], r1[3], r2[3]]} contains NaN or inf")
    if not is_rotation((r0[:3], r1[:3], r2[:3])):
        raise InvalidInput(f"{name} rotation {T[:3, :3].tolist()} is not a rotation matrix (orthonormal, det +1)")
    return T


class FramePoseTask(FrameTaskMixin, Task):
    """Residual (6,): ``p(q) - p_target`` [m] in reference axes, then ``log3(R_target^T R(q))`` [rad]
    in target axes.

    Args:
        frame: frame to place.
        target: homogeneous transform (4, 4) in the reference frame.
        position_weight: scalar or (3,) [cost / m^2], >= 0.
        orientation_weight: scalar or (3,) per target axis [cost / rad^2], >= 0.
    """

    def __init__(self, frame: str, target, position_weight=1.0, orientation_weight=1.0):
        name = type(self).__name__
        w = np.concatenate(
            (
                check_weight(f"{name}({frame}) position_weight", position_weight, 3),
                check_weight(f"{name}({frame}) orientation_weight", orientation_weight, 3),
            )
        )
        super().__init__(w, 6)
        self.frame = frame
        self.set_target(target)

    def set_target(self, target) -> None:
        T = check_pose(f"FramePoseTask({self.frame}) target", target)
        self.target = T  # (4, 4), check_pose's copy
        self.target_rotation = T[:3, :3]  # views of it
        self.target_position = T[:3, 3]

    def compute(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        fid = self.frame_index(state)
        R, p = state.placement(fid)
        J = state.jacobian(fid)
        Y = self.target_rotation.T @ R
        e = np.concatenate((p - self.target_position, log3(Y)))
        J_task = np.vstack((J[:3], jlog3(Y) @ (R.T @ J[3:])))
        return e, J_task

    def error(self, state: KinematicState) -> np.ndarray:
        R, p = state.placement(self.frame_index(state))
        return np.concatenate((p - self.target_position, log3(self.target_rotation.T @ R)))

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return self.compute(state)[1]
