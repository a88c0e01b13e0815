"""The QP IK's iteration as CasADi graphs, built from a chain's Pinocchio model (used by :mod:`poppy_ctrl.ik.compiled`).

For one tip-position task (the default formulation of :class:`~poppy_ctrl.ik.qp.QPSolver`) an iteration of the
general path is a dozen Python, NumPy and Pinocchio calls around a small box QP. Here the same iteration is one
expression graph (any chain of revolute and prismatic joints: each joint's placement in its parent, its axis,
the base and tip frames' placements, composed as :mod:`poppy_ctrl.trajopt.symbolic_fk` composes them):

* the tip ``p(q)`` and its geometric Jacobian ``J`` (:func:`tip_and_jacobian`);
* the model ``|r + J dq|^2 + d |dq|^2`` with ``r = p - target`` and the Marquardt damping
  ``d = damping + mu max(diag J^T J)``, minimised over the joint box ``lower - q <= dq <= upper - q``: the
  unconstrained step, and when it leaves the box a primal active-set method with :data:`PASSES` passes (solve on
  the free joints with the fixed ones at their bounds by a Cholesky factorisation written out in the graph, fix
  the joints the step leaves the box on, release the fixed joints whose multiplier has the wrong sign); the step
  is clipped into the box, so every iterate is inside the limits whatever the passes found;
* the general path's step acceptance: the step is applied only if it lowers ``|r|^2``; ``mu`` follows Nielsen's
  update (and grows by ``nu`` after a rejected step); a local solve ends converged (``|r| <= tol``), stalled
  (``mu`` beyond :data:`MU_MAX`, or a relative decrease below :data:`SMALL_DECREASE`) or at its evaluation limit.

The state carried from one iteration to the next is ``x = [q (n), mu, nu, status, evaluations, accepted]``
(status: :data:`RUNNING`, :data:`CONVERGED`, :data:`AT_LIMIT`, :data:`STALLED`); once it is not RUNNING the
iterations leave ``x`` unchanged (and skip their arithmetic: an MX conditional). Functions, with the parameters
``prm = [tol^2, evaluation limit, damping]``:

* :func:`path_function`: ``(x, target, prm) -> (X (n+5, K), T (3, K), p0 (3,))``: the state and the tip after
  each of K = :data:`STEPS` iterations, and the tip at ``x``'s ``q`` (the serial solve);
* :func:`batch_function`: ``(X, T, P) -> [X; tips]`` after :data:`BATCH_STEPS` iterations, mapped over
  :data:`BATCH` columns (the batch solve), with the tip at each column's final configuration.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from poppy_ctrl.codegen import cholesky_solve
from poppy_ctrl.exceptions import ModelLoadError

STEPS = 8  # LM iterations per call of the serial function (median solve: 6)
BATCH_STEPS = 4  # LM iterations per call of the batch function (finished targets leave between calls; 8 -> 4:
# 261k -> 320k targets/s per CPU second from the q0="nearest" start, 2.5 iterations on average; 3: the same)
BATCH = 128  # targets per call of the mapped batch function
PASSES = 3  # active-set passes on the joint box after the unconstrained step
RUNNING, CONVERGED, AT_LIMIT, STALLED = 0.0, 1.0, 2.0, 3.0
MU_MAX = 1e12  # as poppy_ctrl.ik.qp: relative damping beyond which no descent step exists (a stall)
MU_MIN = 1e-10  # floor of the relative damping
SMALL_DECREASE = 1e-9  # a decrease below this fraction of the cost ends the local solve (stalled)


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def joint_kind(chain, joint_id: int) -> tuple[str, np.ndarray]:
    """(``"revolute"`` or ``"prismatic"``, unit axis in the joint frame (3,)) of one chain joint, from its Pinocchio
    model; :class:`~poppy_ctrl.exceptions.ModelLoadError` for another joint type."""
    jm = chain.model.joints[joint_id]
    short = jm.shortname()
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelPX", "JointModelPY", "JointModelPZ"):
        return ("revolute" if short[-2] == "R" else "prismatic"), np.array(_AXES[short[-1]])
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jm.extract().axis, dtype=float)
        return ("revolute" if "Revolute" in short else "prismatic"), axis / np.linalg.norm(axis)
    raise ModelLoadError(
        f'joint "{chain.model.names[joint_id]}" has type {short}; the compiled IK supports '
        "RX/RY/RZ, RevoluteUnaligned, PX/PY/PZ and PrismaticUnaligned joints"
    )


def _box_passes(A, g, lb, ub, s):
    """From the unconstrained step ``s = -A^-1 g``, :data:`PASSES` active-set passes on ``lb <= s <= ub`` (SX),
    clipped into the box (an approximate minimiser of ``s^T A s / 2 + g^T s`` there)."""
    fixed_lo = s < lb  # 1 where the joint is held at its lower bound
    fixed_hi = s > ub
    for _ in range(PASSES):
        c = ca.if_else(fixed_lo, lb, 0) + ca.if_else(fixed_hi, ub, 0)
        free = 1 - fixed_lo - fixed_hi
        # Reduced system on the free joints, the fixed ones at their bounds: rows/columns masked, unit diagonal.
        Ar = A * (free @ free.T) + ca.diag(1 - free)
        rhs = free * (-g - A @ c) + c
        s = cholesky_solve(Ar, rhs)
        grad = A @ s + g  # the multiplier of a fixed joint (>= 0 at the lower bound, <= 0 at the upper)
        fixed_lo = ca.logic_or(ca.logic_and(fixed_lo, grad >= 0), ca.logic_and(free, s < lb))
        fixed_hi = ca.logic_or(ca.logic_and(fixed_hi, grad <= 0), ca.logic_and(free, s > ub))
    return ca.fmin(ca.fmax(s, lb), ub)


def tip_and_jacobian(chain, q):
    """Tip position (3, 1) in the base frame and its geometric Jacobian (3, n) as SX expressions of ``q`` (n, 1).

    The placements are the Pinocchio model's, composed as :func:`poppy_ctrl.trajopt.symbolic_fk.symbolic_placement`
    composes them (tests check both agree, and agree with Pinocchio);
    column k is ``a_k x (p - o_k)`` for a revolute joint (axis ``a_k`` through ``o_k``, base frame) and ``a_k``
    for a prismatic one: a few products per joint instead of differentiating the whole chain.
    """
    model = chain.model
    M = model.frames[chain.base_id].placement.inverse()
    R, p = ca.DM(np.asarray(M.rotation)), ca.DM(np.asarray(M.translation))
    origins, axes, revolute = [], [], []
    for k, j in enumerate(chain.joint_ids):
        Mj = model.jointPlacements[j]
        p = p + R @ ca.DM(np.asarray(Mj.translation))
        R = R @ ca.DM(np.asarray(Mj.rotation))
        kind, axis = joint_kind(chain, j)
        a = R @ ca.DM(axis)
        origins.append(p)
        axes.append(a)
        revolute.append(kind == "revolute")
        if kind == "revolute":
            K = ca.DM([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
            R = R @ (ca.DM.eye(3) + ca.sin(q[k]) * K + (1.0 - ca.cos(q[k])) * (K @ K))
        else:
            p = p + a * q[k]
    Mt = model.frames[chain.tip_id].placement
    p = p + R @ ca.DM(np.asarray(Mt.translation))
    cols = [ca.cross(a, p - o) if rev else a for a, o, rev in zip(axes, origins, revolute)]
    return p, ca.horzcat(*cols)


def tip_fk_function(chain) -> ca.Function:
    """``q (n,) -> p (3,)``: the chain's tip position in its base frame (SX graph)."""
    qs = ca.SX.sym("q", chain.n)
    return ca.Function("ik_fk", [qs], [tip_and_jacobian(chain, qs)[0]])


