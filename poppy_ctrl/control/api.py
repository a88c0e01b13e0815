"""The stepping interface shared by every floating-base lower-body controller (Placo's and ours).

Configuration convention (Pinocchio free-flyer, the same in Placo): ``q`` has shape (7 + 10,):
``[x, y, z, qx, qy, qz, qw]`` of the pelvis in the world frame (metres, unit quaternion), then the ten
leg joints in the model's order (``robot.model.names[2:]``), radians. World frame: x forward, y left,
z up, ground at z = 0.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np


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
