"""The one interface and result type of every IK method (the paper's baselines and the QP solvers).

A solver is built on a :class:`~poppy_ctrl.kinematics.robot.Chain` and solves for a tip *position*
target in the chain's base frame (metres). Every configuration a solver returns or passes through is
inside the chain's joint limits; ``IKResult.q_path`` keeps them all so tests can check it.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation
from poppy_ctrl.kinematics.robot import Chain

LIMIT_TOL = 1e-9  # [rad] numerical slack allowed when checking joint limits
MAX_ITER = 1_000_000  # largest iteration budget: every iterate is kept in IKResult.q_path (n floats each)
MAX_TARGET = 1e100  # [m] largest target coordinate accepted (beyond, distances would overflow)
# A target farther than FAR_FACTOR x the chain's reach (+ FAR_MARGIN) from the chain's first joint is solved
# on a proxy target in the same direction at that distance: no solver has to work with huge residuals, and
# the result (never converged) has the honest distance to the real target.
FAR_FACTOR = 4.0
FAR_MARGIN = 0.01  # [m]
# The q0="nearest" start table: 16,384 configurations (1 MB with their k-d tree), 8 mm from a reachable target
# (median, Poppy's leg); measured on 20,000 FK targets: mean iterations 6.8 -> 2.5, targets restarting 11 % -> 0.7 %
# (4096: 2.7 and 1 %; 65,536: 2.3 and 0.4 % for a 60 ms build and slower queries).
START_TABLE = 16_384
START_TABLE_SEED = 20_261_220


@dataclass(frozen=True)
class IKResult:
    """Outcome of one IK solve.

    Attributes:
        q: final configuration, shape (n,), radians, in chain order (``joint_names``).
        converged: whether ``error_m <= tol`` was reached.
        iterations: number of updates applied (0 if the start already met the tolerance).
        error_m: final tip-to-target distance [m].
        tip_path: tip position [m, base frame] at the start and after each iteration,
            shape (iterations + 1, 3).
        q_path: configuration at the start and after each iteration, shape (iterations + 1, n).
        time_s: wall time of the solve [s].
        solver: the solver's registry name.
        joint_names: chain joint names.
        target: the target [m, base frame], shape (3,).
        restarts: number of restarts from other seeds used (0 for methods without restarts).
        status: short reason the solve stopped (``"converged"``, ``"max_iter"``, ``"stalled"``, ...).
    """

    q: np.ndarray
    converged: bool
    iterations: int
    error_m: float
    tip_path: np.ndarray
    q_path: np.ndarray
    time_s: float
    solver: str
    joint_names: tuple[str, ...]
    target: np.ndarray
    restarts: int = 0
    status: str = ""
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class BatchResult:
    """Outcome of :meth:`IKSolver.solve_batch` on N targets (one entry per target, in order).

    Attributes:
        q: final configurations, shape (N, n), radians, chain order; every row inside the joint limits.
        converged: shape (N,), bool: ``error_m <= tol``.
        error_m: final tip-to-target distances [m], shape (N,).
        iterations: updates applied per target, shape (N,), int.
        restarts: restarts used per target, shape (N,), int.
        time_s: wall time per target [s], shape (N,): targets solved together share their call's time equally.
        solver: the solver's registry name; joint_names: chain joint names.
    """

    q: np.ndarray
    converged: np.ndarray
    error_m: np.ndarray
    iterations: np.ndarray
    restarts: np.ndarray
    time_s: np.ndarray
    solver: str
    joint_names: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.converged)


def check_targets(targets) -> np.ndarray:
    """Finite targets [m] as an array of shape (N, 3), or :class:`InvalidInput` naming the first bad row."""
    try:
        arr = None if isinstance(targets, str) else np.asarray(targets, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.ndim != 2 or arr.shape[1] != 3:
        shape = None if arr is None else arr.shape
        raise InvalidInput(f"targets (shape {shape}) must be an array of shape (N, 3): rows x, y, z in metres")
    bad = ~np.isfinite(arr).all(axis=1) | (np.abs(np.nan_to_num(arr, nan=0.0)).max(axis=1, initial=0.0) > MAX_TARGET)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        check_target(arr[i].copy())  # raises the single-target message
    return arr


def check_target(target) -> np.ndarray:
    """A finite 3-vector [m], or :class:`InvalidInput` naming the bad value."""
    if type(target) is np.ndarray and target.dtype == np.float64 and target.shape == (3,):
        x, y, z = target.tolist()  # plain floats: several times cheaper than NumPy reductions on 3 numbers
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            raise InvalidInput(f"target {target.tolist()} contains NaN or inf; give finite metres")
        if max(abs(x), abs(y), abs(z)) > MAX_TARGET:
            raise InvalidInput(
                f"target {target.tolist()} m is out of range; each coordinate must be in "
                f"[-{MAX_TARGET:g}, {MAX_TARGET:g}] m"
            )
        return target.copy()  # the common case, kept cheap: IK is called in loops
    try:
        arr = None if isinstance(target, str) else np.asarray(target, dtype=float)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (3,):
        raise InvalidInput(f"target {target!r} must be a 3-vector (x, y, z) in metres")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"target {arr.tolist()} contains NaN or inf; give finite metres")
    if np.abs(arr).max() > MAX_TARGET:
        raise InvalidInput(
            f"target {arr.tolist()} m is out of range; each coordinate must be in [-{MAX_TARGET:g}, {MAX_TARGET:g}] m"
        )
    return arr


def distance(a: np.ndarray, b: np.ndarray) -> float:
    """|a - b| [m] without overflow for huge coordinates (math.hypot scales)."""
    return math.hypot(*(a - b).tolist())


def check_positive(name: str, value, integer: bool = False) -> float | int:
    """``value`` as a positive finite number, or :class:`InvalidInput` naming it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not a number; it must be > 0") from None
    if not np.isfinite(v) or v <= 0 or (integer and v != int(v)):
        kind = "a positive integer" if integer else "a positive finite number"
        raise InvalidInput(f"{name} = {value!r} is not allowed; it must be {kind}")
    return int(v) if integer else v


