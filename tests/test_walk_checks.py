"""The independent walk checker: valid walks pass, each broken requirement is caught by its own check,
the physics it computes agree with analytic cases, and the walk CSV round-trips and rejects bad files."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
import walk_scenarios as ws

from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation, UnknownName, WalkInfeasible
from poppy_ctrl.walking import WalkTrajectory, check_walk, checks, support_phases
from poppy_ctrl.walking.checks import LIMIT_TOL, Check, hull_margin, lie_derivatives, sole_rectangle
from poppy_ctrl.walking.trajectory import FEET, STANCE

ROUND_TRIP_TOL = 1e-12  # [m, rad]
STATIC_ZMP_TOL = 1e-9  # [m] a motionless robot's ZMP is its CoM projection
SLIP_OK_TOL = 1e-6  # [m, rad] the synthetic walks keep the stance soles still to this
TIME = 2.0  # [s] end of the single support in ws.one_leg
CHECK_UNIT_TOL = 1e-12  # [m, rad, ratio] the check functions' worst values on hand-made series


@pytest.fixture(scope="module", params=ws.MODELS)
def robot(request):
    return ws.robot(request.param)


@pytest.fixture(scope="module")
def standing(robot):
    return ws.standing(robot)


@pytest.fixture(scope="module")
def one_leg(robot):
    return ws.one_leg(robot)


def failed_names(report) -> set[str]:
    return {c.name for c in report.failed}


# --------------------------------------------------------------------------------------------- valid walks
@pytest.mark.parametrize("scenario", ["standing", "sway", "one_leg"])
def test_valid_walks_pass_every_check(robot, scenario):
    traj = {"standing": ws.standing, "sway": ws.sway, "one_leg": ws.one_leg}[scenario](robot)
    report = check_walk(traj, robot)
    assert report.passed, [c.message() for c in report.failed]
    report.raise_if_failed()  # no exception
    assert report.min_zmp_margin > 0.0
    assert max(s.position for s in report.phase_slip) < SLIP_OK_TOL
    assert max(s.rotation for s in report.phase_slip) < SLIP_OK_TOL
    assert all(0.0 <= v <= 0.7 for v in report.peak_torque_ratio.values())
    assert set(report.rms_torque_ratio) == set(traj.joint_names)
    assert all(report.rms_torque_ratio[j] <= report.peak_torque_ratio[j] + 1e-12 for j in traj.joint_names)
    json.dumps(report.to_dict())  # the JSON report serialises


def test_one_leg_walk_has_the_phases_the_checks_need(one_leg):
    phases = support_phases(one_leg.phase)
    assert [(p.kind, p.stance) for p in phases] == [("left", ("l_sole",)), ("double", ("l_sole", "r_sole"))]
    assert phases[0].swing == ("r_sole",)
    assert phases[0].stop == phases[1].start


def test_standing_torques_are_symmetric_and_carry_the_weight(robot, standing):
    report = check_walk(standing, robot)
    for joint in ("knee_y", "ankle_y", "hip_y"):
        assert report.peak_torque_ratio[f"l_{joint}"] == pytest.approx(report.peak_torque_ratio[f"r_{joint}"], abs=1e-6)
    assert report.peak_torque_ratio["l_knee_y"] > 0.05, "a crouched stance loads the knees"


# --------------------------------------------------------------------------------------------- broken walks
def _down(robot):
    traj = ws.standing(robot)
    q = traj.q.copy()
    q[:, 2] -= 0.002  # [m] both soles 2 mm into the ground
    return dataclasses.replace(traj, q=q), {}


def _fall(robot):
    traj = ws.standing(robot)
    q = traj.q.copy()
    q[:, 2] -= 0.5 * 1.5 * 9.81 * (traj.t - traj.t[0]) ** 2  # [m] falling at 1.5 g
    return dataclasses.replace(traj, q=q), {}


def _beyond_hip_z(robot):
    """The swing hip yaws 3 deg past its upper limit (slowly, the foot in the air)."""
    return ws.one_leg(robot, swing_yaw=(ws.joint_range(robot, "r_hip_z")[1] + math.radians(3.0), 1.0, 0.5))


def _fast_hip_z(robot):
    """The swing hip yaws out and back within its range, peaking at 1.1 x the motor's no-load speed."""
    lo, hi = ws.joint_range(robot, "r_hip_z")
    angle = 0.8 * (hi if hi > -lo else lo)
    speed = robot.model.velocityLimit[6 + list(robot.model.names[2:]).index("r_hip_z")]
    duration = abs(angle) * math.pi / (1.1 * speed)  # peak speed of the bump: angle pi / duration
    return ws.one_leg(robot, swing_yaw=(angle, duration, 0.8))


