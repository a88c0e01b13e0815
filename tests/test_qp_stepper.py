"""Our floating-base stepper (QPStepper): one QP per tick, hard limits, convergence to consistent targets."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.control.api import LowerBodyStepper, StepTargets, StepWeights
from poppy_ctrl.control.qp_stepper import QPStepper
from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, ModelLoadError, SolverFailed, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.qp import available_backends

DT = 0.02  # [s] pypot's 50 Hz
STEP_MATCH_TOL = 1e-8  # [rad] compiled tick against the general path (the backend's 1e-9 box tolerance)
LIMIT_TOL = 1e-9  # [rad] slack on the joint and velocity limits (the stepper's own STEP_TOL)


@pytest.fixture(scope="module")
def robot():
    return RobotModel.default("legs", floating=True)


@pytest.fixture(scope="module")
def stepper(robot):
    return QPStepper(DT, robot)


def stance(robot, hip_y, knee_y, ankle_y, base=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Symmetric stance: both legs' pitch joints set, the pelvis at ``base`` with roll/pitch/yaw ``rpy``."""
    m = robot.model
    q = robot.neutral()
    q[:3] = base
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(*rpy)).coeffs()
    for side in "lr":
        for name, v in (("hip_y", hip_y), ("knee_y", knee_y), ("ankle_y", ankle_y)):
            q[m.joints[m.getJointId(f"{side}_{name}")].idx_q] = v
    return q


def targets_of(robot, q, weights: StepWeights | None = None) -> StepTargets:
    """Targets that configuration ``q`` meets exactly (so they are reachable)."""
    m, d = robot.model, robot.model.createData()
    pin.framesForwardKinematics(m, d, q)
    com = pin.centerOfMass(m, d, q)
    pose = lambda f: d.oMf[m.getFrameId(f)].homogeneous.copy()  # noqa: E731
    return StepTargets(
        left_sole=pose("l_sole"),
        right_sole=pose("r_sole"),
        com=com,
        pelvis_rotation=d.oMf[m.getFrameId("pelvis")].rotation.copy(),
        weights=StepWeights() if weights is None else weights,
    )


def task_errors(robot, q, targets: StepTargets) -> dict[str, float]:
    m, d = robot.model, robot.model.createData()
    pin.framesForwardKinematics(m, d, q)
    out = {"com": float(np.linalg.norm(pin.centerOfMass(m, d, q) - targets.com))}
    for f, T in (("l_sole", targets.left_sole), ("r_sole", targets.right_sole)):
        M = d.oMf[m.getFrameId(f)]
        out[f] = float(np.linalg.norm(M.translation - T[:3, 3]))
        out[f + "_rot"] = float(np.linalg.norm(pin.log3(T[:3, :3].T @ M.rotation)))
    return out


def test_is_a_lower_body_stepper(stepper):
    assert isinstance(stepper, LowerBodyStepper) and stepper.name == "qp" and stepper.dt == DT


@given(
    st.floats(-0.9, 0.2),
    st.floats(0.0, 1.6),
    st.floats(-0.5, 0.4),
    st.floats(-0.05, 0.05),
    st.floats(-0.2, 0.2),
)
def test_one_step_keeps_limits_and_velocity_limits(robot, stepper, hip, knee, ankle, dx, roll):
    """One tick from a standing pose towards an arbitrary (maybe unreachable) stance."""
    q0 = stance(robot, -0.3, 0.6, -0.3)
    goal = stance(robot, hip, knee, ankle, base=(dx, 0.0, -0.05), rpy=(roll, 0.0, 0.0))
    tg = targets_of(robot, goal)
    tg = StepTargets(tg.left_sole, tg.right_sole, tg.com + np.array([0.03, 0.02, 0.0]), tg.pelvis_rotation)
    r = stepper.step(q0, tg)
    m = robot.model
    joints, joints0 = r.q[7:], q0[7:]
    assert np.all(joints >= m.lowerPositionLimit[7:] - 1e-9) and np.all(joints <= m.upperPositionLimit[7:] + 1e-9)
    vmax = m.velocityLimit[6:]
    assert np.all(np.abs(joints - joints0) <= vmax * DT + 1e-9), "a tick moves a joint at most v_max * dt"
    assert np.all(np.abs(r.v[6:]) <= vmax + 1e-7), "reported joint velocities respect the limits"
    assert np.allclose(pin.integrate(m, q0, r.v * DT), r.q, atol=1e-9), "q_next = integrate(q, v dt)"
    assert abs(np.linalg.norm(r.q[3:7]) - 1.0) < 1e-12, "the pelvis quaternion stays unit"
    assert r.status == "solved" and r.time_s > 0


