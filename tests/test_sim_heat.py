"""The heat figure: RMS winding current / stall current per joint (poppy_ctrl.sim.benchmark.heat)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sim.benchmark import heat
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import replay
from poppy_ctrl.sim.scenarios import synthesize
from poppy_ctrl.sim.servo import SUPPLY_VOLTAGE, servos

STATIC_HEAT_REL_TOL = 0.05  # standing still, the winding and the sampled duty torque agree (within-tick chatter)
STATIC_HEAT_ABS_TOL = 0.005  # [fraction of stall]
HOLD = 0.5  # [s] held after the squat (its end pose loads the knees and ankles)


@pytest.fixture(scope="module")
def run():
    sm = default_model("real")
    r = replay(sm, synthesize(sm, "squat", 1.5), hold=HOLD)
    return sm, r, {j: sm.servos[j].stall_torque for j in sm.joint_names}


@pytest.mark.parametrize("model", ["m1", "m6"])
def test_the_winding_torque_is_the_stall_torque_at_stall_and_zero_at_the_no_load_speed(model):
    mx28 = servos(model)[0]
    no_load_speed = SUPPLY_VOLTAGE / mx28.kt  # [rad/s] the DC motor's: back-EMF = supply voltage
    stall_duty = mx28.kt / mx28.resistance * SUPPLY_VOLTAGE  # duty 1
    assert mx28.winding_torque(stall_duty, 0.0) == pytest.approx(stall_duty)
    assert mx28.winding_torque(stall_duty, no_load_speed) == pytest.approx(0.0, abs=1e-12)


def test_standing_still_the_winding_heat_is_the_holding_torque(run):
    _, r, stall = run
    still = r.t >= 1.5  # the squat ends at rest: the hold has no motion, so no back-EMF
    n0 = int(np.argmax(still))
    walk = dataclasses.replace(r.walk, t=np.array([0.0, HOLD]))
    held = dataclasses.replace(
        r, t=r.t[n0:] - r.t[n0], torque=r.torque[n0:], winding_torque_sq=r.winding_torque_sq[n0:], walk=walk
    )
    w, sampled = heat(held, stall), heat(held, stall, quantity="tick_duty")
    assert max(w.values()) > 0.02, "the squat's end pose loads the joints"
    for j in stall:
        assert w[j] == pytest.approx(sampled[j], rel=STATIC_HEAT_REL_TOL, abs=STATIC_HEAT_ABS_TOL), j


def test_moving_the_winding_heat_leaves_out_the_back_emf(run):
    sm, r, _ = run
    moving = r.t < 1.5
    n = int(np.sum(moving))
    knee = sm.joint_names.index("l_knee_y")
    speed = np.gradient(r.q[:n, knee], r.t[:n])
    assert np.max(np.abs(speed)) > 0.3, "the squat moves the knee"
    # the back-EMF part of the duty torque is not winding current: with it the mean square would be larger
    # where the motor drives the motion (duty and speed of one sign)
    duty = r.torque[1 : n + 1, knee]
    drive = duty * speed > 0
    assert np.mean(r.winding_torque_sq[:n, knee][drive]) < np.mean(duty[drive] ** 2)


def test_heat_over_the_walk_leaves_out_the_hold_and_stops_at_the_fall(run):
    _, r, stall = run
    hold = r.t >= 1.5 - 1e-9
    sq = np.where(hold[:, None], 4.0, 0.0) * np.ones_like(r.winding_torque_sq)
    fake = dataclasses.replace(r, winding_torque_sq=sq)
    assert max(heat(fake, stall).values()) == 0.0, "the walk's ticks only"
    assert min(heat(fake, stall, window="run").values()) > 0.0, "the hold counted"
    early = dataclasses.replace(fake, fall_time=0.5)
    assert max(heat(early, stall, window="run").values()) == 0.0, "nothing after the fall"


@pytest.mark.parametrize(("kwargs", "needle"), [({"quantity": "current"}, '"current"'), ({"window": "all"}, '"all"')])
def test_bad_heat_options_are_refused_by_name(run, kwargs, needle):
    _, r, stall = run
    with pytest.raises(InvalidInput, match=needle):
        heat(r, stall, **kwargs)


@pytest.mark.parametrize(("quantity", "field"), [("winding", "winding_torque_sq"), ("tick_duty", "torque")])
def test_a_run_without_the_quantitys_record_is_refused(run, quantity, field):
    _, r, stall = run
    with pytest.raises(InvalidInput, match=f"no {quantity} torque record"):
        heat(dataclasses.replace(r, **{field: None}), stall, quantity=quantity)