BROKEN = {
    # check: (builder, where the worst value must be)
    "slip_position": (lambda r: (ws.one_leg(r, stance_drift=1e-3), {}), "l_sole"),
    "slip_rotation": (lambda r: (ws.one_leg(r, stance_yaw=math.radians(0.3)), {}), "l_sole"),
    "zmp": (lambda r: (ws.one_leg(r, com_offset=(0.0, 0.035)), {}), "l_sole"),
    "torque": (lambda r: (ws.one_leg(r, knee=math.radians(25.0)), {}), "l_knee_y"),
    "joint_limits": (lambda r: (_beyond_hip_z(r), {}), "r_hip_z"),
    "real_range": (lambda r: (ws.standing(r), {"real_range": {"l_knee_y": (0.0, math.radians(25.0))}}), "l_knee_y"),
    "joint_speed": (lambda r: (_fast_hip_z(r), {}), "r_hip_z"),
    "clearance": (lambda r: (ws.one_leg(r, lift=0.003), {}), "r_sole"),
    "touchdown_tilt": (lambda r: (ws.one_leg(r, touchdown_pitch=math.radians(3.0)), {}), "r_sole"),
    "touchdown_height": (lambda r: (ws.one_leg(r, hover=0.003), {}), "r_sole"),
    "ground": (_down, "l_sole"),
    "friction": (lambda r: (ws.one_leg(r, com_sway=(-0.002, 0.5)), {"mu": 0.01}), "l_sole"),
    "contact_split": (lambda r: (ws.sway(r, period=1.0), {"mu": 0.02}), "l_sole+r_sole"),
}


@pytest.mark.parametrize("check", sorted(BROKEN))
def test_each_broken_requirement_is_caught_by_its_own_check(robot, check):
    build, where = BROKEN[check]
    traj, kwargs = build(robot)
    report = check_walk(traj, robot, **kwargs)
    assert failed_names(report) == {check}, [c.message() for c in report.failed]
    with pytest.raises(WalkInfeasible) as info:
        report.raise_if_failed()
    err = info.value
    assert err.requirement == check and err.where == where
    assert err.time is not None and traj.t[0] <= err.time <= traj.t[-1]
    assert check in str(err) and where in str(err) and f"t = {err.time:.3f} s" in str(err)


def test_broken_touchdowns_and_swings_are_located_at_their_phase(robot):
    tilt = check_walk(ws.one_leg(robot, touchdown_pitch=math.radians(3.0)), robot).check("touchdown_tilt")
    assert tilt.time == pytest.approx(TIME) and tilt.worst == pytest.approx(math.radians(3.0), rel=1e-6)
    low = check_walk(ws.one_leg(robot, lift=0.003), robot).check("clearance")
    assert low.time == pytest.approx(TIME / 2) and low.worst == pytest.approx(0.003, abs=1e-9)


def test_slip_is_measured_from_the_start_of_the_contact(robot):
    report = check_walk(ws.one_leg(robot, stance_drift=1e-3), robot)
    # the stance sole slides 1 mm during the single support and stays there in the double support
    assert report.check("slip_position").worst == pytest.approx(1e-3, abs=1e-9)
    assert report.phase_slip[1].position == pytest.approx(1e-3, abs=1e-9)


def test_a_falling_robot_has_no_zmp(robot):
    traj, _ = _fall(robot)
    report = check_walk(traj, robot)
    zmp = report.check("zmp")
    assert not zmp.passed and zmp.worst == -math.inf and "no contact force" in zmp.where


