"""Analyses of a chain built on its kinematics: the sampled reachable workspace (the paper's Figure 3)."""

from poppy_ctrl.analysis.batch_fk import batch_fk
from poppy_ctrl.analysis.refine import Bounds, Witness, optimized_bounds, reach_witness
from poppy_ctrl.analysis.voxels import VolumeEstimate, estimate_volume
from poppy_ctrl.analysis.workspace import (
    PaperView,
    Workspace,
    sample_configurations,
    sample_workspace,
    volume_convergence,
)

__all__ = [
    "Bounds",
    "PaperView",
    "VolumeEstimate",
    "Witness",
    "Workspace",
    "batch_fk",
    "estimate_volume",
    "optimized_bounds",
    "reach_witness",
    "sample_configurations",
    "sample_workspace",
    "volume_convergence",
]
