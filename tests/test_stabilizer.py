"""The closed loop's controller (poppy_ctrl.walking.stabilizer), without a simulator: what it sends for a given
measured state. The CoM-shift map is checked by forward kinematics (Pinocchio) with the soles held; the
safety property (goals inside the joint bounds and the motors' speeds) on every tick of adversarial inputs."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.footsteps import Timing, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec
from poppy_ctrl.walking.stabilizer import StabilizerGains, WalkStabilizer, joint_bounds

DT = 0.02  # [s] the walk's control period (50 Hz)
SHIFT = np.array([0.002, -0.001])  # [m] a small CoM shift for the first-order check
SHIFT_TOL = 0.1  # relative error of the CoM shift achieved (first order in a 2 mm shift)
SOLE_TOL = 5e-5  # [m] the soles must stay put to this (second order)
STEP = 0.002  # [m] a small touchdown shift for the first-order check of the step map
STEP_TOL = 1e-9  # [m] the touchdown shift commanded at the end of a single support
BOUND_TOL = 1e-12  # [rad]
LATERAL_ROLL_MAX = math.radians(2.0)  # [rad] the swing sole's roll per cm of lateral shift (no ankle roll): at most
# Robotis datasheets at 12 V: no-load speeds (MX-28AT 55 rpm, MX-64AT 63 rpm), restated by this test.
NO_LOAD_SPEED = {"MX-28AT": 55 * 2 * math.pi / 60, "MX-64AT": 63 * 2 * math.pi / 60}
MOTOR = {"hip_x": "MX-28AT", "hip_z": "MX-28AT", "hip_y": "MX-64AT", "knee_y": "MX-28AT", "ankle_y": "MX-28AT"}
MOTOR_ABS_X = "MX-64AT"  # Poppy's torso roll (poppy-humanoid's configuration)


@pytest.fixture(scope="module", params=["paper", "real"])
def plan(request):
    model = request.param
    gen = WalkGenerator(model)
    left, right, steps = walk_command(2, 0.03, 2 * P.GEOMETRIES[model].sole_lateral)
    timing = Timing(single=0.6, double=0.3, start=0.6, end=0.6)
    g = gen.generate(WalkSpec(left, right, tuple(steps), timing, clearance=0.02, model=model))
    robot = RobotModel.default("lumped", floating=True, model=model)
    m, d = robot.model, robot.model.createData()
    com = np.array([pin.centerOfMass(m, d, q) for q in g.q])
    return model, robot, list(g.phase), np.array(g.q), com


def _stabilizer(plan, gains=None, names=None, feedforward=None):
    model, robot, phase, q, com = plan
    names = list(robot.model.names[2:]) if names is None else names
    return WalkStabilizer(robot, names, phase, q, com, DT, model=model, gains=gains, feedforward=feedforward)


def _plan_velocity(com):
    return np.gradient(com, DT, axis=0)


def test_on_plan_state_the_goals_are_the_plan(plan):
    _, _, _, q, com = plan
    st = _stabilizer(plan, StabilizerGains(dcm=0.3, servo_feedforward=False))
    vel = _plan_velocity(com)
    for k in range(len(q)):
        np.testing.assert_allclose(st.goal(k, com[k], vel[k]), q[k, 7:], atol=1e-12)


def test_a_dcm_error_shifts_the_com_against_it(plan):
    """Ahead of the plan (DCM error +x) -> the CoM is moved back (-x) relative to the soles, and vice versa."""
    _, _, _, q, com = plan
    st = _stabilizer(plan, StabilizerGains(dcm=0.5, servo_feedforward=False, dcm_integral=0.0))
    vel = _plan_velocity(com)
    k = len(q) // 2
    st.goal(k, com[k] + [0.01, -0.004, 0.0], vel[k])
    np.testing.assert_allclose(st.last_com_shift, [-0.005, 0.002], atol=1e-12)


def test_the_integral_acts_sagittally_and_is_bounded_by_the_clip(plan):
    """A steady DCM error behind the plan: the integral part grows along the heading only, at K_i x error x dt
    per tick, and never asks for more than the clip."""
    _, _, _, _, com = plan
    gains = StabilizerGains(dcm=0.0, servo_feedforward=False, dcm_integral=2.0, max_com_shift=0.01)
    st = _stabilizer(plan, gains)
    vel = _plan_velocity(com)
    err = np.array([-0.02, 0.005, 0.0])  # behind the plan and to the left
    k = 1
    st.goal(k, com[k] + err, vel[k])
    h = st.heading[k]
    np.testing.assert_allclose(st.last_com_shift, -2.0 * h * (h @ err[:2]) * DT, atol=1e-12)
    for _ in range(500):
        st.goal(k, com[k] + err, vel[k])
    assert np.linalg.norm(st.last_com_shift) <= gains.max_com_shift + 1e-12
    assert abs(st.last_com_shift @ np.array([-h[1], h[0]])) < 1e-12, "no lateral integral"


@pytest.mark.parametrize("which", ["double", "left", "right"])
def test_the_com_shift_map_moves_the_com_with_the_soles_held(plan, which):
    """Joints + M_k dc, the base re-placed so the left sole keeps its world pose: the CoM moves by dc (first
    order), the right sole stays, the CoM height holds."""
    _, robot, phase, q, _ = plan
    st = _stabilizer(plan, StabilizerGains(dcm=0.0, servo_feedforward=False))
    k = [i for i, p in enumerate(phase) if p == which][len([p for p in phase if p == which]) // 2]
    m, d = robot.model, robot.model.createData()
    q0 = q[k].copy()
    q1 = q0.copy()
    q1[7:] += st.maps[k] @ SHIFT
    lf, rf = m.getFrameId("l_sole"), m.getFrameId("r_sole")

    def placed(qq):  # the base moved so that the left sole is where it is in q0
        pin.framesForwardKinematics(m, d, q0)
        target = d.oMf[lf].copy()
        pin.framesForwardKinematics(m, d, qq)
        base = pin.XYZQUATToSE3(qq[:7])
        new_base = target * d.oMf[lf].inverse() * base
        out = qq.copy()
        out[:7] = pin.SE3ToXYZQUAT(new_base)
        return out

    q1 = placed(q1)
    pin.framesForwardKinematics(m, d, q0)
    r0 = d.oMf[rf].translation.copy()
    pin.framesForwardKinematics(m, d, q1)
    r1 = d.oMf[rf].translation.copy()
    shift = pin.centerOfMass(m, d, q1) - pin.centerOfMass(m, d, q0)
    assert np.linalg.norm(shift[:2] - SHIFT) < SHIFT_TOL * np.linalg.norm(SHIFT), shift
    assert abs(shift[2]) < SHIFT_TOL * np.linalg.norm(SHIFT), "the CoM height must hold"
    assert np.linalg.norm(r1 - r0) < SOLE_TOL, "the other sole must stay put"


@pytest.mark.parametrize("which", ["left", "right"])
def test_the_step_map_moves_the_swing_sole_along_the_heading(plan, which):
    """Joints + S_k d in single support, the base re-placed so the stance sole keeps its world pose: the swing
    sole moves by d along the planned heading (first order), the CoM stays (its share is 0 in single support)."""
    st = _stabilizer(plan, StabilizerGains(dcm=0.0, servo_feedforward=False))
    k, moved, com_moved, _ = _swing_sole_moved_by(plan, which, st.step_maps)
    want = STEP * np.array([*st.heading[k], 0.0])
    assert np.linalg.norm(moved - want) < SHIFT_TOL * STEP, moved
    assert np.linalg.norm(com_moved) < SHIFT_TOL * STEP, "the CoM must stay"


def _swing_sole_moved_by(plan, which: str, maps):
    """Joints + maps[k] * STEP at the middle tick k of the ``which`` single support, the base re-placed so the stance
    sole keeps its world pose. Returns (k, the swing sole's translation [m], the CoM's [m], its rotation [rad])."""
    _, robot, phase, q, _ = plan
    ks = [i for i, p in enumerate(phase) if p == which]
    k = ks[len(ks) // 2]
    m, d = robot.model, robot.model.createData()
    stance, swing = (m.getFrameId("l_sole"), m.getFrameId("r_sole"))[:: 1 if which == "left" else -1]
    q0 = q[k].copy()
    q1 = q0.copy()
    q1[7:] += maps[k] * STEP
    pin.framesForwardKinematics(m, d, q0)
    target, s0, c0 = d.oMf[stance].copy(), d.oMf[swing].copy(), pin.centerOfMass(m, d, q0)
    pin.framesForwardKinematics(m, d, q1)
    q1[:7] = pin.SE3ToXYZQUAT(target * d.oMf[stance].inverse() * pin.XYZQUATToSE3(q1[:7]))
    pin.framesForwardKinematics(m, d, q1)
    moved = d.oMf[swing].translation - s0.translation
    rotated = float(np.linalg.norm(pin.log3(s0.rotation.T @ d.oMf[swing].rotation)))
    return k, moved, pin.centerOfMass(m, d, q1) - c0, rotated


@pytest.mark.parametrize("error", [-0.025, 0.025, -0.015])
def test_a_sagittal_dcm_error_moves_the_touchdown_beyond_the_deadband(plan, error):
    """A sagittal DCM error held through the first single support moves the swing sole's touchdown by that
    error (the sign of the error: a robot pushed back steps back), clipped; below the deadband it moves nothing
    and the goals are the step-less loop's."""
    _, _, phase, _q, com = plan
    gains = StabilizerGains(dcm=0.2, dcm_integral=0.0, servo_feedforward=False)
    st, ref = _stabilizer(plan, gains), _stabilizer(plan, replace(gains, step=0.0))
    vel = _plan_velocity(com)
    ss = [i for i, p in enumerate(phase) if p != "double"]
    last = next(i for i in ss if phase[i + 1] == "double")
    for k in range(last + 1):
        c = com[k].copy()
        if phase[k] != "double":
            c[:2] += error * st.heading[k]
        goal, goal_ref = st.goal(k, c, vel[k]), ref.goal(k, c, vel[k])
    want = 0.0 if abs(error) <= gains.step_deadband else float(np.clip(error, -gains.max_step, gains.max_step))
    assert st.step_shift == pytest.approx(want, abs=STEP_TOL)
    if want == 0.0:
        np.testing.assert_allclose(goal, goal_ref, atol=BOUND_TOL)
    else:
        assert np.abs(goal - goal_ref).max() > 10 * BOUND_TOL