def test_an_outside_zmp_in_double_support_also_has_no_split(robot):
    # a static lean: the CoM 3 cm in front of the toes (the pelvis moved forward with the feet fixed)
    q = ws.crouch(robot)
    feet = [ws.Task(f, robot.frame_placement(q, f)) for f in ("l_sole", "r_sole")]
    toes = robot.frame_placement(q, "l_sole").translation[0] + 0.0725
    q = ws.solve(robot, q, [*feet, ws.Task(None, np.array([toes + 0.03, 0.0, 0.0]), rows=(0,))])
    traj = ws.walk(robot, ["double"] * 20, np.tile(q, (20, 1)))
    report = check_walk(traj, robot)
    assert {"zmp", "contact_split"} <= failed_names(report)
    assert report.min_zmp_margin == pytest.approx(-0.03, abs=1e-3)


# --------------------------------------------------------------------------------------------- physics
def test_finite_differences_match_an_analytic_motion(robot):
    """Lie-group central differences vs the exact velocity/acceleration of a smooth motion, 50 Hz."""
    model = robot.model
    w = 2 * math.pi * 1.5  # [rad/s] a 1.5 Hz motion
    dt = 0.02
    t = np.arange(101) * dt
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    amp_p, amp_th = np.array([0.05, 0.03, 0.02]), 0.2
    amp_j = np.linspace(0.05, 0.2, model.nv - 6)
    q = np.empty((len(t), model.nq))
    v_true = np.empty((len(t), model.nv))
    a_true = np.empty((len(t), model.nv))
    for k, tk in enumerate(t):
        s, c = math.sin(w * tk), math.cos(w * tk)
        p, pd, pdd = amp_p * s, amp_p * w * c, -amp_p * w**2 * s
        th, thd, thdd = amp_th * s, amp_th * w * c, -amp_th * w**2 * s
        R = pin.exp3(axis * th)
        q[k, :3] = p
        q[k, 3:7] = pin.Quaternion(R).coeffs()
        q[k, 7:] = amp_j * s
        omega = axis * thd  # body angular velocity (fixed axis)
        v_true[k, :3] = R.T @ pd
        v_true[k, 3:6] = omega
        v_true[k, 6:] = amp_j * w * c
        a_true[k, :3] = R.T @ pdd - np.cross(omega, R.T @ pd)
        a_true[k, 3:6] = axis * thdd
        a_true[k, 6:] = -amp_j * w**2 * s
    v, a = lie_derivatives(model, q, dt)
    wdt2 = (w * dt) ** 2
    v_scale = np.abs(v_true).max(axis=0)
    a_scale = np.abs(a_true).max(axis=0)
    v_err = (np.abs(v - v_true)[1:-1] / v_scale).max(axis=0)
    a_err = (np.abs(a - a_true)[1:-1] / a_scale).max(axis=0)
    # documented: (w dt)^2 / 6 on v and (w dt)^2 / 12 on a inside, for a component of frequency w (joints and
    # the body angular velocity here); the body-frame linear velocity mixes the translation with the
    # rotation (frequencies up to 2 w in the products), so its bound is looser
    assert v_err[3:].max() <= 1.2 * wdt2 / 6, (v_err, wdt2 / 6)
    assert a_err[3:].max() <= 1.2 * wdt2 / 12, (a_err, wdt2 / 12)
    assert v_err[3:].min() >= 0.8 * wdt2 / 6, "the docstring's estimate should be tight, not just a bound"
    assert v_err[:3].max() <= 2 * wdt2 / 6 and a_err[:3].max() <= 2 * wdt2 / 12
    ends = [0, -1]
    assert (np.abs(v - v_true)[ends] / v_scale).max() <= 1.2 * wdt2 / 3
    assert (np.abs(a - a_true)[ends] / a_scale).max() <= 1.2 * w * dt


def test_static_zmp_is_the_com_projection(robot, standing):
    report = check_walk(standing, robot)
    np.testing.assert_allclose(report.zmp, report.com[:, :2], atol=STATIC_ZMP_TOL)


