"""Lateral step adjustment (StabilizerGains.step_lateral, poppy_ctrl.walking.stabilizer), end to end in MuJoCo:
the shipped rising-CoM walk at the recommended gains (P 48, BAM's m6 servos), estimated state with the pelvis IMU,
pushed inward (toward the swing foot) with target A's 5 N for 0.1 s at mid single support. With the lateral
stepping the swing sole lands wider, by at least WIDER_MIN, than in the same run without it (measured: 1.4 cm with
the default 3 cm clip; 3.1 cm before the m6 friction budget took the back-EMF out). It does not keep the walk up
(without it this push is taken, with it the robot falls at 5.2 s; docs/physics.md: the sole lands rolled, Poppy
has no ankle roll), so the test pins what the feature does, not a verdict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.robustness import PUSH_DURATION, TARGET_PUSH, push_vector, single_support_middles
from poppy_ctrl.sim.sensors import ImuSpec
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.stabilizer import StabilizerGains
from poppy_ctrl.walking.trajectory import FEET, STANCE, support_phases

ROOT = Path(__file__).resolve().parents[1]
WALK = "walk_forward_rising_real"
WIDER_MIN = 0.01  # [m] the pushed swing sole's touchdown, sideways outward, with lateral stepping against without
SETTLED = 0.1  # [s] after the touchdown, where the sole's position is read

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs():
    sc = load_walk_scenario(ROOT / "tasks" / f"{WALK}.toml")
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    model = sc.spec.model
    sm = default_model(model, servo_model="m6", gains=recommended_gains(model))
    phase, t_mid = single_support_middles(walk)[1]
    push = Push(t_mid - PUSH_DURATION / 2, *push_vector("inward", phase, TARGET_PUSH), PUSH_DURATION)
    out = {
        k: replay(sm, walk, pushes=[push], closed_loop=StabilizerGains(step_lateral=k), model=model, imu=ImuSpec())
        for k in (0.0, 1.0)
    }
    ss = [p for p in support_phases(walk.phase) if p.kind != "double"][1]
    t_touchdown = float(walk.t[min(ss.stop, len(walk.t) - 1)] - walk.t[0])
    swing = 1 - FEET.index(STANCE[phase][0])  # the swing sole of the pushed single support
    return out, t_touchdown, swing


def test_the_pushed_swing_sole_lands_wider(runs):
    out, t_touchdown, swing = runs
    outward = 1.0 if swing == 0 else -1.0  # l_sole: outward is +y (the walk heads along +x)
    width = {}
    for k, r in out.items():
        i = int(np.searchsorted(r.t, t_touchdown + SETTLED))
        assert r.fall_time is None or r.fall_time > r.t[i], f"step_lateral {k}: fell before the touchdown"
        width[k] = outward * float(r.soles[i, swing, 1] - r.soles[i, 1 - swing, 1])
    assert width[1.0] - width[0.0] >= WIDER_MIN, width
