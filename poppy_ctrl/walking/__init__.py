"""Whole lower-body walks of the floating-base lumped model.

footsteps -> CoM/ZMP plan -> swing feet -> whole-body tracking (:mod:`generator`), the written trajectory
(:mod:`trajectory`) and its independent checks (:mod:`checks`).
"""

from poppy_ctrl.walking.checks import Check, WalkReport, check_walk
from poppy_ctrl.walking.trajectory import SupportPhase, WalkTrajectory, support_phases

__all__ = ["Check", "SupportPhase", "WalkReport", "WalkTrajectory", "check_walk", "support_phases"]