def test_dynamic_zmp_moves_against_the_com_acceleration(robot):
    """Cart-table check on the sway: ZMP_x ~ c_x - c_z * cdd_x / g (small angular momentum)."""
    amplitude, period = 0.01, 1.0
    traj = ws.sway(robot, amplitude=amplitude, period=period)
    report = check_walk(traj, robot, mu=0.5)
    w = 2 * math.pi / period
    cdd = -amplitude * w**2 * np.sin(w * traj.t)
    cart = report.com[:, 0] - report.com[:, 2] * cdd / 9.81
    inner = slice(1, -1)
    dynamic = np.abs(report.com[:, 0] - cart).max()  # [m] the size of the dynamic term (~2 cm here)
    assert dynamic > 0.015
    # the rest is the angular momentum of the pelvis pitching and the legs (about a fifth here)
    assert np.abs(report.zmp[inner, 0] - cart[inner]).max() < 0.25 * dynamic


def test_zmp_agrees_with_the_root_wrench_of_inverse_dynamics(robot):
    """Two Pinocchio paths: centroidal momentum rate (the checker) vs the RNEA root wrench (here)."""
    traj = ws.sway(robot, amplitude=0.01, period=1.0)
    report = check_walk(traj, robot, mu=0.5)
    model, data = robot.model, robot.model.createData()
    v, a = lie_derivatives(model, traj.q, traj.dt)
    for k in range(0, len(traj), 7):
        tau = pin.rnea(model, data, traj.q[k], v[k], a[k])
        pin.forwardKinematics(model, data, traj.q[k])  # rnea does not fill data.oMi
        world = data.oMi[1].act(pin.Force(tau[:6]))  # total contact wrench about the world origin
        zmp = np.array([-world.angular[1], world.angular[0]]) / world.linear[2]
        np.testing.assert_allclose(report.zmp[k], zmp, atol=1e-9)


def test_hull_margin_is_a_signed_distance():
    # a unit square given with an interior point and a point on an edge, in no particular order
    pts = np.array([[1.0, 1.0], [0.0, 0.0], [0.5, 0.5], [1.0, 0.0], [0.5, 0.0], [0.0, 1.0]])
    p = np.array([[0.5, 0.5], [0.9, 0.5], [1.3, 0.5], [1.3, 1.4], [0.5, -0.2]])
    margin = hull_margin(np.repeat(pts[None], len(p), axis=0), p)
    np.testing.assert_allclose(margin, [0.5, 0.1, -0.3, -0.5, -0.2], atol=1e-12)  # -0.5: nearest is the corner


@pytest.mark.parametrize(("model", "size"), [("paper", (0.145, 0.05)), ("real", (0.144, 0.052))])
def test_sole_rectangle_comes_from_the_foot_box(model, size):
    robot = ws.robot(model)
    half = np.array(size) / 2
    np.testing.assert_allclose(sole_rectangle(robot, "l_sole"), [-half[0], half[0], -half[1], half[1]], atol=1e-12)
    np.testing.assert_allclose(sole_rectangle(robot, "r_sole", (0.144, 0.052)), [-0.072, 0.072, -0.026, 0.026])
    with pytest.raises(InvalidInput, match="sole_size"):
        sole_rectangle(robot, "l_sole", (0.144, -1.0))


def test_check_refuses_bad_settings_and_other_models(robot, standing):
    with pytest.raises(InvalidInput, match="mu"):
        check_walk(standing, robot, mu=-0.5)
    with pytest.raises(InvalidInput, match="joints"):
        check_walk(standing, ws.RobotModel.default("legs", floating=True))
    with pytest.raises(InvalidInput, match="real_range"):
        check_walk(standing, robot, real_range={"nose": (0, 1)})


# --------------------------------------------------------------------------------------------- CSV
@pytest.mark.parametrize("units", ["rad", "deg"])
def test_csv_round_trip(tmp_path, robot, one_leg, units):
    path = tmp_path / "walk.csv"
    one_leg.to_csv(path, robot, units=units)
    back = WalkTrajectory.read_csv(path, robot, units=units)
    assert back.phase == one_leg.phase and back.joint_names == one_leg.joint_names
    np.testing.assert_allclose(back.t, one_leg.t, atol=ROUND_TRIP_TOL, rtol=0)
    np.testing.assert_allclose(back.q, one_leg.q, atol=ROUND_TRIP_TOL, rtol=0)
    np.testing.assert_allclose(back.zmp_plan, one_leg.zmp_plan, atol=ROUND_TRIP_TOL, rtol=0)
    with path.open() as f:
        header = next(csv.reader(f))
    assert header[:9] == ["t", "phase", "base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw"]
    assert header[-11:] == [
        *("com_x", "com_y", "com_z", "zmp_x", "zmp_y"),
        *("l_sole_x", "l_sole_y", "l_sole_z", "r_sole_x", "r_sole_y", "r_sole_z"),
    ]
    # the checker gives the same verdict on the file as on the object
    assert check_walk(back, robot).passed


