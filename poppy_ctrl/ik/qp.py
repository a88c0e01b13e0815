"""Differential IK as a sequence of QPs on Pinocchio: soft tasks, damping, hard joint limits.

Each iteration linearises the tasks at ``q`` and solves, for the displacement ``dq`` (shape (nv,)),

    minimize    sum_tasks sum_k w_k (r_k + (J dq)_k)^2 + (damping + mu) |dq|^2
    subject to  lower - q <= dq <= upper - q          (joint position limits, always)
                |dq| <= v_max dt                       (velocity limits, when a period dt is given)

(:func:`build_ik` builds it as a :class:`~poppy_ctrl.qp.QPProblem`; any backend of
:mod:`poppy_ctrl.qp` solves it). ``dq = 0`` is always feasible, so the QP always has a solution.
``mu`` is a Levenberg-Marquardt damping adapted to how well the linear model predicted the cost
decrease: large far from the solution or near singularities (the stretched leg), small near the
solution (Gauss-Newton, quadratic convergence). A step is applied only if it lowers the cost, so the
cost decreases monotonically, and the new configuration is clipped into the limits (the QP box already
keeps it there to the backend's 1e-9 tolerance; clipping removes that noise).

:class:`QPSolver` (registry name ``"qp"``) solves tip-position targets on any :class:`Chain`. A local
solve that stalls (local minimum, limit stall) restarts from deterministic seeds (the middle of the joint
ranges, then uniform in-limit draws from ``seed``, like TRAC-IK's restarts) within an iteration (and
optional time) budget. Restarting stops early once several local solves end at the same distance more than
2 cm from the target (taken as unreachable). An unreachable target returns the best in-limit configuration
found, with ``converged=False`` and its distance.
"""

from __future__ import annotations

import math
import time

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, SolverFailed
from poppy_ctrl.ik.base import IKSolver, PathRecorder, check_nonnegative, check_positive
from poppy_ctrl.ik.limits import Limit, check_dt, default_limits, limit_box
from poppy_ctrl.ik.tasks import ChainState, KinematicState, PositionTask, Task
from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.qp import QPProblem, make_backend


def check_tasks(tasks) -> list[Task]:
    """A list of :class:`Task` instances, or :class:`InvalidInput` naming the first bad entry."""
    if tasks is None:
        return []
    if isinstance(tasks, Task):
        return [tasks]
    out = list(tasks)
    for t in out:
        if not isinstance(t, Task):
            raise InvalidInput(f"task {t!r} ({type(t).__name__}) is not a poppy_ctrl.ik.tasks.Task")
    return out


AGREE_TOL = 1e-6  # [m] local solves ending this close to the best distance "agree" on it
# [m] agreement only ends the search farther than this from the target: closer, a limit stall next to a
# reachable target (seen at 0.26 mm and 1.8 cm, three seeds agreeing) is likelier than an unreachable one.
AGREE_MIN_DIST = 0.02
MU_MAX = 1e12  # relative LM damping beyond which no descent step exists (a stall)
MU_STALL = 1e6  # above this, a backend failure is taken as a stall (steps are ~1e-6 of Gauss-Newton's)
MU_MIN = 1e-10  # floor of the relative LM damping: keeps the QP Hessian well conditioned for every backend
SEED_POOL = 256  # in-limit configurations (and their tips) the restarts are drawn from, nearest tip first


