"""Servo models: pinned step responses (m1, m6; MX-28, MX-64), firmware registers, backlash, encoder, m6 friction."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.bench import step_response
from poppy_ctrl.sim.firmware import Firmware
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.servo import BACKLASH, ENCODER_RESOLUTION, register_gains, servos

# Position error goal - q [deg] at t = 0, 0.02, 0.05, 0.1, 0.2, 0.5 s after a 10 deg upward goal step, the arm
# (0.5 kg at 0.15 m, 0.74 N m) held horizontal on P 32 first; 1 ms physics. Pinned from this model on
# 2026-12-19: a change to a servo model or to the firmware law moves one of them by more than the tolerance.
# m6 re-pinned 2026-12-20: its friction budget's motor torque is now the winding torque kt I (the back-EMF
# taken out, as BAM's actuator torque has it); before: (-12.068, -11.757, -10.739, -8.515, -4.603, -3.408) and
# (-11.16, -10.175, -6.929, -2.686, -1.751, -1.354).
STEP_TIMES = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5)  # [s]
PINNED = {
    ("m1", "MX-28AT"): (-13.551, -12.49, -8.559, -2.905, -2.97, -3.539),
    ("m1", "MX-64AT"): (-11.89, -10.144, -4.859, -0.027, -1.892, -1.935),
    ("m6", "MX-28AT"): (-12.017, -11.665, -10.286, -6.691, -2.824, -2.519),
    ("m6", "MX-64AT"): (-11.148, -10.036, -5.849, -0.75, -0.744, -1.019),
}
STEP_TOL = 0.05  # [deg] pinned response tolerance
MODEL_DIFF_MIN = 0.5  # [deg] m1 and m6 differ by at least this somewhere (so the pin tells them apart)
PLAY_TOL = 0.02  # [deg] steady-state effect of the backlash vs half the play


@pytest.mark.parametrize("key", sorted(PINNED))
def test_step_response_is_pinned(key):
    model, name = key
    servo = next(s for s in servos(model) if s.name == name)
    r = step_response(servo, MotorGains(p=32))
    got = [math.degrees(r.error[round(t / 0.001)]) for t in STEP_TIMES]
    assert np.allclose(got, PINNED[key], atol=STEP_TOL), f"{key}: {np.round(got, 3).tolist()} vs {PINNED[key]}"


@pytest.mark.parametrize("name", ["MX-28AT", "MX-64AT"])
def test_m1_and_m6_differ_beyond_the_pin_tolerance(name):
    a, b = (np.array(PINNED[(m, name)]) for m in ("m1", "m6"))
    assert np.max(np.abs(a - b)) > MODEL_DIFF_MIN


def test_backlash_leaves_half_the_play_of_steady_error():
    servo = servos("m1")[0]
    with_play = step_response(servo, MotorGains(p=32)).error[-1]
    without = step_response(servo, MotorGains(p=32), backlash=False).error[-1]
    assert math.degrees(abs(with_play - without)) == pytest.approx(math.degrees(BACKLASH / 2), abs=PLAY_TOL)


def test_i_register_removes_steady_error_and_torque_limit_clips():
    servo = servos("m1")[1]
    p_only = step_response(servo, MotorGains(p=32))
    with_i = step_response(servo, MotorGains(p=32, i=4), duration=2.0)
    assert abs(with_i.error[-1]) < 0.5 * abs(p_only.error[-1]), "the I term must pull the sag in"
    limited = step_response(servo, MotorGains(p=32, torque_limit=0.3))
    assert np.abs(limited.torque).max() <= 0.3 * servo.stall_torque + 1e-9


def test_d_register_damps_the_approach():
    servo = servos("m1")[1]
    p_only = step_response(servo, MotorGains(p=32))
    with_d = step_response(servo, MotorGains(p=32, d=40))
    # P only overshoots the sag (error near 0 at 0.1 s); the D register slows the approach
    assert abs(with_d.error[100]) > abs(p_only.error[100]) + 1.0 * math.pi / 180


def test_register_scales_follow_the_e_manual():
    s = servos("m1")[1]
    unit = 0.158 * 12.0 * s.kt / s.resistance
    kp, ki, kd = register_gains(s, 32, 4, 8)
    assert kp == pytest.approx(32 * unit)
    assert ki == pytest.approx(8 * 4 * 1000 / 2048 * unit)  # Ki = I 1000/2048, in P units x 8
    assert kd == pytest.approx(8 * 8 * 4 / 1000 * unit)  # Kd = D 4/1000


def test_float_or_out_of_range_registers_are_refused_by_the_api():
    with pytest.raises(InvalidInput, match=r"P register 32\.5"):
        default_model(gains=MotorGains(p=32.5))
    with pytest.raises(InvalidInput, match="integer in"):
        MotorGains(p=255)
    with pytest.raises(UnknownName, match="m7"):
        default_model(servo_model="m7")
    with pytest.raises(InvalidInput, match="missing"):
        default_model(gains={"l_hip_y": MotorGains()})


def test_encoder_steps_are_0088_deg():
    sm = default_model()
    d = mujoco.MjData(sm.model)
    fw = sm.firmware(d)
    q = np.random.default_rng(1).uniform(-1, 1, len(sm.joint_names))
    enc = fw.encoder(q)
    assert np.allclose(enc / ENCODER_RESOLUTION, np.round(enc / ENCODER_RESOLUTION))
    assert np.all(np.abs(enc - q) <= ENCODER_RESOLUTION / 2 + 1e-15)
    assert math.degrees(ENCODER_RESOLUTION) == pytest.approx(0.088, abs=5e-4)


def _bam_friction(f, motor, external, dq):
    """BAM's friction budget written out independently (Rhoban/bam Model.compute_frictions, model m6)."""
    gear = abs(external * f.load_external - motor * f.load_motor)
    gear_s = abs(external * f.load_external_stribeck - motor * f.load_motor_stribeck)
    s = math.exp(-(abs(dq / f.dtheta_stribeck) ** f.alpha))
    loss = f.base + gear + s * f.stribeck + gear_s * s
    enable = np.sign(external) != np.sign(motor)
    dm, de = abs(external) < abs(motor), abs(external) > abs(motor)
    loss += s * (dm * f.quad_external * external**2 + de * f.quad_motor * motor**2) * enable
    return loss


