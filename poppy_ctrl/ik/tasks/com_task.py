"""Put the centre of mass at a target (balance: over the support polygon)."""

from __future__ import annotations

import numpy as np

from poppy_ctrl.ik.tasks.state import KinematicState
from poppy_ctrl.ik.tasks.task import Task, check_vector


class ComTask(Task):
    """Residual ``com(q) - target`` [m] in the reference frame.

    Args:
        target: shape (3,) [m].
        weight: scalar or (3,) per axis [cost / m^2], >= 0 (e.g. zero on z to track only x, y).
    """

    def __init__(self, target, weight=1.0):
        super().__init__(weight, 3)
        self.set_target(target)

    def set_target(self, target) -> None:
        self.target = check_vector("ComTask target", target, 3)

    def error(self, state: KinematicState) -> np.ndarray:
        return state.com() - self.target

    def jacobian(self, state: KinematicState) -> np.ndarray:
        return state.com_jacobian()
