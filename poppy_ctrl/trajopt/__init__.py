"""Swing-foot trajectory optimisation (CasADi + fatrop/IPOPT) for one 5-DOF leg, pelvis fixed.

Public API: :class:`SwingRequest` / :class:`Obstacle` (what to do), :class:`SwingPlanner` /
:func:`plan_swing` (do it), :class:`SwingPlan` (the validated result with its
:class:`~poppy_ctrl.trajopt.trajectory.PiecewiseJerkTrajectory`), :func:`validate` (independent checks),
:func:`~poppy_ctrl.trajopt.pypot_move.write_pypot_move` (a pypot Move file).
"""

from poppy_ctrl.trajopt.request import Obstacle, SwingRequest, default_stance_sole
from poppy_ctrl.trajopt.swing import SwingOptions, SwingPlan, SwingPlanner, plan_swing
from poppy_ctrl.trajopt.trajectory import PiecewiseJerkTrajectory, SampledTrajectory, Samples
from poppy_ctrl.trajopt.validate import ValidationReport, validate

__all__ = [
    "Obstacle",
    "PiecewiseJerkTrajectory",
    "SampledTrajectory",
    "Samples",
    "SwingOptions",
    "SwingPlan",
    "SwingPlanner",
    "SwingRequest",
    "ValidationReport",
    "default_stance_sole",
    "plan_swing",
    "validate",
]