def _rewrite(path, edit):
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    edit(rows)
    with path.open("w", newline="") as f:
        csv.writer(f).writerows(rows)


def _set(column, line, value):
    def edit(rows):
        rows[line - 1][rows[0].index(column)] = value

    return edit


def _drop(column):
    def edit(rows):
        i = rows[0].index(column)
        for row in rows:
            del row[i]

    return edit


def _unit_quaternion_broken(rows):
    i = rows[0].index("base_qw")
    rows[4][i] = repr(float(rows[4][i]) * 1.01)


BAD_FILES = {
    "missing column": (_drop("l_knee_y"), r"missing column.*l_knee_y"),
    "bad phase": (_set("phase", 3, "hop"), r'line 3, column phase: "hop"'),
    "NaN": (_set("com_x", 4, "nan"), r"line 4, column com_x.*not finite"),
    "not a number": (_set("base_x", 6, "abc"), r'line 6, column base_x: "abc" is not a number'),
    "non-uniform t": (_set("t", 7, "0.1234"), r"line 7, column t.*uniform"),
    "non-unit quaternion": (_unit_quaternion_broken, r"line 5, columns base_qx..base_qw.*norm"),
    "joint in degrees": (_set("l_knee_y", 8, "20.0"), r"line 8, column l_knee_y.*units=deg"),
    "sole moved": (_set("l_sole_x", 9, "0.5"), r"line 9, column l_sole_x.*forward kinematics"),
}


@pytest.mark.parametrize("problem", sorted(BAD_FILES))
def test_bad_csv_is_refused_naming_file_line_and_column(tmp_path, robot, one_leg, problem):
    edit, message = BAD_FILES[problem]
    path = tmp_path / "walk.csv"
    one_leg.to_csv(path, robot)
    _rewrite(path, edit)
    with pytest.raises(InvalidInput, match=message) as info:
        WalkTrajectory.read_csv(path, robot)
    assert str(path) in str(info.value)


def test_csv_of_an_out_of_limit_walk_is_not_written(tmp_path, robot):
    traj = _beyond_hip_z(robot)
    path = tmp_path / "walk.csv"
    with pytest.raises(JointLimitViolation, match="r_hip_z"):
        traj.to_csv(path, robot)
    assert list(tmp_path.iterdir()) == []


def test_walk_trajectory_validates_its_samples(robot, standing):
    with pytest.raises(InvalidInput, match="phase"):
        dataclasses.replace(standing, phase=("double",) * (len(standing) - 1) + ("hop",))
    q = standing.q.copy()
    q[3, 5] = 0.5
    with pytest.raises(InvalidInput, match="quaternion"):
        dataclasses.replace(standing, q=q)
    t = standing.t.copy()
    t[5] += 1e-3
    with pytest.raises(InvalidInput, match="uniform"):
        dataclasses.replace(standing, t=t)
    with pytest.raises(InvalidInput, match="units"):
        standing.to_csv("unused.csv", robot, units="grad")


