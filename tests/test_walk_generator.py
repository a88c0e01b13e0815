"""The walk generator: footsteps, the CoM plan and the whole-body tracking on both models."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.model import params as P
from poppy_ctrl.walking.com_plan import plan_com
from poppy_ctrl.walking.footsteps import SolePose, Timing, support_sequence, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec, multibody_zmp

SLIP = 1e-4  # [m] this test's own bound on a stance sole's motion (the checker's requirement is 0.5 mm)
TIMING = Timing(single=0.6, double=0.3, start=0.6, end=0.6)


def test_walk_command_places_alternating_feet_and_closes():
    left, right, steps = walk_command(4, 0.05, 0.1, turn=math.radians(10))
    assert [s.side for s in steps] == ["left", "right", "left", "right"]
    assert left.y - right.y == pytest.approx(0.1)
    last, before = steps[-1].pose, steps[-2].pose
    assert last.yaw == pytest.approx(before.yaw), "the last step brings the feet together"
    assert math.hypot(last.x - before.x, last.y - before.y) == pytest.approx(0.1), "side by side, width apart"


def test_com_plan_keeps_the_pendulum_zmp_inside_the_shrunk_soles():
    left, right, steps = walk_command(3, 0.04, 0.142)
    phases = support_sequence(left, right, steps, TIMING)
    margin = 0.01
    plan = plan_com(phases, 0.5, 0.145, 0.05, margin, np.zeros(2), np.array([steps[-1].pose.x, 0.0]))
    for ph in phases:
        if ph.kind == "double":
            continue
        sole = ph.stance()[0]
        t = np.linspace(ph.t0, ph.t1, 9)[1:-1]
        z = plan.zmp(t)
        assert np.all(np.abs(z[:, 1] - sole.y) <= 0.025 - margin + 2e-3), f"ZMP off the {ph.kind} sole: {z[:, 1]}"
    _c, v, a = plan.at(np.array([0.0, plan.duration]))
    assert np.allclose(v, 0, atol=1e-9) and np.allclose(a, 0, atol=1e-9), "starts and ends at rest"


@pytest.mark.parametrize("model", P.MODELS)
def test_generated_walk_keeps_stance_soles_and_reaches_clearance(model):
    gen = WalkGenerator(model)
    left, right, steps = walk_command(2, 0.04, 2 * P.GEOMETRIES[model].sole_lateral)
    walk = gen.generate(WalkSpec(left, right, tuple(steps), TIMING, clearance=0.02, model=model))
    m, d = walk.robot.model, walk.robot.model.createData()
    soles = {f: [] for f in ("l_sole", "r_sole")}
    for q in walk.q:
        pin.framesForwardKinematics(m, d, q)
        for f in soles:
            soles[f].append(d.oMf[m.getFrameId(f)].translation.copy())
    soles = {f: np.array(v) for f, v in soles.items()}
    for ph in walk.phases:
        idx = (walk.t >= ph.t0 - 1e-9) & (walk.t <= ph.t1 + 1e-9)
        for side, pose in (("left", ph.left), ("right", ph.right)):
            if side == ph.swing_side:
                z = soles[side[0] + "_sole"][idx, 2]
                assert z.max() >= 0.02 - 1e-3, f"{side} swing reaches {z.max():.4f} m"
                continue
            p = soles[side[0] + "_sole"][idx]
            err = np.abs(p - [pose.x, pose.y, 0.0]).max()
            assert err < SLIP, f"{side} stance sole moved {err:.2e} m during a {ph.kind} phase"
    lo, hi = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
    assert np.all(walk.q[:, 7:] >= lo - 1e-12) and np.all(walk.q[:, 7:] <= hi + 1e-12), "joint limits"
    zmp = multibody_zmp(walk.robot, walk.q, 1.0 / walk.spec.rate)
    assert np.abs(zmp - walk.zmp_plan).max() < 5e-3, "the corrected plan predicts the multibody ZMP"


def test_sole_pose_corners():
    c = SolePose(1.0, 2.0, math.pi / 2).corners(0.2, 0.1)
    np.testing.assert_allclose(c.min(axis=0), [0.95, 1.9])
    np.testing.assert_allclose(c.max(axis=0), [1.05, 2.1])