class IKProblemBuilder:
    """Builds the IK QP for fixed tasks/limits into one preallocated :class:`QPProblem` (no re-allocation).

    Args:
        nv: tangent dimension (QP size).
        limits: hard limits (default: joint position limits + velocity limits when ``dt`` is given).
    """

    def __init__(self, nv: int, limits: list[Limit] | None = None):
        self.nv = nv
        self.limits = default_limits() if limits is None else list(limits)
        self.problem = QPProblem(np.eye(nv), np.zeros(nv), lb=np.zeros(nv), ub=np.zeros(nv))
        self._eye = np.eye(nv)

    def linearise(self, state: KinematicState, tasks, scales=None) -> tuple[np.ndarray, np.ndarray, float, list]:
        """Weighted task model at the state's configuration.

        Returns (JtWJ (nv, nv), JtWr (nv,), cost = sum of w r^2, the tasks' residuals). ``scales`` (one
        per task, optional) multiply the tasks' weights.
        """
        if len(tasks) == 1 and scales is None:  # the plain position IK: skip the accumulation
            e, J = tasks[0].compute(state)
            w = tasks[0].weight
            Jw = J.T * w
            return Jw @ J, Jw @ e, float(e @ (w * e)), [e]
        residuals, jacobians, weights = [], [], []
        for k, task in enumerate(tasks):
            e, J = task.compute(state)
            residuals.append(e)
            jacobians.append(J)
            weights.append(task.weight if scales is None else task.weight * scales[k])
        if not tasks:
            return np.zeros((self.nv, self.nv)), np.zeros(self.nv), 0.0, residuals
        # One stacked product instead of one per task: fewer (small, overhead-bound) numpy calls.
        e, J, w = np.concatenate(residuals), np.vstack(jacobians), np.concatenate(weights)
        Jw = J.T * w
        return Jw @ J, Jw @ e, float(e @ (w * e)), residuals

    def fill(self, state: KinematicState, H: np.ndarray, g: np.ndarray, damping: float, dt: float | None) -> QPProblem:
        """Write ``H + damping I``, ``g`` and the limit box at the state's configuration into the problem."""
        p = self.problem
        np.add(H, damping * self._eye, out=p.P)
        p.q[:] = g
        limit_box(state, self.limits, dt, p.lb, p.ub)
        return p


def build_ik(
    state: KinematicState,
    tasks,
    damping: float = 1e-9,
    limits: list[Limit] | None = None,
    dt: float | None = None,
) -> QPProblem:
    """The IK QP in ``dq`` at the state's configuration (a new problem; see the module docstring).

    Args:
        state: updated kinematic state.
        tasks: soft tasks (their weights scale their residuals' squares).
        damping: Tikhonov weight on ``|dq|^2`` (>= 0).
        limits: hard limits (default: position limits, plus velocity limits when ``dt`` is given).
        dt: control period [s] or ``None``.
    """
    tasks = check_tasks(tasks)
    damping = check_nonnegative("damping", damping)
    dt = check_dt(dt)
    builder = IKProblemBuilder(state.nv, limits)
    H, g, _, _ = builder.linearise(state, tasks)
    p = builder.fill(state, H, g, damping, dt)
    return QPProblem(p.P.copy(), p.q.copy(), lb=p.lb.copy(), ub=p.ub.copy())