@pytest.mark.parametrize("backend", ["proxsuite", "daqp"])
def test_repeated_steps_converge_to_reachable_targets(robot, backend):
    q = stance(robot, -0.3, 0.6, -0.3)
    goal = stance(robot, -0.55, 0.95, -0.4, base=(0.01, -0.005, -0.02), rpy=(0.0, 0.05, 0.0))
    tg = targets_of(robot, goal)
    s = QPStepper(DT, robot, backend=backend)
    errors = []
    for _ in range(60):
        q = s.step(q, tg).q
        errors.append(task_errors(robot, q, tg))
    final = errors[-1]
    assert all(v < 1e-6 for v in final.values()), f"{backend}: tasks not met after 60 ticks: {final}"
    assert errors[0]["com"] > 1e-4, "the goal is not met after one tick (velocity limits act)"


def test_posture_target_is_followed_when_tasks_allow(robot, stepper):
    """With only a posture task weighted, the joints go to the posture (limited by v_max dt per tick)."""
    q = stance(robot, -0.3, 0.6, -0.3)
    posture = q[7:].copy()
    posture[3] = 1.0  # left knee
    w = StepWeights(feet_position=0.0, feet_orientation=0.0, com=0.0, pelvis_orientation=0.0, posture=1.0)
    tg = targets_of(robot, q, w)
    tg = StepTargets(tg.left_sole, tg.right_sole, tg.com, tg.pelvis_rotation, posture=posture, weights=w)
    for _ in range(30):
        q = stepper.step(q, tg).q
    assert abs(q[7 + 3] - 1.0) < 1e-6, f"the left knee should reach the posture, got {q[10]}"