def test_double_support_split_is_a_feasible_contact_wrench(robot):
    """On a dynamic sway: the two sole wrenches add up to the dynamics' total, each CoP lies in its sole,
    normal forces are non-negative and friction is inside the pyramid."""
    mu = 0.5
    traj = ws.sway(robot, amplitude=0.01, period=1.0)
    report = check_walk(traj, robot, mu=mu)
    model, data = robot.model, robot.model.createData()
    v, a = lie_derivatives(model, traj.q, traj.dt)
    rect = sole_rectangle(robot, "l_sole")
    for k in range(0, len(traj), 5):
        tau = pin.rnea(model, data, traj.q[k], v[k], a[k])
        pin.framesForwardKinematics(model, data, traj.q[k])
        total = data.oMi[1].act(pin.Force(tau[:6]))  # about the world origin
        force, moment = np.zeros(3), np.zeros(3)
        for i, foot in enumerate(("l_sole", "r_sole")):
            M = data.oMf[model.getFrameId(foot)]
            w = report.contact_wrench[k, i]
            force += w[:3]
            moment += w[3:] + np.cross(M.translation, w[:3])
            f_local, n_local = M.rotation.T @ w[:3], M.rotation.T @ w[3:]
            assert f_local[2] >= -1e-6
            if f_local[2] > 1e-3:
                cop = np.array([-n_local[1], n_local[0]]) / f_local[2]
                assert rect[0] - 1e-6 <= cop[0] <= rect[1] + 1e-6 and rect[2] - 1e-6 <= cop[1] <= rect[3] + 1e-6
            assert abs(f_local[0]) <= mu / math.sqrt(2) * f_local[2] + 1e-6
            assert abs(f_local[1]) <= mu / math.sqrt(2) * f_local[2] + 1e-6
        np.testing.assert_allclose(force, total.linear, atol=1e-6)
        np.testing.assert_allclose(moment, total.angular, atol=1e-6)


def test_report_summarises_for_json(robot, one_leg):
    report = check_walk(one_leg, robot)
    d = json.loads(json.dumps(report.to_dict()))
    assert d["passed"] is True and d["rms_advice"] == pytest.approx(0.2)
    assert [c["name"] for c in d["checks"]] == [c.name for c in report.checks]
    assert d["min_zmp_margin_m"] == pytest.approx(report.min_zmp_margin)
    assert len(d["series"]["t"]) == len(one_leg) and len(d["series"]["zmp"][0]) == 2
    assert [s["kind"] for s in d["phase_slip"]] == ["left", "double"]
    assert d["max_pelvis_roll_deg"] == pytest.approx(math.degrees(report.max_pelvis_roll))
    assert report.rms_within_advice == all(v <= 0.2 for v in report.rms_torque_ratio.values())


def test_csv_needs_a_planned_zmp_and_the_walks_model(tmp_path, robot, standing):
    with pytest.raises(InvalidInput, match="zmp_plan"):
        dataclasses.replace(standing, zmp_plan=None).to_csv(tmp_path / "walk.csv", robot)
    assert list(tmp_path.iterdir()) == []
    paper, real = ws.robot("paper"), ws.robot("real")
    path = tmp_path / "paper.csv"
    ws.standing(paper).to_csv(path, paper)
    with pytest.raises(InvalidInput, match=r"another model|outside the joint limits"):
        WalkTrajectory.read_csv(path, real)
    _rewrite(path, lambda rows: [row.append("1.0") for row in rows])  # an extra, unnamed column
    with pytest.raises(InvalidInput, match="unknown column"):
        WalkTrajectory.read_csv(path, paper)


def test_split_does_not_depend_on_the_qp_backend(robot):
    traj = ws.sway(robot, amplitude=0.01, period=1.0, cycles=1)
    default = check_walk(traj, robot)
    prox = check_walk(traj, robot, backend="proxsuite")
    np.testing.assert_allclose(default.torque, prox.torque, atol=1e-4)  # [N m] solver tolerances


# --------------------------------------------------------------------------------------------- one function per check
# Each check function on hand-made series (no robot): it passes at its limit, fails past it, and locates the
# worst value in time and joint/foot. The removal probes above break each one through check_walk.
T5 = np.array([0.0, 0.1, 0.2, 0.3, 0.4])  # [s] five samples
NAMES = ("a", "b")
PHASES = ("double", "left", "left", "left", "double")  # the right sole swings over samples 1..3


def _stance(phase=PHASES) -> np.ndarray:
    return np.array([[f in STANCE[p] for f in FEET] for p in phase])


def _located(check: Check, passed: bool, worst: float, time: float | None, where: str) -> None:
    assert (check.passed, check.time, check.where) == (passed, time, where), check.message()
    assert check.worst == pytest.approx(worst, abs=CHECK_UNIT_TOL), check.message()


def test_check_joint_limits_locates_the_largest_excess():
    joints = np.zeros((5, 2))
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    joints[1, 0] = 1.0 + 0.5 * LIMIT_TOL  # inside the slack
    _located(checks.check_joint_limits(T5, joints, lo, hi, NAMES), True, 0.5 * LIMIT_TOL, 0.1, "a")
    joints[3, 1] = -1.2
    _located(checks.check_joint_limits(T5, joints, lo, hi, NAMES), False, 0.2, 0.3, "b")


