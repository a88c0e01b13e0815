"""QP layer: the solver-agnostic problem, every available backend on the same problems, typed failures."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.exceptions import InvalidInput, SolverFailed, UnknownName
from poppy_ctrl.ik.qp import build_ik
from poppy_ctrl.ik.tasks import ChainState, OrientationTask, PositionTask
from poppy_ctrl.qp import QPProblem, available_backends, make_backend
from poppy_ctrl.qp.backends import ProxSuiteBackend

BACKENDS = available_backends()


PROXSUITE_REPEAT_TOL = 1e-12  # [x units] ProxSuite's answers to one problem in two workspaces agree to this


def random_problem(rng, n=5, m_in=0, m_eq=0, box=0.2) -> QPProblem:
    M = rng.normal(size=(n, n))
    P = M @ M.T + 1e-2 * np.eye(n)
    G = rng.normal(size=(m_in, n)) if m_in else None
    h = rng.uniform(0.05, 0.2, m_in) if m_in else None
    A = rng.normal(size=(m_eq, n)) if m_eq else None
    b = rng.uniform(-0.05, 0.05, m_eq) if m_eq else None
    return QPProblem(P, rng.normal(size=n), G, h, A, b, lb=np.full(n, -box), ub=np.full(n, box))


def kkt_residual(p: QPProblem, x: np.ndarray) -> float:
    """Optimality check independent of any solver: projected-gradient fixed point on the box-only QP."""
    grad = p.P @ x + p.q
    projected = np.clip(x - grad, p.lb, p.ub)
    return float(np.max(np.abs(projected - x)))


def test_expected_backends_available():
    assert BACKENDS[0] == "proxsuite", "ProxSuite (a core dependency) is the first, default backend"
    for name in ("proxsuite", "daqp", "quadprog", "proxqp", "osqp"):
        assert name in BACKENDS, f"backend {name} should be available in the project venv, got {BACKENDS}"


def test_unknown_backend_names_choices():
    with pytest.raises(UnknownName) as e:
        make_backend("cplex")
    msg = str(e.value)
    assert "cplex" in msg and "proxsuite" in msg and "daqp" in msg, f"message must name value and choices: {msg}"


def test_bad_proxsuite_setting_is_typed():
    with pytest.raises(UnknownName, match="eps_abz"):
        make_backend("proxsuite", eps_abz=1e-9)
    with pytest.raises(UnknownName, match="initial_guess"):
        make_backend("proxsuite", initial_guess="GUESS")


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"P": np.ones((2, 3)), "q": np.zeros(2)}, "square"),
        ({"P": np.eye(2), "q": np.zeros(3)}, "q"),
        ({"P": np.eye(2), "q": [np.nan, 0.0]}, "q"),
        ({"P": np.eye(2), "q": np.zeros(2), "G": np.eye(2)}, "together"),
        ({"P": np.eye(2), "q": np.zeros(2), "lb": [1.0, 0.0], "ub": [0.0, 1.0]}, "empty"),
        ({"P": np.eye(2), "q": np.zeros(2), "lb": [np.inf, 0.0]}, "lb"),
    ],
)
def test_problem_validation(kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        QPProblem(**kwargs)


@pytest.mark.parametrize("m_in, m_eq", [(0, 0), (2, 0), (0, 1), (2, 1)])
def test_backends_agree_on_the_same_problem(m_in, m_eq):
    """One problem built once, solved by every backend: same minimiser, feasible to 1e-9."""
    rng = np.random.default_rng(7 + 10 * m_in + m_eq)
    for trial in range(5):
        p = random_problem(rng, m_in=m_in, m_eq=m_eq)
        xs = {}
        for name in BACKENDS:
            sol = make_backend(name).solve(p)
            assert sol.status == "solved", f"{name} status {sol.status}"
            assert sol.primal_violation <= 1e-8, f"{name} violates constraints by {sol.primal_violation}"
            xs[name] = sol.x.copy()
        ref = xs["daqp"]  # an active-set solver: exact on these small problems
        for name, x in xs.items():
            assert np.allclose(x, ref, atol=1e-6), f"trial {trial}: {name} {x} != daqp {ref}"
            assert abs(p.objective(x) - p.objective(ref)) <= 1e-8, f"{name} objective differs"


def test_backends_agree_on_an_ik_qp(left_leg):
    """The IK QP at a configuration near the limits, built once (as the IK builds it), every backend."""
    state = ChainState(left_leg)
    q = left_leg.lower + 0.02  # a few limits close: the box is active
    state.update(q)
    target = left_leg.fk(q) + np.array([-0.05, 0.04, 0.03])
    tasks = [PositionTask(left_leg.tip, target), OrientationTask("l_sole", np.eye(3), [0.1, 0.1, 0.0])]
    p = build_ik(state, tasks, damping=1e-4)
    assert np.allclose(p.lb, left_leg.lower - q) and np.allclose(p.ub, left_leg.upper - q), "box = limits - q"
    sols = {name: make_backend(name).solve(p).x.copy() for name in BACKENDS}
    x_ref = sols["daqp"]
    active = np.isclose(x_ref, p.lb, atol=1e-9, rtol=0) | np.isclose(x_ref, p.ub, atol=1e-9, rtol=0)
    assert active.any(), f"this problem is built to have an active bound; got x = {x_ref}, box {p.lb}, {p.ub}"
    for name, x in sols.items():
        assert kkt_residual(p, x) < 1e-6, f"{name} solution is not optimal (KKT residual {kkt_residual(p, x)})"
        assert np.all(x >= p.lb - 1e-9) and np.all(x <= p.ub + 1e-9), f"{name} leaves the box"
        assert np.allclose(x, sols["daqp"], atol=1e-6), f"{name} {x} differs from daqp {sols['daqp']}"


@pytest.mark.parametrize("name", BACKENDS)
def test_infeasible_raises_solver_failed_with_status(name):
    rng = np.random.default_rng(3)
    p = random_problem(rng)
    bad = QPProblem(p.P, p.q, A=np.ones((1, 5)), b=np.array([10.0]), lb=p.lb, ub=p.ub)  # sum x = 10, |x| <= 0.2
    with pytest.raises(SolverFailed) as e:
        make_backend(name).solve(bad)
    assert e.value.status is not None, f"{name}: SolverFailed must carry the vendor status"


def test_proxsuite_box_tolerance_is_tight():
    """ProxSuite's default eps_abs 1e-5 exceeds boxes by ~1e-5; ours must stay within 1e-9."""
    rng = np.random.default_rng(11)
    backend = make_backend("proxsuite")
    for _ in range(20):
        p = random_problem(rng, box=0.05)  # most bounds active
        x = backend.solve(p).x
        assert p.primal_violation(x) <= 1e-9, f"box exceeded by {p.primal_violation(x)}"


