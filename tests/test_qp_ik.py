"""The QP IK (registry "qp"): limits on every iterate, convergence, monotone decrease, restarts, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from ik_targets import fk_targets

from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, UnknownName
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.qp import QPSolver, build_ik
from poppy_ctrl.ik.tasks import (
    ChainState,
    ComTask,
    FramePoseTask,
    OrientationTask,
    PositionTask,
    PostureTask,
)
from poppy_ctrl.kinematics.frames import paper_to_pelvis
from poppy_ctrl.qp import available_backends

TOL = 1e-5  # [m]
LIMIT_TOL = 1e-9  # [rad] this test's own slack on the joint limits (not the code's)


@pytest.fixture(scope="module")
def leg():
    from poppy_ctrl.kinematics.robot import RobotModel

    return RobotModel.default("legs").chain("pelvis", "l_ankle")


@pytest.fixture(scope="module")
def solver(leg):
    return make_solver("qp", leg)


def assert_path_in_limits(chain, result, what=""):
    qp = result.q_path
    below = chain.lower - LIMIT_TOL - qp
    above = qp - chain.upper - LIMIT_TOL
    assert np.all(below <= 0) and np.all(above <= 0), (
        f"{what}: an iterate leaves the joint limits by {max(below.max(), above.max()):.3g} rad"
    )
    assert chain.within_limits(result.q, LIMIT_TOL), f"{what}: the returned q leaves the limits"


# ----------------------------------------------------------------- convergence and safety
def test_converges_on_fk_targets(leg, solver):
    targets = fk_targets(leg, 200, seed=1)
    failures = []
    for t in targets:
        r = solver.solve(t)
        assert_path_in_limits(leg, r, f"target {t}")
        if not (r.converged and r.error_m <= TOL):
            failures.append((t, r.error_m, r.status))
        assert np.allclose(leg.fk(r.q), r.tip_path[-1], atol=1e-12), "tip_path must end at FK of the result"
    assert not failures, f"{len(failures)} reachable targets not solved to 1e-5 m: {failures[:3]}"


@given(
    st.tuples(
        st.floats(-0.6, 0.6, allow_nan=False),
        st.floats(-0.6, 0.6, allow_nan=False),
        st.floats(-0.8, 0.4, allow_nan=False),
    )
)
def test_limits_on_every_iterate_reachable_or_not(leg, solver, target):
    """Arbitrary targets in a box around the leg (many unreachable): never an exception, never a violation."""
    r = solver.solve(np.array(target))
    assert_path_in_limits(leg, r, f"target {target}")
    dist = np.linalg.norm(leg.fk(r.q) - np.array(target))
    assert abs(dist - r.error_m) < 1e-12, "error_m is the distance of the returned configuration"
    assert r.converged == (r.error_m <= TOL), "converged means within tol"


@given(st.integers(0, 2**31 - 1))
def test_limits_with_velocity_limits(leg, seed):
    """With a control period dt every iterate moves each joint at most v_max * dt (no restarts: a restart
    jumps to a seed, which is not a motion)."""
    dt = 0.01
    s = make_solver("qp", leg, dt=dt, max_iter=300, max_restarts=0)
    target = fk_targets(leg, 1, seed)[0]
    r = s.solve(target)
    assert_path_in_limits(leg, r, "dt run")
    assert r.iterations > 0, "the zero pose is not at a random target"
    steps = np.abs(np.diff(r.q_path, axis=0))
    assert np.all(steps <= leg.velocity_limit * dt + 1e-9), f"step {steps.max(axis=0)} exceeds v_max * dt"


def test_unreachable_returns_best_in_limits(leg, solver):
    far = leg.fk(leg.neutral()) + np.array([0.0, 0.0, -1.0])  # 1 m below the stretched leg
    r = solver.solve(far)
    assert not r.converged and r.status != "converged"
    reach = np.linalg.norm(leg.fk(leg.neutral()) - np.zeros(3)) + 0.1
    assert r.error_m > 1.0 - reach, "an unreachable target cannot be approached closer than its distance"
    dists = np.linalg.norm(r.tip_path - far, axis=1)
    assert r.error_m <= dists.min() + 1e-12, "the result is the best configuration visited"
    assert_path_in_limits(leg, r, "unreachable")
    # Straight down from the hip: the best is the stretched leg pointing at the target.
    assert r.error_m == pytest.approx(1.0, abs=0.02), f"expected ~1 m from the stretched leg, got {r.error_m}"


@given(st.integers(0, 2**31 - 1))
def test_monotone_error_decrease_single_task(leg, seed):
    """One position task, no restarts: the tip error strictly decreases until converged (or stalled)."""
    s = make_solver("qp", leg, max_restarts=0)
    target = fk_targets(leg, 1, seed)[0]
    r = s.solve(target)
    errors = np.linalg.norm(r.tip_path - target, axis=1)
    assert np.all(np.diff(errors) < 0), f"error not strictly decreasing: {errors}"


def test_zero_step_when_task_met(leg, solver):
    q0 = np.array([0.1, -0.2, -0.4, 0.8, 0.2])
    r = solver.solve(leg.fk(q0), q0=q0)
    assert r.iterations == 0 and r.converged and np.array_equal(r.q, q0), "a met task needs no step"
    state = ChainState(leg)
    state.update(q0)
    p = build_ik(state, [PositionTask(leg.tip, leg.fk(q0))], damping=1e-6)
    assert np.allclose(p.q, 0.0, atol=1e-15), "the QP gradient vanishes when the task is met"
    from poppy_ctrl.qp import make_backend

    for name in available_backends():
        assert np.allclose(make_backend(name).solve(p).x, 0.0, atol=1e-9), f"{name}: dq must be 0"


def test_paper_targets(leg, solver):
    for cm in [(17, -14, -27), (13, -11, -25)]:
        r = solver.solve(paper_to_pelvis(cm))
        assert r.converged and r.error_m <= TOL, f"paper target {cm} cm must be reached, got {r.error_m} m"


def test_restarts_escape_the_knee_stall(leg):
    """From the stretched zero pose the knee can stall at its hyperextension limit; restarts escape it."""
    targets = fk_targets(leg, 60, seed=0)
    no_restart = make_solver("qp", leg, max_restarts=0)
    stalled = [t for t in targets if not no_restart.solve(t).converged]
    assert stalled, "this seed has targets where a single local solve stalls"
    with_restarts = make_solver("qp", leg)
    for t in stalled:
        r = with_restarts.solve(t)
        assert r.converged and r.restarts > 0, f"target {t}: restarts should solve it ({r.status})"


def test_deterministic(leg):
    t = fk_targets(leg, 5, seed=9)
    a = [make_solver("qp", leg).solve(x) for x in t]
    b = [make_solver("qp", leg).solve(x) for x in t]
    for ra, rb in zip(a, b):
        assert np.array_equal(ra.q_path, rb.q_path), "same target, same options: same iterates"


@pytest.mark.parametrize("backend", available_backends())
def test_every_backend_converges(leg, backend):
    s = make_solver("qp", leg, backend=backend)
    for t in fk_targets(leg, 8, seed=3):
        r = s.solve(t)
        assert r.converged, f"{backend}: {r.status} at {r.error_m} m"
        assert_path_in_limits(leg, r, backend)


def test_secondary_orientation_task_keeps_sole_flat(leg):
    """A soft flat-sole task (roll, pitch; yaw free) chooses among position solutions; the position still
    converges to 1e-5 m. Targets: FK of stepping-like leg configurations (the foot below the hip)."""
    flat = OrientationTask("l_sole", np.eye(3), weight=[1e-2, 1e-2, 0.0])
    s_flat = make_solver("qp", leg, tasks=[flat])
    s_plain = make_solver("qp", leg)
    state = ChainState(leg)
    sole = leg.robot.frame_id("l_sole")
    rng = np.random.default_rng(4)
    lo, hi = np.array([-0.15, -0.3, -0.9, 0.2, -0.3]), np.array([0.3, 0.3, 0.2, 1.2, 0.3])  # [rad]
    tilts_flat, tilts_plain = [], []
    for q in rng.uniform(lo, hi, (20, 5)):
        for s, tilts in ((s_flat, tilts_flat), (s_plain, tilts_plain)):
            r = s.solve(leg.fk(q))
            assert r.converged, f"position must converge with a secondary task ({r.status})"
            state.update(r.q)
            R, _ = state.placement(sole)
            tilts.append(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))  # angle of the sole normal from vertical
    assert np.median(tilts_flat) < 0.5 * np.median(tilts_plain), (
        f"the flat-sole task should reduce the sole tilt: {np.median(tilts_flat)} vs {np.median(tilts_plain)} rad"
    )


# ----------------------------------------------------------------- task Jacobians (finite differences)
def _fd_check(task, state, q, eps=1e-6):
    """Max |J - central finite differences| (central: O(eps^2), robust near the log map's singularity)."""
    state.update(q)
    e0, J = task.compute(state)
    # The public methods give what compute() gives (the QP uses compute(), users call jacobian()/error()).
    assert np.array_equal(task.error(state), e0), f"{type(task).__name__}: error() differs from compute()"
    assert np.allclose(task.jacobian(state), J, atol=1e-12), f"{type(task).__name__}: jacobian() differs"
    Jn = np.empty_like(J)
    for i in range(state.nv):
        dq = np.zeros(state.nv)
        dq[i] = eps
        state.update(state.integrate(q, dq))
        e_plus = task.error(state).copy()
        state.update(state.integrate(q, -dq))
        Jn[:, i] = (e_plus - task.error(state)) / (2 * eps)
    state.update(q)
    return np.max(np.abs(J - Jn))


@given(st.integers(0, 2**31 - 1))
def test_task_jacobians_match_finite_differences(leg, seed):
    rng = np.random.default_rng(seed)
    state = ChainState(leg)
    q = leg.random_q(rng)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.linalg.det(R)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, rng.normal(size=3) * 0.1
    tasks = [
        PositionTask("l_ankle", rng.normal(size=3) * 0.1),
        OrientationTask("l_sole", R, [1.0, 2.0, 0.5]),
        FramePoseTask("l_sole", T),
        ComTask(np.zeros(3)),
        PostureTask(np.zeros(leg.n)),
    ]
    for task in tasks:
        err = _fd_check(task, state, q)
        assert err < 1e-5, f"{type(task).__name__}: Jacobian differs from finite differences by {err}"


# ----------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "target", [[np.nan, 0, 0], [0, np.inf, 0], [0.1, 0.2], np.zeros((3, 1)), "abc", [0.1, "x", 0.2]]
)
def test_bad_targets_are_typed(solver, target):
    with pytest.raises(InvalidInput):
        solver.solve(target)


