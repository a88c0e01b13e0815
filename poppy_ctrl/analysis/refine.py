"""Local optimisation on top of a sampled workspace: exact extremes and reachability certificates.

Samples only approach the workspace's boundary from inside, so (1) :func:`optimized_bounds` pushes the
best samples outward along each axis with a bounded optimiser, giving bounds that are reached by an
in-limit configuration, and (2) :func:`reach_witness` looks for an in-limit configuration reaching a
target, starting from the nearest samples' configurations: a found configuration proves the target
reachable; not finding one is evidence (not proof) that it is not.

scipy.optimize (L-BFGS-B, bounded least squares) is used here only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.analysis.voxels import check_points
from poppy_ctrl.analysis.workspace import Workspace
from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation

LIMIT_TOL = 1e-9  # [rad]
WITNESS_TOL = 1e-6  # [m] distance below which a configuration counts as reaching the target


@dataclass(frozen=True)
class Bounds:
    """Axis-aligned bounds [m, base frame] with the in-limit configurations that reach them.

    ``lower``/``upper`` shape (3,); ``q_lower``/``q_upper`` shape (3, n): row a reaches bound a.
    """

    lower: np.ndarray
    upper: np.ndarray
    q_lower: np.ndarray
    q_upper: np.ndarray


@dataclass(frozen=True)
class Witness:
    """Result of :func:`reach_witness` for one target [m, base frame].

    ``reached``: ``error_m <= tol`` for the in-limit configuration ``q`` [rad] (the best one found).
    ``start_distance``: distance [m] from the target to the nearest sample used as a start.
    """

    target: np.ndarray
    reached: bool
    q: np.ndarray
    error_m: float
    start_distance: float


def _check_in_limits(ws: Workspace, q: np.ndarray) -> np.ndarray:
    q = np.clip(q, ws.chain.lower, ws.chain.upper)  # the optimisers stay in bounds up to rounding
    if not ws.chain.within_limits(q, LIMIT_TOL):
        raise JointLimitViolation(f"optimiser returned {q.tolist()} outside the joint limits")
    return q


def optimized_bounds(ws: Workspace, starts: int = 4) -> Bounds:
    """Bounds of ``ws``'s reachable set, from each axis' ``starts`` most extreme samples pushed outward."""
    from scipy.optimize import minimize

    if isinstance(starts, bool) or not isinstance(starts, int) or starts <= 0:
        raise InvalidInput(f"starts = {starts!r} is not allowed; it must be a positive integer")
    chain = ws.chain
    box = list(zip(chain.lower, chain.upper))
    lo_q, hi_q = np.empty((3, chain.n)), np.empty((3, chain.n))
    lo, hi = ws.bounds[0].copy(), ws.bounds[1].copy()
    for axis in range(3):
        for sign, vals, qs in ((1.0, hi, hi_q), (-1.0, lo, lo_q)):
            key = -sign * ws.points[:, axis]
            k = min(starts, len(key))
            top = np.argpartition(key, k - 1)[:k]  # O(N), not a full sort of N samples
            order = top[np.argsort(key[top])]
            best_q, best = ws.configurations[order[0]], ws.points[order[0], axis]
            for i in order:

                def cost(q, a=axis, s=sign):
                    return -s * chain.fk(q)[a], -s * chain.jacobian(q)[a]

                res = minimize(cost, ws.configurations[i], jac=True, method="L-BFGS-B", bounds=box)
                q = _check_in_limits(ws, res.x)
                value = chain.fk(q)[axis]
                if sign * value > sign * best:
                    best_q, best = q, value
            vals[axis], qs[axis] = best, best_q
    return Bounds(lo, hi, lo_q, hi_q)


def reach_witness(ws: Workspace, targets, starts: int = 8, tol: float = WITNESS_TOL) -> list[Witness]:
    """For each target (m, 3) or (3,) [m, base frame], the best in-limit configuration found reaching it.

    First our QP IK's batch solve (:meth:`poppy_ctrl.ik.qp.QPSolver.solve_batch`, tolerance ``tol``) from the
    nearest sample's configuration, for all targets at once; for a target it does not reach, bounded least
    squares (trust region reflective) on ``|fk(q) - target|`` from the configurations of the ``starts``
    nearest samples.
    """
    from scipy.optimize import least_squares

    pts = check_points(targets, "targets")
    if isinstance(starts, bool) or not isinstance(starts, int) or starts <= 0:
        raise InvalidInput(f"starts = {starts!r} is not allowed; it must be a positive integer")
    if not (isinstance(tol, int | float) and np.isfinite(tol) and tol > 0):
        raise InvalidInput(f"tol = {tol!r} is not allowed; it must be a positive distance in metres")
    chain = ws.chain
    dists, idxs = ws.nearest(pts, k=starts)
    dists, idxs = dists.reshape(len(pts), -1), idxs.reshape(len(pts), -1)
    from poppy_ctrl.ik import make_solver

    batch = make_solver("qp", chain, tol=tol).solve_batch(pts, q0=ws.configurations[idxs[:, 0]])
    out = []
    for p, dist, idx, qb in zip(pts, dists, idxs, batch.q):
        q = _check_in_limits(ws, qb)
        err = float(np.linalg.norm(chain.fk(q) - p))
        if err <= tol:
            out.append(Witness(p.copy(), True, q, err, float(dist[0])))
            continue
        best_q, best_err = ws.configurations[idx[0]], float(dist[0])
        if err < best_err:
            best_q, best_err = q, err
        for i in idx:
            res = least_squares(
                lambda q, t=p: chain.fk(q) - t,
                ws.configurations[i],
                jac=lambda q: chain.jacobian(q),
                bounds=(chain.lower, chain.upper),
                method="trf",
                xtol=1e-12,
                ftol=1e-12,
                gtol=1e-12,
            )
            q = _check_in_limits(ws, res.x)
            err = float(np.linalg.norm(chain.fk(q) - p))
            if err < best_err:
                best_q, best_err = q, err
            if best_err <= tol:
                break
        out.append(Witness(p.copy(), best_err <= tol, best_q, best_err, float(dist[0])))
    return out
