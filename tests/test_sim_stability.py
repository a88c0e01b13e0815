"""The stance's linearised growth rate (poppy_ctrl.sim.stability): the ankle-knee mode of the issue at P 32."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import mujoco
import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.bench import pendulum
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.scenarios import synthesize
from poppy_ctrl.sim.servo import register_gains, servos
from poppy_ctrl.sim.stability import (
    GROWTH_TOL,
    held_stance_growth,
    pitch_error_growth,
    smooth_servos,
    stance_growth_rate,
    with_integral,
)
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]

UNSTABLE_MIN = 0.5  # [1/s] the paper stand's mode at P 32 under m1 grows at least this fast (measured 1.07)
RATIO = 0.78  # knee : ankle of the mode (the 1 : 0.79)
RATIO_TOL = 0.05


def _stability(p: int, servo: str = "m1"):
    sm = default_model("paper", servo_model=servo, gains=MotorGains(p=p))
    return stance_growth_rate(sm, synthesize(sm, "stand", 1.0))


def test_p32_stance_has_the_unstable_ankle_knee_mode():
    st = _stability(32)
    assert st.growth_rate > UNSTABLE_MIN and not st.stable, st
    assert abs(st.mode["l_ankle_y"]) == pytest.approx(1.0, abs=RATIO_TOL)
    assert abs(st.mode["r_ankle_y"]) == pytest.approx(1.0, abs=RATIO_TOL)
    assert abs(st.mode["l_knee_y"]) == pytest.approx(RATIO, abs=RATIO_TOL)
    assert st.mode["l_knee_y"] * st.mode["l_ankle_y"] > 0 and st.mode["l_ankle_y"] * st.mode["r_ankle_y"] > 0


@pytest.mark.parametrize(("p", "servo"), [(40, "m1"), (32, "m6")])
def test_stiffer_servos_make_the_stance_stable(p, servo):
    st = _stability(p, servo)
    assert st.growth_rate <= GROWTH_TOL and st.stable, st


INTEGRAL_RATE_TOL = 0.02  # [1/s] discrete one-step map (1 ms) against the continuous characteristic roots
INTEGRAL_RATE_REL_TOL = 0.03  # relative, the same (the implicit 1 ms step damps the fast roots ~2 %)


@pytest.mark.parametrize("i_register", [4, 64])
def test_the_firmware_integral_state_gives_the_pid_loops_characteristic_roots(i_register):
    # One MX-28 swinging a horizontal arm (gravity's torque has no slope there): J s^3 + c s^2 + kp s + ki = 0.
    servo = servos("m1")[0]
    mass, length, dt = 0.5, 0.15, 0.001
    m = pendulum(servo, mass, length, dt)
    gains = MotorGains(p=32, i=i_register)
    kp, ki, _ = register_gains(servo, gains.p, gains.i, gains.d)
    m.dof_damping[0], m.dof_armature[0] = servo.damping, servo.armature
    m.actuator_gaintype[0] = mujoco.mjtGain.mjGAIN_FIXED
    m.actuator_biastype[0] = mujoco.mjtBias.mjBIAS_AFFINE
    m.actuator_gainprm[0, 0], m.actuator_biasprm[0, :3] = kp, [0.0, -kp, 0.0]
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    A, B = np.zeros((2, 2)), np.zeros((2, 1))
    mujoco.mjd_transitionFD(m, d, 1e-6, True, A, B, None, None)
    aug = with_integral(A, B, [0], np.array([kp]), np.array([ki]), dt)
    rate = float(np.max(np.log(np.abs(np.linalg.eigvals(aug)))) / dt)
    inertia = mass * length**2 + servo.armature
    expected = float(np.max(np.roots([inertia, servo.damping, kp, ki]).real))
    assert rate == pytest.approx(expected, rel=INTEGRAL_RATE_REL_TOL, abs=INTEGRAL_RATE_TOL)
    assert with_integral(A, B, [0], np.array([kp]), np.array([0.0]), dt) is A, "no I register: no integral state"


def test_the_stand_settings_i_register_is_in_the_stance_growth_rate():
    sm = default_model("paper", gains=MotorGains(p=32, i=4, torque_limit=0.7))
    with_i = stance_growth_rate(sm, synthesize(sm, "stand", 1.0)).growth_rate
    assert with_i != pytest.approx(_stability(32).growth_rate, abs=INTEGRAL_RATE_TOL), "the I register is ignored"
    assert with_i > GROWTH_TOL, "still unstable at the stand settings under m1"


GROWTH_FIT_TOL = 0.05  # [1/s] the windowed RMS fit against a known exponential envelope
HELD = 8.0  # [s] the held stance of the closed-loop tests
CANCELLED_HELD_TOL = 0.03  # [1/s] the held stance with the I register cancelled against P 32 alone's


@pytest.mark.parametrize("rate", [0.2, -0.3])
def test_pitch_error_growth_recovers_an_oscillations_envelope(rate):
    t = np.arange(0.0, 20.0, 0.02)
    err = 1e-3 * np.exp(rate * t) * np.sin(2 * np.pi * 0.5 * t)
    fitted, rms = pitch_error_growth(t, err)
    assert fitted == pytest.approx(rate, abs=GROWTH_FIT_TOL)
    assert len(rms) == 9  # 2 s windows over 20 s sampled to 19.98 s


def test_pitch_error_growth_leaves_out_large_errors_and_the_fall():
    t = np.arange(0.0, 20.0, 0.02)
    err = 1e-3 * np.exp(0.2 * t) * np.sin(2 * np.pi * 0.5 * t)
    assert pitch_error_growth(t, err, fall_time=6.0)[0] is None, "only two windows before the fall"
    assert pitch_error_growth(t, err * 1e3)[0] is None, "every window beyond the small-signal bound"


@pytest.mark.parametrize(
    ("args", "needle"),
    [((np.zeros(5), np.zeros(4)), "same length"), ((np.arange(5.0), np.zeros(5), None, 0.0), "window 0.0")],
)
def test_pitch_error_growth_refuses_bad_input(args, needle):
    with pytest.raises(InvalidInput, match=needle):
        pitch_error_growth(*args)


@pytest.fixture(scope="module")
def held_walk():
    """walk_in_place_real cut to one step, its first double support lasting HELD + 0.5 s."""
    sc = load_walk_scenario(ROOT / "tasks" / "walk_in_place_real.toml")
    timing = dataclasses.replace(sc.spec.timing, start=HELD + 0.5)
    cw = checked_walk(dataclasses.replace(sc.spec, steps=sc.spec.steps[:1], timing=timing))
    return planned_walk(cw.trajectory, cw.walk.robot)


def test_held_stance_refuses_a_hold_longer_than_the_first_double_support(held_walk):
    sm = default_model("real")
    with pytest.raises(InvalidInput, match=r"timing\.start >= 20"):
        held_stance_growth(sm, held_walk, 20.0, StabilizerGains(), "real")


@pytest.mark.parametrize("hold", [0.0, -1.0, float("nan")])
def test_held_stance_refuses_a_hold_that_is_not_positive(held_walk, hold):
    with pytest.raises(InvalidInput, match="hold"):
        held_stance_growth(default_model("real"), held_walk, hold, StabilizerGains(), "real")


def test_the_closed_loop_holds_the_p48_stance_and_not_the_stand_registers_one(held_walk):
    # smooth servos (the linearisation's), m1, exact state; goals held, P 32 grows at +0.78 /s (linearised)
    stiff = smooth_servos(default_model("real", gains=recommended_gains("real")))
    p48 = held_stance_growth(stiff, held_walk, HELD, StabilizerGains(), "real", "exact")
    assert p48.fall_time is None and p48.growth_rate is not None and p48.growth_rate < 0, p48
    p32 = held_stance_growth(smooth_servos(default_model("real")), held_walk, HELD, StabilizerGains(), "real", "exact")
    assert p32.fall_time is None and p32.growth_rate > GROWTH_TOL, "P 32: the loop slows the mode, does not stop it"
    stand = smooth_servos(default_model("real", gains=MotorGains(p=32, i=4)))
    pi = held_stance_growth(stand, held_walk, HELD, StabilizerGains(cancel_integral=False), "real", "exact")
    assert pi.fall_time is not None, "P 32 / I 4: the stance is lost even with the closed loop"
    # the controller's cancellation of the I register (shipped, on by default) gives the P 32 loop back
    cancelled = held_stance_growth(stand, held_walk, HELD, StabilizerGains(soft_dcm_scale=False), "real", "exact")
    assert cancelled.fall_time is None, cancelled
    assert cancelled.growth_rate == pytest.approx(p32.growth_rate, abs=CANCELLED_HELD_TOL), (cancelled, p32)
    # and with the soft-servo DCM scale (on by default: 0.2 x 48 / 32) the stance is stable
    scaled = held_stance_growth(stand, held_walk, HELD, StabilizerGains(), "real", "exact")
    assert scaled.fall_time is None and scaled.growth_rate < 0, scaled