def test_bad_start_configurations(leg, solver):
    with pytest.raises(InvalidInput, match="shape"):
        solver.solve([0.0, 0.0, -0.3], q0=np.zeros(4))
    with pytest.raises(InvalidInput, match="outside"):
        solver.solve([0.0, 0.0, -0.3], q0=leg.upper + 0.1)


def test_unknown_names_list_the_choices(leg):
    with pytest.raises(UnknownName, match="qq"):
        make_solver("qq", leg)
    with pytest.raises(UnknownName) as e:
        make_solver("qp", leg, backend="mosek")
    assert "mosek" in str(e.value) and "proxsuite" in str(e.value), str(e.value)
    with pytest.raises(FrameNotFound) as e:
        make_solver("qp", leg, tasks=[OrientationTask("l_heel", np.eye(3))])
    assert "l_heel" in str(e.value) and "l_sole" in str(e.value), str(e.value)


@pytest.mark.parametrize(
    "make",
    [
        lambda: PositionTask("l_ankle", np.zeros(3), weight=-1.0),
        lambda: OrientationTask("l_sole", np.eye(3), weight=[1.0, -0.1, 0.0]),
        lambda: FramePoseTask("l_sole", np.eye(4), position_weight=np.nan),
        lambda: ComTask(np.zeros(3), weight=[1.0, 1.0]),
        lambda: PostureTask(np.zeros(5), weight=-1e-3),
        lambda: OrientationTask("l_sole", 2 * np.eye(3)),
        lambda: FramePoseTask("l_sole", np.ones((4, 4))),
        lambda: PositionTask("l_ankle", [0.0, np.nan, 0.0]),
    ],
)
def test_bad_task_inputs_are_typed(make):
    with pytest.raises(InvalidInput):
        make()


