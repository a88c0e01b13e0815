"""Our floating-base stepping controller: one differential-IK QP per control tick.

Soft tasks (weights from :class:`~poppy_ctrl.control.api.StepWeights`, each multiplying a squared
residual): both soles' pose (:class:`~poppy_ctrl.ik.tasks.FramePoseTask`, position and orientation
weighted separately), the centre of mass (:class:`~poppy_ctrl.ik.tasks.ComTask`), the pelvis
orientation (:class:`~poppy_ctrl.ik.tasks.OrientationTask` on ``pelvis``) and a joint posture
(:class:`~poppy_ctrl.ik.tasks.PostureTask`; without a posture target it pulls towards the current
joints, i.e. it penalises joint motion). Hard constraints: joint position limits and the motors' velocity
limits from the URDF over one tick (``|dq| <= v_max dt``). The feet are soft on purpose: with 5-DOF
legs (no ankle roll) two 6-D foot tasks are rank-deficient and would make a hard QP infeasible whenever a
target cannot be met exactly; as soft tasks the QP is always feasible (``dq = 0`` satisfies the limits).

Configurations follow :mod:`poppy_ctrl.control.api` (Pinocchio free-flyer ``q`` (17,), ``v`` (16,)).

By default (``compiled=None``) a tick is one call of generated C (:func:`poppy_ctrl.codegen.whole_body.lower_body_step`,
the walk tracker's Gauss-Newton iteration: the same normal equations from the same model, the kinematics,
Jacobians, ``log3``/``Jlog3``, Cholesky and integration in one graph). When its step keeps the joints inside the
tick's box (position limits intersected with ``|dq| <= v_max dt``) that step is the box QP's unique solution
(the QP is strictly convex); when it leaves the box, three active-set passes (a second generated function,
:func:`poppy_ctrl.codegen.whole_body.box_step`) look for the box QP's minimiser and take it when its KKT conditions
hold; when they do not, the backend solves the box QP on the compiled ``H``, ``g``;
when an orientation error is near pi (where ``log3`` needs Pinocchio's special case) or a result is not finite,
the tick is taken by the general path, which builds the QP from the task objects (``compiled=False``: always).
The posture weight is baked into the graph: one compiled function per weight, at most
:data:`MAX_COMPILED_WEIGHTS` of them per stepper (further weights take the general path).
"""

from __future__ import annotations

import time

import numpy as np

from poppy_ctrl.control.api import LowerBodyStepper, StepResult, StepTargets, StepWeights, check_floating_q
from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, SolverFailed
from poppy_ctrl.ik.base import check_nonnegative
from poppy_ctrl.ik.limits import ConfigurationLimit, VelocityLimit, check_dt
from poppy_ctrl.ik.qp import IKProblemBuilder
from poppy_ctrl.ik.tasks import ComTask, FloatingState, FramePoseTask, OrientationTask, PostureTask
from poppy_ctrl.ik.tasks.task import check_weight
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.qp import QPProblem, make_backend

FEET = ("l_sole", "r_sole")
PELVIS = "pelvis"
STEP_TOL = 1e-9  # [rad] slack on the velocity-limit check (backend tolerance 1e-9)
MAX_COMPILED_WEIGHTS = 4  # distinct posture weights compiled per stepper (each one is a function of its own)


