"""Hard limits of the differential IK, as box bounds on the tangent displacement ``dq``.

- :class:`ConfigurationLimit`: joint position limits, ``lower - q <= dq <= upper - q`` on every actuated
  joint, so a full QP step lands inside the limits (a safety property, never traded off).
- :class:`VelocityLimit`: ``|dq| <= v_max * dt`` when a control period ``dt`` [s] is given; inactive
  otherwise (plain IK, where iterations are not time steps).

Both contain ``dq = 0`` whenever ``q`` is inside its limits, so the QP of a soft-task IK is always
feasible. Limits write into preallocated bound arrays so hot loops allocate nothing.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik.tasks.state import KinematicState


def check_dt(dt) -> float | None:
    """``None`` or a positive finite period [s]."""
    if dt is None:
        return None
    try:
        v = float(dt)
    except (TypeError, ValueError):
        raise InvalidInput(f"dt = {dt!r} is not a number; give a control period in seconds (> 0)") from None
    if not np.isfinite(v) or v <= 0:
        raise InvalidInput(f"dt = {dt!r} is not allowed; it must be a positive finite period in seconds")
    return v


class Limit(ABC):
    """A hard constraint expressed as bounds on ``dq`` (shape (state.nv,))."""

    @abstractmethod
    def tighten(self, state: KinematicState, lb: np.ndarray, ub: np.ndarray, dt: float | None) -> None:
        """Intersect ``[lb, ub]`` (in place) with this limit at the state's configuration."""


class ConfigurationLimit(Limit):
    """Joint position limits of the state's actuated joints (the description's lower/upper)."""

    def tighten(self, state, lb, ub, dt):
        qj = state.joint_q()
        if state.joints_are_tangent:
            np.maximum(lb, state.joint_lower - qj, out=lb)
            np.minimum(ub, state.joint_upper - qj, out=ub)
            return
        idx = state.joint_v_idx
        lb[idx] = np.maximum(lb[idx], state.joint_lower - qj)
        ub[idx] = np.minimum(ub[idx], state.joint_upper - qj)


class VelocityLimit(Limit):
    """Joint velocity limits ``v_max`` [rad/s] (default: the description's) over one period ``dt``.

    Args:
        v_max: optional override, shape (n_joints,) or scalar, > 0; ``None`` uses the state's limits
            (joints the description gives no velocity limit stay free).
    """

    def __init__(self, v_max=None):
        if v_max is not None:
            arr = np.asarray(v_max, dtype=float)
            if np.any(~(arr > 0)):
                raise InvalidInput(f"velocity limit v_max = {arr.tolist()} must be > 0 (rad/s or m/s)")
            v_max = arr
        self.v_max = v_max

    def tighten(self, state, lb, ub, dt):
        if dt is None:
            return
        vmax = state.joint_velocity_limit if self.v_max is None else np.broadcast_to(self.v_max, state.joint_q().shape)
        step = vmax * dt
        if state.joints_are_tangent:
            np.maximum(lb, -step, out=lb)
            np.minimum(ub, step, out=ub)
            return
        idx = state.joint_v_idx
        lb[idx] = np.maximum(lb[idx], -step)
        ub[idx] = np.minimum(ub[idx], step)


def default_limits() -> list[Limit]:
    """Joint position limits plus velocity limits (the latter only act when a ``dt`` is given)."""
    return [ConfigurationLimit(), VelocityLimit()]


def limit_box(
    state: KinematicState, limits, dt: float | None, lb: np.ndarray | None = None, ub: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds ``lb <= dq <= ub`` (shape (nv,)) of all ``limits``; fills ``lb``/``ub`` if given."""
    if lb is None:
        lb = np.empty(state.nv)
    if ub is None:
        ub = np.empty(state.nv)
    rest = limits
    if limits and type(limits[0]) is ConfigurationLimit and state.joints_are_tangent:
        # The first limit on the unbounded box is the box itself (max(-inf, x) = x): written, not intersected.
        q = state.joint_q()
        np.subtract(state.joint_lower, q, out=lb)
        np.subtract(state.joint_upper, q, out=ub)
        rest = limits[1:]
    else:
        lb.fill(-np.inf)
        ub.fill(np.inf)
    for limit in rest:
        if dt is not None or type(limit) is not VelocityLimit:  # a velocity limit acts only with a period
            limit.tighten(state, lb, ub, dt)
    return lb, ub
