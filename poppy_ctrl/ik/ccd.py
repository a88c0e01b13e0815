"""Cyclic Coordinate Descent (CCD): the paper's first IK baseline, for a tip position target.

One iteration is one sweep over the chain from the last joint to the first. For each joint the paper
rotates it by the angle between the lines (joint -> tip) and (joint -> target). For a joint with a
fixed axis that angle is taken between the two vectors projected on the plane normal to the axis (the
rotation the joint can actually make), signed about the axis, the shorter way round; a joint whose
projection is degenerate (it does not move the tip, like the ankle for the ankle point) is skipped.
A prismatic joint moves along its axis by the projection of the tip error. Every per-joint update is
clamped into the joint's range, so no intermediate configuration leaves the limits. Each update turns
its joint towards that joint's best angle (along which the distance only falls), so the distance to
the target never grows.

The joint axes are those of :meth:`Chain.joint_axes`, read from one tip Jacobian per sweep
(:func:`joint_lines`, 4x cheaper); they stay exact through the sweep because it runs backwards.

The stop rule defaults to the paper's: at most 10,000 sweeps, or tip-to-target distance < 1 cm.
"""

from __future__ import annotations

import math

import numpy as np

from poppy_ctrl.ik.base import IKSolver, PathRecorder, check_positive
from poppy_ctrl.kinematics.robot import Chain

PAPER_MAX_ITER = 10_000  # the paper's stop rule: 10,000 iterations ...
PAPER_TOL = 0.01  # [m] ... or distance to the target < 1 cm
DEGENERATE = 1e-9  # [m] a projection shorter than this has no direction: the joint is skipped


def _rotate_about(p, o, a, angle):
    """Point ``p`` rotated by ``angle`` [rad] about the unit axis ``a`` through ``o`` (Rodrigues).

    Plain float 3-tuples: at this size numpy's per-call overhead would dominate a sweep.
    """
    rx, ry, rz = p[0] - o[0], p[1] - o[1], p[2] - o[2]
    ax, ay, az = a
    c, s = math.cos(angle), math.sin(angle)
    dot = (ax * rx + ay * ry + az * rz) * (1.0 - c)
    cx, cy, cz = ay * rz - az * ry, az * rx - ax * rz, ax * ry - ay * rx
    return (
        o[0] + rx * c + cx * s + ax * dot,
        o[1] + ry * c + cy * s + ay * dot,
        o[2] + rz * c + cz * s + az * dot,
    )


def _signed_angle(p, t, o, a):
    """Angle [rad] rotating (o -> p) onto (o -> t) about the unit axis ``a``, in the plane normal to ``a``.

    None when either projection is shorter than :data:`DEGENERATE` (the joint cannot help).
    """
    ax, ay, az = a
    ux, uy, uz = p[0] - o[0], p[1] - o[1], p[2] - o[2]
    vx, vy, vz = t[0] - o[0], t[1] - o[1], t[2] - o[2]
    ua = ux * ax + uy * ay + uz * az
    va = vx * ax + vy * ay + vz * az
    ux, uy, uz = ux - ua * ax, uy - ua * ay, uz - ua * az
    vx, vy, vz = vx - va * ax, vy - va * ay, vz - va * az
    if math.sqrt(ux * ux + uy * uy + uz * uz) < DEGENERATE or math.sqrt(vx * vx + vy * vy + vz * vz) < DEGENERATE:
        return None
    # u x v is parallel to a (both lie in the plane normal to a); its component along a is the sine.
    sin = ax * (uy * vz - uz * vy) + ay * (uz * vx - ux * vz) + az * (ux * vy - uy * vx)
    cos = ux * vx + uy * vy + uz * vz
    return math.atan2(sin, cos)


def joint_lines(chain: Chain, q: np.ndarray, tip: np.ndarray) -> tuple[list, list, list]:
    """Per chain joint, in the base frame: a point on its axis, the unit axis, is_revolute (lists of n).

    The same lines as :meth:`Chain.joint_axes` (whose points are the joint frames' origins; any point of
    the axis serves CCD), read from one tip Jacobian at about a quarter of the cost: for a revolute joint
    the column is (v, w) with w along the axis and v = w x r, r = tip - (a point on the axis), so
    (v / |w|) x a is the part of r normal to the axis, and tip minus that part lies on the axis. A prismatic
    joint's column is (axis, 0). ``tip`` is ``chain.fk(q)``. Plain floats: n is small, numpy calls cost more.
    """
    J = chain.jacobian6(q).T.tolist()  # n rows (vx, vy, vz, wx, wy, wz)
    px, py, pz = tip.tolist()
    points, axes, revolute = [], [], []
    for vx, vy, vz, wx, wy, wz in J:
        w = math.sqrt(wx * wx + wy * wy + wz * wz)
        if w > 1e-12:
            ax, ay, az = wx / w, wy / w, wz / w
            vx, vy, vz = vx / w, vy / w, vz / w
            # r_normal = v x a
            points.append((px - (vy * az - vz * ay), py - (vz * ax - vx * az), pz - (vx * ay - vy * ax)))
            axes.append((ax, ay, az))
            revolute.append(True)
        else:
            v = math.sqrt(vx * vx + vy * vy + vz * vz)
            points.append((px, py, pz))
            axes.append((vx / v, vy / v, vz / v))
            revolute.append(False)
    return points, axes, revolute


