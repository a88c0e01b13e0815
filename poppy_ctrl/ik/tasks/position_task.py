"""Put a point (a frame's origin) at a 3-D target: the paper's end-effector task."""

from __future__ import annotations

import numpy as np

from poppy_ctrl.ik.tasks.state import KinematicState
from poppy_ctrl.ik.tasks.task import FrameTaskMixin, Task, check_vector


class PositionTask(FrameTaskMixin, Task):
    """Residual ``p_frame(q) - target`` [m] in the state's reference frame; weight per axis of that frame.

    Args:
        frame: frame whose origin is placed.
        target: shape (3,) [m], in the reference frame (a chain's base frame, or the world).
        weight: scalar or (3,), >= 0 [cost / m^2].
    """

    def __init__(self, frame: str, target, weight=1.0):
        super().__init__(weight, 3)
        self.frame = frame
        self.set_target(target)

    def set_target(self, target) -> None:
        self.target = check_vector(f"PositionTask({self.frame}) target", target, 3)

    def compute(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        fid = self._fid if self._fid_model is state.model else self.frame_index(state)  # frame_index, inlined
        p, J = state.position_and_jacobian(fid)
        return p - self.target, J

    def error(self, state: KinematicState) -> np.ndarray:
        return state.position(self.frame_index(state)) - self.target

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return state.jacobian(self.frame_index(state))[:3]
