"""The QP IK's compiled iteration (poppy_ctrl.ik.compiled, poppy_ctrl.codegen.ik): when it is used, its kinematics
against Pinocchio and trajopt's symbolic FK, compiled C against CasADi's virtual machine, its shortcut against the
general machinery, its limit guard."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from ik_targets import fk_targets

from poppy_ctrl import codegen
from poppy_ctrl.codegen.ik import tip_and_jacobian
from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.base import IKSolver
from poppy_ctrl.ik.tasks import OrientationTask
from poppy_ctrl.kinematics.robot import RobotModel

FK_TOL = 1e-12  # [m] symbolic FK and Jacobian against Pinocchio
VM_TOL = 1e-9  # [rad] compiled C against the virtual machine (the same graph; round-off only)
ARM = Path(__file__).parent / "data" / "arm7_mixed.urdf"


@pytest.fixture(scope="module")
def leg():
    return RobotModel.default("legs").chain("pelvis", "l_ankle")


def test_default_solver_is_compiled_and_options_select_the_general_path(leg):
    assert make_solver("qp", leg).backend_name == "compiled"
    assert make_solver("qp", leg, compiled=False).compiled is None
    assert make_solver("qp", leg, backend="daqp_direct").backend_name == "daqp_direct"
    assert make_solver("qp", leg, dt=0.01).compiled is None
    flat = OrientationTask("l_ankle", np.eye(3), weight=1e-3)
    assert make_solver("qp", leg, tasks=[flat]).compiled is None
    with pytest.raises(InvalidInput, match="extra tasks"):
        make_solver("qp", leg, tasks=[flat], compiled=True)
    with pytest.raises(InvalidInput, match="compiled"):
        make_solver("qp", leg, compiled="yes")


@pytest.mark.parametrize("which", ["leg", "arm"])
def test_tip_and_jacobian_match_pinocchio(leg, which):
    chain = leg if which == "leg" else RobotModel.from_urdf(ARM).chain("base_link", "tool")
    q = ca.SX.sym("q", chain.n)
    f = ca.Function("f", [q], list(tip_and_jacobian(chain, q)))
    from poppy_ctrl.trajopt.symbolic_fk import fk_function

    placement = fk_function(chain)
    for qv in chain.random_q(np.random.default_rng(3), 20):
        p, J = (np.asarray(v) for v in f(qv))
        assert np.allclose(p.ravel(), chain.fk(qv), atol=FK_TOL, rtol=0)
        assert np.allclose(J, chain.jacobian(qv), atol=FK_TOL, rtol=0)
        assert np.allclose(p.ravel(), np.asarray(placement(qv)[0]).ravel(), atol=FK_TOL, rtol=0)


def test_compiled_and_virtual_machine_agree(leg, monkeypatch):
    targets = fk_targets(leg, 40, seed=5)
    compiled = make_solver("qp", leg)
    assert compiled.compiled.native, codegen.last_outcome("ik_path")
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "0")
    vm = make_solver("qp", leg)
    assert not vm.compiled.native
    for t in targets:
        a, b = compiled.solve(t), vm.solve(t)
        assert a.iterations == b.iterations and a.restarts == b.restarts
        assert np.allclose(a.q_path, b.q_path, atol=VM_TOL, rtol=0)
    ba, bb = compiled.solve_batch(targets), vm.solve_batch(targets)
    assert np.allclose(ba.q, bb.q, atol=VM_TOL, rtol=0) and np.array_equal(ba.iterations, bb.iterations)


def test_shortcut_gives_what_the_general_machinery_gives(leg):
    """QPSolver.solve answers most targets from one compiled call; IKSolver.solve runs the full machinery."""
    s = make_solver("qp", leg)
    for t in fk_targets(leg, 60, seed=8):
        a, b = s.solve(t), IKSolver.solve(s, t)
        assert np.array_equal(a.q_path, b.q_path) and np.array_equal(a.tip_path, b.tip_path)
        assert (a.converged, a.iterations, a.restarts, a.status) == (b.converged, b.iterations, b.restarts, b.status)


def test_compiled_matches_the_general_path_on_the_paper_targets(leg):
    from poppy_ctrl.kinematics.frames import paper_to_pelvis

    for cm in [(17, -14, -27), (13, -11, -25)]:
        t = paper_to_pelvis(cm)
        a, b = make_solver("qp", leg).solve(t), make_solver("qp", leg, compiled=False).solve(t)
        assert a.converged and b.converged
        assert np.linalg.norm(leg.fk(a.q) - t) <= 1e-5


@pytest.mark.parametrize("where", ["shortcut", "machinery"])
def test_an_iterate_outside_the_limits_is_refused(leg, where):
    """The guard on every iterate: a compiled function that returned a joint 1e-6 rad beyond its limit."""
    s = make_solver("qp", leg)
    real = s.compiled.run_path

    def leaky(x, target, prm):
        X, T, p0 = (a.copy() for a in real(x, target, prm))
        X[3, :] = leg.upper[3] + 1e-6
        return X, T, p0

    s.compiled.run_path = leaky
    t = fk_targets(leg, 1, seed=2)[0]
    with pytest.raises(JointLimitViolation):
        s.solve(t) if where == "shortcut" else IKSolver.solve(s, t)


def test_evaluator_native_and_casadi_agree():
    x = ca.SX.sym("x", 3)
    y = ca.SX.sym("y", 2, 2)
    f = ca.Function("poppy_test_eval", [x, y], [ca.sin(x) * y[0, 1], y @ y + x[0]])
    served = codegen.compiled("poppy_test_eval", "test-eval-1", lambda: f)
    native, vm = codegen.Evaluator(served), codegen.Evaluator(f)
    for ev in (native, vm):
        ev.inputs[0][:] = [0.1, 0.2, 0.3]
        ev.inputs[1][:] = [[1.0, 2.0], [3.0, 4.0]]
    a, b = [o.copy() for o in native()], [o.copy() for o in vm()]
    assert not vm.native
    for u, v in zip(a, b):
        assert np.allclose(u, v, atol=1e-15)
    assert np.allclose(b[1], np.array([[1.0, 2.0], [3.0, 4.0]]) @ np.array([[1.0, 2.0], [3.0, 4.0]]) + 0.1)


@pytest.mark.parametrize("compiled", [True, False])
def test_reachable_target_where_four_local_solves_agree(leg, compiled):
    """FK target 70346 of the benchmark's 100,000: four local solves stall at the same 2.47 cm, which ended
    the search as "unreachable" while it needed agree=4 agreeing ends; the default (6) reaches it."""
    q = np.array(
        [-0.35316873880464167, -1.0414947492042093, 1.6899532535821296, 1.364170708843357, 0.47751034587295016]
    )
    target = leg.fk(q)
    r = make_solver("qp", leg, compiled=compiled).solve(target)
    assert r.converged and np.linalg.norm(leg.fk(r.q) - target) <= 1e-5, (r.status, r.error_m)
    early = make_solver("qp", leg, compiled=compiled, agree=4).solve(target)
    assert early.status == "best_confirmed", "this target needs more than four agreeing stalls to be reached"