@pytest.mark.parametrize(
    "options",
    [
        {"weight": -1.0},
        {"damping": -1e-3},
        {"lm_damping": np.inf},
        {"dt": 0.0},
        {"max_restarts": -1},
        {"max_restarts": 1.5},
        {"tasks": ["not a task"]},
        {"tol": -1.0},
        {"max_iter": 0},
        {"backend_settings": 3},
    ],
)
def test_bad_solver_options_are_typed(leg, options):
    with pytest.raises(InvalidInput):
        QPSolver(leg, **options)


# ----------------------------------------------------------------- CLI
def _cli(argv, capsys):
    from poppy_ctrl.cli import main

    try:
        rc = main(argv)
    except SystemExit as e:  # argparse errors
        rc = e.code
    return rc, *capsys.readouterr()


def _write_targets(path, points):
    path.write_text("x,y,z\n" + "".join(",".join(repr(float(v)) for v in p) + "\n" for p in points))
    return path


def test_cli_ik_qp_with_backend(leg, tmp_path, capsys):
    import csv

    pts = fk_targets(leg, 6, seed=21)
    far = [0.0, 0.0, -1.2]  # unreachable: a row with converged = 0, not an error
    src = _write_targets(tmp_path / "in.csv", [*pts, far])
    out = tmp_path / "out.csv"
    argv = ["ik", "--targets", str(src), "--out", str(out), "--solver", "qp", "--backend", "daqp"]
    rc, _, err = _cli([*argv, "--tol", "1e-6", "--max-iter", "500"], capsys)
    assert rc == 0, err
    with out.open(newline="") as f:
        reader = csv.DictReader(line for line in f if not line.startswith("#"))
        header, rows = reader.fieldnames, list(reader)
    expected = ["x", "y", "z", *leg.joint_names, "converged", "error_m", "iterations", "time_s"]
    assert header == expected, f"output columns {header} != documented {expected}"
    assert len(rows) == 7
    for row, p in zip(rows[:6], pts):
        q = np.array([float(row[j]) for j in leg.joint_names])
        assert row["converged"] == "1" and float(row["error_m"]) <= 1e-6, row
        assert np.linalg.norm(leg.fk(q) - p) <= 1e-6, "the written joints reach the target"
        assert leg.within_limits(q, LIMIT_TOL)
    assert rows[6]["converged"] == "0" and float(rows[6]["error_m"]) > 0.5


