"""The task interface: a residual that the IK drives to zero, its Jacobian, and non-negative weights.

A task contributes ``sum_k w_k (r_k + (J dq)_k)^2`` to the QP cost, where ``r(q)`` is its residual
(:meth:`Task.error`, zero when the task is met), ``J = dr/dq`` its Jacobian (:meth:`Task.jacobian`)
and ``w`` its weights, one per residual component ([cost] / [residual unit]^2). A new task is a new
file implementing ``error`` and ``jacobian``; the solvers do not change.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.tasks.state import KinematicState

SHORT_VECTOR = 64  # vectors up to this size are checked as plain floats
ROTATION_TOL = 1e-6  # largest deviation from orthonormality (and from det = 1) a rotation may have


def check_weight(name: str, value, dim: int) -> np.ndarray:
    """A scalar or (dim,) weight as a finite non-negative array of shape (dim,)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not a number; weights must be finite and >= 0") from None
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.shape != (dim,):
        raise InvalidInput(f"{name} has shape {arr.shape}; expected a scalar or ({dim},)")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise InvalidInput(f"{name} = {arr.tolist()} is not allowed; weights must be finite and >= 0")
    return arr


def float_array(name: str, value, shape: tuple[int, ...], what: str) -> np.ndarray:
    """A float64 copy of ``value`` with ``shape`` (cheap for the common float64 ndarray input)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape:
        return value.copy()  # the common case, kept cheap: controllers set targets every tick
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not {what}") from None
    if arr.shape != shape:
        raise InvalidInput(f"{name} has shape {arr.shape}; expected {shape} ({what})")
    return arr


def check_vector(name: str, value, dim: int) -> np.ndarray:
    """A finite vector of shape (dim,) (a copy), or :class:`InvalidInput` naming the bad value."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (dim,):
        arr = value.copy()  # the common case, kept cheap: controllers set targets every tick
    else:
        arr = float_array(name, value, (dim,), f"a vector of {dim} numbers")
    # Plain floats for the short vectors of targets (several times cheaper than np.isfinite(...).all()).
    if not (all(map(math.isfinite, arr.tolist())) if dim <= SHORT_VECTOR else np.isfinite(arr).all()):
        raise InvalidInput(f"{name} = {arr.tolist()} contains NaN or inf")
    return arr


def is_rotation(rows) -> bool:
    """Whether 3 rows of 3 plain floats form a rotation (orthonormal, det +1, within 1e-6; NaN fails)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = rows  # plain floats: much cheaper than numpy here
    t = ROTATION_TOL
    return (  # written out, no generator (three checks every control tick); NaN compares False: fails
        abs(a0 * a0 + a1 * a1 + a2 * a2 - 1.0) <= t
        and abs(b0 * b0 + b1 * b1 + b2 * b2 - 1.0) <= t
        and abs(c0 * c0 + c1 * c1 + c2 * c2 - 1.0) <= t
        and abs(a0 * b0 + a1 * b1 + a2 * b2) <= t
        and abs(a0 * c0 + a1 * c1 + a2 * c2) <= t
        and abs(b0 * c0 + b1 * c1 + b2 * c2) <= t
        and abs(a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0) - 1.0) <= t
    )


def check_rotation(name: str, value) -> np.ndarray:
    """A rotation matrix (3, 3) (orthonormal, det +1 within 1e-6; NaN fails), a copy, or InvalidInput."""
    R = float_array(name, value, (3, 3), "a 3x3 rotation matrix")
    if not is_rotation(R.tolist()):
        raise InvalidInput(f"{name} = {R.tolist()} is not a rotation matrix (orthonormal, det +1)")
    return R


class Task(ABC):
    """Base class of every task.

    Attributes:
        dim: residual dimension.
        weight: per-component weights, shape (dim,), all >= 0.
    """

    dim: int

    def __init__(self, weight, dim: int):
        self.dim = dim
        self.weight = check_weight(f"{type(self).__name__} weight", weight, dim)

    def set_weight(self, weight) -> None:
        self.weight = check_weight(f"{type(self).__name__} weight", weight, self.dim)

    @abstractmethod
    def error(self, state: KinematicState) -> np.ndarray:
        """Residual r(q), shape (dim,), zero when the task is met."""

    @abstractmethod
    def jacobian(self, state: KinematicState) -> np.ndarray:
        """dr/dq along tangent displacements, shape (dim, state.nv)."""

    def compute(self, state: KinematicState) -> tuple[np.ndarray, np.ndarray]:
        """(residual, Jacobian); tasks that share work between the two override this."""
        return self.error(state), self.jacobian(state)

    def cost(self, state: KinematicState) -> float:
        """The task's weighted squared residual ``sum_k w_k r_k^2`` at the state's configuration."""
        e = self.error(state)
        return float(self.weight @ (e * e))


class FrameTaskMixin:
    """Resolves a frame name once per model (a bad name raises FrameNotFound with the valid ones)."""

    frame: str
    _fid_model = None
    _fid = -1

    def frame_index(self, state: KinematicState) -> int:
        if self._fid_model is not state.model:
            self._fid = state.frame_id(self.frame)
            self._fid_model = state.model
        return self._fid
