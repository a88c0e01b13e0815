"""Shared fixtures. Randomness is seeded: hypothesis runs derandomized, numpy uses fixed seeds."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from poppy_ctrl.kinematics.robot import RobotModel

settings.register_profile(
    "poppy",
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=50,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("poppy")


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    """The project's generated lower-body model."""
    return RobotModel.default("legs")


@pytest.fixture
def left_leg(robot):
    """pelvis -> l_ankle chain (the paper's leg)."""
    return robot.chain("pelvis", "l_ankle")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)