class CCDSolver(IKSolver):
    """The paper's CCD on any revolute/prismatic :class:`Chain`.

    Args:
        chain: the serial chain; targets are tip positions [m] in its base frame.
        tol: stop when the tip-to-target distance is <= tol [m] (default 0.01, the paper's 1 cm).
        max_iter: maximum number of sweeps (default 10,000, the paper's).
        stall_tol: opt-in extra stop rule, off by default (paper-faithful): stop with status
            ``"stalled"`` when a whole sweep changes no joint by more than ``stall_tol`` [rad or m].
            CCD is deterministic, so a sweep that changes nothing is a fixed point: every later sweep
            would repeat it.

    Result ``status``: ``"converged"``, ``"max_iter"`` or ``"stalled"``. ``extra`` holds
    ``best_error_m`` / ``best_iteration`` (the closest recorded iterate; the result is the last one).
    """

    name = "ccd"
    default_tol = PAPER_TOL
    default_max_iter = PAPER_MAX_ITER

    def __init__(
        self,
        chain: Chain,
        *,
        tol: float | None = None,
        max_iter: int | None = None,
        stall_tol: float | None = None,
    ):
        super().__init__(chain, tol=tol, max_iter=max_iter)
        self.stall_tol = None if stall_tol is None else check_positive("stall_tol", stall_tol)
        self._lower = chain.lower.tolist()
        self._upper = chain.upper.tolist()

    def _sweep(self, q: list[float], tip: np.ndarray, target: tuple) -> list[float]:
        """One sweep, last joint to first, from ``q`` whose tip is ``tip``; updates ``q`` in place (clamped)."""
        origins, axes, revolute = joint_lines(self.chain, np.asarray(q), tip)
        # Joint k's placement depends only on the joints before it, so the placements computed at the start
        # of the sweep stay exact while the sweep works backwards; only the tip moves, and it is moved
        # analytically by each joint's actual (clamped) motion.
        p = tuple(tip.tolist())
        lo, hi = self._lower, self._upper
        for k in range(len(q) - 1, -1, -1):
            o, a = origins[k], axes[k]
            if revolute[k]:
                step = _signed_angle(p, target, o, a)
                if step is None:
                    continue
            else:
                step = a[0] * (target[0] - p[0]) + a[1] * (target[1] - p[1]) + a[2] * (target[2] - p[2])
            new = min(max(q[k] + step, lo[k]), hi[k])
            moved = new - q[k]
            q[k] = new
            if moved == 0.0:
                continue
            if revolute[k]:
                p = _rotate_about(p, o, a, moved)
            else:
                p = (p[0] + moved * a[0], p[1] + moved * a[1], p[2] + moved * a[2])
        return q

    def _solve(self, target: np.ndarray, q0: np.ndarray, rec: PathRecorder) -> tuple[str, int, dict]:
        t = tuple(target.tolist())
        q = q0.tolist()
        tip = rec.tips[-1]
        d = tip - target
        err = math.sqrt(d.dot(d))  # what np.linalg.norm computes for a vector, without its checks
        best_err, best_it = err, 0
        status = "max_iter"
        for it in range(1, self.max_iter + 1):
            if err <= self.tol:
                break
            prev = list(q)
            self._sweep(q, tip, t)
            qa = np.array(q)
            tip = self.chain.fk(qa)
            rec.add_owned(qa, tip)  # both arrays are new each sweep and never written again
            d = tip - target
            err = math.sqrt(d.dot(d))
            if err < best_err:
                best_err, best_it = err, it
            if self.stall_tol is not None and max(abs(x - y) for x, y in zip(q, prev)) <= self.stall_tol:
                status = "stalled"
                break
        if err <= self.tol:
            status = "converged"
        return status, 0, {"best_error_m": best_err, "best_iteration": best_it}