@pytest.mark.parametrize("which", ["left", "right"])
def test_the_lateral_step_map_moves_the_swing_sole_sideways(plan, which):
    """Joints + S_k^lat d in single support, the base re-placed so the stance sole keeps its world pose: the swing
    sole moves by d to the left of the heading (first order), the CoM stays, and the sole rolls (Poppy has no
    ankle roll: a flat sole cannot move sideways) by at most LATERAL_ROLL_MAX per cm."""
    st = _stabilizer(plan, StabilizerGains(dcm=0.0, servo_feedforward=False, step_lateral=1.0))
    k, moved, com_moved, roll = _swing_sole_moved_by(plan, which, st.step_maps_lateral)
    want = STEP * np.array([*st.lateral[k], 0.0])
    assert np.linalg.norm(moved - want) < SHIFT_TOL * STEP, moved
    assert np.linalg.norm(com_moved) < SHIFT_TOL * STEP, "the CoM must stay"
    assert 0 < roll <= LATERAL_ROLL_MAX * STEP / 0.01, roll


def _lateral_run(plan, gains, error_out: float):
    """The loop through the first single support with a lateral DCM error held there: ``error_out`` [m] toward the
    swing sole's outside. Returns (the stabiliser, the last goal, the swing sole's sign: +1 left)."""
    _, _, phase, _q, com = plan
    st = _stabilizer(plan, gains)
    vel = _plan_velocity(com)
    ss = [i for i, p in enumerate(phase) if p != "double"]
    last = next(i for i in ss if phase[i + 1] == "double")
    out = 1.0 if st._moving[ss[0]] == 0 else -1.0
    for k in range(last + 1):
        c = com[k].copy()
        if phase[k] != "double":
            c[:2] += out * error_out * st.lateral[k]
        goal = st.goal(k, c, vel[k])
    return st, goal, out