def test_check_real_range_bounds_only_the_named_joints():
    joints = np.zeros((5, 2))
    joints[:, 0] = 5.0  # [rad] joint "a" has no real range here
    joints[2, 1] = 0.6
    check = checks.check_real_range(T5, joints, {"b": (-0.5, 0.5)}, NAMES)
    assert check.name == "real_range"
    _located(check, False, 0.1, 0.2, "b")
    _located(checks.check_real_range(T5, joints, {"b": (-0.7, 0.7)}, NAMES), True, -0.1, 0.2, "b")
    with pytest.raises(UnknownName, match="c"):
        checks.check_real_range(T5, joints, {"c": (0.0, 1.0)}, NAMES)


def test_check_joint_speed_against_the_ratio():
    ratio = np.full((5, 2), 0.5)
    ratio[4, 1] = 1.0
    _located(checks.check_joint_speed(T5, ratio, 1.0, NAMES), True, 1.0, 0.4, "b")
    _located(checks.check_joint_speed(T5, ratio, 0.9, NAMES), False, 1.0, 0.4, "b")


@pytest.mark.parametrize(("fn", "unit"), [("check_slip_position", "m"), ("check_slip_rotation", "rad")])
def test_check_slip_per_foot(fn, unit):
    slip = np.zeros((5, 2))
    slip[2, 0] = 2e-3
    check = getattr(checks, fn)(T5, slip, 1e-3)
    assert check.unit == unit
    _located(check, False, 2e-3, 0.2, "l_sole")
    _located(getattr(checks, fn)(T5, slip, 2e-3), True, 2e-3, 0.2, "l_sole")


def test_stance_slip_is_relative_to_the_start_of_each_contact():
    stance = _stance(("double", "left", "double", "double", "right"))
    pos = np.zeros((5, 2, 3))
    pos[2:, 1, 0] = 0.01  # the right sole lands 1 cm further: a new contact, no slip
    pos[3:, 1, 0] = 0.012  # then slides 2 mm
    rot = np.tile(np.eye(3), (5, 2, 1, 1))
    rot[4, 0] = pin.exp3(np.array([0.0, 0.0, 0.01]))  # the left sole turns 0.01 rad while swinging: no slip
    samples = SimpleNamespace(t=T5, sole_position=pos, sole_rotation=rot)
    runs = checks.contact_runs(stance)
    assert runs == [(0, 4, 0), (0, 1, 1), (2, 5, 1)]  # (start, stop, foot), foot by foot
    slip_p, slip_r = checks.stance_slip(samples, runs)
    np.testing.assert_allclose(slip_p[:, 1], [0, 0, 0, 0.002, 0.002], atol=CHECK_UNIT_TOL)
    np.testing.assert_allclose(slip_r, 0.0, atol=CHECK_UNIT_TOL)


def test_check_clearance_takes_each_swing_peak_and_the_lowest_of_them():
    corner_z = np.zeros((5, 2, 4))
    corner_z[1:4, 1] = np.array([0.004, 0.006, 0.005])[:, None] + np.array([0.0, 0.001, 0.002, 0.003])
    phases = support_phases(PHASES)
    _located(checks.check_clearance(T5, corner_z, phases, 0.006), True, 0.006, 0.2, "r_sole")
    _located(checks.check_clearance(T5, corner_z, phases, 0.0065), False, 0.006, 0.2, "r_sole")
    standing = checks.check_clearance(T5, corner_z, support_phases(["double"] * 5), 0.02)
    assert standing.passed and standing.worst == math.inf and standing.time is None


def test_check_touchdown_tilt_reads_the_first_sample_of_each_contact():
    stance = _stance()
    rot = np.tile(np.eye(3), (5, 2, 1, 1))
    rot[3, 1] = pin.exp3(np.array([0.0, 0.2, 0.0]))  # tilted in the air: not a touchdown
    rot[4, 1] = pin.exp3(np.array([0.0, math.radians(2.0), 0.0]))  # the right sole lands 2 deg pitched
    runs = checks.contact_runs(stance)
    _located(checks.check_touchdown_tilt(T5, rot, runs, math.radians(1.0)), False, math.radians(2.0), 0.4, "r_sole")
    _located(checks.check_touchdown_tilt(T5, rot, runs, math.radians(2.5)), True, math.radians(2.0), 0.4, "r_sole")


