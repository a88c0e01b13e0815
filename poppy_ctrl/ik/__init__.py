"""IK solvers behind one interface (:class:`IKSolver`) and one result type (:class:`IKResult`).

Solvers are registered by name and imported lazily, so a missing optional dependency only affects
the solver that needs it.
"""

from __future__ import annotations

import importlib

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.ik.base import IKResult, IKSolver
from poppy_ctrl.kinematics.robot import Chain

# name -> "module:Class"
SOLVERS: dict[str, str] = {
    "ccd": "poppy_ctrl.ik.ccd:CCDSolver",
    "jacobian": "poppy_ctrl.ik.jacobian:JacobianSolver",
    "qp": "poppy_ctrl.ik.qp:QPSolver",
    "placo": "poppy_ctrl.ik.placo_ik:PlacoSolver",
}


def solver_class(name: str) -> type[IKSolver]:
    if name not in SOLVERS:
        raise UnknownName("solver", name, SOLVERS)
    module, cls = SOLVERS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_solver(name: str, chain: Chain, **options) -> IKSolver:
    """Build the solver registered as ``name`` on ``chain`` (options: ``tol``, ``max_iter``, ...)."""
    return solver_class(name)(chain, **options)


__all__ = ["SOLVERS", "IKResult", "IKSolver", "make_solver", "solver_class"]
