"""Quadratic programs: a solver-agnostic problem (:mod:`.problem`) and the backends that solve it
(:mod:`.backends`). The IK solvers build problems here and never import a QP vendor themselves."""

from poppy_ctrl.qp.backends import QPBackend, QPSolution, available_backends, make_backend, solve_qp
from poppy_ctrl.qp.problem import QPProblem

__all__ = ["QPBackend", "QPProblem", "QPSolution", "available_backends", "make_backend", "solve_qp"]