@pytest.mark.parametrize("error_out", [0.025, 0.045, -0.025, 0.015])
def test_a_lateral_dcm_error_moves_the_touchdown_sideways_beyond_the_deadband(plan, error_out):
    """A lateral DCM error held through the first single support moves the swing sole's touchdown sideways by that
    error (outward: a robot pushed toward its swing side steps wider), clipped by max_step_lateral; below the
    deadband nothing moves and the goals are those of the loop without lateral stepping."""
    gains = StabilizerGains(dcm=0.2, dcm_integral=0.0, servo_feedforward=False, step_lateral=1.0, min_sole_gap=0.0)
    st, goal, out = _lateral_run(plan, gains, error_out)
    _, goal_ref, _ = _lateral_run(plan, replace(gains, step_lateral=0.0), error_out)
    m = gains.max_step_lateral
    want = 0.0 if abs(error_out) <= gains.step_lateral_deadband else out * float(np.clip(error_out, -m, m))
    assert st.step_shift_lateral == pytest.approx(want, abs=STEP_TOL)
    if want == 0.0:
        np.testing.assert_allclose(goal, goal_ref, atol=BOUND_TOL)
    else:
        assert np.abs(goal - goal_ref).max() > 10 * BOUND_TOL


INWARD_ROOM = 0.01  # [m] the planned gap minus min_sole_gap in the inward-limit test


