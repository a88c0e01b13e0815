"""IK solvers behind one interface (:class:`IKSolver`) and one result type (:class:`IKResult`).

Solvers are registered by name and imported lazily, so a missing optional dependency only affects
the solver that needs it, and reading the registry (``SOLVERS``) imports no numerical library.
"""

from __future__ import annotations

import importlib
import inspect
from typing import TYPE_CHECKING

from poppy_ctrl.exceptions import InvalidInput, UnknownName

if TYPE_CHECKING:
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
    """Build the solver registered as ``name`` on ``chain`` (options: ``tol``, ``max_iter``, ...).

    An option the solver does not take raises :class:`InvalidInput` listing the ones it does.
    """
    cls = solver_class(name)
    params = inspect.signature(cls.__init__).parameters
    allowed = [p for p, v in params.items() if v.kind is inspect.Parameter.KEYWORD_ONLY]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise InvalidInput(f'solver "{name}" has no option(s) {unknown}; its options are {sorted(allowed)}')
    return cls(chain, **options)


def __getattr__(name: str):
    # IKResult, IKSolver, BatchResult on first use: the registry (SOLVERS, read by ``poppy-ctrl ik --help``) stays
    # light.
    if name in ("IKResult", "IKSolver", "BatchResult"):
        return getattr(importlib.import_module("poppy_ctrl.ik.base"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["SOLVERS", "BatchResult", "IKResult", "IKSolver", "make_solver", "solver_class"]
