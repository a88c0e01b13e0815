"""Whole lower-body walks of the floating-base lumped model: the written trajectory and its independent checks."""

from poppy_ctrl.walking.checks import Check, WalkReport, check_walk
from poppy_ctrl.walking.trajectory import SupportPhase, WalkTrajectory, support_phases

__all__ = ["Check", "SupportPhase", "WalkReport", "WalkTrajectory", "check_walk", "support_phases"]