def test_cli_ik_qp_on_another_urdf(tmp_path, capsys):
    from pathlib import Path

    from poppy_ctrl.kinematics.robot import RobotModel

    urdf = Path(__file__).parent / "data" / "arm7_mixed.urdf"
    chain = RobotModel.from_urdf(urdf).chain("base_link", "tool")
    src = _write_targets(tmp_path / "in.csv", fk_targets(chain, 4, seed=5))
    out = tmp_path / "out.csv"
    argv = ["ik", "--targets", str(src), "--out", str(out), "--solver", "qp", "--backend", "proxsuite"]
    rc, _, err = _cli([*argv, "--urdf", str(urdf), "--base", "base_link", "--tip", "tool"], capsys)
    assert rc == 0, err
    lines = [line for line in out.read_text().splitlines() if not line.startswith("#")]  # the metadata line
    assert lines[0].split(",")[3:10] == chain.joint_names and len(lines) == 5
    assert all(line.split(",")[10] == "1" for line in lines[1:]), "every FK target converges"


def test_cli_ik_unknown_backend_exits_2(leg, tmp_path, capsys):
    src = _write_targets(tmp_path / "in.csv", fk_targets(leg, 2, seed=1))
    out = tmp_path / "out.csv"
    rc, _, err = _cli(["ik", "--targets", str(src), "--out", str(out), "--solver", "qp", "--backend", "nope"], capsys)
    assert rc == 2 and "nope" in err and "proxsuite" in err, err
    assert len(err.strip().splitlines()) == 1, "one line, no traceback"
    assert not out.exists(), "no output file on error"


