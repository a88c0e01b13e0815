"""Placo (Rhoban's QP kinematics solver) as a chain IK backend, and the loader shared with the stepper.

Placo always adds a free-flyer root (``[x, y, z, qx, qy, qz, qw]``, Pinocchio's convention) to the
URDF it loads. :class:`PlacoModelMap` maps configurations between the project's Pinocchio model
(fixed or floating base) and Placo's state by joint *name*, so nothing depends on both libraries
ordering joints alike.

:class:`PlacoSolver` solves one chain's tip-position IK: the floating base is masked where Pinocchio
has the root (so every frame, the chain's base included, sits where Pinocchio has it), joints outside
the chain are masked at the chain's reference configuration, the tip target is a *soft* position
task (a hard one is infeasible whenever the target is out of reach), joint limits are Placo's hard
inequalities. Every QP step is one recorded iterate; stalled attempts restart from deterministic seeds.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import placo

from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, SolverFailed
from poppy_ctrl.ik.base import IKSolver, PathRecorder, check_nonnegative
from poppy_ctrl.kinematics.robot import Chain, RobotModel

CLIP_TOL = 1e-12  # [rad] QP round-off clipped back into the limits; anything larger is a failure
STALL_RATIO = 0.95  # an iterate must cut the attempt's best error by 5 % to count as progress
STALL_PATIENCE = 3  # iterations without progress before an attempt is declared stalled
# Restarting stops once AGREE attempts ended within AGREE_TOL of the best distance and that distance exceeds
# AGREE_MIN_DIST: the target is then taken as unreachable (as in the QP IK). Closer than that, a stall on a
# limit next to a reachable target is likelier (3-DOF legs: the other hip-abduction branch), so the
# restarts go on.
AGREE = 10
AGREE_TOL = 1e-6  # [m]
AGREE_MIN_DIST = 0.02  # [m]
FREE_FLYER_IDENTITY = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])  # [x y z qx qy qz qw]


def strip_geometry(urdf_text: str) -> str:
    """The URDF without ``<visual>``/``<collision>`` elements (kinematics and inertias kept).

    Placo builds geometry models on load and fails on a mesh file it cannot find; the IK needs none.
    """
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise ModelLoadError(f"robot description is not valid XML: {e}") from e
    for link in root.iter("link"):
        for child in [c for c in link if c.tag in ("visual", "collision")]:
            link.remove(child)
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class PlacoModelMap:
    """Index maps between a :class:`RobotModel` configuration and Placo's state vector.

    Attributes:
        joint_names: the 1-DOF joints, in the Pinocchio model's order.
        pin_q: their indices in the Pinocchio configuration, shape (m,).
        placo_q: their indices in Placo's configuration, shape (m,).
        pin_v: their indices in the Pinocchio velocity, shape (m,).
        placo_v: their indices in Placo's velocity, shape (m,).
        floating: whether the Pinocchio model has the free-flyer root (then ``q[:7]`` maps to Placo's).
        nq_placo, nv_placo: sizes of Placo's configuration and velocity.
    """

    joint_names: tuple[str, ...]
    pin_q: np.ndarray
    placo_q: np.ndarray
    pin_v: np.ndarray
    placo_v: np.ndarray
    floating: bool
    nq_placo: int
    nv_placo: int

    def to_placo(self, q_pin: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Placo configuration, shape (nq_placo,), for the Pinocchio configuration ``q_pin``.

        A fixed-base model's root sits at the world origin, as in Pinocchio.
        """
        out = np.empty(self.nq_placo) if out is None else out
        out[:7] = q_pin[:7] if self.floating else FREE_FLYER_IDENTITY
        out[self.placo_q] = q_pin[self.pin_q]
        return out

    def from_placo(self, q_placo: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Write Placo's configuration into the Pinocchio configuration ``out`` (returned)."""
        if self.floating:
            out[:7] = q_placo[:7]
        out[self.pin_q] = q_placo[self.placo_q]
        return out


def load_placo_robot(robot: RobotModel) -> tuple[placo.RobotWrapper, PlacoModelMap]:
    """Load ``robot``'s description into Placo (geometry stripped) and map its joints by name.

    Raises :class:`ModelLoadError` when the description cannot be loaded or uses joints Placo
    indexes wrongly (Placo assumes every joint after the root has one configuration coordinate).
    """
    if not robot.urdf_text:
        raise ModelLoadError(f'robot "{robot.source}" has no URDF text; Placo needs the description it came from')
    text = strip_geometry(robot.urdf_text)
    try:
        # With the content given, the path only serves to find meshes, and there are none left.
        wrapper = placo.RobotWrapper("", placo.Flags.ignore_collisions, text)
    except Exception as e:  # Boost.Python maps C++ errors to RuntimeError/ValueError
        raise ModelLoadError(f'Placo cannot load "{robot.source}": {e}') from e
    pmodel = wrapper.model
    if pmodel.nq < 7 or pmodel.joints[1].shortname() != "JointModelFreeFlyer":
        raise ModelLoadError(f'Placo did not add its free-flyer root to "{robot.source}"')
    names, pin_q, placo_q, pin_v, placo_v = [], [], [], [], []
    model = robot.model
    first = 2 if robot.floating else 1  # skip "universe" (and Pinocchio's own free-flyer)
    for j in range(first, model.njoints):
        name = model.names[j]
        jm = model.joints[j]
        if jm.shortname().startswith("JointModelRUB") or "RevoluteUnbounded" in jm.shortname():
            raise ModelLoadError(
                f'joint "{name}" is continuous: continuous joints (1-DOF revolute joints without limits) are not '
                'supported; give it type="revolute" with a <limit lower=... upper=...>'
            )
        if jm.nq != 1 or jm.nv != 1:
            raise ModelLoadError(
                f'joint "{name}" ({jm.shortname()}) has nq={jm.nq}, nv={jm.nv}; the Placo backend supports '
                "only 1-DOF revolute/prismatic joints"
            )
        if not pmodel.existJointName(name):
            raise ModelLoadError(f'joint "{name}" of "{robot.source}" is missing from Placo\'s model')
        pj = pmodel.joints[pmodel.getJointId(name)]
        names.append(name)
        pin_q.append(jm.idx_q)
        pin_v.append(jm.idx_v)
        placo_q.append(pj.idx_q)
        placo_v.append(pj.idx_v)
    if len(names) + 1 != pmodel.njoints - 1 or pmodel.nq != 7 + len(names) or pmodel.nv != 6 + len(names):
        raise ModelLoadError(
            f'Placo\'s model of "{robot.source}" has {pmodel.njoints - 2} joints besides its root, '
            f"Pinocchio's has {len(names)}: they do not match"
        )
    mapping = PlacoModelMap(
        joint_names=tuple(names),
        pin_q=np.array(pin_q, dtype=int),
        placo_q=np.array(placo_q, dtype=int),
        pin_v=np.array(pin_v, dtype=int),
        placo_v=np.array(placo_v, dtype=int),
        floating=robot.floating,
        nq_placo=pmodel.nq,
        nv_placo=pmodel.nv,
    )
    # Limits from Pinocchio's model, explicitly: Placo widens a [0, 0] range to "unlimited" on load.
    for name, iq in zip(names, pin_q):
        lo, hi = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
        wrapper.set_joint_limits(name, lo, hi)
    return wrapper, mapping


class PlacoSolver(IKSolver):
    """Chain IK with Placo's ``KinematicsSolver``: one QP (soft tip position task, hard limits) per iteration.

    Options:
        tol: tip distance [m] counted as converged (default 1e-5).
        max_iter: budget of recorded iterations over all attempts (default 200).
        restarts: attempts from other seeds after the first one stalls (default 30; fewer when several
            attempts end at the same distance more than 2 cm from the target, taken as unreachable). The seeds, fixed
            at construction: the middle of the joint ranges, then uniform draws inside the limits from
            ``seed``; so a solve depends only on (target, q0), never on earlier solves.
        posture_weight: weight of a soft posture task pulling the chain joints toward ``posture``
            (default 0: none). The tip task has weight 1 on metres and the two trade off: on the leg,
            a weight of 1e-6 leaves ~1.5e-5 m of tip error, so keep it <= 1e-7 for the 1e-5 m tolerance.
        posture: chain posture [rad], shape (n,) (default: the zero pose clipped into the limits).
        seed: seed of the restart configurations.
    """

    name = "placo"
    default_max_iter = 200

    def __init__(
        self,
        chain: Chain,
        *,
        tol: float | None = None,
        max_iter: int | None = None,
        restarts: int = 30,
        posture_weight: float = 0.0,
        posture=None,
        seed: int = 0,
    ):
        super().__init__(chain, tol=tol, max_iter=max_iter)
        if isinstance(restarts, bool) or not isinstance(restarts, int | np.integer) or restarts < 0:
            raise InvalidInput(f"restarts = {restarts!r} is not allowed; it must be an integer >= 0")
        pw = check_nonnegative("posture_weight", posture_weight)
        self.restarts = int(restarts)
        self.posture_weight = pw
        self.posture = chain.neutral() if posture is None else chain.check_q(posture)
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise InvalidInput(f"seed = {seed!r} is not allowed; it must be an integer >= 0")
        # Restart seeds, shape (restarts, n): the middle of the ranges (far from the straight-knee
        # singularity of a zero pose), then uniform draws inside the limits.
        seeds = chain.random_q(np.random.default_rng(int(seed)), self.restarts)
        if self.restarts:
            seeds[0] = 0.5 * (chain.lower + chain.upper)
        self.seeds = seeds

        self.robot, self.map = load_placo_robot(chain.robot)
        names = self.map.joint_names
        chain_set = set(chain.joint_names)
        # Placo state with every joint at the chain's reference configuration (root where Pinocchio has it).
        self._q_placo = self.map.to_placo(chain.q_ref)
        self._chain_idx = np.array([self.map.placo_q[names.index(n)] for n in chain.joint_names], dtype=int)

        solver = placo.KinematicsSolver(self.robot)
        solver.mask_fbase(True)
        for name, iq in zip(names, self.map.placo_q):
            if name not in chain_set:
                solver.mask_dof(name)
                # A masked joint must not make the QP infeasible if q_ref sits outside its own range.
                lo, hi = self.robot.get_joint_limits(name)
                v = float(self._q_placo[iq])
                self.robot.set_joint_limits(name, min(lo, v), max(hi, v))
        solver.enable_joint_limits(True)
        self._task = solver.add_position_task(chain.tip, np.zeros(3))
        self._task.configure("tip_position", "soft", 1.0)
        if self.posture_weight > 0:
            posture_task = solver.add_joints_task()
            posture_task.set_joints({n: float(v) for n, v in zip(chain.joint_names, self.posture)})
            posture_task.configure("posture", "soft", self.posture_weight)
        self.solver = solver

        # The chain's base frame does not move during a solve (only joints past it do): its placement
        # in the world converts targets in and tips out.
        self.robot.state.q = self._q_placo
        self.robot.update_kinematics()
        T_world_base = self.robot.get_T_world_frame(chain.base)
        self._R = np.array(T_world_base[:3, :3])
        self._Rt = self._R.T.copy()
        self._p = np.array(T_world_base[:3, 3])
        self._base_is_world = bool(np.array_equal(T_world_base, np.eye(4)))
        oMb = chain.robot.frame_placement(chain.q_ref, chain.base)
        if not np.allclose(T_world_base, oMb.homogeneous, atol=1e-9):
            raise ModelLoadError(
                f'Placo places frame "{chain.base}" at {T_world_base.tolist()}, Pinocchio at '
                f"{oMb.homogeneous.tolist()}: the two models disagree"
            )

    # ----------------------------------------------------------------- Placo state helpers
    def _set_chain(self, q: np.ndarray) -> None:
        self._q_placo[self._chain_idx] = q
        self.robot.state.q = self._q_placo
        self.robot.update_kinematics()

    def _tip(self) -> np.ndarray:
        """Tip position [m] in the chain's base frame, from Placo's current kinematics."""
        p_world = self.robot.get_T_world_frame(self.chain.tip)[:3, 3]  # a fresh array each call
        if self._base_is_world:
            return p_world
        return self._Rt @ (p_world - self._p)

    def _checked_q(self, q: np.ndarray) -> np.ndarray:
        """``q`` if inside the limits, clipped if outside by round-off only; else :class:`SolverFailed`."""
        lo, hi = self.chain.lower, self.chain.upper
        if np.minimum(q - lo, hi - q).min() >= 0.0:  # False for NaN too
            return q
        if not np.all(np.isfinite(q)):
            raise SolverFailed(f"Placo returned a non-finite configuration {q.tolist()}", status="non_finite")
        over = np.maximum(lo - q, q - hi)
        if over.max() > CLIP_TOL:
            k = int(over.argmax())
            raise SolverFailed(
                f'Placo moved joint "{self.chain.joint_names[k]}" to {q[k]!r}, {over[k]:.3g} rad outside '
                f"[{lo[k]!r}, {hi[k]!r}]",
                status="limit_violation",
            )
        q = np.clip(q, lo, hi)
        self._set_chain(q)  # keep Placo on the clipped configuration
        return q

    # ----------------------------------------------------------------- IK
    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder) -> tuple[str, int, dict]:
        # Hot loop: one QP step, one kinematics update, one recorded iterate; Python work kept minimal.
        self._task.target_world = target if self._base_is_world else self._R @ target + self._p
        tol = self.tol
        budget = self.max_iter - 1  # one slot kept to record the best configuration last
        d = rec.tips[0] - target
        best_err = math.sqrt(d.dot(d))
        best_k = k = 0  # index of the best iterate / of the last iterate in rec
        qp_steps = attempts = 0
        solve, update = self.solver.solve, self.robot.update_kinematics
        state, idx = self.robot.state, self._chain_idx
        lo_l, hi_l = self.chain.lower.tolist(), self.chain.upper.tolist()
        tip_of, add = self._tip, rec.add
        seeds = self.seeds
        ends: list[float] = []  # where each attempt ended [m]
        confirmed = False
        for attempt in range(len(seeds) + 1):
            if best_err <= tol or k >= budget:
                break
            if best_err > AGREE_MIN_DIST and sum(abs(e - best_err) <= AGREE_TOL for e in ends) >= AGREE:
                confirmed = True  # several seeds end at the same distance: likely the closest point
                break
            seed = q0 if attempt == 0 else seeds[attempt - 1]
            attempts += 1
            self._set_chain(seed)
            err = best_err
            if attempt > 0:  # the jump to a new seed is an iterate like any other
                tip = tip_of()
                add(seed, tip)
                k += 1
                d = tip - target
                err = math.sqrt(d.dot(d))
                if err < best_err:
                    best_err, best_k = err, k
            attempt_best = err
            stall = 0
            while err > tol and k < budget and stall < STALL_PATIENCE:
                try:
                    solve(True)
                    update()
                except Exception as e:  # Placo raises RuntimeError("QPError: ...") for a failed QP
                    raise SolverFailed(f"Placo's QP failed for target {target.tolist()}: {e}", status=str(e)) from e
                qp_steps += 1
                q = state.q[idx]  # fancy indexing copies out of Placo's buffer (which solve() reallocates)
                # Plain floats beat numpy reductions on 5 elements; NaN fails the comparison too.
                if not all(a <= v <= b for a, v, b in zip(lo_l, q.tolist(), hi_l)):
                    q = self._checked_q(q)
                tip = tip_of()
                add(q, tip)
                k += 1
                d = tip - target
                err = math.sqrt(d.dot(d))
                if err < best_err:
                    best_err, best_k = err, k
                if err < STALL_RATIO * attempt_best:
                    attempt_best, stall = err, 0
                else:
                    stall += 1
            ends.append(min(err, attempt_best))
        if best_err <= tol:
            status = "converged"
        elif k >= budget:
            status = "max_iter"
        elif confirmed:
            status = "best_confirmed"
        else:
            status = "stalled"  # every attempt stalled
        if best_k != k:
            add(rec.qs[best_k], rec.tips[best_k])
        return status, max(attempts - 1, 0), {"qp_steps": qp_steps, "attempts": attempts}


__all__ = ["PlacoModelMap", "PlacoSolver", "load_placo_robot", "strip_geometry"]