def test_proxsuite_workspace_is_reused_and_rebuilt():
    rng = np.random.default_rng(2)
    backend = ProxSuiteBackend()
    p1, p2 = random_problem(rng), random_problem(rng)
    backend.solve(p1)
    qp = backend._qp
    x2 = backend.solve(p2).x.copy()
    assert backend._qp is qp, "same dimensions: the dense QP object is updated, not re-allocated"
    assert np.allclose(x2, make_backend("daqp").solve(p2).x, atol=1e-7), "an updated workspace solves the new QP"
    backend.solve(random_problem(rng, n=4))
    assert backend._qp is not qp, "new dimensions need a new workspace"


@pytest.mark.parametrize("guess", ["WARM_START_WITH_PREVIOUS_RESULT", "WARM_START", "NO_INITIAL_GUESS"])
def test_proxsuite_initial_guess_modes(guess):
    rng = np.random.default_rng(4)
    backend = make_backend("proxsuite", initial_guess=guess)
    ref = make_backend("daqp")
    for _ in range(4):
        p = random_problem(rng)
        assert np.allclose(backend.solve(p, x0=np.zeros(5)).x, ref.solve(p).x, atol=1e-7), guess


@given(st.integers(0, 10_000))
def test_zero_is_feasible_for_ik_boxes(seed):
    """lower - q <= 0 <= upper - q whenever q is in limits: the IK QP is always feasible."""
    rng = np.random.default_rng(seed)
    n = 5
    lower, upper = -rng.uniform(0.1, 2, n), rng.uniform(0.1, 2, n)
    q = rng.uniform(lower, upper)
    M = rng.normal(size=(3, n))
    p = QPProblem(M.T @ M + 1e-9 * np.eye(n), rng.normal(size=n), lb=lower - q, ub=upper - q)
    x = make_backend("proxsuite").solve(p).x
    assert np.all(q + x >= lower - 1e-9) and np.all(q + x <= upper + 1e-9), "the step must land inside the limits"