def test_an_inward_lateral_step_stops_at_the_min_sole_gap(plan):
    """An error toward the stance sole asks the swing sole to step inward: it stops INWARD_ROOM inside the planned
    touchdown, where the soles' centres are min_sole_gap apart sideways."""
    _, _, phase, _q, _com = plan
    st0 = _stabilizer(plan, StabilizerGains(step_lateral=1.0, servo_feedforward=False))
    k0 = next(i for i, p in enumerate(phase) if p != "double")
    k = max(i for i in range(k0, int(st0._touchdown[k0])) if st0._progress[i] <= st0.gains.step_freeze)  # last update
    f = int(st0._moving[k])
    td = int(st0._touchdown[k])
    gap = abs(float(st0.lateral[k] @ (st0.plan_soles[td, f] - st0.plan_soles[td, 1 - f])))
    gains = StabilizerGains(dcm=0.2, dcm_integral=0.0, servo_feedforward=False, step_lateral=1.0,
                            min_sole_gap=gap - INWARD_ROOM)  # fmt: skip
    st, _, out = _lateral_run(plan, gains, -0.025)
    assert st.step_shift_lateral == pytest.approx(-out * INWARD_ROOM, abs=STEP_TOL)
    st, _, out = _lateral_run(plan, replace(gains, min_sole_gap=gap + 0.01), -0.025)
    assert st.step_shift_lateral == pytest.approx(0.0, abs=STEP_TOL)  # already narrower than allowed: no inward step


LAG = -0.025  # [m] a steady sagittal lag behind the plan, beyond the deadband
PUSH_ERROR = 0.05  # [m] a sagittal DCM error that appears in single support only (a push), on top of the lag
LAG_LEARNT_TOL = 0.25  # relative: the lag learnt over the walk's first double supports (0.3 s time constant)


@pytest.mark.parametrize("lag_time, push", [(0.0, 0.0), (0.3, 0.0), (0.3, PUSH_ERROR)])
def test_the_deadband_is_measured_from_the_double_supports_lag(plan, lag_time, push):
    """A steady lag held from the start (double supports included): with step_lag_time > 0 it is learnt and moves
    no touchdown (the integral's business), with 0 the absolute deadband steps on it; an error that appears in
    single support on top of the lag clears the deadband from the lag and moves the touchdown by the whole error."""
    _, _, phase, _q, com = plan
    gains = StabilizerGains(dcm=0.2, dcm_integral=0.0, servo_feedforward=False, step_lag_time=lag_time)
    st = _stabilizer(plan, gains)
    vel = _plan_velocity(com)
    ss = [i for i, p in enumerate(phase) if p != "double"]
    last = next(i for i in ss if phase[i + 1] == "double")
    for k in range(last + 1):
        c = com[k].copy()
        c[:2] += (LAG + (push if phase[k] != "double" else 0.0)) * st.heading[k]
        st.goal(k, c, vel[k])
    assert st.step_lag == (0.0 if lag_time == 0 else pytest.approx(LAG, rel=LAG_LEARNT_TOL))
    e = LAG + push
    stepped = abs(e - st.step_lag) > gains.step_deadband
    want = float(np.clip(e, -gains.max_step, gains.max_step)) if stepped else 0.0
    assert st.step_shift == pytest.approx(want, abs=STEP_TOL)
    assert stepped == (lag_time == 0.0 or push != 0.0)