def check_nonnegative(name: str, value) -> float:
    """``value`` as a finite number >= 0, or :class:`InvalidInput` naming it."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not a number; it must be finite and >= 0") from None
    if not np.isfinite(v) or v < 0:
        raise InvalidInput(f"{name} = {value!r} is not allowed; it must be finite and >= 0")
    return v


def limit_bounds(chain: Chain) -> tuple[list[float], list[float]]:
    """The chain's joint limits widened by :data:`LIMIT_TOL`, as plain float lists (lower, upper)."""
    return (chain.lower - LIMIT_TOL).tolist(), (chain.upper + LIMIT_TOL).tolist()


class PathRecorder:
    """Collects (q, tip) after each iteration and enforces the joint-limit safety property.

    ``bounds``: the chain's limits widened by :data:`LIMIT_TOL`, as two lists of floats (what
    :func:`limit_bounds` returns); solvers pass them precomputed since this check runs every iteration.
    """

    __slots__ = ("_hi", "_hi_a", "_lo", "_lo_a", "chain", "qs", "tips")

    def __init__(self, chain: Chain, q0: np.ndarray, tip0: np.ndarray, bounds: tuple[list, list] | None = None):
        self.chain = chain
        self._lo, self._hi = limit_bounds(chain) if bounds is None else bounds
        self._lo_a = self._hi_a = None
        self.qs = [q0.copy()]
        self.tips = [tip0.copy()]

    def add(self, q: np.ndarray, tip: np.ndarray) -> None:
        # Plain floats: on a handful of joints this is several times cheaper than numpy reductions,
        # and a NaN fails the comparison as it should.
        for lo, v, hi in zip(self._lo, q.tolist(), self._hi):
            if not lo <= v <= hi:
                raise JointLimitViolation(
                    f"internal error: iterate {q.tolist()} leaves the limits "
                    f"[{self.chain.lower.tolist()}, {self.chain.upper.tolist()}]"
                )
        self.qs.append(q.copy())
        self.tips.append(tip.copy())

    def add_owned(self, q: np.ndarray, tip: np.ndarray) -> None:
        """:meth:`add` for arrays the caller hands over (never written again): kept without a copy."""
        for lo, v, hi in zip(self._lo, q.tolist(), self._hi):
            if not lo <= v <= hi:
                self.add(q, tip)  # raises
        self.qs.append(q)
        self.tips.append(tip)

    def add_many(self, qs: np.ndarray, tips: np.ndarray) -> None:
        """:meth:`add` for several iterates at once: ``qs`` (m, n), ``tips`` (m, 3)."""
        if self._lo_a is None:
            self._lo_a, self._hi_a = np.asarray(self._lo), np.asarray(self._hi)
        lo, hi = self._lo_a, self._hi_a
        if not ((qs >= lo).all() and (qs <= hi).all()):  # a NaN fails too
            bad = qs[~((qs >= lo) & (qs <= hi)).all(axis=1)][0]
            raise JointLimitViolation(
                f"internal error: iterate {bad.tolist()} leaves the limits "
                f"[{self.chain.lower.tolist()}, {self.chain.upper.tolist()}]"
            )
        self.qs.extend(qs.copy())
        self.tips.extend(tips.copy())

    @property
    def iterations(self) -> int:
        return len(self.qs) - 1


