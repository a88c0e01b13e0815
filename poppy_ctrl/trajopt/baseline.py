"""The baseline swing: a smooth Cartesian sole curve tracked by inverse kinematics.

Curve (normalised time ``tau = t / T``, ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``, the minimum-jerk
quintic with zero velocity and acceleration at both ends):

- horizontal position and yaw: ``start + (end - start) s(tau)``;
- height: ``z0 + (z1 - z0) s(tau) + H b(tau)`` with the bump ``b = 64 tau^3 (1 - tau)^3`` (zero value,
  velocity and acceleration at both ends, 1 at mid-swing), ``H`` chosen so the sole centre is exactly
  at the clearance height at mid-swing (raised over the tallest obstacle top plus a margin when there
  are obstacles);
- the sole flat throughout.

With terrain bars (obstacles or a step), a bump is too round to clear an edge next to the feet, so the
curve becomes a box step: the sole rises with ``s`` during the first ``lift`` of the swing (to the higher
of the clearance height and the tallest bar top plus a margin), moves horizontally with ``s`` in the
middle, and comes down during the last ``lift``.

It is shaped like Placo's ``SwingFootQuintic`` (endpoints at rest, a given mid-swing height) but is our
own closed form. Tracking: at each sample the sole position is an IK target and a flat, yawed sole a
soft orientation task, solved from the previous sample's configuration. ``tracker="qp"`` uses the
project's QP IK (registry name ``"qp"``, position exact to 1e-10 m, orientation as a weighted soft task);
``tracker="flat"`` uses :class:`~poppy_ctrl.trajopt.flat_ik.FlatFootIK` (position and yaw exact, tilt
minimised). The baseline is the optimiser's initial guess and the benchmark's comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.trajopt.flat_ik import FlatFootIK

TRACKERS = ("qp", "flat")
OBSTACLE_APEX_MARGIN = 0.01  # [m] the baseline's apex is this much above the tallest obstacle
BOX_LIFT = 0.25  # fraction of the swing spent lifting (and lowering) in the box step
QP_ORIENTATION_WEIGHT = (1e-2, 1e-2, 1e-4)  # [cost/rad^2] roll, pitch, yaw of the sole (position: 1/m^2)


def min_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """s, ds/dtau, d2s/dtau2 of the minimum-jerk quintic."""
    return (
        tau**3 * (10 - 15 * tau + 6 * tau**2),
        30 * tau**2 * (1 - tau) ** 2,
        60 * tau * (1 - tau) * (1 - 2 * tau),
    )


def bump(tau: np.ndarray) -> np.ndarray:
    """64 tau^3 (1 - tau)^3: 0 with zero slope and curvature at both ends, 1 at tau = 1/2."""
    return 64 * tau**3 * (1 - tau) ** 3


def yaw_of(R: np.ndarray) -> float:
    """Yaw [rad] of a (nearly flat) rotation: the heading of its x axis in the pelvis x-y plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def flat_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SwingCurve:
    """The baseline's Cartesian sole curve (see the module docstring); positions [m], yaws [rad].

    ``apex`` is the bump height H [m] (``lift = 0``) or the box step's absolute top height [m].
    """

    start: np.ndarray
    end: np.ndarray
    start_yaw: float
    end_yaw: float
    duration: float
    apex: float
    lift: float = 0.0

    @classmethod
    def for_request(cls, request, start_yaw: float, end_yaw: float) -> SwingCurve:
        """The curve from ``request.start`` to ``request.end`` reaching ``request.clearance_z``."""
        bars = request.terrain()
        if not bars:
            mid = 0.5 * (request.start[2] + request.end[2])
            return cls(request.start, request.end, start_yaw, end_yaw, request.duration, request.clearance_z - mid)
        top = max(request.ground_z + b.height for b in bars) + OBSTACLE_APEX_MARGIN
        apex = max(top, request.clearance_z)
        return cls(request.start, request.end, start_yaw, end_yaw, request.duration, float(apex), BOX_LIFT)

    def at(self, t) -> tuple[np.ndarray, np.ndarray]:
        """Sole positions (m, 3) and yaws (m,) at times ``t`` [s]."""
        tau = np.clip(np.atleast_1d(np.asarray(t, dtype=float)) / self.duration, 0.0, 1.0)
        if self.lift == 0.0:
            s = min_jerk(tau)[0]
            p = self.start + np.outer(s, self.end - self.start)
            p[:, 2] += self.apex * bump(tau)
        else:
            a = self.lift
            s = min_jerk(np.clip((tau - a) / (1 - 2 * a), 0.0, 1.0))[0]
            p = self.start + np.outer(s, self.end - self.start)
            up = min_jerk(np.clip(tau / a, 0.0, 1.0))[0]
            down = min_jerk(np.clip((tau - (1 - a)) / a, 0.0, 1.0))[0]
            z0, z1 = self.start[2], self.end[2]
            p[:, 2] = np.where(tau < 0.5, z0 + (self.apex - z0) * up, self.apex + (z1 - self.apex) * down)
        yaw = self.start_yaw + (self.end_yaw - self.start_yaw) * s
        return p, yaw


class Tracker:
    """Solves one sample of the curve: a sole position [m] and yaw [rad] from a nearby configuration."""

    def __init__(self, chain: Chain, kind: str = "qp"):
        if kind not in TRACKERS:
            raise UnknownName("baseline tracker", kind, TRACKERS)
        self.kind = kind
        self.chain = chain
        if kind == "qp":
            from poppy_ctrl.ik import make_solver
            from poppy_ctrl.ik.tasks import OrientationTask

            self._task = OrientationTask(chain.tip, np.eye(3), weight=list(QP_ORIENTATION_WEIGHT))
            self._ik = make_solver("qp", chain, tasks=[self._task], tol=1e-10, max_iter=300, max_restarts=0)
        else:
            self._flat = FlatFootIK(chain)

    def solve(self, position: np.ndarray, yaw: float, q0: np.ndarray) -> np.ndarray:
        if self.kind == "qp":
            self._task.set_target(flat_rotation(yaw))
            return self._ik.solve(position, q0=q0).q
        return self._flat.solve(position, yaw, q0=q0).q


def track(curve: SwingCurve, times: np.ndarray, tracker: Tracker, q_start: np.ndarray) -> np.ndarray:
    """Configurations (m, n) following ``curve`` at ``times`` [s], each solved from the previous one.

    The first sample is ``q_start`` (the curve starts at its sole pose).
    """
    positions, yaws = curve.at(times)
    qs = np.empty((len(times), tracker.chain.n))
    q = np.asarray(q_start, dtype=float)
    for i, (p, y) in enumerate(zip(positions, yaws)):
        q = q_start.copy() if i == 0 and times[0] == 0.0 else tracker.solve(p, float(y), q)
        qs[i] = q
    return qs