class QPStepper(LowerBodyStepper):
    """One QP step per call for the floating-base lower body (registry-free; see the module docstring).

    Args:
        dt: control period [s] (> 0).
        robot: a floating-base model with frames ``l_sole``, ``r_sole``, ``pelvis`` and positive velocity
            limits (default ``RobotModel.default("legs", floating=True)``).
        backend: QP backend name (``poppy_ctrl.qp.available_backends()``; default ``"daqp_direct"``, the walk
            tracker's: on the box QP of a squat tick whose step leaves the box DAQP took 7.8 us, ProxSuite 63 us).
        backend_settings: options forwarded to the backend.
        damping: Tikhonov weight on ``|dq|^2`` (>= 0), mostly for the free-flyer coordinates.
        compiled: ``None`` (default): the compiled tick when the model allows it (a free-flyer root followed
            by revolute joints), else the general path; ``True``: the compiled tick or :class:`InvalidInput`;
            ``False``: the general path.

    Attributes:
        compiled: whether ticks run the compiled tick (with the general path as its fallback).
        ticks_by_path: ticks taken so far by each path: ``"compiled"`` (the compiled step), ``"compiled+box"``
            (the compiled active-set passes on a step that left the box), ``"compiled+qp"`` (the backend on the
            compiled ``H``, ``g``), ``"general"``.
    """

    name = "qp"

    def __init__(
        self,
        dt: float,
        robot: RobotModel | None = None,
        *,
        backend: str = "daqp_direct",
        backend_settings: dict | None = None,
        damping: float = 1e-6,
        compiled: bool | None = None,
    ):
        dt = check_dt(dt)
        if dt is None:
            raise InvalidInput("dt = None is not allowed; the stepper needs a control period in seconds")
        super().__init__(dt)
        self.robot = RobotModel.default("legs", floating=True) if robot is None else robot
        if not isinstance(self.robot, RobotModel) or not self.robot.floating:
            raise InvalidInput(f"robot {self.robot!r} must be a RobotModel built with floating=True")
        for frame in (*FEET, PELVIS):
            self.robot.frame_id(frame)  # FrameNotFound names the valid frames
        self.state = FloatingState(self.robot)
        st = self.state
        self.joint_names = st.joint_names
        self.lower, self.upper = st.joint_lower.copy(), st.joint_upper.copy()
        self.velocity_limit = st.joint_velocity_limit.copy()
        self._step_max = self.velocity_limit * self.dt  # [rad] the most a joint may move in one tick
        if not (np.isfinite(self.lower).all() and np.isfinite(self.upper).all()):
            raise ModelLoadError(f'robot "{self.robot.source}" has joints without finite position limits')
        if not np.isfinite(self.velocity_limit).all():
            raise ModelLoadError(
                f'robot "{self.robot.source}" lacks velocity limits for some joints {self.velocity_limit.tolist()}: '
                "the stepper enforces them"
            )
        self.damping = check_nonnegative("damping", damping)
        if backend_settings is not None and not isinstance(backend_settings, dict):
            raise InvalidInput(f"backend_settings = {backend_settings!r} must be a dict of backend options")
        self.backend = make_backend(backend, **(backend_settings or {}))
        eye4 = np.eye(4)
        self.feet = [FramePoseTask(f, eye4) for f in FEET]
        self.com = ComTask(np.zeros(3))
        self.pelvis = OrientationTask(PELVIS, np.eye(3))
        self.posture = PostureTask(np.zeros(len(self.joint_names)))
        self.tasks = [*self.feet, self.com, self.pelvis, self.posture]
        self.builder = IKProblemBuilder(st.nv, [ConfigurationLimit(), VelocityLimit()])
        self._weights: StepWeights | None = None
        idx = st.joint_q_idx  # a slice when contiguous (the free-flyer first): views, no gather
        contiguous = bool(np.all(np.diff(idx) == 1))
        self._q_idx = slice(int(idx[0]), int(idx[-1]) + 1) if contiguous else idx
        vdx = st.joint_v_idx
        self._v_idx = slice(int(vdx[0]), int(vdx[-1]) + 1) if bool(np.all(np.diff(vdx) == 1)) else vdx
        if compiled is not None and not isinstance(compiled, bool):
            raise InvalidInput(f"compiled = {compiled!r} must be None (automatic), True or False")
        self.compiled = False
        nv = self.robot.model.nv
        # The box QP of a compiled step that leaves the box (the joints' bounds written per tick into views).
        self._box_qp = QPProblem(np.eye(nv), np.zeros(nv), lb=np.full(nv, -np.inf), ub=np.full(nv, np.inf))
        self.ticks_by_path = {"compiled": 0, "compiled+box": 0, "compiled+qp": 0, "general": 0}
        self._ticks: dict[float, tuple] = {}  # posture weight -> (evaluator, parameter views) of its compiled tick
        self._box_ev = None  # the evaluator of the compiled box step (whole_body.box_step)
        if compiled is not False:
            model = self.robot.model
            why = None
            if not (contiguous and int(idx[0]) == 7 and model.nq == model.nv + 1 and len(idx) == model.nq - 7):
                why = "the compiled tick needs a free-flyer root followed by the 1-DOF joints"
            else:
                self._v_joints = slice(6, model.nv)  # the joints' tangent indices (after the free-flyer's 6)
                try:
                    self._tick_for(float(StepWeights().posture))
                except ModelLoadError as e:
                    why = str(e)
            if why is None:
                self.compiled = True
            elif compiled:
                raise InvalidInput(f'compiled=True is not possible for robot "{self.robot.source}": {why}')

    # ----------------------------------------------------------------- input checks
    def _check_q(self, q) -> np.ndarray:
        return check_floating_q(q, self.robot.model.nq, self._q_idx, self.lower, self.upper)

    def _set_weights(self, w: StepWeights) -> None:
        if w == self._weights:
            return  # unchanged since the last tick
        for name in ("feet_position", "feet_orientation", "com", "pelvis_orientation", "posture"):
            v = getattr(w, name)
            if isinstance(v, bool):
                raise InvalidInput(f"weight {name} = {v!r} is not allowed; it must be a finite number >= 0")
            check_weight(f"weight {name}", v, 1)
        for task in self.feet:
            task.set_weight(np.concatenate((np.full(3, float(w.feet_position)), np.full(3, float(w.feet_orientation)))))
        self.com.set_weight(w.com)
        self.pelvis.set_weight(w.pelvis_orientation)
        self.posture.set_weight(w.posture)
        self._weights = w

    def _set_targets(self, q: np.ndarray, targets: StepTargets) -> None:
        if not isinstance(targets, StepTargets):
            raise InvalidInput(f"targets must be a StepTargets, got {type(targets).__name__}")
        if not isinstance(targets.weights, StepWeights):
            raise InvalidInput(f"targets.weights must be a StepWeights, got {type(targets.weights).__name__}")
        self.feet[0].set_target(targets.left_sole)
        self.feet[1].set_target(targets.right_sole)
        self.com.set_target(targets.com)
        self.pelvis.set_target(targets.pelvis_rotation)
        self.posture.set_target(q[self._q_idx] if targets.posture is None else targets.posture)
        self._set_weights(targets.weights)

    # ----------------------------------------------------------------- the compiled tick
    def _tick_for(self, posture_weight: float) -> tuple | None:
        """(evaluator, parameter views) of the compiled tick for one posture weight (baked into its graph);
        None when :data:`MAX_COMPILED_WEIGHTS` other weights already have theirs."""
        entry = self._ticks.get(posture_weight)
        if entry is not None or len(self._ticks) >= MAX_COMPILED_WEIGHTS:
            return entry
        from poppy_ctrl import codegen
        from poppy_ctrl.codegen import whole_body

        model, nj = self.robot.model, len(self.joint_names)
        fids = [self.robot.frame_id(f) for f in (*FEET, PELVIS)]
        sqrt_posture = np.full(nj, np.sqrt(posture_weight))
        ev = codegen.Evaluator(whole_body.lower_body_step(model, fids[:2], fids[2], sqrt_posture, self.damping))
        if self._box_ev is None:  # the box step, shared by every posture weight
            self._box_ev = codegen.Evaluator(whole_body.box_step(model))
        p = ev.inputs[1]
        slices = whole_body.Layout(nj).slices()
        pv = {k: p[sl] for k, sl in slices.items()}  # views of the packed parameters
        # A sole's rotation (column by column) is followed by its position: the pose's top three rows in Fortran
        # order, written by one assignment per tick; the pelvis rotation likewise through a (3, 3) view.
        for key in ("l", "r"):
            rot, pos = slices[f"R_{key}"], slices[f"p_{key}"]
            assert pos.start == rot.stop, "the compiled tick's layout keeps a sole's rotation and position together"
            pv[f"pose_{key}"] = p[rot.start : pos.stop].reshape(3, 4, order="F")
        pv["R_pelvis_3x3"] = pv["R_pelvis"].reshape(3, 3, order="F")
        assert all(np.shares_memory(pv[k], p) for k in ("pose_l", "pose_r", "R_pelvis_3x3")), "views, not copies"
        self._ticks[posture_weight] = entry = (ev, pv)
        return entry

    def _step_compiled(self, q: np.ndarray, targets: StepTargets) -> tuple[np.ndarray, np.ndarray, str] | None:
        """The compiled tick's (q_next, dq, status), or None when the general path must take this tick."""
        w = targets.weights
        entry = self._tick_for(float(w.posture))
        if entry is None:
            return None
        ev, pv = entry
        qj = q[self._q_idx]
        # The targets as _set_targets validated them (the tasks' copies), written into the packed parameters.
        pv["pose_l"][...] = self.feet[0].target[:3]
        pv["pose_r"][...] = self.feet[1].target[:3]
        pv["R_pelvis_3x3"][...] = self.pelvis.target
        pv["com"][:] = self.com.target
        pv["posture"][:] = self.posture.target
        if pv.get("weights") is not w:  # the rows' square-root weights, packed again only when they change
            sfp, sfo = np.sqrt(float(w.feet_position)), np.sqrt(float(w.feet_orientation))
            sw = pv["sw"]
            sw[0:3] = sw[6:9] = sfp
            sw[3:6] = sw[9:12] = sfo
            sw[12:15] = np.sqrt(float(w.pelvis_orientation))
            sw[15:18] = np.sqrt(float(w.com))
            pv["weights"] = w
        step, lo, hi = self._step_max, pv["lo"], pv["hi"]  # the tick's box: limits within v_max dt of qj
        np.maximum(np.subtract(qj, step, out=lo), self.lower, out=lo)
        np.minimum(np.add(qj, step, out=hi), self.upper, out=hi)
        ev.inputs[0][:] = q
        q_next, dq, inside, H, g, regular = ev()
        if inside[0] == 1.0:
            self.ticks_by_path["compiled"] += 1
            return q_next.copy(), dq.copy(), "solved"
        if regular[0] != 1.0 or not (np.isfinite(H).all() and np.isfinite(g).all()):
            return None
        # The step leaves the box: the compiled active-set passes first (their KKT check says when they found the
        # QP's minimiser), then the backend.
        box = self._box_ev
        bq, bH, bg, bdq, blo, bhi = box.inputs
        bq[:] = q
        bH[...] = H
        bg[:] = g
        bdq[:] = dq
        blo[:] = lo
        bhi[:] = hi
        q_box, x, ok = box()
        if ok[0] == 1.0:
            self.ticks_by_path["compiled+box"] += 1
            return q_box.copy(), x.copy(), "solved"
        # The passes did not find it: the backend solves the box QP on the compiled H, g, in a problem built once.
        p = self._box_qp
        p.P[...] = H
        p.q[...] = g
        lb, ub = p.lb[self._v_joints], p.ub[self._v_joints]  # views: the free-flyer's bounds stay infinite
        np.minimum(np.subtract(lo, qj, out=lb), 0.0, out=lb)
        np.maximum(np.subtract(hi, qj, out=ub), 0.0, out=ub)
        x = self.backend.solve_x(p)
        self.ticks_by_path["compiled+qp"] += 1
        return self.state.integrate(q, x), x.copy(), "solved"

    # ----------------------------------------------------------------- stepping
    def step(self, q: np.ndarray, targets: StepTargets) -> StepResult:
        """Next configuration (17,) and velocity (16,) after one QP step of ``dt`` from ``q``.

        Raises InvalidInput for a bad ``q``/targets and SolverFailed if the backend fails.
        """
        t0 = time.perf_counter()
        q = self._check_q(q)
        self._set_targets(q, targets)
        out = self._step_compiled(q, targets) if self.compiled else None
        if out is None:
            out = self._step_general(q)
        return self._finish(q, *out, t0)

    def _step_general(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
        """The general path: the QP built from the task objects, solved by the backend."""
        st = self.state
        st.update(q)
        H, g, _, _ = self.builder.linearise(st, self.tasks)
        problem = self.builder.fill(st, H, g, self.damping, self.dt)
        sol = self.backend.solve(problem)
        self.ticks_by_path["general"] += 1
        return st.integrate(q, sol.x), sol.x, sol.status

    def _finish(self, q: np.ndarray, q_next: np.ndarray, dq: np.ndarray, status: str, t0: float) -> StepResult:
        """Joints clipped into the limits, the velocity-limit check, the result."""
        joints = q_next[self._q_idx]
        if isinstance(self._q_idx, slice):  # a view: clipped in place (removes the backend's box noise)
            np.minimum(np.maximum(joints, self.lower, out=joints), self.upper, out=joints)
        else:
            joints = np.clip(joints, self.lower, self.upper)
            q_next[self._q_idx] = joints
        step = joints - q[self._q_idx]  # revolute joints integrate additively
        over = float((np.abs(step) - self._step_max).max())
        if over > STEP_TOL:
            raise SolverFailed(
                f"QP step {step.tolist()} exceeds the velocity limits x dt by {over:.3g} rad",
                status="velocity_violation",
            )
        v = dq / self.dt
        if isinstance(self._v_idx, slice):  # the joints' velocities written through a view
            np.divide(step, self.dt, out=v[self._v_idx])
        else:
            v[self._v_idx] = step / self.dt
        return StepResult(q=q_next, v=v, time_s=time.perf_counter() - t0, status=status)


__all__ = ["QPStepper"]
