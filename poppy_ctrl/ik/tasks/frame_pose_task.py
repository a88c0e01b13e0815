"""Place a frame (position and orientation), e.g. a sole on the ground, with separate weights."""

from __future__ import annotations

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.tasks.state import KinematicState, jlog3, log3
from poppy_ctrl.ik.tasks.task import FrameTaskMixin, Task, check_rotation, check_vector, check_weight


def check_pose(name: str, value) -> np.ndarray:
    """A homogeneous transform (4, 4): a rotation block, finite translation, last row (0, 0, 0, 1)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (4, 4):
        T = value
    else:
        try:
            T = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput(f"{name} = {value!r} is not a 4x4 homogeneous transform") from None
        if T.shape != (4, 4):
            raise InvalidInput(f"{name} has shape {T.shape}; expected a (4, 4) homogeneous transform")
    if T[3].tolist() != [0.0, 0.0, 0.0, 1.0]:
        raise InvalidInput(f"{name} last row {T[3].tolist()} must be [0, 0, 0, 1]")
    check_vector(f"{name} translation", T[:3, 3], 3)
    check_rotation(f"{name} rotation", T[:3, :3])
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
        self.target_rotation = T[:3, :3].copy()
        self.target_position = T[:3, 3].copy()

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
