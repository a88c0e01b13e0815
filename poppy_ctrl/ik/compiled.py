"""The QP IK's local solve by compiled CasADi functions: K Levenberg-Marquardt iterations per call.

The graphs (:mod:`poppy_ctrl.codegen.ik`: the chain's FK and geometric Jacobian, the damped Gauss-Newton step on
the joint box, the step acceptance) are generated as C and compiled once per machine by :mod:`poppy_ctrl.codegen`
(CasADi's virtual machine evaluates the same graphs without a compiler, or with ``POPPY_CTRL_CODEGEN=0``), and
called through :class:`poppy_ctrl.codegen.Evaluator` on fixed NumPy buffers. :class:`CompiledIK` holds a chain's
serial function (the path of K iterations) and its batch function (mapped over targets).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from poppy_ctrl import codegen
from poppy_ctrl.codegen.ik import (
    AT_LIMIT,
    BATCH,
    BATCH_STEPS,
    CONVERGED,
    RUNNING,
    STALLED,
    STEPS,
    batch_function,
    chain_fingerprint,
    iteration_function,
    path_function,
    tip_fk_function,
)
from poppy_ctrl.kinematics.robot import Chain

__all__ = ["AT_LIMIT", "BATCH", "BATCH_STEPS", "CONVERGED", "RUNNING", "STALLED", "STEPS", "CompiledIK"]


def _source_key() -> str:
    here = Path(__file__)
    graphs = here.parent.parent / "codegen" / "ik.py"
    return hashlib.sha256(here.read_bytes() + graphs.read_bytes()).hexdigest()


class CompiledIK:
    """The compiled serial and batch iteration functions of one chain (see the module docstring).

    Raises :class:`~poppy_ctrl.exceptions.ModelLoadError` for a joint type the symbolic FK does not cover.
    """

    def __init__(self, chain: Chain):
        self.n = chain.n
        key = _source_key() + "|" + chain_fingerprint(chain)  # raises ModelLoadError on an unsupported joint
        built: dict = {}  # the iteration graph, built once if a function has to be compiled

        def one():
            if "one" not in built:
                built["one"] = iteration_function(chain)
                built["fk"] = tip_fk_function(chain)
            return built["one"]

        def path():
            return path_function(one(), built["fk"], self.n, "ik_path")

        self._path = codegen.Evaluator(codegen.compiled("ik_path", key, path))
        self.path_outcome = codegen.last_outcome("ik_path")
        self._batch = None
        self._batch_builder = lambda: codegen.Evaluator(
            codegen.compiled("ik_batch", key, lambda: batch_function(one(), self.n, "ik_batch"))
        )

    @property
    def native(self) -> bool:
        """Whether the serial function runs compiled code (else CasADi's virtual machine)."""
        return self._path.native

    def run_path(self, x: np.ndarray, target: np.ndarray, prm: np.ndarray) -> list[np.ndarray]:
        """States (n+5, K) and tips (3, K) after each of the K iterations from ``x``, and the tip (3,) at ``x``
        (buffers, overwritten by the next call: copy to keep)."""
        ev = self._path
        ev.inputs[0][:] = x
        ev.inputs[1][:] = target
        ev.inputs[2][:] = prm
        return ev()

    def prepare_batch(self) -> None:
        """Build (compile, or load from the cache) the batch function now rather than in the first call."""
        if self._batch is None:
            self._batch = self._batch_builder()

    def run_batch(self, X: np.ndarray, T: np.ndarray, P: np.ndarray) -> np.ndarray:
        """States and tips ``[x, tip]`` (m, n+8) after BATCH_STEPS iterations of the states ``X`` (m, n+5)
        toward the targets ``T`` (m, 3) with the parameters ``P`` (m, 3), m <= BATCH (a view: copy to keep)."""
        if self._batch is None:
            self._batch = self._batch_builder()
        ev = self._batch
        m = len(X)
        # An (r, BATCH) Fortran-ordered buffer is a C-ordered (BATCH, r) array: rows are targets.
        ev.inputs[0].T[:m] = X
        ev.inputs[1].T[:m] = T
        ev.inputs[2].T[:m] = P
        if m < BATCH:  # padding: finished states, which the iterations leave unchanged
            ev.inputs[0].T[m:] = X[0]
            ev.inputs[0].T[m:, self.n + 2] = CONVERGED
        return ev()[0].T[:m]
