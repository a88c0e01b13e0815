"""The controller's cancellation of the servos' I register (poppy_ctrl.walking.servo_integral), the firmware's gear
play on its P + I torque, and the cancellation in the stance's linearisation."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.bench import pendulum
from poppy_ctrl.sim.firmware import Firmware
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import closed_loop_controller, replay
from poppy_ctrl.sim.scenarios import synthesize
from poppy_ctrl.sim.servo import register_gains, servos
from poppy_ctrl.sim.stability import GROWTH_TOL, stance_growth_rate
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.servo_integral import (
    SOFT_DCM_SCALE_MAX,
    IntegralCanceller,
    IntegralCancelling,
    soft_servo_dcm_scale,
)
from poppy_ctrl.walking.stabilizer import SensorFeedback, StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
STAND = MotorGains(p=32, i=4)
TICK = 0.02  # [s]
TIMESTEP = 0.002  # [s] the bench's physics step
TORQUE_TOL = 1e-9  # [N m] the firmware's torque against its formula
# [N m] ki |z - z_est| on the bench, ~1 % of the arm's 0.74 N m gravity load (measured 0.005 at the 10 deg step,
# bounded: +-0.003 over 20 s of sway)
ESTIMATE_TOL = 0.008
P_ONLY_TOL = math.radians(0.15)  # [rad] the cancelled PI servo against the P servo, same goals
CANCELLED_RATE_TOL = 0.005  # [1/s] the cancelled stance's growth against the P servo's (measured <= 0.001)
DIFFERENT = math.radians(1.0)  # [rad] the PI servo left alone leaves the P servo's path by more


def _servo():
    return servos("m1")[0]  # the MX-28 (knees, ankles)


def test_the_gear_play_acts_on_the_p_plus_i_torque():
    servo = _servo()
    m = pendulum(servo, 0.5, 0.15)
    d = mujoco.MjData(m)
    fw = Firmware(m, d, [0], [0], [servo], [STAND])
    fw.reset([0.0])
    kp, ki = fw.kp[0], fw.ki[0]
    h = servo.backlash / 2
    z = 3 * kp * h / ki  # an integral carrying three half-plays' worth of torque
    fw.integral[:] = z
    fw.apply()  # at the goal (q = 0): e = 0; the play takes kp h off the I torque
    assert d.ctrl[0] == pytest.approx(ki * z - kp * h, abs=TORQUE_TOL), "the I torque bypassed the play"
    fw.integral[:] = z
    fw.set_goal([-ki * z / kp])  # P and I cancel: the motor's torque is 0, and so is the output's
    fw.apply()
    assert d.ctrl[0] == pytest.approx(0.0, abs=TORQUE_TOL)


def _bench_run(gains: MotorGains, cancel: bool, seconds: float = 6.0):
    """The loaded arm on 20 ms ticks: goals hold, step up 10 deg at 1 s and sway 5 deg at 0.4 Hz from 3 s; the
    canceller (if ``cancel``) reads the encoder one tick late. Returns (q per tick, ki (z - z_est) per tick)."""
    servo = _servo()
    m = pendulum(servo, 0.5, 0.15, TIMESTEP)
    d = mujoco.MjData(m)
    fw = Firmware(m, d, [0], [0], [servo], [gains])
    fw.reset([0.0])
    kp, ki, _ = register_gains(servo, gains.p, gains.i, gains.d)
    tmax = servo.stall_torque * gains.torque_limit
    c = IntegralCanceller([ki / kp], TICK, [-3.0], [3.0], delay=1, clamp=[tmax / kp])
    ticks = round(seconds / TICK)
    q, w = np.zeros(ticks), np.zeros(ticks)
    buf = [fw.encoder(d.qpos[:1].copy())]
    for k in range(ticks):
        t = k * TICK
        goal = -math.radians(10.0) * (t >= 1.0) - math.radians(5.0) * math.sin(2 * math.pi * 0.4 * t) * (t >= 3.0)
        buf.append(fw.encoder(d.qpos[:1].copy()))
        reading = buf.pop(0)  # one tick late
        sent = c.goal(np.array([goal]), reading) if cancel else np.array([goal])
        q[k] = d.qpos[0]
        w[k] = ki * (fw.integral[0] - c.integral[0]) if cancel else 0.0
        fw.set_goal(sent)
        for _ in range(round(TICK / TIMESTEP)):
            fw.apply()
            mujoco.mj_step(m, d)
    return q, w


def test_the_canceller_tracks_the_firmwares_integral_and_leaves_a_p_servo():
    q_pi, w = _bench_run(STAND, cancel=True)
    assert np.max(np.abs(w)) <= ESTIMATE_TOL, np.max(np.abs(w))
    q_p, _ = _bench_run(MotorGains(p=32), cancel=False)
    q_left, _ = _bench_run(STAND, cancel=False)
    assert np.max(np.abs(q_left - q_p)) > DIFFERENT, "the I register changes the arm's path (else no test)"
    assert np.max(np.abs(q_pi - q_p)) <= P_ONLY_TOL, np.degrees(np.max(np.abs(q_pi - q_p)))


def test_without_an_i_register_the_canceller_passes_the_goals_through_bit_for_bit():
    c = IntegralCanceller(np.zeros(3), TICK, -np.ones(3), np.ones(3))
    goal = np.array([0.1, -0.2, 0.3]) / 3
    assert np.array_equal(c.goal(goal, np.zeros(3)), goal) and np.array_equal(c.goal(goal, goal), goal)


def test_the_goals_sent_stay_inside_the_joint_limits():
    c = IntegralCanceller([0.5], TICK, [-0.1], [0.1])
    for _ in range(200):  # the joint stuck 0.5 rad short: the estimate grows, the offset would leave the limits
        sent = c.goal(np.array([0.09]), np.array([-0.4]))
        assert -0.1 <= sent[0] <= 0.1


def test_the_state_vector_carries_the_canceller_to_the_next_tick():
    # the linearisation probes the canceller through state() / set_state(): a copy must send the same goals
    a = IntegralCanceller([0.5, 0.2], TICK, -np.ones(2), np.ones(2), delay=1)
    for k in range(4):
        a.goal(np.array([0.1, -0.1]) * k, np.array([0.02, 0.01]) * k)
    b = IntegralCanceller([0.5, 0.2], TICK, -np.ones(2), np.ones(2), delay=1)
    b.set_state(a.state())
    goal, y = np.array([0.3, -0.2]), np.array([0.05, 0.04])
    assert np.array_equal(a.goal(goal, y), b.goal(goal, y)) and np.array_equal(a.state(), b.state())
    with pytest.raises(InvalidInput, match="state must have shape"):
        b.set_state(np.zeros(3))


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [({"rate": [-0.1]}, ">= 0"), ({"rate": [math.nan]}, ">= 0"), ({"dt": 0.0}, "tick dt"), ({"delay": 6}, "delay"),
     ({"delay": True}, "delay"), ({"delay": 1.0}, "delay"), ({"lower": [0.0, 1.0]}, "lower"),
     ({"clamp": [-1.0]}, "clamp >= 0")],
)  # fmt: skip
def test_bad_canceller_arguments_are_refused(kwargs, needle):
    args = {"rate": [0.5], "dt": TICK, "lower": [-1.0], "upper": [1.0], **kwargs}
    with pytest.raises(InvalidInput, match=needle):
        IntegralCanceller(**args)


def test_the_cancel_integral_gain_must_be_a_bool():
    with pytest.raises(InvalidInput, match="cancel_integral"):
        StabilizerGains(cancel_integral=1)
    with pytest.raises(InvalidInput, match="cancel_integral"):
        stance_growth_rate(default_model("paper"), synthesize(default_model("paper"), "stand", 1.0), cancel_integral=1)


def _stand(servo: str, gains: MotorGains, cancel: bool) -> float:
    sm = default_model("paper", servo_model=servo, gains=gains)
    return stance_growth_rate(sm, synthesize(sm, "stand", 1.0), cancel_integral=cancel).growth_rate


def test_the_cancellation_in_the_linearisation_gives_the_p_servos_stance_back():
    # m6 at P 32: stable without I, the I register makes it grow, the cancellation (its own code, probed) removes it
    p_only, pi, cancelled = _stand("m6", MotorGains(p=32), False), _stand("m6", STAND, False), _stand("m6", STAND, True)
    assert p_only <= GROWTH_TOL and pi > 5 * GROWTH_TOL, (p_only, pi)
    assert cancelled <= GROWTH_TOL, cancelled
    assert _stand("m6", MotorGains(p=32), True) == p_only, "no I register: nothing to cancel"
    # m1: the P 32 mode itself is left (the DCM feedback is not in the linearisation), the I register's share gone
    m1_p, m1_cancelled = _stand("m1", MotorGains(p=32), False), _stand("m1", STAND, True)
    assert m1_cancelled == pytest.approx(m1_p, abs=CANCELLED_RATE_TOL), (m1_cancelled, m1_p)


@pytest.fixture(scope="module")
def short_walk():
    sc = load_walk_scenario(ROOT / "tasks" / "walk_in_place_real.toml")
    cw = checked_walk(dataclasses.replace(sc.spec, steps=sc.spec.steps[:2]))
    return planned_walk(cw.trajectory, cw.walk.robot)


def test_at_the_recommended_gains_the_cancellation_changes_nothing(short_walk):
    sm = default_model("real", gains=recommended_gains("real"))
    loop = closed_loop_controller(sm, short_walk, StabilizerGains(), "real")
    assert isinstance(loop, SensorFeedback), "no I register: the loop is not wrapped"
    on = replay(sm, short_walk, closed_loop=StabilizerGains(), model="real")
    off = replay(sm, short_walk, closed_loop=StabilizerGains(cancel_integral=False), model="real")
    assert np.array_equal(on.q, off.q) and np.array_equal(on.goal, off.goal) and np.array_equal(on.base, off.base)


def test_with_the_i_register_the_closed_loop_sends_the_cancelled_goals(short_walk):
    sm = default_model("real", gains=STAND)
    assert isinstance(closed_loop_controller(sm, short_walk, StabilizerGains(), "real"), IntegralCancelling)
    assert not isinstance(
        closed_loop_controller(sm, short_walk, StabilizerGains(cancel_integral=False), "real"), IntegralCancelling
    )


@pytest.mark.parametrize(("p", "scale"), [(32, 1.5), (48, 1.0), (64, 1.0), (16, SOFT_DCM_SCALE_MAX), (24, 2.0)])
def test_the_soft_servo_dcm_scale(p, scale):
    assert soft_servo_dcm_scale(p) == pytest.approx(scale)


@pytest.mark.parametrize("p", [0, -3, 255, math.nan, True, "32"])
def test_a_bad_p_register_for_the_soft_dcm_scale_is_refused(p):
    with pytest.raises(InvalidInput, match="p_register"):
        soft_servo_dcm_scale(p)


def test_the_soft_dcm_scale_applies_while_an_i_register_is_cancelled(short_walk):
    stand = default_model("real", gains=STAND)
    base = StabilizerGains().dcm
    loop = closed_loop_controller(stand, short_walk, StabilizerGains(), "real")
    assert loop.stabilizer.gains.dcm == pytest.approx(base * 48 / 32)
    off = closed_loop_controller(stand, short_walk, StabilizerGains(soft_dcm_scale=False), "real")
    assert off.stabilizer.gains.dcm == base
    acting = closed_loop_controller(stand, short_walk, StabilizerGains(cancel_integral=False), "real")
    assert acting.stabilizer.gains.dcm == base, "the integral acting: no scale"
    p32 = closed_loop_controller(default_model("real", gains=MotorGains(p=32)), short_walk, StabilizerGains(), "real")
    assert p32.stabilizer.gains.dcm == base, "no I register: no scale"
    with pytest.raises(InvalidInput, match="soft_dcm_scale"):
        StabilizerGains(soft_dcm_scale=0)


def test_a_canceller_refuses_limits_crossed_a_bad_start_integral_bad_shapes_and_a_state_before_its_first_tick():
    with pytest.raises(InvalidInput, match="lower <= upper"):
        IntegralCanceller(rate=[0.5], dt=TICK, lower=[1.0], upper=[-1.0])
    c = IntegralCanceller(rate=[0.5], dt=TICK, lower=[-1.0], upper=[1.0])
    for z0 in ([math.nan], [0.0, 0.0]):
        with pytest.raises(InvalidInput, match="z0 must be finite"):
            c.reset(z0)
    with pytest.raises(InvalidInput, match="goal and position must have shape"):
        c.goal([0.0, 0.0], [0.0])
    with pytest.raises(InvalidInput, match="no state before its first tick"):
        c.state()