def test_daqp_box_only_path_agrees_with_the_general_layout():
    """daqp_direct's box-only fast path gives what the general layout (an explicit zero-row constraint block)
    gives, bit for bit, and does not write the problem's arrays."""
    from poppy_ctrl.qp.backends import DaqpBackend

    rng = np.random.default_rng(41)
    box, general = DaqpBackend(), DaqpBackend()
    for _ in range(50):
        p = random_problem(rng)
        before = [a.copy() for a in (p.P, p.q, p.lb, p.ub)]
        s = box.solve(p)
        # The same problem with an inactive inequality row takes the general layout.
        g = general.solve(QPProblem(p.P, p.q, G=np.zeros((1, 5)), h=np.ones(1), lb=p.lb, ub=p.ub))
        assert np.allclose(s.x, g.x, atol=1e-12) and s.status == "solved" and s.iterations >= 0
        assert 0.0 <= s.primal_violation <= 1e-9
        assert all(np.array_equal(a, b) for a, b in zip(before, (p.P, p.q, p.lb, p.ub)))


@pytest.mark.parametrize(
    "x, flag, match",
    [
        (np.array([0.0, 0.0, 0.0, 0.0, 0.5]), 1, "violating the constraints"),
        (np.array([0.0, np.nan, 0.0, 0.0, 0.0]), 1, "non-finite"),
        (np.zeros(4), 1, "shape"),
        (np.zeros(5), -4, "iteration limit"),
        (np.zeros(5), 7, "unknown exitflag 7"),
    ],
)
@pytest.mark.parametrize("method", ["solve", "solve_x"])
def test_daqp_box_only_path_refuses_bad_vendor_outputs(monkeypatch, x, flag, match, method):
    from poppy_ctrl.qp.backends import DaqpBackend

    backend = DaqpBackend()
    monkeypatch.setattr(backend._daqp, "solve", lambda *a, **k: (x, 0.0, flag, {"iterations": 1}))
    with pytest.raises(SolverFailed, match=match):
        getattr(backend, method)(random_problem(np.random.default_rng(42)))


@pytest.mark.parametrize("method", ["solve", "solve_x"])
def test_daqp_vendor_exception_is_solver_failed(monkeypatch, method):
    from poppy_ctrl.qp.backends import DaqpBackend

    def boom(*a, **k):
        raise ValueError("Buffer has wrong number of dimensions")

    backend = DaqpBackend()
    monkeypatch.setattr(backend._daqp, "solve", boom)
    with pytest.raises(SolverFailed, match="daqp_direct failed: Buffer has wrong number of dimensions"):
        getattr(backend, method)(random_problem(np.random.default_rng(44)))


@pytest.mark.parametrize("name", ["daqp_direct", "proxsuite", "quadprog"])
@pytest.mark.parametrize("m_in", [0, 2])
def test_solve_x_is_the_solutions_x(name, m_in):
    """The hot loops' solve_x gives solve(...).x (box-only and with inequality rows): bit for bit from DAQP and
    quadprog; ProxSuite's last bits vary with its inputs' memory alignment (seen between two identical runs)."""
    rng = np.random.default_rng(45)
    a, b = make_backend(name), make_backend(name)
    for _ in range(20):
        p = random_problem(rng, m_in=m_in)
        x, ref = a.solve_x(p), b.solve(p).x
        if name == "proxsuite":
            assert np.allclose(x, ref, rtol=0.0, atol=PROXSUITE_REPEAT_TOL)
        else:
            assert np.array_equal(x, ref)


