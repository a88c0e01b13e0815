"""The whole-body tracker's Gauss-Newton iteration as one compiled function: the walking layer's names for it.

The graph (the free-flyer tree's kinematics, Jacobians, ``log3``/``Jlog3``, the normal equations, the Cholesky
solve, the integration) is built in :mod:`poppy_ctrl.codegen.whole_body`, below every layer that uses it (CasADi
stays in the code-generation package); its module docstring describes ``(q, p) -> (q_next, dq, inside, H, g)``.
This module keeps the names :class:`~poppy_ctrl.walking.tracker.WholeBodyTracker` and its tests import.
"""

from __future__ import annotations

from poppy_ctrl.codegen.whole_body import (
    NEAR_PI,
    SMALL_ANGLE,
    Layout,
    build_tick_function,
    model_fingerprint,
    tracker_step,
)

__all__ = ["NEAR_PI", "SMALL_ANGLE", "Layout", "build_tick_function", "model_fingerprint", "tracker_step"]