class IKSolver(ABC):
    """Base class of every IK method.

    Subclasses implement :meth:`_solve`; :meth:`solve` validates inputs, times the call and
    assembles the :class:`IKResult`.
    """

    name: str = "abstract"
    default_tol: float = 1e-5  # [m]
    default_max_iter: int = 1000

    def __init__(self, chain: Chain, *, tol: float | None = None, max_iter: int | None = None):
        self.chain = chain
        self.tol = check_positive("tol", self.default_tol if tol is None else tol)
        self.max_iter = check_positive("max_iter", self.default_max_iter if max_iter is None else max_iter, True)
        if self.max_iter > MAX_ITER:
            raise InvalidInput(
                f"max_iter = {max_iter!r} is out of range; allowed: [1, {MAX_ITER}] (every iterate is stored)"
            )
        self._bounds = limit_bounds(chain)
        self._neutral = chain.neutral()
        self._neutral.flags.writeable = False  # the default start is shared by every solve: never mutated
        self._neutral_tip = chain.fk(self._neutral)
        centre, radius = chain.reach()
        self._far_centre, self._far_radius = centre, FAR_FACTOR * radius + FAR_MARGIN
        self._start_table = None  # (configurations, k-d tree of their tips), built by nearest_start

    def _proxy(self, target: np.ndarray) -> np.ndarray:
        """``target`` itself, or for a far target the point toward it at the far radius (see FAR_FACTOR)."""
        d = distance(target, self._far_centre)
        if d <= self._far_radius:
            return target
        return self._far_centre + (target - self._far_centre) * (self._far_radius / d)

    def solve(self, target, q0=None) -> IKResult:
        """Solve for the tip position ``target`` [m, base frame] from ``q0`` (default: zero pose)."""
        target = check_target(target)
        q0 = self._check_q0(q0)
        t0 = time.perf_counter()
        tip0 = self._neutral_tip if q0 is self._neutral else self.chain.fk(q0)
        rec = PathRecorder(self.chain, q0, tip0, self._bounds)
        goal = self._proxy(target)
        status, restarts, extra = self._solve(goal, q0, rec)
        if goal is not target:
            # The solver kept its best iterate for the proxy; the result is the best for the real target.
            # |tip - t|^2 = |t|^2 + |tip|^2 - 2 tip.t: rank by |tip|^2 / |t| - 2 tip.u (u = t / |t|), which keeps
            # the differences between tips that the distances themselves lose to round-off for a huge |t|.
            tips = np.array(rec.tips) - self._far_centre
            rel = target - self._far_centre
            scale = float(np.abs(rel).max())
            norm = scale * float(np.linalg.norm(rel / scale))
            key = np.einsum("ij,ij->i", tips, tips) / norm - 2.0 * tips @ (rel / norm)
            k = int(np.argmin(key))
            if k != len(rec.qs) - 1:
                rec.add(rec.qs[k], rec.tips[k])
            extra = {**extra, "proxy_target": goal}
        elapsed = time.perf_counter() - t0
        q = rec.qs[-1]
        err = distance(rec.tips[-1], target)
        return IKResult(
            q=q,
            converged=err <= self.tol,
            iterations=rec.iterations,
            error_m=err,
            tip_path=np.array(rec.tips),
            q_path=np.array(rec.qs),
            time_s=elapsed,
            solver=self.name,
            joint_names=tuple(self.chain.joint_names),
            target=target,
            restarts=restarts,
            status=status,
            extra=extra,
        )

    def _check_q0(self, q0) -> np.ndarray:
        if q0 is None:
            return self._neutral
        q0 = self.chain.check_q(q0)
        if not self.chain.within_limits(q0, LIMIT_TOL):
            raise InvalidInput(
                f"start configuration {q0.tolist()} is outside the joint limits "
                f"[{self.chain.lower.tolist()}, {self.chain.upper.tolist()}]"
            )
        return self.chain.clamp(q0)

    def _check_q0s(self, q0, count: int, targets: np.ndarray | None = None) -> np.ndarray:
        """Start configurations (count, n): one ``q0`` (n,) for all, one per target (count, n), or
        ``"nearest"``: :meth:`nearest_start` of ``targets``."""
        if isinstance(q0, str):
            if q0 == "nearest" and targets is not None:
                return self.nearest_start(targets)
            raise InvalidInput(
                f"q0 = {q0!r} is not allowed; give one start ({self.chain.n},), one per target ({count}, "
                f'{self.chain.n}), "nearest" or None (the zero pose)'
            )
        arr = None if q0 is None or isinstance(q0, str) else np.asarray(q0, dtype=float)
        if arr is None or arr.ndim != 2:
            return np.broadcast_to(self._check_q0(q0), (count, self.chain.n))  # a view: no (count, n) copy
        if arr.shape != (count, self.chain.n):
            raise InvalidInput(f"q0 has shape {arr.shape}; give one start ({self.chain.n},) or one per target "
                               f"({count}, {self.chain.n})")  # fmt: skip
        # Vectorised _check_q0 (a Python loop over the rows cost more than solving them): the first bad row
        # gets _check_q0's message.
        lo, hi = self.chain.lower - LIMIT_TOL, self.chain.upper + LIMIT_TOL
        bad = ~((arr >= lo) & (arr <= hi)).all(axis=1)  # NaN fails too
        if bad.any():
            self._check_q0(arr[int(np.flatnonzero(bad)[0])])  # raises
        return np.clip(arr, self.chain.lower, self.chain.upper)

    def nearest_start(self, targets) -> np.ndarray:
        """Per target (N, 3) [m, base frame], the configuration (N, n) of a fixed table of
        :data:`START_TABLE` seeded in-limit configurations whose tip is nearest it (a k-d tree on the table's
        tips): the start ``q0="nearest"`` of :meth:`solve_batch` (a few millimetres from most reachable
        targets, so a local solve needs two or three iterations instead of six from the zero pose)."""
        targets = check_targets(targets)
        if self._start_table is None:
            from scipy.spatial import cKDTree

            qs = self.chain.random_q(np.random.default_rng(START_TABLE_SEED), START_TABLE)
            tips = np.array([self.chain.fk(q) for q in qs]).reshape(-1, 3)
            self._start_table = qs, cKDTree(tips)
        qs, tree = self._start_table
        return qs[tree.query(targets)[1]] if len(targets) else np.empty((0, self.chain.n))

    def solve_batch(self, targets, q0=None) -> BatchResult:
        """Solve every row of ``targets`` (N, 3) [m, base frame] from ``q0``: the zero pose (default), one start
        (n,) for all, one start per target (N, n), or ``"nearest"`` (each target from :meth:`nearest_start`).

        Each target gets what :meth:`solve` would give it (the same guarantees: every configuration within
        the limits, ``converged`` iff within ``tol``). This generic version calls :meth:`solve` per target;
        solvers with a vectorised path override it.
        """
        targets = check_targets(targets)
        q0s = self._check_q0s(q0, len(targets), targets)
        out = _BatchArrays(len(targets), self.chain.n)
        for i, t in enumerate(targets):
            out.put(i, self.solve(t, q0s[i]))
        return out.result(self)

    @abstractmethod
    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder) -> tuple[str, int, dict]:
        """Iterate from ``q0``, calling ``rec.add(q, tip)`` after every update.

        Returns (status, restarts, extra). The final configuration is the last one recorded; a solver
        that restarts must record its best configuration last.
        """


