"""The stepping interface shared by every floating-base lower-body controller (Placo's and ours).

Configuration convention (Pinocchio free-flyer, the same in Placo): ``q`` has shape (7 + 10,):
``[x, y, z, qx, qy, qz, qw]`` of the pelvis in the world frame (metres, unit quaternion), then the ten
leg joints in the model's order (``robot.model.names[2:]``), radians. World frame: x forward, y left,
z up, ground at z = 0.
"""

from __future__ import annotations

import math
import operator
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.base import LIMIT_TOL


@dataclass(frozen=True)
class StepWeights:
    """Task weights (>= 0) of the soft tasks; joint position and velocity limits are always hard."""

    feet_position: float = 100.0
    feet_orientation: float = 10.0
    com: float = 10.0
    pelvis_orientation: float = 1.0
    posture: float = 1e-3


@dataclass(frozen=True)
class StepTargets:
    """What one control tick tracks, all in the world frame.

    Attributes:
        left_sole: homogeneous pose of ``l_sole``, shape (4, 4), metres.
        right_sole: homogeneous pose of ``r_sole``, shape (4, 4), metres.
        com: centre of mass position, shape (3,), metres.
        pelvis_rotation: pelvis orientation, shape (3, 3).
        posture: leg joint reference, shape (10,), radians (``None``: the current joints).
        weights: soft-task weights.
    """

    left_sole: np.ndarray
    right_sole: np.ndarray
    com: np.ndarray
    pelvis_rotation: np.ndarray
    posture: np.ndarray | None = None
    weights: StepWeights = StepWeights()


@dataclass(frozen=True)
class StepResult:
    """One tick's outcome: the next configuration (inside the joint limits) and its velocity."""

    q: np.ndarray  # (17,) next configuration
    v: np.ndarray  # (16,) velocity applied over dt [m/s, rad/s]
    time_s: float  # wall time of the step [s]
    status: str  # backend status ("solved", ...)


class LowerBodyStepper(ABC):
    """Given the current configuration, targets and ``dt``, return the next configuration.

    One QP per call; joint position limits and the motors' velocity limits are hard constraints.
    """

    name: str = "abstract"

    def __init__(self, dt: float):
        self.dt = dt  # [s] control period

    @abstractmethod
    def step(self, q: np.ndarray, targets: StepTargets) -> StepResult: ...


QUATERNION_TOL = 1e-6  # max |norm(quaternion) - 1| accepted for the pelvis orientation


def check_floating_q(q, nq: int, joint_idx, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A validated float copy of a floating-base configuration, shape (nq,).

    Raises :class:`~poppy_ctrl.exceptions.InvalidInput` for a non-numeric, wrongly shaped or non-finite
    ``q``, a non-unit pelvis quaternion, or joints (``q[joint_idx]``) outside ``[lower, upper]`` by more
    than :data:`~poppy_ctrl.ik.base.LIMIT_TOL`; joints outside by less (the caller's round-off) are clipped.
    """
    if type(q) is np.ndarray and q.dtype == np.float64 and q.shape == (nq,):
        q = q.copy()  # the common case, kept cheap: this runs every control tick
    else:
        try:
            q = np.array(q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput(f"q = {q!r} is not numeric; expected shape ({nq},)") from None
        if q.shape != (nq,):
            raise InvalidInput(f"q has shape {q.shape}, expected ({nq},): [x y z qx qy qz qw, joints]")
    # Plain floats: on 17 numbers several times cheaper than NumPy's reductions (this runs every control tick).
    values = q.tolist()
    if not all(map(math.isfinite, values)):
        raise InvalidInput(f"q = {values} contains NaN or inf")
    x, y, z, w = values[3:7]
    norm = (x * x + y * y + z * z + w * w) ** 0.5
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise InvalidInput(f"pelvis quaternion {values[3:7]} has norm {norm}; it must be a unit quaternion")
    if isinstance(joint_idx, slice):  # the common case: every joint within its limits, nothing to clip
        joints = values[joint_idx]
        if all(map(operator.le, lower.tolist(), joints)) and all(map(operator.le, joints, upper.tolist())):
            return q
    joints = q[joint_idx]
    excess = float(np.maximum(lower - joints, joints - upper).max())
    if excess > LIMIT_TOL:
        raise InvalidInput(
            f"configuration joints {joints.tolist()} are outside the limits "
            f"[{lower.tolist()}, {upper.tolist()}] by {excess:.3g} rad"
        )
    if excess > 0.0:  # round-off of the caller's integration: start from inside
        q[joint_idx] = np.clip(joints, lower, upper)
    return q
