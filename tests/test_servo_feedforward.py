"""The closed loop's servo compensation with the firmware's I register (poppy_ctrl.sim.replay.servo_feedforward)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import integral_handover, servo_feedforward
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk

ROOT = Path(__file__).resolve().parents[1]

TORQUE_TOL = 1e-9  # [N m] kp e + ki z reproduces the asked torque (exact for held rows)
HANDOVER_LEFT = 0.05  # after five time constants the P part carries at most this share of a held torque
HANDOVER_LEFT_3TC = 0.08  # after three (e^-3 = 0.05, the stance's torque drifting slowly)
LOADED = 0.01  # [rad] a P 32 knee's offset under the body's weight is more
START = 9.0  # [s] the held first double support (three time constants of P 32 / I 4: 6.1 s)


def test_integral_handover_gives_the_torque_and_hands_the_static_part_to_the_integral():
    t = np.arange(0.0, 12.0, 0.02)
    kp, ki = np.array([12.6, 30.0]), np.array([6.2, 0.0])  # an MX-28 at P 32 / I 4, and a P-only servo
    u = np.tile([0.5, 0.8], (len(t), 1))  # [N m] held
    e = integral_handover(u, t, kp, ki)
    z = np.concatenate([[0.0], np.cumsum(e[:-1, 0] * np.diff(t))])  # the firmware's integral of the error
    # held rows: the exact update integrates e (which decays exponentially), the rectangle sum only approximates it
    assert kp[0] * e[0, 0] + ki[0] * z[0] == pytest.approx(u[0, 0], abs=TORQUE_TOL)
    assert e[0, 0] == pytest.approx(u[0, 0] / kp[0]), "the integral starts empty: P carries it all"
    late = t >= 5 * kp[0] / ki[0]
    assert np.all(np.abs(kp[0] * e[late, 0]) <= HANDOVER_LEFT * u[0, 0]), "the integral carries the held torque"
    assert np.allclose(e[:, 1], u[:, 1] / kp[1]), "no I register: the P-only offset tau / kp"


@pytest.fixture(scope="module")
def long_stance():
    """walk_in_place_real cut to one step, its first double support held START s."""
    sc = load_walk_scenario(ROOT / "tasks" / "walk_in_place_real.toml")
    spec = dataclasses.replace(
        sc.spec, steps=sc.spec.steps[:1], timing=dataclasses.replace(sc.spec.timing, start=START)
    )
    cw = checked_walk(spec)
    return planned_walk(cw.trajectory, cw.walk.robot)


def test_the_feedforward_without_i_register_is_tau_over_kp_and_with_it_decays_on_a_held_stance(long_stance):
    sm_p = default_model("real", gains=MotorGains(p=32))
    sm_pi = default_model("real", gains=MotorGains(p=32, i=4))
    p_only, pi = servo_feedforward(sm_p, long_stance, "real"), servo_feedforward(sm_pi, long_stance, "real")
    knees = [sm_p.joint_names.index(j) for j in ("l_knee_y", "r_knee_y")]
    assert np.all(np.abs(p_only[0, knees]) > LOADED), "the bent knees carry the body"
    assert np.allclose(pi[0], p_only[0]), "at the start the integral is empty"
    tc = sm_pi.kp("l_knee_y") / sm_pi.ki("l_knee_y")
    t = long_stance.t - long_stance.t[0]
    late = (t >= 3 * tc) & (t <= START - 1.0)
    assert late.sum() > 10
    assert np.all(np.abs(pi[late][:, knees]) <= HANDOVER_LEFT_3TC * np.abs(p_only[late][:, knees])), "not handed over"