def test_bad_inputs_are_typed(robot, stepper):
    q = stance(robot, -0.3, 0.6, -0.3)
    tg = targets_of(robot, q)
    with pytest.raises(InvalidInput, match="shape"):
        stepper.step(q[:16], tg)
    bad = q.copy()
    bad[0] = np.nan
    with pytest.raises(InvalidInput, match="NaN"):
        stepper.step(bad, tg)
    bad = q.copy()
    bad[3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(InvalidInput, match="quaternion"):
        stepper.step(bad, tg)
    bad = q.copy()
    bad[10] = 3.0  # left knee beyond 112 deg
    with pytest.raises(InvalidInput, match="limits"):
        stepper.step(bad, tg)
    with pytest.raises(InvalidInput, match="rotation"):
        stepper.step(q, StepTargets(tg.left_sole, tg.right_sole, tg.com, 2 * np.eye(3)))
    with pytest.raises(InvalidInput):
        stepper.step(q, StepTargets(tg.left_sole, tg.right_sole, [0.0, np.inf, 0.0], tg.pelvis_rotation))
    with pytest.raises(InvalidInput):
        stepper.step(q, StepTargets(np.eye(3), tg.right_sole, tg.com, tg.pelvis_rotation))
    with pytest.raises(InvalidInput, match=r"(?i)posture"):
        stepper.step(q, StepTargets(tg.left_sole, tg.right_sole, tg.com, tg.pelvis_rotation, posture=np.zeros(5)))
    with pytest.raises(InvalidInput, match="com"):
        stepper.step(
            q, StepTargets(tg.left_sole, tg.right_sole, tg.com, tg.pelvis_rotation, weights=StepWeights(com=-1))
        )
    with pytest.raises(InvalidInput):
        stepper.step(q, "targets")


def test_bad_construction_is_typed(robot):
    with pytest.raises(InvalidInput):
        QPStepper(0.0, robot)
    with pytest.raises(InvalidInput):
        QPStepper(None, robot)
    with pytest.raises(InvalidInput, match="floating"):
        QPStepper(DT, RobotModel.default("legs"))
    with pytest.raises(UnknownName) as e:
        QPStepper(DT, robot, backend="gurobi")
    assert all(b in str(e.value) for b in available_backends()), str(e.value)
    arm = RobotModel.from_urdf("tests/data/arm7_mixed.urdf", floating=True)
    with pytest.raises(FrameNotFound, match="l_sole"):
        QPStepper(DT, arm)


# ------------------------------------------------------------------ the compiled tick against the general path
def _tick_cases(robot):
    """(q, targets) of 12 ticks: free boxes (the even ones) and far CoM targets where the velocity limits bind."""
    rng = np.random.default_rng(3)
    for k in range(12):
        q = stance(robot, -0.3 + 0.1 * rng.normal(), 0.6 + 0.1 * rng.normal(), -0.3, rpy=(0, 0.05 * rng.normal(), 0))
        targets = targets_of(robot, stance(robot, -0.35, 0.7, -0.35))
        if k % 2:
            far = targets.com + np.array([0.0, 0.0, -0.08])
            targets = StepTargets(targets.left_sole, targets.right_sole, far, targets.pelvis_rotation)
        yield k, q, targets


def test_compiled_tick_equals_the_general_path(robot):
    """The default (compiled) tick and the general path give the same step, on free boxes and on binding ones
    (there the compiled active-set passes' step, whose KKT conditions the graph checks, against DAQP's QP)."""
    fast, general = QPStepper(DT, robot), QPStepper(DT, robot, compiled=False)
    assert fast.compiled and not general.compiled
    binding = 0
    for k, q, targets in _tick_cases(robot):
        a, b = fast.step(q, targets), general.step(q, targets)
        assert np.abs(a.q - b.q).max() <= STEP_MATCH_TOL, f"case {k}: {np.abs(a.q - b.q).max()}"
        assert np.abs(a.v - b.v).max() <= STEP_MATCH_TOL / DT, f"case {k}"
        assert a.status == b.status == "solved"
        binding += bool(np.any(np.abs(np.abs(b.q[7:] - q[7:]) - fast._step_max) <= LIMIT_TOL))
    paths = fast.ticks_by_path
    assert binding >= 3, f"the velocity limits must bind in some cases (they did in {binding})"
    assert paths["compiled+box"] >= binding and paths["compiled"] + paths["compiled+box"] == 12, paths
    assert general.ticks_by_path["general"] == 12


def test_a_box_qp_tick_equals_the_general_path(robot):
    """Fault injected: the compiled box step's KKT check fails (``ok`` 0, as when its active-set passes do not
    reach the minimiser), so a binding tick takes the backend's QP on the compiled H, g (the compiled+qp path): the
    same steps as the general path."""
    fast, general = QPStepper(DT, robot), QPStepper(DT, robot, compiled=False)
    box = fast._box_ev

    class NotFound:
        inputs = box.inputs

        def __call__(self):
            out = box()
            out[2][0] = 0.0
            return out

    fast._box_ev = NotFound()
    for k, q, targets in _tick_cases(robot):
        a, b = fast.step(q, targets), general.step(q, targets)
        assert np.abs(a.q - b.q).max() <= STEP_MATCH_TOL, f"case {k}: {np.abs(a.q - b.q).max()}"
        assert np.abs(a.v - b.v).max() <= STEP_MATCH_TOL / DT, f"case {k}"
    paths = fast.ticks_by_path
    assert paths["compiled+qp"] >= 3 and paths["compiled+box"] == 0 and paths["general"] == 0, paths


def test_compiled_ticks_keep_the_limits_over_a_squat(robot):
    """60 compiled ticks towards a deep squat and back: every tick inside the joint and velocity limits."""
    s = QPStepper(DT, robot)
    m = robot.model
    lower, upper, vmax = m.lowerPositionLimit[7:], m.upperPositionLimit[7:], m.velocityLimit[6:]
    q = stance(robot, -0.3, 0.6, -0.3)
    deep, back = targets_of(robot, stance(robot, -0.9, 1.6, -0.6)), targets_of(robot, q)
    deep = StepTargets(deep.left_sole, deep.right_sole, deep.com + np.array([0.0, 0.0, -0.1]), deep.pelvis_rotation)
    for k in range(60):
        r = s.step(q, deep if k < 30 else back)
        joints = r.q[7:]
        assert np.all(joints >= lower - LIMIT_TOL) and np.all(joints <= upper + LIMIT_TOL), f"tick {k}"
        assert np.all(np.abs(joints - q[7:]) <= vmax * DT + LIMIT_TOL), f"tick {k}: a joint moved beyond v_max dt"
        assert np.all(np.abs(r.v[6:]) <= vmax + LIMIT_TOL / DT), f"tick {k}"
        q = r.q
    assert s.ticks_by_path["compiled+box"] > 0 and s.ticks_by_path["general"] == 0, s.ticks_by_path


def test_an_orientation_error_near_pi_takes_the_general_path(robot):
    """A pelvis target turned by pi (log3's special case): the tick falls back to the general path."""
    fast, general = QPStepper(DT, robot), QPStepper(DT, robot, compiled=False)
    q = stance(robot, -0.3, 0.6, -0.3)
    tg = targets_of(robot, q)
    flipped = tg.pelvis_rotation @ pin.rpy.rpyToMatrix(0.0, 0.0, np.pi)
    tg = StepTargets(tg.left_sole, tg.right_sole, tg.com, flipped)
    a, b = fast.step(q, tg), general.step(q, tg)
    assert fast.ticks_by_path == {"compiled": 0, "compiled+box": 0, "compiled+qp": 0, "general": 1}
    assert np.abs(a.q - b.q).max() <= STEP_MATCH_TOL


def test_posture_weights_beyond_the_compiled_ones_take_the_general_path(robot, monkeypatch):
    from poppy_ctrl.control import qp_stepper

    monkeypatch.setattr(qp_stepper, "MAX_COMPILED_WEIGHTS", 1)  # the default weight's function only
    s = QPStepper(DT, robot)
    q = stance(robot, -0.3, 0.6, -0.3)
    tg = targets_of(robot, q, StepWeights(posture=0.5))
    s.step(q, tg)
    assert s.ticks_by_path["general"] == 1 and len(s._ticks) == 1


def test_compiled_must_be_a_bool_or_none(robot):
    with pytest.raises(InvalidInput, match="compiled"):
        QPStepper(DT, robot, compiled="yes")


def test_compiled_true_is_refused_when_the_graph_cannot_be_built(robot, monkeypatch):
    """A model the graph does not support: compiled=True names why; the default falls back to the general path."""
    from poppy_ctrl.codegen import whole_body

    def unsupported(*args, **kwargs):
        raise ModelLoadError('joint "l_knee_y" has type JointModelPZ')

    monkeypatch.setattr(whole_body, "lower_body_step", unsupported)
    with pytest.raises(InvalidInput, match=r"compiled=True is not possible.*JointModelPZ"):
        QPStepper(DT, robot, compiled=True)
    s = QPStepper(DT, robot)
    assert not s.compiled
    q = stance(robot, -0.3, 0.6, -0.3)
    s.step(q, targets_of(robot, q))
    assert s.ticks_by_path["general"] == 1


def test_a_non_finite_compiled_result_takes_the_general_path(robot):
    """Fault injected: the compiled function returns a NaN in H (and a step outside the box)."""
    s = QPStepper(DT, robot)
    weight = float(StepWeights().posture)
    ev, pv = s._ticks[weight]

    class Broken:
        inputs = ev.inputs

        def __call__(self):
            out = ev()
            out[2][0] = 0.0  # inside: no
            out[3][0, 0] = np.nan
            return out

    s._ticks[weight] = (Broken(), pv)
    q = stance(robot, -0.3, 0.6, -0.3)
    r = s.step(q, targets_of(robot, stance(robot, -0.35, 0.7, -0.35)))
    assert s.ticks_by_path == {"compiled": 0, "compiled+box": 0, "compiled+qp": 0, "general": 1}
    assert np.isfinite(r.q).all() and r.status == "solved"


def test_joints_outside_by_round_off_are_clipped_and_list_targets_accepted(robot):
    """A configuration outside its limits by less than the slack starts from inside (clipped, not refused), and
    targets given as nested lists are taken by the compiled tick as the arrays are (it reads the checked copies)."""
    from poppy_ctrl.control.api import check_floating_q

    s = QPStepper(DT, robot)
    m = robot.model
    q = stance(robot, -0.3, 0.6, -0.3)
    lower, upper = m.lowerPositionLimit[7:], m.upperPositionLimit[7:]
    q[7] = lower[0] - 0.5 * LIMIT_TOL
    q[8] = upper[1] + 0.5 * LIMIT_TOL
    checked = check_floating_q(q, m.nq, slice(7, 17), lower, upper)
    assert checked[7] == lower[0] and checked[8] == upper[1] and q[7] < lower[0], "clipped into a copy"
    assert np.array_equal(checked[9:], q[9:])
    inside = checked.copy()
    assert check_floating_q(inside, m.nq, slice(7, 17), lower, upper) is not inside  # always a copy
    tg = targets_of(robot, checked)
    as_lists = StepTargets(tg.left_sole.tolist(), tg.right_sole.tolist(), tg.com.tolist(), tg.pelvis_rotation.tolist())
    a, b = s.step(q, tg), QPStepper(DT, robot).step(q, as_lists)
    assert np.array_equal(a.q, b.q) and s.ticks_by_path["general"] == 0


def test_a_step_beyond_the_velocity_limits_is_refused(robot):
    """Fault injected: the compiled step moves a joint 1 mrad beyond v_max dt (inside its position limits); the
    stepper's own check refuses it with SolverFailed(status="velocity_violation") instead of sending it."""
    s = QPStepper(DT, robot)
    weight = float(StepWeights().posture)
    ev, pv = s._ticks[weight]
    q = stance(robot, -0.3, 0.6, -0.3)
    knee = 7 + 3  # the left knee's q index
    over = s._step_max[3] + 1e-3

    class TooFast:
        inputs = ev.inputs

        def __call__(self):
            out = ev()
            out[0][:] = q
            out[0][knee] += over  # q_next
            out[1][:] = 0.0
            out[1][6 + 3] = over  # dq
            out[2][0] = 1.0  # "inside the box"
            return out

    s._ticks[weight] = (TooFast(), pv)
    with pytest.raises(SolverFailed, match="exceeds the velocity limits") as info:
        s.step(q, targets_of(robot, q))
    assert info.value.status == "velocity_violation"


def test_the_box_steps_kkt_check_refuses_an_unfinished_active_set(robot):
    """The squat's first tick binds the velocity limits; one active-set pass fixes two joints at bounds whose
    multipliers have the wrong sign: the box step's KKT check must refuse it (``ok`` 0: the caller's QP takes the
    tick); three passes release them and give DAQP's minimiser (``ok`` 1)."""
    import poppy_ctrl.codegen.whole_body as wb
    from poppy_ctrl.qp import QPProblem, make_backend

    s = QPStepper(DT, robot)
    weight = float(StepWeights().posture)
    ev, pv = s._ticks[weight]
    q = stance(robot, -0.3, 0.6, -0.3)
    deep = targets_of(robot, stance(robot, -0.5, 0.9, -0.4))
    tg = StepTargets(deep.left_sole, deep.right_sole, deep.com + np.array([0.0, 0.0, -0.03]), deep.pelvis_rotation)
    s.step(q, tg)  # packs this tick's parameters into ev.inputs
    _, dq, inside, H, g, regular = (o.copy() for o in ev())
    assert inside[0] == 0.0 and regular[0] == 1.0, "the unconstrained step must leave the box here"
    lo, hi = pv["lo"].copy(), pv["hi"].copy()
    out = {}
    for passes in (1, 3):
        f = wb.build_box_step_function(robot.model, passes)  # CasADi's VM: no compilation
        out[passes] = [np.asarray(o.full()).ravel() for o in f(q, H, g, dq, lo, hi)]
    assert out[1][2][0] == 0.0, "one pass ends with wrongly active bounds: the KKT check must refuse it"
    _, x3, ok3 = out[3]
    assert ok3[0] == 1.0
    qj, nv = q[7:], robot.model.nv
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[6:], ub[6:] = np.minimum(lo - qj, 0.0), np.maximum(hi - qj, 0.0)
    x = make_backend("daqp_direct").solve(QPProblem(H, g, lb=lb, ub=ub)).x
    assert np.abs(x3 - x).max() <= STEP_MATCH_TOL, np.abs(x3 - x).max()