def test_daqp_box_only_path_without_an_iteration_count():
    from poppy_ctrl.qp.backends import DaqpBackend

    backend = DaqpBackend()
    p = random_problem(np.random.default_rng(43))
    x = backend.solve(p).x.copy()
    backend._daqp = type("Daqp", (), {"solve": staticmethod(lambda *a, **k: (x, 0.0, 1, {}))})
    s = backend.solve(p)
    assert np.array_equal(s.x, x) and s.iterations == -1 and s.status == "solved"


# A row of magnitude ~70 (|row| . |x| + |rhs|, a CoM plan's end-state row) violated by 1.7e-6: the absolute
# check (1e-6) refuses it, the scaled one accepts it; a violation of SCALED_REFUSED stays refused either way.
ROW_SCALE = 70.0
ROUNDING_MISS = 1.7e-6
SCALED_REFUSED = 1e-3


def _big_row_problem(miss: float) -> tuple[QPProblem, np.ndarray]:
    """One equality row 35 x0 - 35 x1 = 0 and one inequality, with x = (1 + miss/35, 1) returned by 'DAQP'."""
    p = QPProblem(np.eye(2), np.zeros(2), G=np.array([[1.0, 1.0]]), h=np.array([3.0]),
                  A=np.array([[ROW_SCALE / 2, -ROW_SCALE / 2]]), b=np.zeros(1))  # fmt: skip
    return p, np.array([1.0 + miss / (ROW_SCALE / 2), 1.0])


def test_scaled_violation_is_relative_to_each_row():
    p, x = _big_row_problem(ROUNDING_MISS)
    assert p.primal_violation(x) == pytest.approx(ROUNDING_MISS)
    assert p.scaled_violation(x) == pytest.approx(ROUNDING_MISS / (ROW_SCALE + ROUNDING_MISS), rel=1e-6)
    # Rows below magnitude 1 are checked in their units; +inf bounds are no row.
    q = QPProblem(np.eye(1), np.zeros(1), G=np.array([[0.1]]), h=np.array([0.0]), ub=np.array([np.inf]))
    assert q.scaled_violation(np.array([0.5])) == pytest.approx(0.05)


@pytest.mark.parametrize("scaled, miss, refused", [
    (False, ROUNDING_MISS, True), (True, ROUNDING_MISS, False), (True, SCALED_REFUSED, True)
])  # fmt: skip
def test_daqp_scaled_check_accepts_rounding_on_big_rows_only(monkeypatch, scaled, miss, refused):
    from poppy_ctrl.qp.backends import DaqpBackend

    backend = DaqpBackend(scaled=scaled)
    p, x = _big_row_problem(miss)
    monkeypatch.setattr(backend._daqp, "solve", lambda *a, **k: (x, 0.0, 1, {"iterations": 1}))
    if refused:
        with pytest.raises(SolverFailed, match="violating the constraints"):
            backend.solve(p)
    else:
        assert backend.solve(p).primal_violation == pytest.approx(miss / ROW_SCALE, rel=1e-3)


def test_com_plan_equality_check_refuses_a_minimiser_that_misses_its_end_state(monkeypatch):
    """The CoM plan's equality-constrained shortcut (walking.com_plan._solve_screened) checks its minimiser
    against the end-state rows, relative to each row: a multiplier solve gone wrong (here: returning zeros)
    leaves the end state missed, and the plan is refused with a SolverFailed naming the equality constraints."""
    from types import SimpleNamespace

    from poppy_ctrl.walking import com_plan

    A = np.array([[ROW_SCALE / 2, ROW_SCALE / 2]])
    st = SimpleNamespace(L=np.eye(2), A_t=A, A=A, b=np.array([1.0]), G=np.zeros((1, 2)))
    h = np.ones(1)
    x, _ = com_plan._solve_screened(st, np.zeros(2), h, None)  # the true minimiser meets the row
    assert abs(A @ x - 1.0).max() <= ROUNDING_MISS
    monkeypatch.setattr(com_plan.np.linalg, "solve", lambda M, v: np.zeros_like(v))
    with pytest.raises(SolverFailed, match="equality constraints are violated"):
        com_plan._solve_screened(st, np.zeros(2), h, None)