class _BatchArrays:
    """Preallocated arrays of a :class:`BatchResult` being filled."""

    def __init__(self, n: int, n_joints: int):
        self.q = np.empty((n, n_joints))
        self.converged = np.zeros(n, dtype=bool)
        self.error_m = np.empty(n)
        self.iterations = np.zeros(n, dtype=np.int64)
        self.restarts = np.zeros(n, dtype=np.int64)
        self.time_s = np.empty(n)

    def put(self, i: int, r: IKResult) -> None:
        self.q[i] = r.q
        self.converged[i] = r.converged
        self.error_m[i] = r.error_m
        self.iterations[i] = r.iterations
        self.restarts[i] = r.restarts
        self.time_s[i] = r.time_s

    def result(self, solver: IKSolver) -> BatchResult:
        lo, hi = solver._bounds
        if not ((self.q >= np.asarray(lo)).all() and (self.q <= np.asarray(hi)).all()):
            raise JointLimitViolation(f"internal error: {solver.name} returned a configuration outside the limits")
        return BatchResult(
            q=self.q,
            converged=self.converged,
            error_m=self.error_m,
            iterations=self.iterations,
            restarts=self.restarts,
            time_s=self.time_s,
            solver=solver.name,
            joint_names=tuple(solver.chain.joint_names),
        )