def test_check_touchdown_height_reads_the_lowest_corner_at_touchdown():
    corner_z = np.zeros((5, 2, 4))
    corner_z[3, 1] = 0.01  # in the air
    corner_z[4, 1] = [0.003, 0.002, 0.004, 0.005]  # lands hovering 2 mm above the ground
    runs = checks.contact_runs(_stance())
    _located(checks.check_touchdown_height(T5, corner_z, runs, 1e-3), False, 0.002, 0.4, "r_sole")
    _located(checks.check_touchdown_height(T5, corner_z, runs, 3e-3), True, 0.002, 0.4, "r_sole")


def test_check_ground_finds_the_deepest_corner():
    corner_z = np.zeros((5, 2, 4))
    corner_z[2, 0, 3] = -2e-4
    _located(checks.check_ground(T5, corner_z, 1e-4), False, -2e-4, 0.2, "l_sole")
    _located(checks.check_ground(T5, corner_z, 3e-4), True, -2e-4, 0.2, "l_sole")


def test_check_zmp_names_the_support_and_a_missing_contact_force():
    margin = np.array([0.02, 0.01, 0.015, 0.02, 0.03])
    fz = np.full(5, 20.0)
    label = np.array(["l_sole+r_sole", "l_sole", "l_sole", "l_sole", "l_sole+r_sole"])
    _located(checks.check_zmp(T5, margin, fz, label, 0.005), True, 0.01, 0.1, "l_sole")
    _located(checks.check_zmp(T5, margin, fz, label, 0.012), False, 0.01, 0.1, "l_sole")
    margin[3], fz[3] = -np.inf, -1.0
    falling = checks.check_zmp(T5, margin, fz, label, 0.0)
    assert not falling.passed and falling.worst == -math.inf and falling.where == "l_sole: no contact force (-1 N)"


def test_check_friction_reads_single_support_only():
    stance = _stance()
    label = np.array(["+".join(f for f, s in zip(FEET, row) if s) for row in stance])
    friction = np.array([9.0, 0.1, 0.3, 0.2, 9.0])  # double-support values are not friction ratios
    _located(checks.check_friction(T5, friction, stance, label, 0.3), True, 0.3, 0.2, "l_sole")
    _located(checks.check_friction(T5, friction, stance, label, 0.25), False, 0.3, 0.2, "l_sole")
    none = checks.check_friction(T5, friction, _stance(["double"] * 5), label, 0.5)
    assert none.passed and none.worst == 0.0 and none.time is None


def test_check_contact_split_counts_the_samples_without_one():
    failed = np.array([False, False, True, False, True])
    _located(checks.check_contact_split(T5, failed), False, 2.0, 0.2, "l_sole+r_sole")
    _located(checks.check_contact_split(T5, np.zeros(5, dtype=bool)), True, 0.0, None, "")


def test_check_torque_ignores_samples_without_torques():
    ratio = np.full((5, 2), 0.2)
    ratio[1] = np.nan  # no double-support split there
    ratio[3, 0] = 0.6
    _located(checks.check_torque(T5, ratio, 0.7, NAMES), True, 0.6, 0.3, "a")
    _located(checks.check_torque(T5, ratio, 0.5, NAMES), False, 0.6, 0.3, "a")


def test_check_walk_runs_the_dynamics_once_per_sample(robot, one_leg, monkeypatch):
    """The checks share one pass of forward kinematics and inverse dynamics (walk_samples)."""
    calls = {"rnea": 0, "computeCentroidalMomentumTimeVariation": 0, "computeJointJacobians": 0}
    for name in calls:
        real = getattr(pin, name)

        def counted(*args, _real=real, _name=name):
            calls[_name] += 1
            return _real(*args)

        monkeypatch.setattr(pin, name, counted)
    report = check_walk(one_leg, robot)
    assert report.passed
    assert calls == dict.fromkeys(calls, len(one_leg))