def iteration_function(chain) -> ca.Function:
    """One LM iteration ``(x, target, prm) -> (x_next, tip)`` on the chain's tip position.

    Three SX graphs joined by an MX conditional: the model and its unconstrained step; the active-set passes,
    evaluated only when that step leaves the box (most iterations skip them); the step's acceptance.
    """
    n = chain.n
    qs = ca.SX.sym("q", n)
    p_sym, J_sym = tip_and_jacobian(chain, qs)
    fk = ca.Function("fk", [qs], [p_sym])
    fkj = ca.Function("fkj", [qs], [p_sym, J_sym])
    lo, hi = ca.DM(chain.lower), ca.DM(chain.upper)

    # 1. The model at q: A = J^T J + d I, g = J^T r, the unconstrained step and whether it leaves the box.
    x = ca.SX.sym("x", n + 5)
    target = ca.SX.sym("target", 3)
    prm = ca.SX.sym("prm", 3)
    q, mu = x[:n], x[n]
    p, J = fkj(q)
    r = p - target
    H = J.T @ J
    g = J.T @ r
    d = prm[2] + mu * ca.fmax(ca.mmax(ca.diag(H)), 1e-12)
    A = H + d * ca.SX.eye(n)
    s0 = cholesky_solve(A, -g)
    lb, ub = lo - q, hi - q
    leaves = ca.logic_or(ca.mmax(s0 - ub) > 0, ca.mmax(lb - s0) > 0)
    model = ca.Function("ik_model", [x, target, prm], [A, g, lb, ub, s0, leaves, p, ca.dot(r, r)])

    # 2. The active-set passes.
    As, gs, lbs, ubs, ss = (ca.SX.sym(k, *shape) for k, shape in
                            (("A", (n, n)), ("g", (n, 1)), ("lb", (n, 1)), ("ub", (n, 1)), ("s", (n, 1))))  # fmt: skip
    passes = ca.Function("ik_box_passes", [As, gs, lbs, ubs, ss], [_box_passes(As, gs, lbs, ubs, ss)])

    # 3. The step's acceptance and the next state.
    s = ca.SX.sym("s", n)
    pc = ca.SX.sym("p", 3)
    cost = ca.SX.sym("cost")
    tol2, limit = prm[0], prm[1]
    nu, status, evals, accepted = x[n + 1], x[n + 2], x[n + 3], x[n + 4]
    Hc = J.T @ J  # recomputed from x: cheaper than passing it (the graph shares nothing across functions)
    gc = J.T @ (p - target)
    q_new = ca.fmin(ca.fmax(q + s, lo), hi)
    step = q_new - q
    predicted = -ca.dot(2 * gc + Hc @ step, step)
    p_new = fk(q_new)
    r_new = p_new - target
    cost_new = ca.dot(r_new, r_new)
    actual = cost - cost_new
    ok = ca.logic_and(actual > 0, predicted > 0)
    rho = actual / ca.if_else(predicted > 0, predicted, 1.0)
    mu_ok = ca.fmax(mu * ca.fmax(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), MU_MIN)
    small = actual <= SMALL_DECREASE * cost
    status_ok = ca.if_else(cost_new <= tol2, CONVERGED, ca.if_else(small, STALLED, RUNNING))
    mu_bad = mu * nu
    status_bad = ca.if_else(mu_bad > MU_MAX, STALLED, RUNNING)
    stepped = ca.vertcat(
        ca.if_else(ok, q_new, q),
        ca.if_else(ok, mu_ok, mu_bad),
        ca.if_else(ok, 2.0, 2.0 * nu),
        ca.if_else(ok, status_ok, status_bad),
        evals + 1,
        accepted + ca.if_else(ok, 1.0, 0.0),
    )
    # Before stepping: already converged (a start that meets the tolerance), or out of evaluations.
    at_start = ca.if_else(cost <= tol2, CONVERGED, ca.if_else(evals >= limit, AT_LIMIT, RUNNING))
    held = ca.vertcat(x[: n + 2], at_start, x[n + 3 :])
    running = ca.logic_and(status == RUNNING, at_start == RUNNING)
    x_next = ca.if_else(running, stepped, ca.if_else(status == RUNNING, held, x))
    tip = ca.if_else(ca.logic_and(running, ok), p_new, pc)
    accept = ca.Function("ik_accept", [x, target, prm, s, pc, cost], [x_next, tip])

    xm = ca.MX.sym("x", n + 5)
    tm = ca.MX.sym("target", 3)
    pm = ca.MX.sym("prm", 3)
    Am, gm, lbm, ubm, s0m, leaves_m, p_m, cost_m = model(xm, tm, pm)
    sm = ca.if_else(leaves_m, passes(Am, gm, lbm, ubm, s0m), s0m, True)  # short-circuit: one branch runs
    x_next_m, tip_m = accept(xm, tm, pm, sm, p_m, cost_m)
    # A finished state (converged, stalled, at its limit: padding columns of the batch too) only gets its tip.
    out = ca.if_else(xm[n + 2] == RUNNING, ca.vertcat(x_next_m, tip_m), ca.vertcat(xm, fk(xm[:n])), True)
    return ca.Function(
        "ik_iteration", [xm, tm, pm], [out[: n + 5], out[n + 5 :]], ["x", "target", "prm"], ["x_next", "tip"]
    )


