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

from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation, SolverFailed
from poppy_ctrl.ik.base import (
    BatchResult,
    IKResult,
    IKSolver,
    PathRecorder,
    _BatchArrays,
    check_nonnegative,
    check_positive,
    check_target,
    check_targets,
    distance,
)
from poppy_ctrl.ik.limits import ConfigurationLimit, Limit, VelocityLimit, check_dt, default_limits, limit_box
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
BATCH_CHUNK = 65536  # targets per chunk of QPSolver.solve_batch (bounds its working memory)
SEED_POOL = 256  # in-limit configurations (and their tips) the restarts are drawn from, nearest tip first
CONVERGED_ = 1.0  # poppy_ctrl.ik.compiled.CONVERGED (that module imports CasADi: loaded only when used)


class IKProblemBuilder:
    """Builds the IK QP for fixed tasks/limits into one preallocated :class:`QPProblem` (no re-allocation).

    Args:
        nv: tangent dimension (QP size).
        limits: hard limits (default: joint position limits + velocity limits when ``dt`` is given).
    """

    def __init__(self, nv: int, limits: list[Limit] | None = None):
        self.nv = nv
        self.limits = tuple(default_limits() if limits is None else limits)
        # The box's bounds are the two rows of one (2, nv) buffer: the position limits alone write both with one
        # subtraction from the limits stacked [lower; upper] (the numbers of limit_box).
        self._box = np.zeros((2, nv))
        self.problem = QPProblem(np.eye(nv), np.zeros(nv), lb=self._box[0], ub=self._box[1])
        self._diag = np.einsum("ii->i", self.problem.P)  # a writeable view of P's diagonal
        # fill decides once per state and period (``limits`` is a tuple: fixed with the builder) whether the
        # position limits alone act; _bounds2 is then the state's [lower; upper] stacked, else None.
        self._mode_of: KinematicState | None = None
        self._mode_dt: float | None = None
        self._bounds2: np.ndarray | None = None
        self._stack_dims: list | None = None  # the stacked tasks' sizes of the buffers below
        self._stack: tuple = ()
        self._slices: list[slice] = []

    def linearise(
        self, state: KinematicState, tasks, scales=None, unit: bool = False
    ) -> tuple[np.ndarray, np.ndarray, float, list]:
        """Weighted task model at the state's configuration.

        Returns (JtWJ (nv, nv), JtWr (nv,), cost = sum of w r^2, the tasks' residuals). ``scales`` (one
        per task, optional) multiply the tasks' weights. ``unit``: the caller knows the one task's weights
        are all 1 (the cost is then ``r . r``, the same number without the product by the weights).
        """
        # np.dot, not @: on these small arrays matmul's call costs more than its product; the same numbers
        # (checked bit for bit on 20,000 leg configurations, plain and stacked; e . J is J.T @ e's, J.T . e not).
        dot = np.dot
        if len(tasks) == 1 and scales is None:  # the plain position IK: skip the accumulation
            e, J = tasks[0].compute(state)
            if unit:  # J.T * 1 is J.T: the same products (checked bit for bit on 20,000 leg configurations)
                # One C-ordered copy of J (a chain's columns of the robot's Jacobian are a strided view): np.dot
                # would otherwise copy it twice itself; the same bits (checked on 20,000 configurations).
                J = J.copy()
                return dot(J.T, J), dot(e, J), float(dot(e, e)), [e]
            w = tasks[0].weight
            Jw = J.T * w
            return dot(Jw, J), dot(Jw, e), float(dot(e, w * e)), [e]
        if not tasks:
            return np.zeros((self.nv, self.nv)), np.zeros(self.nv), 0.0, []
        # One stacked product instead of one per task: fewer (small, overhead-bound) numpy calls. The stack
        # is written into buffers kept while the tasks' sizes stay (the values np.concatenate/np.vstack gave).
        dims = [t.dim for t in tasks]
        if dims != self._stack_dims:
            m = sum(dims)
            # Jw is F-ordered, as J.T * w makes it (the layout decides the matrix products' rounding); it is
            # written through its C-ordered transpose, by the weights as a column (one contiguous product).
            w, Jw = np.empty(m), np.empty((m, self.nv)).T
            self._stack = np.empty(m), np.empty((m, self.nv)), w, Jw
            self._w_col, self._Jw_t = w[:, None], Jw.T
            ends = np.cumsum(dims).tolist()
            self._slices = [slice(a, b) for a, b in zip([0, *ends[:-1]], ends)]
            self._stack_dims = dims
        e, J, w, Jw = self._stack
        residuals = []
        for k, (task, sl) in enumerate(zip(tasks, self._slices)):
            ek, Jk = task.compute(state)
            residuals.append(ek)
            e[sl] = ek
            J[sl] = Jk
            if scales is None:
                w[sl] = task.weight
            else:
                np.multiply(task.weight, scales[k], out=w[sl])
        np.multiply(J, self._w_col, out=self._Jw_t)  # Jw = J.T * w
        return dot(Jw, J), dot(Jw, e), float(dot(e, w * e)), residuals

    def fill(self, state: KinematicState, H: np.ndarray, g: np.ndarray, damping: float, dt: float | None) -> QPProblem:
        """Write ``H + damping I``, ``g`` and the limit box at the state's configuration into the problem."""
        p = self.problem
        P = p.P
        P[...] = H
        self._diag += damping  # H + damping I (off the diagonal, H + 0 = H: the same numbers)
        p.q[:] = g
        if self._mode_of is not state or self._mode_dt is not dt:  # a new state or period: decide once
            self._bounds2 = np.vstack((state.joint_lower, state.joint_upper)) if self._box_alone(state, dt) else None
            self._mode_of, self._mode_dt = state, dt
        box = self._box
        if self._bounds2 is not None and p.lb.base is box and p.ub.base is box:  # (the problem's own bounds)
            np.subtract(self._bounds2, state.joint_q(), out=box)
        else:
            limit_box(state, self.limits, dt, p.lb, p.ub)
        return p

    def redamp(self, H: np.ndarray, damping: float) -> QPProblem:
        """The problem last filled with ``H + damping I`` instead (its ``g`` and box kept: the same point and
        tasks, another damping, as after a rejected Levenberg-Marquardt step)."""
        self.problem.P[...] = H
        self._diag += damping
        return self.problem

    def _box_alone(self, state: KinematicState, dt: float | None) -> bool:
        """Whether the position limits alone act (a velocity limit only with a period) on a state whose
        tangent space is its joints: the box is then ``[lower; upper] - q``, one subtraction into the builder's
        buffer (the numbers of :func:`limit_box`) while the problem's bounds are that buffer's rows."""
        limits = self.limits
        return (
            state.joints_are_tangent
            and (dt is None or len(limits) == 1)
            and 1 <= len(limits) <= 2
            and type(limits[0]) is ConfigurationLimit
            and (len(limits) == 1 or type(limits[1]) is VelocityLimit)
        )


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
        compiled: ``None`` (default) runs the compiled iteration (:mod:`poppy_ctrl.ik.compiled`) whenever the
            formulation allows it (the position task alone, no ``dt``, no ``backend`` given) and the general QP
            path otherwise; ``True`` requires it (:class:`InvalidInput` saying why not); ``False`` never.
            Both follow the same restarts and budgets; the compiled one's box step is an active-set
            solve with a fixed number of passes, clipped into the limits.
        backend: QP backend name of the general path (``poppy_ctrl.qp.available_backends()``; default
            ``"proxsuite"``); giving one selects the general path unless ``compiled=True`` is refused.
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
            configuration returned (default 6: with 4, one reachable target of 100,000 on Poppy's leg ended
            as "unreachable", four local solves stalling at the same 2.47 cm; the fifth restart reaches it).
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
        compiled: bool | None = None,
        backend: str | None = None,
        backend_settings: dict | None = None,
        weight: float = 1.0,
        tasks=None,
        damping: float = 1e-9,
        lm_damping: float = 1e-3,
        dt: float | None = None,
        max_restarts: int = 20,
        agree: int = 6,
        seed: int = 0,
        local_max_iter: int = 60,
        time_budget_s: float | None = None,
    ):
        super().__init__(chain, tol=tol, max_iter=max_iter)
        if backend_settings is not None and not isinstance(backend_settings, dict):
            raise InvalidInput(f"backend_settings = {backend_settings!r} must be a dict of backend options")
        if compiled not in (None, True, False):
            raise InvalidInput(f"compiled = {compiled!r} must be None (automatic), True or False")
        explicit_backend = backend is not None or backend_settings is not None
        backend = "proxsuite" if backend is None else backend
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
        # The weight array when it is all ones (the general path's cost shortcut; a new weight is not this one).
        self._unit_weight = self.position_task.weight if np.all(self.position_task.weight == 1.0) else None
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
        self._middle_tip = chain.fk(self.middle)  # the restarts' tips: the middle's, and seed_tips for the pool
        self.compiled = None  # poppy_ctrl.ik.compiled.CompiledIK when the compiled iteration is used
        why_not = [
            why
            for why, bad in (
                ("extra tasks are given", bool(self.extra_tasks)),
                ("dt (velocity limits) is given", self.dt is not None),
                ("a backend is given", explicit_backend and compiled is None),
                ("compiled=False", compiled is False),
            )
            if bad
        ]
        if not why_not:
            from poppy_ctrl.exceptions import ModelLoadError
            from poppy_ctrl.ik.compiled import CompiledIK

            try:
                self.compiled = CompiledIK(chain)
            except ModelLoadError as e:
                why_not.append(str(e))
            else:
                # prm = [tol^2, evaluation limit (set per local solve), damping]; x = [q, mu, nu, status, ...]
                self._prm = np.array([self.tol * self.tol, 0.0, self.damping])
                self._x0 = np.concatenate([np.zeros(chain.n), [self.lm_damping, 2.0, 0.0, 0.0, 0.0]])
                self._bounds_a = np.asarray(self._bounds[0]), np.asarray(self._bounds[1])
                self._joint_names = tuple(chain.joint_names)
        if compiled is True and self.compiled is None:
            raise InvalidInput(f"compiled=True is not possible here: {'; '.join(why_not)}; use compiled=None")
        self.backend_name = "compiled" if self.compiled is not None else backend

    # ----------------------------------------------------------------- one local solve
    def _local(self, q: np.ndarray, rec: PathRecorder, budget: list[int], deadline: float | None, best: list):
        """LM iterations from ``q`` until converged, stalled or out of budget.

        Returns (status, final squared tip error [m^2]).

        ``budget`` = [QP solves left] and ``best`` = [squared error, q, tip] are updated in place.
        """
        if self.compiled is not None:
            return self._local_compiled(q, rec, budget, deadline, best)
        st, tasks, builder = self.state, self.tasks, self.builder
        solve_x, dot, maximum, minimum = self.backend.solve_x, np.dot, np.maximum, np.minimum
        lower, upper = self.chain.lower, self.chain.upper
        target = self.position_task.target
        tol2 = self.tol * self.tol
        damping, dt, local_max = self.damping, self.dt, self.local_max_iter
        # The tasks' weights as they are (scales of 1) until the secondary tasks are dropped (then scales 1, 0, ...).
        scales = None
        # The position task alone with unit weights (the default): its cost is the squared tip error itself.
        unit = not self.extra_tasks and self.position_task.weight is self._unit_weight
        st.update(q)
        H, g, cost, res = builder.linearise(st, tasks, scales, unit)
        # Marquardt-style: the LM damping is relative to the largest curvature of the task model.
        h_max = max(*H.diagonal().tolist(), 1e-12)
        p_err2 = cost if unit else float(res[0] @ res[0])  # the position task is first: residual tip - target
        mu_rel, nu = self.lm_damping, 2.0
        failures = local = 0
        moved = True  # whether the problem must be filled at the point (else only re-damped)
        while True:
            if p_err2 <= tol2:
                return "converged", p_err2
            if budget[0] <= 0 or (deadline is not None and time.perf_counter() > deadline):
                return "budget", p_err2
            if local >= local_max:
                return "stalled", p_err2
            if moved:  # a new point (or new task weights): the whole QP
                problem = builder.fill(st, H, g, damping + mu_rel * h_max, dt)
                moved = False
            else:  # after a rejected step or a failed solve: the same point, only the damping changes
                problem = builder.redamp(H, damping + mu_rel * h_max)
            budget[0] -= 1
            local += 1
            try:
                dq = solve_x(problem)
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
            maximum(q_new, lower, out=q_new)  # removes the backend's <= 1e-9 box noise
            minimum(q_new, upper, out=q_new)
            st.update(q_new)
            H_new, g_new, cost_new, res = builder.linearise(st, tasks, scales, unit)
            actual = cost - cost_new
            if actual > 0.0:
                step = q_new - q
                predicted = -float(dot(g + g + dot(H, step), step))  # decrease of the linear model's cost
            if actual > 0.0 and predicted > 0.0:
                moved = True
                rho = actual / predicted
                mu_rel = max(mu_rel * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), MU_MIN)  # Nielsen's update
                nu = 2.0
                small = actual <= 1e-9 * cost
                q, H, g, cost = q_new, H_new, g_new, cost_new
                h_max = max(*H.diagonal().tolist(), 1e-12)
                p_err2 = cost if unit else float(res[0] @ res[0])
                tip = res[0] + target
                rec.add_owned(q, tip)  # q_new and tip are new arrays, never written again
                if p_err2 < best[0]:
                    best[:] = [p_err2, q, tip]
                if small and p_err2 > tol2:
                    if self.extra_tasks and scales is None:
                        scales = np.ones(len(tasks))
                        scales[1:] = 0.0  # the secondary tasks have chosen: finish the position alone
                        H, g, cost, res = builder.linearise(st, tasks, scales)
                        h_max = max(*H.diagonal().tolist(), 1e-12)
                        local = 0
                        moved = True
                        continue
                    return "stalled", p_err2
            else:
                # The state stays at the rejected q_new: the next QP is redamp's (the point's g and box kept in
                # the problem), and the next trial step updates the state again.
                mu_rel *= nu
                nu *= 2.0
                if mu_rel > MU_MAX:
                    return "stalled", p_err2

    def solve(self, target, q0=None) -> IKResult:
        """:meth:`IKSolver.solve`; with the compiled iteration, a target met by the first call of it (most
        reachable ones: K = 8 iterations) is answered without the restart machinery, with the same result."""
        if self.compiled is None:
            return super().solve(target, q0)
        t0 = time.perf_counter()
        target = check_target(target)
        q = self._check_q0(q0)
        c = self._far_centre
        if math.hypot(target[0] - c[0], target[1] - c[1], target[2] - c[2]) > self._far_radius:
            return super().solve(target, q0)
        n = self.chain.n
        prm = self._prm
        prm[1] = min(self.local_max_iter, self.max_iter)
        x = self._x0.copy()
        x[:n] = q
        X, T, p0 = self.compiled.run_path(x, target, prm)
        k = int(X[n + 4, -1])
        if X[n + 2, -1] != CONVERGED_ or X[n + 3, -1] != k:  # not converged, or a rejected step: the general way
            return super().solve(target, q0)
        q_path = np.concatenate([q[None, :], X[:n, :k].T])
        lo, hi = self._bounds_a
        if not ((q_path >= lo).all() and (q_path <= hi).all()):
            raise JointLimitViolation(f"internal error: an iterate of {q_path.tolist()} leaves the limits")
        tip_path = np.concatenate([p0[None, :], T[:, :k].T])
        err = distance(tip_path[-1], target)
        if err > self.tol:
            return super().solve(target, q0)
        return IKResult(
            q=q_path[-1],
            converged=True,
            iterations=k,
            error_m=err,
            tip_path=tip_path,
            q_path=q_path,
            time_s=time.perf_counter() - t0,
            solver=self.name,
            joint_names=self._joint_names,
            target=target,
            restarts=0,
            status="converged",
            extra={"qp_solves": k, "backend": "compiled", "local_ends_m": [err]},
        )

    def _local_compiled(self, q: np.ndarray, rec: PathRecorder, budget: list[int], deadline: float | None, best: list):
        """:meth:`_local` by the compiled iteration: the same statuses, budgets and path records."""
        from poppy_ctrl.ik.compiled import AT_LIMIT, CONVERGED, RUNNING, STALLED

        n = self.chain.n
        target = self.position_task.target
        prm = self._prm
        prm[1] = min(self.local_max_iter, budget[0])
        x = self._x0.copy()
        x[:n] = q
        tip = None
        while True:
            X, T, _ = self.compiled.run_path(x, target, prm)  # buffers, overwritten by the next call
            acc0, acc1 = x[n + 4], X[n + 4, -1]
            if acc1 > acc0:
                k = int(acc1 - acc0)
                if X[n + 3, -1] - x[n + 3] == k:  # no rejected step: the accepted ones are the first k
                    rec.add_many(X[:n, :k].T, T[:, :k].T)
                else:
                    steps = np.flatnonzero(np.diff(X[n + 4], prepend=acc0) > 0)
                    rec.add_many(X[:n, steps].T, T[:, steps].T)
                tip = rec.tips[-1]
            x = X[:, -1].copy()
            if x[n + 2] != RUNNING or (deadline is not None and time.perf_counter() > deadline):
                break
        budget[0] -= int(x[n + 3])
        status = x[n + 2]
        q_end = x[:n]
        if tip is None:  # no step accepted: the attempt ends where it started
            tip = rec.tips[-1]
            err2 = float((tip - target) @ (tip - target))
        else:
            err2 = float((tip - target) @ (tip - target))
            if err2 < best[0]:
                best[:] = [err2, q_end.copy(), tip]
        if status == CONVERGED:
            return "converged", err2
        if status == STALLED:
            return "stalled", err2
        if status == AT_LIMIT:
            return ("budget" if budget[0] <= 0 else "stalled"), err2
        return "budget", err2  # the wall-time deadline

    def solve_batch(self, targets, q0=None, chunk: int = BATCH_CHUNK) -> BatchResult:
        """:meth:`IKSolver.solve_batch`, vectorised by the compiled iteration when it is in use.

        The local solves run in the mapped compiled function, ``chunk`` targets at a time (the working memory
        is bounded by the chunk, plus the (N, n) result), with the restarts of :meth:`solve` (the middle of
        the ranges, then the pool's configurations nearest the target first) as long as no restart-ending
        rule can apply (fewer local solves than ``agree``); a target still unsolved then (and a far target)
        is solved by :meth:`solve` itself. Each target gets what :meth:`solve` gives it (from its own start:
        with ``q0="nearest"``, :meth:`nearest_start`'s, found chunk by chunk).
        """
        if self.compiled is None:
            return super().solve_batch(targets, q0)
        from poppy_ctrl.ik.compiled import BATCH, CONVERGED, RUNNING

        chunk = check_positive("chunk", chunk, integer=True)
        targets = check_targets(targets)
        nearest = isinstance(q0, str) and q0 == "nearest"  # per chunk below: no (N, n) array of starts
        q0s = None if nearest else self._check_q0s(q0, len(targets))
        n, N = self.chain.n, len(targets)
        out = _BatchArrays(N, n)
        base = np.array([self.tol * self.tol, 0.0, self.damping])
        x0 = np.concatenate([np.zeros(n), [self.lm_damping, 2.0, RUNNING, 0.0, 0.0]])
        self.compiled.prepare_batch()  # not timed: a one-off compilation (or cache load)
        for start in range(0, N, chunk):
            t0 = time.perf_counter()
            T = targets[start : start + chunk]
            m = len(T)
            q0c = self.nearest_start(T) if nearest else q0s[start : start + m]
            near = np.linalg.norm(T - self._far_centre, axis=1) <= self._far_radius
            X = np.repeat(x0[None, :], m, axis=0)  # states, one row per target
            X[:, :n] = q0c
            P = np.repeat(base[None, :], m, axis=0)
            tips = np.empty((m, 3))
            used = np.zeros(m)  # evaluations spent (the max_iter budget)
            steps = np.zeros(m)  # iterations recorded: accepted steps and restart jumps
            restarts = np.zeros(m, dtype=np.int64)
            done = np.zeros(m, dtype=bool)
            todo = np.flatnonzero(near)
            orders: dict[int, np.ndarray] = {}  # the pool's order per target, from its first pooled restart
            P[:, 1] = min(self.local_max_iter, self.max_iter)
            while todo.size:
                active = todo
                while active.size:
                    for k in range(0, active.size, BATCH):
                        idx = active[k : k + BATCH]
                        Y = self.compiled.run_batch(X[idx], T[idx], P[idx])
                        X[idx] = Y[:, : n + 5]
                        tips[idx] = Y[:, n + 5 :]
                    active = active[X[active, n + 2] == RUNNING]
                used[todo] += X[todo, n + 3]
                steps[todo] += X[todo, n + 4]
                conv = X[todo, n + 2] == CONVERGED
                done[todo[conv]] = True
                left = self.max_iter - used[todo]
                # A restart as solve() makes it; other ends (no budget, restart rules) are left to solve().
                again = ~conv & (restarts[todo] < self.max_restarts) & (left > 0) & (restarts[todo] + 1 < self.agree)
                todo = todo[again]
                # Restart r = 0 from the middle of the ranges, r >= 1 from the pool's r-th configuration nearest
                # the target (solve's order: a stable sort of the squared distances), for all targets at once.
                first = todo[restarts[todo] == 0]
                X[first, :n] = self.middle
                pooled = todo[restarts[todo] == 1].tolist()
                for k in range(0, len(pooled), 1024):  # bounded temporaries: (1024, pool, 3)
                    new = pooled[k : k + 1024]
                    d2 = np.sum((self.seed_tips[None, :, :] - T[new, None, :]) ** 2, axis=2)
                    orders.update(zip(new, np.argsort(d2, axis=1, kind="stable")))
                for i in todo[restarts[todo] > 0].tolist():
                    X[i, :n] = self.seed_pool[orders[i][restarts[i] - 1]]
                X[todo, n:] = x0[n:]
                P[todo, 1] = np.minimum(self.local_max_iter, self.max_iter - used[todo])
                restarts[todo] += 1
                steps[todo] += 1
            sl = slice(start, start + m)
            out.q[sl] = X[:, :n]
            out.iterations[sl] = steps
            out.restarts[sl] = restarts
            out.error_m[sl] = np.linalg.norm(tips - T, axis=1)
            out.converged[sl] = done & (out.error_m[sl] <= self.tol)
            share = (time.perf_counter() - t0) / m
            out.time_s[sl] = share
            for i in np.flatnonzero(~out.converged[sl]):
                r = self.solve(T[i], q0c[i])
                out.put(start + int(i), r)
                out.time_s[start + int(i)] = r.time_s + share
        return out.result(self)

    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder):
        self.position_task.target = target  # validated by IKSolver.solve
        deadline = None if self.time_budget_s is None else time.perf_counter() + self.time_budget_s
        budget = [self.max_iter]
        tip0 = rec.tips[0]
        d0 = tip0 - target
        best = [float(d0 @ d0), q0, tip0]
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
                seed, tip = self.middle, self._middle_tip
                order = np.argsort(np.sum((self.seed_tips - target) ** 2, axis=1), kind="stable")
            else:
                seed, tip = self.seed_pool[order[restarts - 1]], self.seed_tips[order[restarts - 1]]
            restarts += 1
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
