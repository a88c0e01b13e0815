"""The pelvis yaw closing a narrow double support (side steps): its value against the hip geometry, a closed-chain
IK of the whole model that closes at that yaw and not below it, the errors, and the walks it leaves alone."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import least_squares

from poppy_ctrl.exceptions import TrajectoryInfeasible
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.walking.footsteps import Timing, support_sequence, walk_command
from poppy_ctrl.walking.generator import nominal_posture
from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, offset_at, pelvis_yaw_offsets

ROOT = Path(__file__).resolve().parents[1]
YAW_TOL = 1e-7  # [rad] this test's agreement between the solver and the hip geometry
CLOSED = 1e-7  # [m] a sole this close to its target: the chain closes
OPEN = 1e-4  # [m] a sole at least this far from its target: it does not
TIMING = Timing(single=0.6, double=0.3, start=0.8, end=0.8)


def _robot(model):
    return RobotModel.default("lumped", floating=True, model=model)


def _solver(model):
    robot = _robot(model)
    return robot, ClosureSolver(robot, nominal_posture(robot, math.radians(20)))


def _hip_geometry(robot):
    """Spacing of the hip_z axes and the sole's lateral offset from its axis [m], at the zero pose."""
    m, d = robot.model, robot.model.createData()
    pin.framesForwardKinematics(m, d, pin.neutral(m))
    y = {n: d.oMi[m.getJointId(n)].translation[1] for n in ("l_hip_z", "r_hip_z")}
    sole = d.oMf[m.getFrameId("l_sole")].translation[1]
    return y["l_hip_z"] - y["r_hip_z"], sole - y["l_hip_z"], 2 * sole


@pytest.mark.parametrize("model", P.MODELS)
@pytest.mark.parametrize("d", [0.005, 0.01])
def test_closure_yaw_is_the_hip_geometry_s(model, d):
    robot, solver = _solver(model)
    H, c, w = _hip_geometry(robot)
    expected = math.acos((w - d - 2 * c) / H)  # W(psi) = H cos(psi) + 2 c
    assert solver.width(0.0) == pytest.approx(w, abs=1e-12)
    assert solver.closure_yaw(w - d) == pytest.approx(expected, abs=YAW_TOL)
    assert solver.closure_yaw(w - d, sign=-1.0) == pytest.approx(-expected, abs=YAW_TOL)


def _closed_chain_error(robot, width, yaw):
    """The largest sole error [m] of a least-squares IK of the whole model: both soles flat at yaw 0, ``width``
    apart, the pelvis level at ``yaw`` (orientation fixed), every joint inside its limits."""
    m, d = robot.model, robot.model.createData()
    post = nominal_posture(robot, math.radians(20))
    q = pin.neutral(m)
    q[7:] = post
    z = robot.frame_placement(q, "l_sole").translation[2]
    quat = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, yaw)).coeffs()
    targets = [(m.getFrameId(f), pin.SE3(np.eye(3), np.array([0.0, s * width / 2, z]))) for f, s in
               (("l_sole", 1), ("r_sole", -1))]  # fmt: skip

    def config(x):
        qq = np.zeros(m.nq)
        qq[:3], qq[3:7], qq[7:] = x[:3], quat, x[3:]
        return qq

    def residual(x):
        pin.framesForwardKinematics(m, d, config(x))
        return np.concatenate([pin.log6(T.actInv(d.oMf[f])).vector for f, T in targets])

    lo, hi = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
    best = math.inf
    for hz in (0.0, -yaw, yaw):  # a few starts: the hip yaws at 0 and at either sign of the pelvis yaw
        x0 = np.concatenate([[0.0, 0.0, 0.0], post])
        for j in ("l_hip_z", "r_hip_z"):
            x0[3 + list(robot.model.names[2:]).index(j)] = hz
        x0[3:] = np.clip(x0[3:], lo + 1e-9, hi - 1e-9)
        s = least_squares(residual, x0, bounds=(np.r_[[-1.0] * 3, lo], np.r_[[1.0] * 3, hi]),
                          xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=3000)  # fmt: skip
        pin.framesForwardKinematics(m, d, config(s.x))
        best = min(best, max(np.linalg.norm(d.oMf[f].translation - T.translation) for f, T in targets))
    return best


@pytest.mark.parametrize("model", P.MODELS)
def test_the_closure_yaw_closes_the_linkage_and_a_smaller_yaw_does_not(model):
    robot, solver = _solver(model)
    width = solver.width(0.0) - 0.01
    psi = solver.closure_yaw(width)
    assert _closed_chain_error(robot, width, psi) < CLOSED
    assert _closed_chain_error(robot, width, psi - math.radians(2)) > OPEN
    assert _closed_chain_error(robot, solver.width(0.0), 0.0) < CLOSED, "the zero-pose width closes unyawed"


def test_too_wide_or_too_narrow_a_double_support_is_a_named_error():
    _, paper = _solver("paper")
    with pytest.raises(TrajectoryInfeasible, match="wider than the zero-pose width"):
        paper.closure_yaw(paper.width(0.0) + 0.001)
    _, real = _solver("real")
    # The real robot turns its toes out by at most 25 deg on hip_z: a 15 mm narrower stance needs ~27.5 deg.
    with pytest.raises(TrajectoryInfeasible, match="beyond the hip_z ranges") as e:
        real.closure_yaw(real.width(0.0) - 0.015)
    assert e.value.requirement == "pelvis_yaw"


@pytest.mark.parametrize("stem", ["walk_in_place_paper", "walk_forward_real", "walk_turn_paper", "walk_turn_real"])
def test_walks_without_a_narrow_double_support_keep_the_mean_yaw(stem):
    spec = load_walk_scenario(ROOT / "tasks" / f"{stem}.toml").spec
    _, solver = _solver(spec.model)
    phases = support_sequence(spec.left, spec.right, list(spec.steps), spec.timing)
    assert pelvis_yaw_offsets(solver, phases) is None


@pytest.mark.parametrize("model", P.MODELS)
def test_side_steps_yaw_only_the_narrow_double_supports_and_blend_through_the_swings(model):
    _, solver = _solver(model)
    w = solver.width(0.0)
    left, right, steps = walk_command(4, 0.0, w, lateral=0.01)
    phases = support_sequence(left, right, steps, TIMING)
    offsets = pelvis_yaw_offsets(solver, phases)
    psi = solver.closure_yaw(w - 0.01)
    for ph, off in zip(phases, offsets, strict=True):
        if ph.kind == "double":
            narrow = ph.left.y - ph.right.y < w - 1e-6
            assert off == pytest.approx(psi if narrow else 0.0, abs=1e-12)
    t = np.linspace(0.0, phases[-1].t1, 2001)
    yaw = np.array([offset_at(float(s), phases, offsets) for s in t])
    # continuous: no step larger than the quintic's steepest slope (1.875 psi / single) allows
    assert np.max(np.abs(np.diff(yaw))) <= 1.875 * psi / TIMING.single * (t[1] - t[0]) * (1 + 1e-9)
    assert yaw.min() >= -1e-12 and yaw.max() <= psi + 1e-12