def test_goals_stay_inside_the_bounds_and_speeds_on_every_tick(plan):
    """Adversarial measurements (the CoM metres away, 10 m/s) with the largest gain: every goal is inside the
    joint bounds and within the motor's no-load speed x one tick of the previous goal."""
    model, robot, _, q, com = plan
    names = list(robot.model.names[2:])
    st = _stabilizer(plan, StabilizerGains(dcm=5.0, max_com_shift=0.1, servo_feedforward=False))
    lo, hi = joint_bounds(robot, names, model)
    if model == "real":
        for i, j in enumerate(names):
            if j in P.REAL_MOTOR_CONFIG:
                a, b = P.real_range_deg(j)
                assert lo[i] >= math.radians(a) - BOUND_TOL and hi[i] <= math.radians(b) + BOUND_TOL, j
    m = robot.model
    speed = np.array([NO_LOAD_SPEED[MOTOR_ABS_X if j == "abs_x" else MOTOR[j[2:]]] for j in names])
    assert np.all(speed > 0)
    rng = np.random.default_rng(11)
    prev = None
    for k in range(len(q)):
        c = com[k] + rng.normal(0, 1.0, 3)
        v = rng.normal(0, 10.0, 3)
        g = st.goal(k, c, v)
        assert np.all(g >= lo - BOUND_TOL) and np.all(g <= hi + BOUND_TOL), f"tick {k}"
        iq = [m.joints[m.getJointId(j)].idx_q for j in names]
        assert np.all(g >= m.lowerPositionLimit[iq] - BOUND_TOL) and np.all(g <= m.upperPositionLimit[iq] + BOUND_TOL)
        if prev is not None:
            assert np.all(np.abs(g - prev) <= speed * DT * (1 + 1e-9)), f"tick {k}: faster than the motors"
        prev = g


def test_feedforward_is_added_and_the_joint_order_is_the_callers(plan):
    _, robot, _, q, com = plan
    names = list(robot.model.names[2:])[::-1]
    ff = np.tile(np.linspace(-0.01, 0.01, len(names)), (len(q), 1))
    st = _stabilizer(plan, StabilizerGains(dcm=0.0, dcm_integral=0.0), names=names, feedforward=ff)
    k = len(q) // 3
    expected = q[k, 7:][::-1] + ff[k]
    lo, hi = st.lower, st.upper
    np.testing.assert_allclose(st.goal(k, com[k], np.zeros(3)), np.clip(expected, lo, hi), atol=1e-12)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dcm": -0.1},
        {"dcm": math.nan},
        {"dcm": 6.0},
        {"max_com_shift": math.inf},
        {"max_com_shift": -1.0},
        {"dcm_integral": -1.0},
        {"dcm_integral": 21.0},
        {"step": -1.0},
        {"max_step": 0.5},
        {"step_deadband": math.nan},
        {"step_freeze": 1.5},
        {"step_lag_time": -0.1},
        {"step_lag_time": 11.0},
        {"step_lateral": -0.5},
        {"step_lateral": 5.5},
        {"max_step_lateral": -0.01},
        {"max_step_lateral": 0.07},
        {"step_lateral_deadband": math.nan},
        {"step_lateral_deadband": 0.2},
        {"min_sole_gap": -0.01},
        {"min_sole_gap": 0.31},
    ],
)
def test_bad_gains_are_refused(kwargs):
    with pytest.raises(InvalidInput, match=next(iter(kwargs))):
        StabilizerGains(**kwargs)


