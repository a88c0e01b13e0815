"""The swing validator rejects a trajectory that breaks exactly one of its requirements, for every requirement.

Each test starts from a planned swing that passes every check, changes its samples (or the request they are
checked against) so that exactly one requirement is broken, and asserts that the validator names exactly that
requirement. The amounts are this file's own constants, chosen just beyond what the requirement allows, so a
check that is removed or loosened (by a factor of ten) lets a broken trajectory through and fails a test here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from poppy_ctrl.trajopt import Obstacle, SwingPlanner, SwingRequest, default_stance_sole
from poppy_ctrl.trajopt.request import SOLE_HALF_LENGTH, SOLE_HALF_WIDTH
from poppy_ctrl.trajopt.trajectory import Samples
from poppy_ctrl.trajopt.validate import validate_samples

RATE = 1000.0  # [Hz] samples checked
SPEED_EXCESS = 1.001  # x velocity limit
POSE_SHIFT = 1e-5  # [m] requested start/end moved by this (the requirement: 1e-6 m)
Q_SHIFT = 1e-7  # [rad] endpoint configuration differs by this (the requirement: 1e-9 rad)
REST_EXCESS = 1e-7  # [rad/s], [rad/s^2] end velocity/acceleration (the requirement: 1e-9)
TILT_EXCESS = 3e-4  # [rad] beyond the flatness tolerance (the requirement allows 1e-4 of slack)
DIP = 1e-4  # [m] sole centre / corner below the ground or inside a bar (the requirement: 1e-6 m)
LIMIT_EXCESS = 1e-7  # [rad] beyond a joint limit (the requirement: 1e-9 rad)
CORNERS = np.array([[sx * SOLE_HALF_LENGTH, sy * SOLE_HALF_WIDTH, 0.0] for sx in (1, -1) for sy in (1, -1)])


@pytest.fixture(scope="module")
def planner() -> SwingPlanner:
    return SwingPlanner()


@pytest.fixture(scope="module")
def step(planner):
    stance = default_stance_sole("left")
    return planner.plan(
        SwingRequest("left", stance - np.array([0.05, 0, 0]), stance + np.array([0.05, 0, 0]), 0.5, 0.03)
    )


@pytest.fixture(scope="module")
def cable_step(planner):
    stance = default_stance_sole("left")
    bar = Obstacle(0.0, 0.008, 0.005)
    return planner.plan(
        SwingRequest(
            "left", stance - np.array([0.085, 0, 0]), stance + np.array([0.105, 0, 0]), 0.8, 0.02, obstacles=(bar,)
        )
    )


def _samples(plan) -> Samples:
    s = plan.trajectory.sample(RATE)
    return Samples(s.t, s.q.copy(), s.qd.copy(), s.qdd.copy(), s.jerk.copy(), s.joint_names)


def _failed(plan, samples=None, request=None, chain=None, q_start=None, q_end=None) -> list[str]:
    traj = plan.trajectory
    report = validate_samples(
        chain or traj.chain,
        samples or _samples(plan),
        request or plan.request,
        plan.q_start if q_start is None else q_start,
        plan.q_end if q_end is None else q_end,
        traj.q(traj.duration / 2),
    )
    return sorted(c.name for c in report.failed)


def _tilt(chain, q) -> float:
    R = chain.placement(q).rotation
    return math.acos(min(1.0, max(-1.0, R[2, 2])))


def _move_sole(chain, q, dz: float = 0.0, pitch: float = 0.0) -> np.ndarray:
    """``q`` changed so that the sole centre moves ``dz`` [m] down-to-up and the sole pitches by ``pitch``
    [rad] about the base y axis, the rest of its position and its roll unchanged (Gauss-Newton)."""
    M0 = chain.placement(q)
    want_p = M0.translation + np.array([0.0, 0.0, dz])
    c, s = math.cos(pitch), math.sin(pitch)
    want_R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]) @ M0.rotation
    q = q.copy()
    for _ in range(20):
        M = chain.placement(q)
        dR = want_R @ M.rotation.T
        w = 0.5 * np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]])
        err = np.concatenate([want_p - M.translation, w[:2]])  # position + roll/pitch (yaw left free)
        J = chain.jacobian6(q)[:5]
        q = q + np.linalg.lstsq(J, err, rcond=None)[0]
    return q


def test_the_unchanged_swings_pass(step, cable_step):
    assert _failed(step) == [], "the reference swing must pass every check for the tests below to mean anything"
    assert _failed(cable_step) == []


def test_joint_limits(step):
    s = _samples(step)
    leg = step.trajectory.chain
    for k, side in ((0, "upper"), (s.q.shape[1] - 1, "lower")):
        # The same trajectory on a leg whose limit is LIMIT_EXCESS inside what the swing uses.
        chain = leg.robot.chain(leg.base, leg.tip)
        if side == "upper":
            chain.upper[k] = float(s.q[:, k].max()) - LIMIT_EXCESS
        else:
            chain.lower[k] = float(s.q[:, k].min()) + LIMIT_EXCESS
        assert _failed(step, chain=chain) == ["joint limits"], f"joint {k} over its {side} limit"


def test_speed_limits(step):
    s = _samples(step)
    chain = step.trajectory.chain
    i = len(s.t) // 3
    k = int(np.argmax(np.abs(s.qd[i]) / chain.velocity_limit))
    s.qd[i, k] = math.copysign(SPEED_EXCESS * chain.velocity_limit[k], s.qd[i, k] or 1.0)
    assert _failed(step, samples=s) == ["speed limits"]


def test_start_and_end_pose(step):
    req = step.request
    assert _failed(step, request=dataclasses.replace(req, start=req.start + np.array([POSE_SHIFT, 0, 0]))) == [
        "start pose"
    ]
    assert _failed(step, request=dataclasses.replace(req, end=req.end + np.array([0, POSE_SHIFT, 0]))) == ["end pose"]
    dq = np.zeros(step.q_start.shape)
    dq[1] = Q_SHIFT
    assert _failed(step, q_start=step.q_start + dq) == ["start pose"], "the start configuration is checked too"
    assert _failed(step, q_end=step.q_end - dq) == ["end pose"], "the end configuration is checked too"


@pytest.mark.parametrize(("index", "which"), [(0, "qd"), (0, "qdd"), (-1, "qd"), (-1, "qdd")])
def test_rest_at_the_ends(step, index, which):
    s = _samples(step)
    getattr(s, which)[index, 2] = REST_EXCESS
    assert _failed(step, samples=s) == ["rest at the ends"]


def test_flatness(step):
    s = _samples(step)
    chain = step.trajectory.chain
    tol = step.request.tilt_tol
    i = int(0.4 * len(s.t))  # mid-air, away from T/2 (checked separately for the clearance)
    q_orig = s.q[i].copy()
    for excess, expected in ((TILT_EXCESS, ["flatness"]), (-TILT_EXCESS, [])):
        lo, hi = 0.0, 0.2  # bisection on the pitch that tilts the sole to tol + excess
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _tilt(chain, _move_sole(chain, q_orig, pitch=mid)) < tol + excess else (lo, mid)
        s.q[i] = _move_sole(chain, q_orig, pitch=hi)
        assert abs(_tilt(chain, s.q[i]) - (tol + excess)) < 1e-6, "test set-up: the tilt was not reached"
        assert _failed(step, samples=s) == expected, f"a sole tilted {excess:+.0e} rad beyond the tolerance"


def test_ground(step):
    s = _samples(step)
    chain = step.trajectory.chain
    i = 1  # just after lift-off: the sole is still at the ground
    above = float(chain.fk(s.q[i])[2] - step.request.start[2])
    s.q[i] = _move_sole(chain, s.q[i], dz=-(above + DIP))
    assert chain.fk(s.q[i])[2] < step.request.start[2] - DIP / 2, "test set-up: the sole is not below the ground"
    # A flat sole below the ground has its corners below it too: both requirements are broken.
    assert _failed(step, samples=s) == ["ground", "sole corners"]


def test_sole_corners(step):
    s = _samples(step)
    chain = step.trajectory.chain
    i = 1
    s.q[i] = _move_sole(chain, s.q[i], pitch=math.radians(1.0))  # toes down by ~1.3 mm, centre where it was
    M = chain.placement(s.q[i])
    corner_z = (M.translation + (M.rotation @ CORNERS.T).T)[:, 2].min()
    assert corner_z < step.request.start[2] - DIP, "test set-up: no corner below the ground"
    assert _tilt(chain, s.q[i]) < step.request.tilt_tol, "test set-up: the sole must stay within the flatness"
    assert _failed(step, samples=s) == ["sole corners"]


def test_obstacles(cable_step):
    req = cable_step.request
    s = _samples(cable_step)
    chain = cable_step.trajectory.chain
    bar = req.obstacles[0]
    lowest = np.inf  # lowest sole point above the bar's span, over the swing
    for q in s.q:
        M = chain.placement(q)
        pts = np.vstack([M.translation, M.translation + (M.rotation @ CORNERS.T).T])
        over = (pts[:, 0] >= bar.x0) & (pts[:, 0] <= bar.x1)
        if over.any():
            lowest = min(lowest, float(pts[over, 2].min()))
    assert math.isfinite(lowest), "test set-up: the sole never passes over the bar"
    taller = Obstacle(bar.x0, bar.x1, lowest - float(req.start[2]) + DIP)
    assert taller.height < req.clearance, "test set-up: the bar must stay below the mid-swing clearance"
    assert _failed(cable_step, request=dataclasses.replace(req, obstacles=(taller,))) == ["obstacles"]


def test_clearance(step):
    req = step.request
    assert _failed(step, request=dataclasses.replace(req, clearance=req.clearance + 10 * DIP)) == ["clearance"]