@pytest.mark.parametrize("backend", ["quadprog", "osqp"])
def test_cli_ik_backend_of_a_missing_qp_extra_names_the_extra(leg, tmp_path, capsys, monkeypatch, backend):
    """The base install has no `qp` extra: its backends' packages do not import (None in sys.modules makes
    ``import`` raise ImportError, as for a missing package, even after qpsolvers listed the solver)."""
    import sys

    monkeypatch.setitem(sys.modules, backend, None)
    src = _write_targets(tmp_path / "in.csv", fk_targets(leg, 2, seed=1))
    out = tmp_path / "out.csv"
    rc, _, err = _cli(["ik", "--targets", str(src), "--out", str(out), "--solver", "qp", "--backend", backend], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "pip install 'poppy_ctrl[qp]'" in err and f'"{backend}"' in err and "Traceback" not in err, err
    assert not out.exists(), "no output file on error"


# ----------------------------------------------------------------- benchmark smoke
def test_ik_benchmark_smoke(tmp_path):
    """experiments/ik_benchmark.py: CSV first, then the summary and the Markdown derived from it."""
    import csv
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "experiments" / "ik_benchmark.py"
    spec = importlib.util.spec_from_file_location("ik_benchmark_experiment", path)
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench  # its dataclasses resolve their module through sys.modules
    try:
        spec.loader.exec_module(bench)
    finally:
        sys.modules.pop(spec.name, None)
    argv = ["--out", str(tmp_path), "--smoke", "--n", "6", "--m", "2", "--slow-n", "2", "--slow-m", "1"]
    argv += ["--batch-n", "300", "--memory-n", "500", "--iter-n", "10"]
    assert bench.main(argv) == 0
    outputs = ("solves.csv", "summary.csv", "ratios.csv", "batch.csv", "iterations.csv", "steps.csv")
    for name in (*outputs, "ik_benchmark.md"):
        assert (tmp_path / name).is_file(), f"{name} missing"
    with (tmp_path / "summary.csv").open(newline="") as f:
        summary = list(csv.DictReader(f))
    methods = {r["method"] for r in summary}
    assert {"ccd", "jacobian_paper", "jacobian_tuned", "placo", "pink", "ikpy"} <= methods, methods
    assert {"qp"} | {f"qp[{b}]" for b in available_backends()} <= methods, methods
    with (tmp_path / "ratios.csv").open(newline="") as f:
        ratios = {(r["ours"], r["peer"]): r for r in csv.DictReader(f)}
    assert {("qp", "placo"), ("qp", "pink"), ("qp", "ikpy"), ("qp[daqp_direct]", "placo")} <= set(ratios)
    assert int(ratios[("qp", "placo")]["targets"]) == 6 and int(ratios[("qp", "pink")]["targets"]) == 2
    with (tmp_path / "batch.csv").open(newline="") as f:
        batch = {r["row"]: r for r in csv.DictReader(f)}
    for name in ("qp solve_batch (compiled)", 'qp solve_batch q0="nearest" (compiled)'):
        row = batch[name]
        assert int(row["n"]) == 300 and float(row["success"]) == 1.0 and int(row["violations"]) == 0, name
        assert float(row["ratio_cpu"]) > 0 and float(row["load"]) >= 0, name
    assert float(batch["memory"]["peak_mb"]) > 0 and float(batch['memory q0="nearest"']["peak_mb"]) > 0
    with (tmp_path / "iterations.csv").open(newline="") as f:
        iters = {r["method"]: r for r in csv.DictReader(f)}
    assert {"qp[daqp_direct] (general path)", "qp[daqp_direct] + posture task (general path)", "placo"} <= set(iters)
    assert all(float(r["cpu_us"]) > 0 and int(r["iterations"]) > 0 for r in iters.values())
    for r in summary:
        assert int(r["violations"]) == 0, f"{r['method']} on {r['set']}: joint-limit violations"
        if r["method"].startswith("qp[") and r["set"] in ("reachable", "paper"):
            assert float(r["success_tol"]) == 1.0, f"{r['method']} {r['set']} success {r['success_tol']}"
        if r["set"] == "unreachable":
            assert float(r["success_1cm"]) == 0.0, "unreachable targets cannot be met"
    md = (tmp_path / "ik_benchmark.md").read_text()
    assert "| qp[proxsuite] | reachable | 6 of 6 |" in md and "| ccd | reachable | 2 of 6 |" in md
    assert "median step [us]" in md and "| qp |" in md and "CPU" in md
    with (tmp_path / "steps.csv").open(newline="") as f:
        steps = list(csv.DictReader(f))
    ours = [s["path"] for s in steps if s["stepper"] == "qp"]
    paths = {"compiled", "compiled+box", "compiled+qp", "general"}  # each tick's path, ours only
    assert ours and set(ours) <= paths, set(ours)
    assert all(s["path"] == "" for s in steps if s["stepper"] != "qp")
    assert "| qp: compiled ticks |" in md
    assert "| qp | placo | 6 |" in md and "| qp solve_batch (compiled) | 300 | 1 | 100.000% | 0 |" in md
    assert "| qp[daqp_direct] + posture task (general path) | 10 | 1 |" in md
