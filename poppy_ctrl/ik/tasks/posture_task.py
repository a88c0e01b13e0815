"""Pull the actuated joints towards a reference posture (regularises redundant directions)."""

from __future__ import annotations

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.tasks.state import KinematicState
from poppy_ctrl.ik.tasks.task import Task, check_vector


class PostureTask(Task):
    """Residual ``joint_q(q) - target`` [rad or m], one component per actuated joint of the state.

    Args:
        target: shape (n_joints,), in the state's joint order (``state.joint_names``).
        weight: scalar or (n_joints,) [cost / rad^2], >= 0.
    """

    def __init__(self, target, weight=1.0):
        target = np.asarray(target, dtype=float) if not isinstance(target, str) else target
        n = np.size(target)
        super().__init__(weight, n)
        self.set_target(target)
        self._jac_cache: tuple | None = None

    def set_target(self, target) -> None:
        self.target = check_vector("PostureTask target", target, self.dim)

    def _check(self, state: KinematicState) -> None:
        if len(state.joint_names) != self.dim:
            raise InvalidInput(
                f"PostureTask target has {self.dim} joints; the state has {len(state.joint_names)}: {state.joint_names}"
            )

    def error(self, state: KinematicState) -> np.ndarray:
        self._check(state)
        return state.joint_q() - self.target

    def compute(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        # error() and jacobian() with one size check per state (an IK iteration calls this every time).
        cache = self._jac_cache
        if cache is None or cache[0] is not state:
            self._check(state)
            cache = self._jacobian(state)
        return state.joint_q() - self.target, cache[1]

    def jacobian(self, state: KinematicState) -> np.ndarray:
        self._check(state)
        return self._jacobian(state)[1]

    def _jacobian(self, state: KinematicState) -> tuple:
        """(state, the Jacobian (dim, nv): ones at the joints' tangent indices), kept for the last state (its
        tangent layout never changes)."""
        if self._jac_cache is None or self._jac_cache[0] is not state:
            J = np.zeros((self.dim, state.nv))
            J[np.arange(self.dim), state.joint_v_idx] = 1.0
            self._jac_cache = (state, J)
        return self._jac_cache
