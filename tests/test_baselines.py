"""The paper's IK baselines (CCD, Jacobian): joint-limit safety, stop rule, result fields, measured rates."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.ccd import PAPER_MAX_ITER, PAPER_TOL, CCDSolver, joint_lines
from poppy_ctrl.ik.jacobian import PAPER_GAMMA, TUNED_GAMMA, JacobianSolver, min_norm_lstsq
from poppy_ctrl.kinematics.frames import paper_to_pelvis
from poppy_ctrl.kinematics.robot import RobotModel

LIMIT_TOL = 1e-9  # [rad]
T1_CM, T2_CM = (17.0, -14.0, -27.0), (13.0, -11.0, -25.0)  # the paper's legible Table 4 targets
KNEE1 = np.radians([0.0, 0.0, 0.0, 1.0, 0.0])  # zero pose with the knee flexed 1 degree (off the singularity)

# A revolute-prismatic-revolute arm: the baselines must work on any chain, prismatic joints included.
RPR_URDF = """<robot name="rpr">
<link name="base"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="tip"/>
<joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
<limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
<joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/><origin xyz="0.1 0 0"/><axis xyz="1 0 0"/>
<limit lower="0" upper="0.2" effort="1" velocity="1"/></joint>
<joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/><origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
<limit lower="-1.5" upper="1.5" effort="1" velocity="1"/></joint>
<joint name="tipj" type="fixed"><parent link="l3"/><child link="tip"/><origin xyz="0.1 0 0"/></joint>
</robot>"""

# Settings exercised by the safety properties (max_iter kept small: the property holds at every iterate).
SETTINGS = [
    ("ccd", {}),
    ("jacobian", {}),
    ("jacobian", {"gamma": TUNED_GAMMA}),
    ("jacobian", {"gamma": TUNED_GAMMA, "damping": 0.02}),
    ("jacobian", {"gamma": 2.0}),  # overshooting step: clamping must still hold every iterate
    ("jacobian", {"gamma": 5.0, "inverse": "transpose"}),
]
unit = st.floats(0.0, 1.0)


def _check_result(chain, res, target, tol, max_iter):
    n = chain.n
    assert res.q_path.shape == (res.iterations + 1, n), "q_path: the start plus one row per iteration"
    assert res.tip_path.shape == (res.iterations + 1, 3), "tip_path: the start plus one row per iteration"
    assert res.iterations <= max_iter, "the stop rule caps the number of iterations"
    assert np.all(res.q_path >= chain.lower - LIMIT_TOL) and np.all(res.q_path <= chain.upper + LIMIT_TOL), (
        "every iterate must stay inside the joint limits"
    )
    fk_path = np.array([chain.fk(q) for q in res.q_path])
    np.testing.assert_allclose(res.tip_path, fk_path, atol=1e-12, err_msg="tip_path must be fk(q_path)")
    np.testing.assert_array_equal(res.q, res.q_path[-1], err_msg="the result is the last iterate")
    assert math.isclose(res.error_m, float(np.linalg.norm(chain.fk(res.q) - target)), abs_tol=1e-12)
    assert res.converged == (res.error_m <= tol), "converged means error <= tol"
    assert res.status == ("converged" if res.converged else "max_iter"), f"unexpected status {res.status}"
    assert res.extra["best_error_m"] <= res.error_m + 1e-15, "the best iterate is at least as close as the last"
    assert res.joint_names == tuple(chain.joint_names)
    assert np.isfinite(res.error_m) and res.time_s >= 0


@pytest.mark.parametrize(("name", "opts"), SETTINGS)
@given(u=st.tuples(unit, unit, unit, unit, unit), far=st.booleans(), d=st.tuples(unit, unit, unit))
def test_every_iterate_within_limits_reachable_and_unreachable(robot, name, opts, u, far, d):
    chain = robot.chain("pelvis", "l_ankle")
    q_goal = chain.lower + np.array(u) * (chain.upper - chain.lower)
    target = chain.fk(q_goal)
    if far:
        # 1 m from the pelvis centre in some direction: every ankle point lies within 0.019 + 0.362 m of it
        # (hip roll offset + the leg from the roll axis), so the target is >= 0.6 m out of reach.
        v = np.array(d) - 0.5
        target = v / np.linalg.norm(v) if np.linalg.norm(v) > 1e-3 else np.array([1.0, 0, 0])
    solver = make_solver(name, chain, max_iter=60, **opts)
    res = solver.solve(target)
    _check_result(chain, res, target, solver.tol, 60)
    if far:
        assert not res.converged and res.error_m > 0.5, "a target 1 m away cannot be reached"


@pytest.mark.parametrize(("name", "opts"), [("ccd", {}), ("jacobian", {"gamma": TUNED_GAMMA})])
def test_works_on_other_chains_with_prismatic_joint(name, opts, rng):
    chain = RobotModel.from_string(RPR_URDF).chain("base", "tip")
    solver = make_solver(name, chain, tol=1e-4, max_iter=500, **opts)
    results = [solver.solve(chain.fk(q)) for q in chain.random_q(rng, 40)]
    for res in results:
        _check_result(chain, res, res.target, 1e-4, 500)
    rate = np.mean([r.converged for r in results])
    assert rate >= 0.95, f"{name} reached only {rate:.0%} of FK targets on a 3-DOF RPR arm"


@pytest.mark.parametrize("which", ["leg", "rpr"])
def test_joint_lines_match_chain_joint_axes(robot, rng, which):
    """CCD reads the joint axes from one tip Jacobian; they must be the lines of Chain.joint_axes."""
    chain = (
        robot.chain("pelvis", "l_ankle") if which == "leg" else RobotModel.from_string(RPR_URDF).chain("base", "tip")
    )
    for q in chain.random_q(rng, 50):
        points, axes, revolute = (np.array(x) for x in joint_lines(chain, q, chain.fk(q)))
        origins, axes_ref, revolute_ref = chain.joint_axes(q)
        np.testing.assert_array_equal(revolute, revolute_ref, err_msg="same joint kinds")
        np.testing.assert_allclose(axes, axes_ref, atol=1e-12, err_msg="same unit axes (signed)")
        off_line = np.cross(points - origins, axes_ref)[revolute_ref]
        np.testing.assert_allclose(off_line, 0.0, atol=1e-12, err_msg="the points lie on the joint axes")


def test_right_leg_mirrors_left_leg(robot):
    """Same algorithm on the mirrored leg and mirrored target: same iteration count."""
    left, right = robot.chain("pelvis", "l_ankle"), robot.chain("pelvis", "r_ankle")
    for name in ("ccd", "jacobian"):
        rl = make_solver(name, left).solve(paper_to_pelvis(T1_CM, "left"), KNEE1)
        rr = make_solver(name, right).solve(paper_to_pelvis(T1_CM, "right"), KNEE1)
        assert rl.iterations == rr.iterations and rl.converged == rr.converged, f"{name}: legs must mirror"


def test_paper_defaults():
    assert PAPER_MAX_ITER == 10_000 and PAPER_TOL == 0.01, "the paper's stop rule: 10,000 iterations or 1 cm"
    chain = RobotModel.default().chain()
    for cls in (CCDSolver, JacobianSolver):
        s = cls(chain)
        assert (s.max_iter, s.tol) == (PAPER_MAX_ITER, PAPER_TOL), f"{cls.__name__} defaults to the paper rule"
        assert getattr(s, "stall_tol", None) is None, "the stall rule is opt-in"
    assert JacobianSolver(chain).gamma == PAPER_GAMMA and JacobianSolver(chain).inverse == "pinv"


def test_tuned_jacobian_converges_on_fk_targets(left_leg):
    """Measured rates (seeded): from a flexed knee >= 95 % (seen: 97 %), from the singular zero pose >= 80 %."""
    rng = np.random.default_rng(7)
    targets = [left_leg.fk(q) for q in left_leg.random_q(rng, 120)]
    solver = make_solver("jacobian", left_leg, gamma=TUNED_GAMMA, max_iter=300)
    for q0, floor in ((KNEE1, 0.95), (None, 0.80)):
        res = [solver.solve(t, q0) for t in targets]
        for r in res:
            if r.converged:
                assert np.linalg.norm(left_leg.fk(r.q) - r.target) <= PAPER_TOL, "converged => within 1 cm"
        rate = np.mean([r.converged for r in res])
        assert rate >= floor, f"tuned Jacobian converged on {rate:.1%} of FK targets from {q0}, below {floor:.0%}"
        assert np.median([r.iterations for r in res if r.converged]) <= 10, "a Newton-like step needs few iterations"


def test_tuned_jacobian_on_walking_workspace(left_leg):
    """Targets reached with the hip pitch <= 50 deg and the knee flexed >= 10 deg: all but rare cases converge."""
    rng = np.random.default_rng(11)
    lo = np.radians([-25.0, -60.0, -60.0, 10.0, -35.0])  # hip_z: 60 deg toes in .. 40 out
    hi = np.radians([45.0, 40.0, 50.0, 112.0, 30.0])
    solver = make_solver("jacobian", left_leg, gamma=TUNED_GAMMA, max_iter=300)
    res = [solver.solve(left_leg.fk(q), KNEE1) for q in rng.uniform(lo, hi, (150, 5))]
    rate = np.mean([r.converged for r in res])
    assert rate >= 0.99, f"tuned Jacobian reached {rate:.1%} of walking-workspace targets (measured 99.97 % on 3000)"


def test_ccd_rate_and_monotone_error(left_leg):
    """CCD: each joint update is the best motion of that joint (clamped), so the error never grows."""
    rng = np.random.default_rng(3)
    solver = make_solver("ccd", left_leg, max_iter=300)
    res = [solver.solve(left_leg.fk(q)) for q in left_leg.random_q(rng, 120)]
    for r in res:
        dist = np.linalg.norm(r.tip_path - r.target, axis=1)
        assert np.all(np.diff(dist) <= 1e-12), "CCD's distance to the target must be non-increasing per sweep"
    rate = np.mean([r.converged for r in res])
    assert rate >= 0.85, f"CCD converged on {rate:.1%} of FK targets from the zero pose (measured ~92 %)"


def test_ccd_on_the_paper_targets(left_leg):
    """From the zero pose: T1 converges; T2 gets stuck with the knee at its hyperextension limit (paper: no setting)."""
    ccd = make_solver("ccd", left_leg)
    r1 = ccd.solve(paper_to_pelvis(T1_CM))
    assert r1.converged and r1.iterations < 200, f"CCD should reach T1, got {r1.status} after {r1.iterations}"
    r2 = ccd.solve(paper_to_pelvis(T2_CM))
    assert not r2.converged and r2.iterations == PAPER_MAX_ITER, "CCD does not reach T2 within the paper's rule"
    assert math.isclose(r2.q[3], left_leg.lower[3], abs_tol=1e-12), "stuck with the knee on its lower limit"


def test_paper_gamma_matches_small_step_prediction(left_leg):
    """pinv with a small gamma contracts the error by (1 - gamma) per step: N ~ ln(d0 / tol) / -ln(1 - gamma)."""
    jac = make_solver("jacobian", left_leg)
    for t_cm in (T1_CM, T2_CM):
        target = paper_to_pelvis(t_cm)
        res = jac.solve(target, KNEE1)
        d0 = np.linalg.norm(left_leg.fk(KNEE1) - target)
        predicted = math.log(d0 / PAPER_TOL) / -math.log(1 - PAPER_GAMMA)
        assert res.converged, f"paper-setting Jacobian should reach {t_cm} from a flexed knee"
        assert abs(res.iterations - predicted) <= 0.05 * predicted, f"{res.iterations} vs predicted {predicted:.0f}"


def test_zero_pose_singularity_pins_the_knee(left_leg):
    """From the straight-leg zero pose the first knee step goes to hyperextension: the Jacobian method is stuck."""
    res = make_solver("jacobian", left_leg, max_iter=2000).solve(paper_to_pelvis(T2_CM))
    assert not res.converged, "documented failure mode (see experiments/table4.py); if this changes, update table4.md"
    assert np.any(np.isclose(res.q_path[:, 3], left_leg.lower[3], atol=1e-12)), "the knee reaches its lower limit"


@pytest.mark.parametrize("name", ["ccd", "jacobian"])
def test_unreachable_with_paper_defaults(left_leg, name):
    target = left_leg.fk(left_leg.neutral()) + np.array([1.0, 0.0, 0.0])
    res = make_solver(name, left_leg).solve(target)
    assert not res.converged and res.status == "max_iter" and res.iterations == PAPER_MAX_ITER
    assert np.isfinite(res.error_m) and res.error_m > 0.6, "honest distance of the last in-limit iterate"
    assert left_leg.within_limits(res.q, LIMIT_TOL)


def test_start_at_target_needs_no_iteration(left_leg, rng):
    q = left_leg.random_q(rng)
    for name in ("ccd", "jacobian"):
        res = make_solver(name, left_leg).solve(left_leg.fk(q), q)
        assert res.converged and res.iterations == 0 and res.q_path.shape == (1, 5)


@pytest.mark.parametrize("name", ["ccd", "jacobian"])
def test_opt_in_stall_rule_stops_at_the_fixed_point(left_leg, name):
    target = paper_to_pelvis(T2_CM)
    full = make_solver(name, left_leg, max_iter=3000).solve(target)
    stalled = make_solver(name, left_leg, max_iter=3000, stall_tol=1e-12).solve(target)
    assert stalled.status == "stalled" and stalled.iterations < full.iterations, "stuck runs stop early"
    assert abs(stalled.error_m - full.error_m) < 1e-6, "stopping at a fixed point does not change the result"


@pytest.mark.parametrize(
    "opts",
    [
        {"gamma": 0.0},
        {"gamma": -0.1},
        {"gamma": float("nan")},
        {"gamma": "big"},
        {"inverse": "inv"},
        {"inverse": None},
        {"damping": -0.01},
        {"damping": float("inf")},
        {"damping": 0.01, "inverse": "transpose"},
        {"tol": 0.0},
        {"max_iter": 0},
        {"max_iter": 2.5},
        {"stall_tol": -1.0},
    ],
)
def test_bad_jacobian_options_are_typed_errors(left_leg, opts):
    with pytest.raises(InvalidInput) as e:
        make_solver("jacobian", left_leg, **opts)
    key = next(iter(opts))
    assert key in str(e.value), f"the message must name the bad option: {e.value}"


def test_bad_inverse_lists_choices(left_leg):
    with pytest.raises(UnknownName, match="pinv"):
        JacobianSolver(left_leg, inverse="inverse")


@pytest.mark.parametrize("opts", [{"tol": -1}, {"max_iter": -5}, {"stall_tol": 0}, {"tol": "x"}])
def test_bad_ccd_options_are_typed_errors(left_leg, opts):
    with pytest.raises(InvalidInput, match=next(iter(opts))):
        make_solver("ccd", left_leg, **opts)


@pytest.mark.parametrize("name", ["ccd", "jacobian"])
def test_bad_targets_and_starts(left_leg, name):
    s = make_solver(name, left_leg)
    for bad in ([np.nan, 0, 0], [0, 0], "far"):
        with pytest.raises(InvalidInput):
            s.solve(bad)
    with pytest.raises(InvalidInput, match="outside the joint limits"):
        s.solve([0.0, 0.07, -0.3], left_leg.upper + 0.1)


def _load_table4():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "table4.py"
    spec = importlib.util.spec_from_file_location("table4_experiment", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_table4_smoke_outputs_are_consistent(tmp_path, left_leg):
    import csv

    out = tmp_path / "t4"
    assert _load_table4().main(["--smoke", "--out", str(out)]) == 0
    for name in ("table4.csv", "figure2_paths.csv", "table4.md", "figure2.png"):
        assert (out / name).is_file(), f"table4.py must write {name}"
    assert (out / "figure2.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", "figure2.png is a PNG"
    rows = list(csv.DictReader((out / "table4.csv").open()))
    table = [r for r in rows if r["kind"] == "table"]
    assert len(table) == 2 * 2 * 3, "starts x targets x runs of tasks/paper_targets.toml"
    assert any(r["kind"] == "sweep" for r in rows), "the gamma sweep is in the CSV"
    md = (out / "table4.md").read_text()
    joints = left_leg.joint_names
    for r in rows:
        err_cm, it = float(r["error_cm"]), int(r["iterations"])
        assert (r["converged"] == "1") == (err_cm <= 1.0), "converged iff within the paper's 1 cm"
        assert 0 <= it <= 10_000
        q = np.radians([float(r[f"{j}_deg"]) for j in joints])
        assert left_leg.within_limits(q, 1e-9), "written configurations stay inside the limits"
        target = paper_to_pelvis((float(r["X_cm"]), float(r["Y_cm"]), float(r["Z_cm"])))
        assert abs(np.linalg.norm(left_leg.fk(q) - target) * 100 - err_cm) < 1e-6, "error_cm = |fk(q) - target|"
    for r in table:
        assert f"| {r['label']} | " in md, "every CSV row appears in the Markdown table"
    assert "| 560 |" in md, "the paper's numbers are shown side by side"
    # Recompute one row from scratch: the CSV holds the solver's actual output.
    r = next(r for r in table if (r["start"], r["target"], r["run"]) == ("knee1", "T2", "jacobian_paper"))
    res = make_solver("jacobian", left_leg).solve(paper_to_pelvis(T2_CM), KNEE1)
    assert int(r["iterations"]) == res.iterations and abs(float(r["error_cm"]) - 100 * res.error_m) < 1e-9
    # Figure data: one point per iterate of the T1 runs it shows.
    paths = list(csv.DictReader((out / "figure2_paths.csv").open()))
    for r in table:
        if r["target"] == "T1" and r["run"] in ("ccd", "jacobian_paper"):
            pts = [p for p in paths if (p["start"], p["run"]) == (r["start"], r["run"])]
            assert len(pts) == int(r["iterations"]) + 1, "figure path = start + one point per iteration"
            last = np.array([float(pts[-1][k]) for k in ("X_cm", "Y_cm", "Z_cm")])
            assert abs(np.linalg.norm(last - np.array(T1_CM)) - float(r["error_cm"])) < 1e-6


def test_the_lean_least_squares_is_numpys_lstsq_bit_for_bit(left_leg, rng):
    """min_norm_lstsq (the Jacobian method's step) returns np.linalg.lstsq(J, e, rcond=None)[0] exactly, on
    full-rank and rank-deficient Jacobians (the straight leg is singular), other shapes, and raises its error."""
    cases = [(left_leg.jacobian(q), rng.normal(size=3) * 0.1) for q in left_leg.random_q(rng, 50)]
    cases.append((left_leg.jacobian(left_leg.neutral()), np.array([0.05, -0.04, 0.08])))  # singular
    J = rng.normal(size=(3, 5))
    J[:, 1] = J[:, 0]
    J[2] = 0.0
    cases += [(J, rng.normal(size=3)), (np.zeros((3, 5)), np.ones(3)), (1e-300 * rng.normal(size=(3, 5)), np.ones(3))]
    cases += [(rng.normal(size=(m, n)), rng.normal(size=m)) for m, n in ((3, 3), (3, 7), (6, 5), (2, 4))]
    for J, e in cases:
        ours, numpy_s = min_norm_lstsq(J, e), np.linalg.lstsq(J, e, rcond=None)[0]
        assert ours.shape == numpy_s.shape and ours.tobytes() == numpy_s.tobytes(), (J, e)
    with pytest.raises(np.linalg.LinAlgError, match="SVD did not converge"):
        min_norm_lstsq(np.full((3, 5), np.nan), np.ones(3))