class QPSolver(IKSolver):
    """Tip-position IK by sequential QPs with adaptive (Levenberg-Marquardt) damping and restarts.

    Options (besides ``tol`` [m] and ``max_iter``, the total QP-solve budget over all restarts):
        backend: QP backend name (``poppy_ctrl.qp.available_backends()``; default ``"proxsuite"``).
        backend_settings: dict forwarded to the backend (e.g. ``{"eps_abs": 1e-10}``).
        weight: weight of the tip-position task [cost / m^2] (default 1).
        tasks: extra soft tasks on the chain (orientation, posture, ...). They choose among the
            solutions of the position target: when a local solve stalls with the target unmet, their
            weights are dropped and the position is finished alone.
        damping: constant Tikhonov damping (default 1e-9); lm_damping: initial relative LM damping.
        dt: period [s] turning on velocity limits (each iteration then moves at most ``v_max dt``).
        max_restarts: restarts from seeds after stalls (default 20); seed: seeds' RNG seed (default 0).
        agree: stop restarting once this many local solves ended at the best distance (within 1e-6 m)
            and that distance exceeds 2 cm: the target is then taken as unreachable and the best
            configuration returned (default 4).
        local_max_iter: QP solves per local attempt before restarting (default 60).
        time_budget_s: optional wall-time budget per solve [s] (default none: deterministic).
    """

    name = "qp"
    default_max_iter = 1000

    def __init__(
        self,
        chain: Chain,
        *,
        tol: float | None = None,
        max_iter: int | None = None,
        backend: str = "proxsuite",
        backend_settings: dict | None = None,
        weight: float = 1.0,
        tasks=None,
        damping: float = 1e-9,
        lm_damping: float = 1e-3,
        dt: float | None = None,
        max_restarts: int = 20,
        agree: int = 4,
        seed: int = 0,
        local_max_iter: int = 60,
        time_budget_s: float | None = None,
    ):
        super().__init__(chain, tol=tol, max_iter=max_iter)
        if backend_settings is not None and not isinstance(backend_settings, dict):
            raise InvalidInput(f"backend_settings = {backend_settings!r} must be a dict of backend options")
        self.backend_name = backend
        self.backend = make_backend(backend, **(backend_settings or {}))
        self.damping = check_nonnegative("damping", damping)
        self.lm_damping = check_nonnegative("lm_damping", lm_damping)
        self.dt = check_dt(dt)
        if isinstance(max_restarts, bool) or not isinstance(max_restarts, int | np.integer) or max_restarts < 0:
            raise InvalidInput(f"max_restarts = {max_restarts!r} must be an integer >= 0")
        self.max_restarts = int(max_restarts)
        self.agree = check_positive("agree", agree, integer=True)
        self.local_max_iter = check_positive("local_max_iter", local_max_iter, integer=True)
        self.time_budget_s = None if time_budget_s is None else check_positive("time_budget_s", time_budget_s)
        self.state = ChainState(chain)
        self.position_task = PositionTask(chain.tip, np.zeros(3), weight)
        self.extra_tasks = check_tasks(tasks)
        for t in self.extra_tasks:  # resolve frame names now, so a bad one fails at construction
            t.compute(self.state)
        self.tasks = [self.position_task, *self.extra_tasks]
        self.builder = IKProblemBuilder(chain.n)
        # Restart seeds: the middle of the joint ranges first (far from the stretched-leg singularity and
        # from every limit; measured: mean QP solves 8.3 -> 7.2, p95 24 -> 16 on 2000 leg targets), then
        # configurations of a fixed pool of uniform in-limit draws, nearest tip to the target first: the
        # same draws for every target let a family of targets (a hip near its limit) stall from each of the
        # first few, so that "agreeing" seeds ended the search at a reachable target (1 % of them on a
        # 3-DOF leg).
        self.seed_pool = chain.random_q(
            np.random.default_rng(seed), size=max(SEED_POOL, self.max_restarts) if self.max_restarts else 0
        )
        self.seed_tips = np.array([chain.fk(q) for q in self.seed_pool]).reshape(-1, 3)
        self.middle = 0.5 * (chain.lower + chain.upper)

    # ----------------------------------------------------------------- one local solve
    def _local(self, q: np.ndarray, rec: PathRecorder, budget: list[int], deadline: float | None, best: list):
        """LM iterations from ``q`` until converged, stalled or out of budget.

        Returns (status, final squared tip error [m^2]).

        ``budget`` = [QP solves left] and ``best`` = [squared error, q, tip] are updated in place.
        """
        st, tasks, builder, backend = self.state, self.tasks, self.builder, self.backend
        lower, upper = self.chain.lower, self.chain.upper
        target = self.position_task.target
        tol2 = self.tol * self.tol
        damping, dt, local_max = self.damping, self.dt, self.local_max_iter
        scales = None if not self.extra_tasks else np.ones(len(tasks))
        st.update(q)
        H, g, cost, res = builder.linearise(st, tasks, scales)
        p_err2 = float(res[0] @ res[0])  # the position task is first: its residual is tip - target
        mu_rel, nu = self.lm_damping, 2.0
        failures = local = 0
        while True:
            if p_err2 <= tol2:
                return "converged", p_err2
            if budget[0] <= 0 or (deadline is not None and time.perf_counter() > deadline):
                return "budget", p_err2
            if local >= local_max:
                return "stalled", p_err2
            # Marquardt-style: the LM damping is relative to the largest curvature of the task model.
            problem = builder.fill(st, H, g, damping + mu_rel * max(H.diagonal().max(), 1e-12), dt)
            budget[0] -= 1
            local += 1
            try:
                dq = backend.solve(problem).x
            except SolverFailed:
                if mu_rel > MU_STALL:
                    # Heavily damped after rejected steps: the steps are ~0 and some backends (quadprog)
                    # fail on such badly scaled QPs. No descent is left here: a stall, not an error.
                    return "stalled", p_err2
                failures += 1
                if failures >= 5:
                    raise
                mu_rel *= 10.0  # better conditioned next try
                continue
            failures = 0
            q_new = q + dq
            np.maximum(q_new, lower, out=q_new)  # removes the backend's <= 1e-9 box noise
            np.minimum(q_new, upper, out=q_new)
            step = q_new - q
            predicted = -((g + g + H @ step) @ step)  # decrease of the linear model's cost
            st.update(q_new)
            H_new, g_new, cost_new, res = builder.linearise(st, tasks, scales)
            actual = cost - cost_new
            if actual > 0.0 and predicted > 0.0:
                rho = actual / predicted
                mu_rel = max(mu_rel * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), MU_MIN)  # Nielsen's update
                nu = 2.0
                small = actual <= 1e-9 * cost
                q, H, g, cost = q_new, H_new, g_new, cost_new
                p_err2 = float(res[0] @ res[0])
                tip = res[0] + target
                rec.add(q, tip)
                if p_err2 < best[0]:
                    best[:] = [p_err2, q, tip]
                if small and p_err2 > tol2:
                    if scales is not None and scales[1:].any():
                        scales[1:] = 0.0  # the secondary tasks have chosen: finish the position alone
                        H, g, cost, res = builder.linearise(st, tasks, scales)
                        local = 0
                        continue
                    return "stalled", p_err2
            else:
                st.update(q)  # back to the accepted configuration (the box is built from it)
                mu_rel *= nu
                nu *= 2.0
                if mu_rel > MU_MAX:
                    return "stalled", p_err2

    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder):
        self.position_task.target = target  # validated by IKSolver.solve
        deadline = None if self.time_budget_s is None else time.perf_counter() + self.time_budget_s
        budget = [self.max_iter]
        tip0 = rec.tips[0]
        best = [float((tip0 - target) @ (tip0 - target)), q0, tip0]
        status, end = self._local(q0, rec, budget, deadline, best)
        ends = [math.sqrt(end)]  # where each local solve ended [m]
        restarts = 0
        while status == "stalled" and restarts < self.max_restarts and budget[0] > 0:
            if deadline is not None and time.perf_counter() > deadline:
                status = "budget"
                break
            best_m = math.sqrt(best[0])
            if best_m > AGREE_MIN_DIST and sum(abs(e - best_m) <= AGREE_TOL for e in ends) >= self.agree:
                status = "best_confirmed"  # several seeds end at the same distance: likely the closest point
                break
            if restarts == 0:
                seed = self.middle
                order = np.argsort(np.sum((self.seed_tips - target) ** 2, axis=1), kind="stable")
            else:
                seed = self.seed_pool[order[restarts - 1]]
            restarts += 1
            tip = self.chain.fk(seed)
            rec.add(seed, tip)  # a jump between in-limit configurations
            if float((tip - target) @ (tip - target)) < best[0]:
                best[:] = [float((tip - target) @ (tip - target)), seed, tip]
            status, end = self._local(seed.copy(), rec, budget, deadline, best)
            ends.append(math.sqrt(end))
        if status != "converged" and not np.array_equal(rec.qs[-1], best[1]):
            rec.add(best[1], best[2])  # the result is the best configuration found
        if status == "stalled" and restarts >= self.max_restarts:
            status = "restarts_exhausted"
        extra = {"qp_solves": self.max_iter - budget[0], "backend": self.backend_name, "local_ends_m": ends}
        return status, restarts, extra
