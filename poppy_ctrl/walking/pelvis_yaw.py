"""The pelvis yaw that closes a narrow double support (side steps).

Poppy's legs have no ankle roll: with both soles flat and the pelvis level, each leg's only roll joint
(``hip_x``) must stay at minus the pelvis roll, and every pitch axis below ``hip_z`` is parallel to the sole's
y axis. So each sole lies at a fixed lateral offset (along its own y axis) from its ``hip_z`` axis, and with
both feet at the same yaw the lateral distance between the soles (in the feet's frame) is fixed by the pelvis
orientation alone: ``W(psi) = H cos(psi) + 2 c``, with ``psi`` the pelvis yaw relative to the feet, ``H`` the
spacing of the ``hip_z`` axes and ``c`` the sole's lateral offset from its axis (paper model: H = 142 mm,
c = 0; real model: H = 133 mm, c = -20.4 mm, the knee set inward). A pelvis roll only narrows it further.
So parallel feet can never stand wider than the zero-pose width ``W(0)``, and a double support narrower by
``d`` needs ``|psi| >= acos((W(0) - d - 2c) / H)`` (the fore-aft stagger of the hips, ``H sin(psi)``, is
taken up by the legs' forward reach). :func:`closure_yaw` solves ``W(psi) = width`` from the model's forward
kinematics (no geometry is assumed beyond the flat, parallel soles): the smallest yaw that closes the
linkage with the pelvis level, which the tracker then reaches exactly (its pelvis task asks for it).

:func:`pelvis_yaw_offsets` gives every phase of a walk its yaw offset from the feet's mean yaw: in each
double support the closure yaw (0 unless the parallel feet stand narrower than the zero-pose width: every
walk but a side step keeps the mean yaw), and through each single support a quintic rest-to-rest blend
from the previous double support's offset to the next one's, while one leg is free to turn the pelvis on
the stance ``hip_z``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from scipy.optimize import brentq

from poppy_ctrl.exceptions import InvalidInput, TrajectoryInfeasible
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.walking.footsteps import Phase, rz

HIP_YAW = ("l_hip_z", "r_hip_z")
SOLES = ("l_sole", "r_sole")
PARALLEL_TOL = 1e-9  # [rad] feet at the same yaw
WIDTH_TOL = 1e-9  # [m] a double support this close to the zero-pose width needs no yaw
LIMIT_MARGIN = math.radians(0.5)  # [rad] the closure yaw stays this far inside each hip_z range


class ClosureSolver:
    """The pelvis yaw closing a double support of parallel feet on one floating-base model.

    ``posture`` (n_joints,) [rad]: the leg pose used for the forward kinematics (the width does not depend on
    the pitch joints; the walk's nominal posture).
    """

    def __init__(self, robot: RobotModel, posture: np.ndarray):
        if not robot.floating:
            raise InvalidInput(f'robot "{robot.source}" must be built with floating=True')
        self.robot = robot
        m = robot.model
        self.data = m.createData()
        self.q0 = pin.neutral(m)
        self.q0[7:] = posture
        self.idx = [m.joints[m.getJointId(j)].idx_q for j in HIP_YAW]
        self.frames = [m.getFrameId(f) for f in SOLES]
        self.lower = [float(m.lowerPositionLimit[i]) for i in self.idx]
        self.upper = [float(m.upperPositionLimit[i]) for i in self.idx]
        # The sign of each hip_z axis (+1: a + angle turns the sole to the left), from the kinematics.
        self.axis = []
        for i, f in zip(self.idx, self.frames, strict=True):
            q = self.q0.copy()
            q[i] += 1e-3
            R = self._placements(q)[self.frames.index(f)].rotation
            self.axis.append(1.0 if math.atan2(R[1, 0], R[0, 0]) > 0 else -1.0)

    def _placements(self, q: np.ndarray) -> list[pin.SE3]:
        pin.framesForwardKinematics(self.robot.model, self.data, q)
        return [self.data.oMf[f] for f in self.frames]

    def hip_yaws(self, psi: float) -> list[float]:
        """Both ``hip_z`` angles [rad] keeping the soles at yaw 0 under a pelvis at yaw ``psi``."""
        return [-psi * a for a in self.axis]

    def width(self, psi: float) -> float:
        """Lateral distance [m] between the sole centres (left minus right, along the soles' y axis) with the
        pelvis level at yaw ``psi`` [rad] relative to the parallel soles."""
        q = self.q0.copy()
        q[3:7] = pin.Quaternion(rz(psi)).coeffs()
        for i, h in zip(self.idx, self.hip_yaws(psi), strict=True):
            q[i] = h
        left, right = self._placements(q)
        return float((left.translation - right.translation)[1])

    def max_yaw(self, sign: float) -> float:
        """The largest pelvis yaw [rad] of sign ``sign`` both hip_z ranges allow (``LIMIT_MARGIN`` inside)."""
        out = math.inf
        for a, lo, hi in zip(self.axis, self.lower, self.upper, strict=True):
            bound = hi if -sign * a > 0 else lo  # hip_z = -psi * a
            out = min(out, abs(bound) - LIMIT_MARGIN)
        return max(out, 0.0)

    def closure_yaw(self, width: float, sign: float = 1.0) -> float:
        """The smallest pelvis yaw [rad] (of sign ``sign``) relative to parallel soles ``width`` [m] apart
        (laterally, in their frame) that closes the legs' linkage with the pelvis level.

        Raises:
            TrajectoryInfeasible: wider than the zero-pose width, or narrower than the hip_z ranges allow.
        """
        w0 = self.width(0.0)
        if width > w0 + WIDTH_TOL:
            raise TrajectoryInfeasible(
                f"a double support {1000 * width:.1f} mm wide is wider than the zero-pose width "
                f"{1000 * w0:.1f} mm, which flat parallel soles cannot exceed",
                requirement="pelvis_yaw",
            )
        if width >= w0 - WIDTH_TOL:
            return 0.0
        top = self.max_yaw(sign)
        if self.width(sign * top) > width:
            need = brentq(lambda p: self.width(sign * p) - width, 0.0, math.pi / 2, xtol=1e-12)
            raise TrajectoryInfeasible(
                f"a double support {1000 * width:.1f} mm wide ({1000 * (w0 - width):.1f} mm narrower than the "
                f"zero-pose width) needs {math.degrees(need):.2f} deg of pelvis yaw, beyond the hip_z ranges "
                f"({math.degrees(top):.2f} deg allowed): make the side step smaller",
                requirement="pelvis_yaw",
            )
        return sign * brentq(lambda p: self.width(sign * p) - width, 0.0, top, xtol=1e-12)


def _lateral_width(phase: Phase) -> float | None:
    """The lateral distance [m] between a double support's parallel soles (left minus right, in their
    frame), or ``None`` if the feet are not parallel."""
    left, right = phase.left, phase.right
    if abs(math.remainder(left.yaw - right.yaw, 2 * math.pi)) > PARALLEL_TOL:
        return None
    return -math.sin(left.yaw) * (left.x - right.x) + math.cos(left.yaw) * (left.y - right.y)


def _smoothstep(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s**3 * (10 - 15 * s + 6 * s * s)


def pelvis_yaw_offsets(solver: ClosureSolver, phases: list[Phase], sign: float = 1.0) -> list[float] | None:
    """Per phase, the pelvis yaw offset [rad] from the feet's mean yaw at the phase's end (double supports:
    their closure yaw, of sign ``sign``); ``None`` if every double support has its feet at the zero-pose width
    or not parallel (the walk keeps the mean yaw: nothing changes)."""
    w0 = solver.width(0.0)
    offsets: list[float] = []
    narrow = False
    for ph in phases:
        if ph.kind != "double":
            offsets.append(math.nan)
            continue
        width = _lateral_width(ph)
        if width is None or width >= w0 - WIDTH_TOL:
            offsets.append(0.0)
            continue
        narrow = True
        offsets.append(solver.closure_yaw(width, sign))
    if not narrow:
        return None
    for k, ph in enumerate(phases):  # a single support ends where the next double support starts
        if ph.kind != "double":
            offsets[k] = offsets[k + 1]
    return offsets


def offset_at(t: float, phases: list[Phase], offsets: list[float]) -> float:
    """The pelvis yaw offset [rad] at time ``t`` [s]: constant in a double support, a quintic blend from the
    previous phase's offset to this one's through a single support."""
    k = next((i for i, p in enumerate(phases) if t <= p.t1 + 1e-9), len(phases) - 1)
    ph = phases[k]
    if ph.kind == "double" or k == 0:
        return offsets[k]
    s = _smoothstep((t - ph.t0) / ph.duration)
    return offsets[k - 1] + s * (offsets[k] - offsets[k - 1])


class TurningClosure:
    """The level-pelvis closure of a double support of feet at any yaws (turns, arcs), on one model.

    With the pelvis level and both soles flat, each sole centre lies at a fixed lateral offset ``c_i`` (along
    the sole's own y axis) from its ``hip_z`` axis, whose ground point is ``p + Rz(psi) o_i`` (``p``, ``psi``:
    the pelvis position and yaw; ``o_i`` the axis' offset in the pelvis frame, both from the model's forward
    kinematics at the walk's posture). For the soles' poses ``(s_i, a_i)`` that is two equations
    ``n_i . (s_i - p - Rz(psi) o_i) = c_i`` (``n_i = (-sin a_i, cos a_i)``) in three unknowns: the pelvis of a
    double support moves on a one-parameter family. Given its forward position ``u`` (along the feet's mean
    heading; from the CoM plan) the remaining equation in ``psi`` is :meth:`slack` (the width the legs reach
    minus the width they must span, ``H cos(psi) + 2c - W`` for parallel feet): minus its maximum over ``psi``
    is how much too wide [m] the feet stand for a pelvis there (:meth:`excess`, > 0: the legs cannot close;
    parallel feet at the zero-pose width: 0), and its roots are the pelvis yaws that close the legs (two, one either
    side of the mean heading, when the feet stand narrower).
    """

    GRID = np.radians(np.arange(-45.0, 45.001, 0.5))  # [rad] yaw offsets from the mean searched for roots

    def __init__(self, solver: ClosureSolver):
        self.solver = solver
        m, d = solver.robot.model, solver.data
        pin.framesForwardKinematics(m, d, solver.q0)
        self.o = [np.array(d.oMi[m.getJointId(j)].translation[:2]) for j in HIP_YAW]
        self.c = [float(d.oMf[f].translation[1] - o[1]) for f, o in zip(solver.frames, self.o, strict=True)]
        self.com_offset = np.array(pin.centerOfMass(m, d, solver.q0)[:2])  # CoM minus pelvis, pelvis axes

    def slack(self, left, right, u: float, psi: np.ndarray) -> np.ndarray:
        """The lateral reach [m] left over (< 0: missing) by the legs of a level pelvis at yaws ``psi`` (m,)
        [rad], its position's component along the mean heading ``u`` [m], over soles ``left``, ``right``
        (:class:`SolePose`)."""
        psi = np.atleast_1d(np.asarray(psi, dtype=float))
        u = np.asarray(u, dtype=float)  # broadcast against psi
        mean = math.atan2(math.sin(left.yaw) + math.sin(right.yaw), math.cos(left.yaw) + math.cos(right.yaw))
        mvec = np.array([math.cos(mean), math.sin(mean)])
        c, s = np.cos(psi), np.sin(psi)

        def rhs(sole, o, off):  # n . (s - Rz(psi) o) - c, per psi
            n = np.array([-math.sin(sole.yaw), math.cos(sole.yaw)])
            return n, n @ np.array([sole.x, sole.y]) - (c * o[0] - s * o[1]) * n[0] - (s * o[0] + c * o[1]) * n[1] - off

        nl, bl = rhs(left, self.o[0], self.c[0])
        nr, br = rhs(right, self.o[1], self.c[1])
        inv = np.linalg.inv(np.array([nl, mvec]))
        px, py = inv[0, 0] * bl + inv[0, 1] * u, inv[1, 0] * bl + inv[1, 1] * u  # the pelvis of each yaw
        return -(nr[0] * px + nr[1] * py - br)  # the right hip's distance short of its sole's line

    def mean_yaw(self, left, right) -> float:
        return math.atan2(math.sin(left.yaw) + math.sin(right.yaw), math.cos(left.yaw) + math.cos(right.yaw))

    def excess(self, left, right, u: float) -> float:
        """Minus the maximum over the pelvis yaw of :meth:`slack` [m] (> 0: no level pelvis closes the legs)."""
        mean = self.mean_yaw(left, right)
        f = self.slack(left, right, u, mean + self.GRID)
        k = int(np.argmax(f))
        lo, hi = max(k - 1, 0), min(k + 1, len(f) - 1)
        fine = np.linspace(self.GRID[lo], self.GRID[hi], 41)
        return -float(self.slack(left, right, u, mean + fine).max())

    def excess_many(self, left, right, u: np.ndarray) -> np.ndarray:
        """:meth:`excess` for every pelvis position ``u`` (m,) [m] at once: (m,) [m]."""
        u = np.asarray(u, dtype=float)[:, None]
        mean = self.mean_yaw(left, right)
        k = np.clip(np.argmax(self.slack(left, right, u, mean + self.GRID[None, :]), axis=1), 1, len(self.GRID) - 2)
        fine = self.GRID[k - 1][:, None] + (self.GRID[k + 1] - self.GRID[k - 1])[:, None] * np.linspace(0, 1, 41)
        return -self.slack(left, right, u, mean + fine).max(axis=1)

    def roots_many(self, left, right, u: np.ndarray, iterations: int = 50) -> tuple[np.ndarray, np.ndarray]:
        """The lowest and the highest closing yaw [rad] (absolute) for every pelvis position ``u`` (m,) [m]
        (NaN where the legs do not close), by bisection from the grid's sign changes."""
        u = np.asarray(u, dtype=float)
        mean = self.mean_yaw(left, right)
        g = mean + self.GRID
        f = self.slack(left, right, u[:, None], g[None, :])
        change = np.sign(f[:, :-1]) != np.sign(f[:, 1:])
        out = []
        for k in (np.argmax(change, axis=1), change.shape[1] - 1 - np.argmax(change[:, ::-1], axis=1)):
            a, b = g[k], g[k + 1]
            fa = self.slack(left, right, u, a)
            for _ in range(iterations):
                mid = (a + b) / 2
                fm = self.slack(left, right, u, mid)
                same = np.sign(fm) == np.sign(fa)
                a, fa, b = np.where(same, mid, a), np.where(same, fm, fa), np.where(same, b, mid)
            out.append(np.where(change.any(axis=1), (a + b) / 2, np.nan))
        return out[0], out[1]

    def roots(self, left, right, u: float) -> list[float]:
        """The pelvis yaws [rad] (absolute) that close the legs with the pelvis at ``u``, ascending."""
        mean = self.mean_yaw(left, right)
        g = mean + self.GRID
        f = self.slack(left, right, u, g)
        out = []
        for k in np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:])):
            out.append(brentq(lambda p: float(self.slack(left, right, u, p)[0]), g[k], g[k + 1], xtol=1e-12))
        return out

    def swing_shift(self, stance: np.ndarray, swing: np.ndarray, i_stance: int, u: float, psi: float) -> float:
        """How far [m] the swing sole (pose (4, 4), flat) must move along its own y axis for the legs to
        close with a level pelvis at yaw ``psi`` [rad], its position's component along the soles' mean
        heading ``u`` [m], the stance sole (4, 4) on leg ``i_stance`` (0: left) placing it."""
        i_sw = 1 - i_stance
        a_st, a_sw = (math.atan2(T[1, 0], T[0, 0]) for T in (stance, swing))
        mean = math.atan2(math.sin(a_st) + math.sin(a_sw), math.cos(a_st) + math.cos(a_sw))
        Rp = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
        n_st = np.array([-math.sin(a_st), math.cos(a_st)])
        A = np.array([n_st, [math.cos(mean), math.sin(mean)]])
        p = np.linalg.solve(A, [n_st @ (stance[:2, 3] - Rp @ self.o[i_stance]) - self.c[i_stance], u])
        n_sw = np.array([-math.sin(a_sw), math.cos(a_sw)])
        return float(self.c[i_sw] - n_sw @ (swing[:2, 3] - p - Rp @ self.o[i_sw]))

    def hip_yaws(self, left, right, psi: float) -> list[float]:
        """Both ``hip_z`` angles [rad] of soles ``left``, ``right`` under a pelvis at yaw ``psi``."""
        return [a * (sole.yaw - psi) for a, sole in zip(self.solver.axis, (left, right), strict=True)]

    def hip_margin(self, left, right, psi: float) -> float:
        """The smallest distance [rad] of the two ``hip_z`` angles inside their ranges (< 0: outside)."""
        hips = self.hip_yaws(left, right, psi)
        return min(min(h - lo, hi - h) for h, lo, hi in zip(hips, self.solver.lower, self.solver.upper, strict=True))


__all__ = ["ClosureSolver", "TurningClosure", "offset_at", "pelvis_yaw_offsets"]