def test_bad_inputs_are_refused(plan):
    _, robot, _, q, com = plan
    st = _stabilizer(plan)
    with pytest.raises(InvalidInput, match="finite"):
        st.goal(0, np.array([math.nan, 0, 0]), np.zeros(3))
    for soles in (np.zeros(3), np.full((2, 3), math.nan)):
        with pytest.raises(InvalidInput, match="soles"):
            st.goal(0, com[0], np.zeros(3), soles=soles)
    with pytest.raises(InvalidInput, match="feedforward"):
        _stabilizer(plan, feedforward=np.zeros((3, 3)))
    with pytest.raises(InvalidInput, match="do not match"):
        _stabilizer(plan, names=["l_hip_x"])
    with pytest.raises(InvalidInput, match="phase"):
        WalkStabilizer(robot, list(robot.model.names[2:]), ["flying"] * len(q), q, com, DT)


def test_bad_plan_shapes_and_period_are_refused(plan):
    _, robot, phase, q, com = plan
    names = list(robot.model.names[2:])
    with pytest.raises(InvalidInput, match="plan shapes"):
        WalkStabilizer(robot, names, phase, q[:-1], com, DT)
    with pytest.raises(InvalidInput, match="tick period"):
        WalkStabilizer(robot, names, phase, q, com, 0.0)


class _FixedEstimator:
    """An estimator stub: always the same CoM state (the plan's at tick k plus an offset)."""

    def __init__(self, com, vel):
        self.com, self.vel = com, vel

    def reset(self):
        pass

    def update(self, sensors, phase):
        from poppy_ctrl.walking.estimator import StateEstimate

        return StateEstimate(t=sensors.t, base=np.zeros(7), base_velocity=np.zeros(6), com=self.com,
                             com_velocity=self.vel)  # fmt: skip


@pytest.mark.parametrize("p_register", [32, 48, 128])
def test_on_the_encoders_alone_the_dcm_gain_falls_as_the_servos_stiffen(plan, p_register):
    """SensorFeedback scales the proportional DCM gain by min(1, DCM_REFERENCE_P / P) on a tick without an IMU
    reading (stiff servos carry out the correction of an estimate blind to the sole's roll); with one, not."""
    from poppy_ctrl.robot_io.interface import Imu, Sensors
    from poppy_ctrl.walking.stabilizer import DCM_REFERENCE_P, SensorFeedback

    _, robot, phase, q, com = plan
    k = len(q) // 2
    offset = np.array([0.01, -0.004, 0.0])
    gains = StabilizerGains(dcm=0.5, servo_feedforward=False, dcm_integral=0.0)
    n = len(robot.model.names[2:])
    enc = Sensors(t=0.0, position=np.zeros(n), temperature=np.zeros(n), voltage=12.0)
    imu = Sensors(t=0.0, position=np.zeros(n), temperature=np.zeros(n), voltage=12.0,
                  imu=Imu(orientation=np.array([0.0, 0.0, 0.0, 1.0]), angular_rate=np.zeros(3)))  # fmt: skip
    vel = _plan_velocity(com)
    for sensors, scale in ((enc, min(1.0, DCM_REFERENCE_P / p_register)), (imu, 1.0)):
        fb = SensorFeedback(_stabilizer(plan, gains), _FixedEstimator(com[k] + offset, vel[k]), phase, p_register)
        fb.goal(k, sensors)
        np.testing.assert_allclose(fb.stabilizer.last_com_shift, -0.5 * scale * offset[:2], atol=1e-12)


def test_bad_p_register_and_dcm_scale_are_refused(plan):
    from poppy_ctrl.walking.stabilizer import SensorFeedback

    _, _, phase, _, com = plan
    st = _stabilizer(plan)
    with pytest.raises(InvalidInput, match="p_register"):
        SensorFeedback(st, _FixedEstimator(com[0], com[0]), phase, p_register=0)
    with pytest.raises(InvalidInput, match="dcm_scale"):
        st.goal(0, com[0], np.zeros(3), dcm_scale=1.5)