def path_function(one: ca.Function, fk: ca.Function, n: int, name: str) -> ca.Function:
    x = ca.MX.sym("x", n + 5)
    target = ca.MX.sym("target", 3)
    prm = ca.MX.sym("prm", 3)
    xs, tips = [], []
    xk = x
    for _ in range(STEPS):
        xk, tip = one(xk, target, prm)
        xs.append(xk)
        tips.append(tip)
    p0 = fk(x[:n])
    return ca.Function(
        name, [x, target, prm], [ca.horzcat(*xs), ca.horzcat(*tips), p0], ["x", "target", "prm"], ["X", "T", "p0"]
    )


def batch_function(one: ca.Function, n: int, name: str) -> ca.Function:
    x = ca.MX.sym("x", n + 5)
    target = ca.MX.sym("target", 3)
    prm = ca.MX.sym("prm", 3)
    xk, tip = x, None
    for _ in range(BATCH_STEPS):
        xk, tip = one(xk, target, prm)
    single = ca.Function("ik_final_one", [x, target, prm], [ca.vertcat(xk, tip)])
    mapped = single.map(BATCH)
    X = ca.MX.sym("X", n + 5, BATCH)
    Tg = ca.MX.sym("T", 3, BATCH)
    P = ca.MX.sym("P", 3, BATCH)
    return ca.Function(name, [X, Tg, P], [mapped(X, Tg, P)], ["X", "T", "P"], ["X_next"])


def chain_fingerprint(chain) -> str:
    """Everything the graph depends on: the joints' types, axes and placements, the base/tip frames, limits."""
    model = chain.model
    parts = [str(chain.n), repr(chain.lower.tolist()), repr(chain.upper.tolist())]
    for j in chain.joint_ids:
        kind, axis = joint_kind(chain, j)
        M = model.jointPlacements[j]
        parts += [kind, repr(axis.tolist()), repr(np.asarray(M.homogeneous).tolist())]
    for fid in (chain.base_id, chain.tip_id):
        parts.append(repr(np.asarray(model.frames[fid].placement.homogeneous).tolist()))
    return "|".join(parts)