def test_m6_friction_loss_is_bams_budget():
    sm = default_model(servo_model="m6")
    m = sm.model
    d = mujoco.MjData(m)
    d.qpos[2] = 0.4
    fw = sm.firmware(d)
    rng = np.random.default_rng(3)
    d.qpos[7:] = rng.uniform(-0.3, 0.3, m.nq - 7)
    d.qvel[6:] = rng.uniform(-3, 3, m.nv - 6)
    fw.reset(d.qpos[7:] + 0.1)
    fw.apply()
    mujoco.mj_step(m, d)  # actuator, bias and constraint forces of a real step
    fw.apply()
    for j in sm.joint_names:
        dof = sm.dof_index(j)
        own = [d.efc_force[r] for r in range(d.nefc) if d.efc_type[r] == 1 and d.efc_id[r] == dof]
        ext = d.qfrc_constraint[dof] - d.qfrc_bias[dof] - sum(own)
        # BAM's motor torque is kt I = kt / R V - kt^2 / R omega (MXActuator.compute_torque): here the duty
        # torque (the actuator force) minus the back-EMF, which the model has as joint damping
        motor = d.qfrc_actuator[dof] - sm.servos[j].back_emf * d.qvel[dof]
        want = _bam_friction(sm.servos[j].friction, motor, ext, d.qvel[dof])
        assert m.dof_frictionloss[dof] == pytest.approx(max(want, 1e-9), rel=1e-9, abs=1e-12), j
    assert isinstance(fw, Firmware)


def test_a_replay_on_m6_does_not_depend_on_the_run_before_it():
    """m6 writes its friction budget into the shared MuJoCo model every step; a new run starts from the rest
    values, forwarded (Firmware.reset), so the same replay gives the same trajectory whatever ran before it
    on the model (before: a fall left friction losses and a solver warm start that changed the next run)."""
    from pathlib import Path

    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.sim.replay import Push, replay
    from poppy_ctrl.sim.walk_csv import planned_walk
    from poppy_ctrl.walking.checked import checked_walk
    from poppy_ctrl.walking.stabilizer import StabilizerGains

    sc = load_walk_scenario(Path(__file__).resolve().parents[1] / "tasks" / "walk_in_place_paper.toml")
    cw = checked_walk(sc.spec)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    sm = default_model("paper", servo_model="m6", gains=MotorGains(p=48))
    kw = {"closed_loop": StabilizerGains(), "model": "paper", "state": "exact"}
    first = replay(sm, walk, **kw)
    fell = replay(sm, walk, pushes=[Push(1.0, 60.0, 0.0, 0.3)], **kw)
    assert fell.fall_time is not None
    again = replay(sm, walk, **kw)
    assert np.array_equal(first.q, again.q) and np.array_equal(first.base, again.base)
