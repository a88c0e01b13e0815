"""Independent validation of a swing on a fine time grid, with Pinocchio (not the optimiser's model).

Every requirement is checked on the samples and reported with its worst value and its tolerance:

========================  =======================================================================
check                     passes when (at every sample unless stated)
========================  =======================================================================
joint limits              lower - 1e-9 rad <= q <= upper + 1e-9 rad
speed limits              |qd| <= velocity_limit (MX-28 330 deg/s, MX-64 378 deg/s) * (1 + 1e-9)
start / end pose          sole within 1e-6 m of the requested start/end position; q = q_start/q_end
rest at the ends          |qd|, |qdd| <= 1e-9 at t = 0 and t = T (rad/s, rad/s^2)
flatness                  angle(sole normal, pelvis z) <= tilt_tol + 1e-4 rad
ground                    sole centre z >= ground - 1e-6 m (piecewise ground on a step)
sole corners              the four sole corners z >= ground - allowance - 1e-6 m
obstacles                 no sole corner/centre strictly inside a bar (x in [x0, x1], z < top - 1e-6 m)
clearance                 sole centre z(T/2) >= clearance height - 1e-6 m
========================  =======================================================================

``allowance`` is how far the endpoint poses' own corners sit below their sole centre (0 for flat
endpoints): a sole that must start tilted cannot do better at t = 0.

The tolerances are the validator's; the optimiser enforces the limits with margins inside them.
Sampling is at ``rate`` Hz (default 1 kHz) plus the exact mid-swing instant.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.trajopt.request import SwingRequest
from poppy_ctrl.trajopt.trajectory import JointTrajectory, Samples
from poppy_ctrl.trajopt.transcription import SOLE_POINTS

LIMIT_TOL = 1e-9  # [rad]
SPEED_TOL = 1e-9  # relative
POSE_TOL = 1e-6  # [m]
REST_TOL = 1e-9  # [rad/s], [rad/s^2]
TILT_TOL_SLACK = 1e-4  # [rad]
HEIGHT_TOL = 1e-6  # [m]
DEFAULT_RATE = 1000.0  # [Hz]


@dataclass(frozen=True)
class Check:
    """One requirement: ``value`` is the worst case (units in ``unit``); ``ok`` if within ``limit``."""

    name: str
    ok: bool
    value: float
    limit: float
    unit: str

    def __str__(self) -> str:
        state = "ok" if self.ok else "VIOLATED"
        return f"{self.name}: {state} (worst {self.value:.6g} {self.unit}, limit {self.limit:.6g})"


@dataclass(frozen=True)
class ValidationReport:
    """All checks plus the peaks the benchmark compares (all over the samples, all joints)."""

    checks: tuple[Check, ...]
    peak_speed: float  # [rad/s]
    peak_speed_ratio: float  # max |qd| / velocity_limit
    peak_acceleration: float  # [rad/s^2]
    peak_jerk: float  # [rad/s^3]
    max_tilt: float  # [rad]
    min_ground_gap: float  # [m] lowest sole centre above the ground
    mid_height: float  # [m] sole centre above the clearance reference at T/2
    samples: int

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.ok]

    def check(self, name: str) -> Check:
        return next(c for c in self.checks if c.name == name)


def _ground_at(x: np.ndarray, request: SwingRequest) -> np.ndarray:
    """Ground height [m] under positions ``x`` (the start plane, or the step's two planes)."""
    z0 = float(request.start[2])
    dz = request.rise
    if dz == 0.0:
        return np.full_like(x, z0)
    edge = request.edge_x()
    return np.where(x < edge, z0, z0 + dz)


def endpoint_allowance(chain: Chain, q_start: np.ndarray, q_end: np.ndarray) -> float:
    """How far [m] the endpoint poses' lowest sole corner sits below their sole centre (>= 0)."""
    worst = 0.0
    for q in (q_start, q_end):
        M = chain.placement(q)
        dz = (M.rotation @ SOLE_POINTS[1:].T)[2]
        worst = max(worst, float(-dz.min()))
    return worst


def validate_samples(
    chain: Chain,
    samples: Samples,
    request: SwingRequest,
    q_start: np.ndarray,
    q_end: np.ndarray,
    mid_q: np.ndarray | None = None,
) -> ValidationReport:
    """Check ``samples`` of a swing against ``request`` (see the module docstring).

    ``mid_q`` is the configuration at exactly T/2 (default: the sample nearest to it).
    """
    q, qd, qdd, jerk = samples.q, samples.qd, samples.qdd, samples.jerk
    checks = []

    lim = max(float(np.max(chain.lower - q)), float(np.max(q - chain.upper)), 0.0)
    checks.append(Check("joint limits", lim <= LIMIT_TOL, lim, LIMIT_TOL, "rad outside"))
    ratio = float(np.max(np.abs(qd) / chain.velocity_limit))
    checks.append(Check("speed limits", ratio <= 1.0 + SPEED_TOL, ratio, 1.0, "x velocity limit"))

    placements = [chain.placement(qi) for qi in q]
    pos = np.array([M.translation for M in placements])
    rot = np.array([M.rotation for M in placements])
    e0 = float(np.linalg.norm(pos[0] - request.start))
    e1 = float(np.linalg.norm(pos[-1] - request.end))
    dq0 = float(np.max(np.abs(q[0] - q_start)))
    dq1 = float(np.max(np.abs(q[-1] - q_end)))
    checks.append(Check("start pose", e0 <= POSE_TOL and dq0 <= LIMIT_TOL, e0, POSE_TOL, "m"))
    checks.append(Check("end pose", e1 <= POSE_TOL and dq1 <= LIMIT_TOL, e1, POSE_TOL, "m"))
    rest = max(float(np.max(np.abs(qd[[0, -1]]))), float(np.max(np.abs(qdd[[0, -1]]))))
    checks.append(Check("rest at the ends", rest <= REST_TOL, rest, REST_TOL, "rad/s or rad/s^2"))

    tilt = np.arccos(np.clip(rot[:, 2, 2], -1.0, 1.0))
    max_tilt = float(tilt.max())
    checks.append(Check("flatness", max_tilt <= request.tilt_tol + TILT_TOL_SLACK, max_tilt, request.tilt_tol, "rad"))

    ground = _ground_at(pos[:, 0], request)
    gap = float(np.min(pos[:, 2] - ground))
    checks.append(Check("ground", gap >= -HEIGHT_TOL, gap, 0.0, "m above"))

    allowance = endpoint_allowance(chain, q_start, q_end)
    pts = pos[:, None, :] + np.einsum("mij,kj->mki", rot, SOLE_POINTS[1:])  # (m, 4, 3)
    corner_gap = float(np.min(pts[..., 2] - _ground_at(pts[..., 0], request) + allowance))
    checks.append(Check("sole corners", corner_gap >= -HEIGHT_TOL, corner_gap, 0.0, "m above"))

    all_pts = np.concatenate([pos[:, None, :], pts], axis=1)  # centre + corners
    depth = 0.0
    for o in request.obstacles:
        inside = (all_pts[..., 0] >= o.x0) & (all_pts[..., 0] <= o.x1)
        top = float(request.start[2]) + o.height - allowance
        if inside.any():
            depth = max(depth, float(np.max(np.where(inside, top - all_pts[..., 2], 0.0))))
    checks.append(Check("obstacles", depth <= HEIGHT_TOL, depth, 0.0, "m inside"))

    q_mid = mid_q if mid_q is not None else q[int(np.argmin(np.abs(samples.t - samples.t[-1] / 2)))]
    z_mid = float(chain.fk(q_mid)[2])
    mid_height = z_mid - (request.clearance_z - request.clearance)
    checks.append(
        Check("clearance", z_mid >= request.clearance_z - HEIGHT_TOL, mid_height, request.clearance, "m at T/2")
    )

    return ValidationReport(
        checks=tuple(checks),
        peak_speed=float(np.max(np.abs(qd))),
        peak_speed_ratio=ratio,
        peak_acceleration=float(np.max(np.abs(qdd))),
        peak_jerk=float(np.max(np.abs(jerk))),
        max_tilt=max_tilt,
        min_ground_gap=gap,
        mid_height=mid_height,
        samples=len(samples.t),
    )


def validate(
    trajectory: JointTrajectory,
    request: SwingRequest,
    q_start: np.ndarray,
    q_end: np.ndarray,
    rate: float = DEFAULT_RATE,
) -> ValidationReport:
    """Sample ``trajectory`` at ``rate`` [Hz] (and exactly at T/2) and check it against ``request``."""
    samples = trajectory.sample(rate)
    mid_q = trajectory.q(trajectory.duration / 2)
    return validate_samples(trajectory.chain, samples, request, q_start, q_end, mid_q)
