"""Independent checks of a written walk, computed from its samples alone (Pinocchio multibody dynamics).

Nothing here reads a generator's state: :func:`check_walk` takes a :class:`WalkTrajectory` (the CSV's
samples) and the floating-base model, differentiates the configurations and checks every requirement, one
``check_<name>`` function per row below (each a function of series computed once, :func:`walk_samples`):

==================  ============================================================================  ==========
check               passes when                                                                   where
==================  ============================================================================  ==========
joint_limits        lower - 1e-9 <= q <= upper + 1e-9 [rad] (model limits or ``limits``)           every sample
real_range          the same against ``real_range`` (the real robot's range, Move output)        every sample
joint_speed         |qd| / velocity limit (no-load speed) <= ``speed_ratio_max``                  every sample
slip_position       |p - p0| <= ``slip_pos`` [m], p0 = the stance sole at the start of its contact  stance feet
slip_rotation       angle(R0^T R) <= ``slip_rot`` [rad]                                            stance feet
clearance           max over the phase of the swing sole's lowest corner >= requested clearance  single support
touchdown_tilt      angle(sole z, world z) <= ``touchdown_tilt`` at the first sample of a contact each contact
touchdown_height    lowest sole corner <= ``touchdown_height`` [m] at the first sample of a contact each contact
ground              every sole corner z >= -``ground_tol`` [m]                                     every sample
zmp                 signed distance of the multibody ZMP to the support polygon >= ``zmp_margin``  every sample
                    (-inf where the vertical contact force is <= 0: the robot falls faster than g)
friction            |tangential| / normal force of the stance sole <= ``mu`` (exact cone)        single support
contact_split       a split of the contact wrench over both soles exists (QP, see below)         double support
torque              |tau| / effort (stall torque at 12 V) <= ``torque_ratio_max``                every sample
==================  ============================================================================  ==========

Derivatives: ``v``, ``a`` by finite differences on the Lie group, both expressed at sample k:
``d+ = difference(q_k, q_k+1)``, ``d- = difference(q_k, q_k-1)``, ``v = (d+ - d-) / 2 dt``,
``a = (d+ + d-) / dt^2`` (central, exact for constant-velocity screw motions); at the two ends the
one-sided three-point formulas (no rest assumption). For a motion component of angular frequency w the
interior relative errors are (w dt)^2 / 6 on v and (w dt)^2 / 12 on a (2 % and 1 % for a 3 Hz
component at 50 Hz; the pelvis linear velocity, in the pelvis frame, mixes translation and rotation
frequencies: up to twice that measured); at the ends the error on a is first order, (w dt) relative
(``tests/test_walk_checks.py`` measures them on an analytic motion).

Balance: the total contact wrench is the rate of the centroidal momentum minus gravity
(``pin.computeCentroidalMomentumTimeVariation``); the ZMP is where its horizontal moment vanishes on the
ground plane z = 0. The support polygon is the stance sole rectangle (projected on the ground), or the
convex hull of both in double support; the rectangle is the foot link's box in the URDF (or ``sole_size``).

Contact wrenches and torques: ``tau = rnea(q, v, a) - sum J_c^T w_c`` with ``w_c`` = (force, moment about
the sole centre) in world axes and ``J_c`` the sole's LOCAL_WORLD_ALIGNED Jacobian; the six free-flyer rows
must vanish. In single support they determine the stance wrench. In double support a QP picks the split
(each sole: normal force >= 0, CoP inside its sole, inner friction pyramid ``|f_x|, |f_y| <= mu/sqrt(2) f_z``
in sole axes, which is inside the exact cone) minimising the sum of squared torque ratios; no solution =
``contact_split`` fails, and those samples have no torques (NaN). Not modelled: yaw-moment friction limits.
"""

from __future__ import annotations

import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput, ModelLoadError, SolverFailed, UnknownName, WalkInfeasible
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.qp import QPProblem, make_backend
from poppy_ctrl.qp.backends import DaqpBackend, ProxSuiteBackend
from poppy_ctrl.walking.trajectory import FEET, SupportPhase, WalkTrajectory, support_phases

LIMIT_TOL = 1e-9  # [rad] slack on joint limits
ROBOTIS_RMS_ADVICE = 0.2  # Robotis: sustained load at most 1/5 of the stall torque (reported, not enforced)
DEFAULT_CLEARANCE = 0.01  # [m] requested swing clearance when neither the caller nor the walk gives one
SPLIT_REGULARISATION = 1e-8  # weight of |w|^2 in the double-support QP (makes it strictly convex)


@dataclass(frozen=True)
class Check:
    """One requirement: ``worst`` (in ``unit``) against ``limit``; ``sense`` is "<=" or ">=".

    ``time`` [s] and ``where`` (joint or foot) locate the worst value (``None`` / "" if nothing to check).
    """

    name: str
    passed: bool
    worst: float
    limit: float
    unit: str
    sense: str
    time: float | None = None
    where: str = ""

    def message(self) -> str:
        at = f" at t = {self.time:.3f} s" if self.time is not None else ""
        where = f" ({self.where})" if self.where else ""
        state = "ok" if self.passed else "FAILED"
        need = f"required {self.sense} {self.limit:.6g}"
        return f"{self.name} {state}: worst {self.worst:.6g} {self.unit}{at}{where}, {need}"

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "passed": self.passed,
            "worst": _json_float(self.worst),
            "limit": _json_float(self.limit),
            "unit": self.unit,
            "sense": self.sense,
            "time": self.time,
            "where": self.where,
        }


@dataclass(frozen=True)
class PhaseSlip:
    """Largest stance-sole slip of one support phase (over its stance feet), relative to each contact's start."""

    kind: str
    t_start: float  # [s]
    t_end: float  # [s]
    position: float  # [m]
    rotation: float  # [rad]


@dataclass(frozen=True, eq=False)
class WalkReport:
    """Every check plus the figures and series of the walk (SI units; series have one row per sample).

    Attributes:
        checks: the checks, in the order of the module table.
        joint_names: joint order of ``torque`` and of the per-joint dicts.
        t: (m,) [s]; zmp: (m, 2) multibody ZMP [m, world]; com: (m, 3) [m, world];
        zmp_margin: (m,) signed distance of the ZMP inside the support polygon [m] (positive inside);
        torque: (m, nj) joint torques [N m] (NaN where no double-support split exists);
        contact_wrench: (m, 2, 6) per sole (l, r): force [N] and moment about the sole centre [N m], world
            axes (NaN for a swing sole or where no split exists);
        peak_torque_ratio / rms_torque_ratio: per joint, |tau| / effort (peak, root mean square);
        peak_speed_ratio: per joint, max |qd| / velocity limit;
        phase_slip: per support phase, the largest stance-sole slip;
        max_pelvis_roll: max |roll| of the pelvis [rad] and max_pelvis_roll_time [s];
        zmp_plan_error: max distance between the planned and the multibody ZMP [m] (None without a plan);
        elapsed: wall time of the check [s].
    """

    checks: tuple[Check, ...]
    joint_names: tuple[str, ...]
    t: np.ndarray
    zmp: np.ndarray
    com: np.ndarray
    zmp_margin: np.ndarray
    torque: np.ndarray
    contact_wrench: np.ndarray
    effort: np.ndarray
    peak_torque_ratio: dict[str, float]
    rms_torque_ratio: dict[str, float]
    peak_speed_ratio: dict[str, float]
    phase_slip: tuple[PhaseSlip, ...]
    max_pelvis_roll: float
    max_pelvis_roll_time: float
    zmp_plan_error: float | None
    elapsed: float
    rms_advice: float = ROBOTIS_RMS_ADVICE
    settings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise UnknownName("walk check", name, [c.name for c in self.checks])

    @property
    def min_zmp_margin(self) -> float:
        """The smallest ZMP margin over the walk [m] (negative: the ZMP left the support polygon)."""
        return float(np.min(self.zmp_margin))

    @property
    def rms_within_advice(self) -> bool:
        """Whether every joint's RMS torque ratio is within Robotis' 1/5 advice (reported, not a check)."""
        return all(v <= self.rms_advice for v in self.rms_torque_ratio.values())

    def raise_if_failed(self) -> None:
        """:class:`WalkInfeasible` naming the first failed check, its time and joint/foot (and the others)."""
        failed = self.failed
        if not failed:
            return
        first = failed[0]
        others = f"; also failed: {', '.join(c.name for c in failed[1:])}" if len(failed) > 1 else ""
        raise WalkInfeasible(
            f"walk check {first.message()}{others}",
            requirement=first.name,
            time=first.time,
            where=first.where,
            violations={c.name: c.worst for c in failed},
        )

    def to_dict(self, series: bool = True) -> dict:
        """A JSON-serialisable summary (non-finite numbers become None); ``series`` adds the per-sample data."""
        out = {
            "passed": self.passed,
            "checks": [c.to_dict() for c in self.checks],
            "min_zmp_margin_m": _json_float(self.min_zmp_margin),
            "peak_torque_ratio": {k: _json_float(v) for k, v in self.peak_torque_ratio.items()},
            "rms_torque_ratio": {k: _json_float(v) for k, v in self.rms_torque_ratio.items()},
            "rms_advice": self.rms_advice,
            "rms_within_advice": self.rms_within_advice,
            "peak_speed_ratio": {k: _json_float(v) for k, v in self.peak_speed_ratio.items()},
            "phase_slip": [
                {
                    "kind": s.kind,
                    "t_start": s.t_start,
                    "t_end": s.t_end,
                    "position_mm": s.position * 1e3,
                    "rotation_deg": math.degrees(s.rotation),
                }
                for s in self.phase_slip
            ],
            "max_pelvis_roll_deg": math.degrees(self.max_pelvis_roll),
            "max_pelvis_roll_time": self.max_pelvis_roll_time,
            "zmp_plan_error_m": _json_float(self.zmp_plan_error),
            "elapsed_s": self.elapsed,
            "settings": dict(self.settings),
        }
        if series:
            out["series"] = {
                "t": self.t.tolist(),
                "zmp": _json_array(self.zmp),
                "com": _json_array(self.com),
                "zmp_margin": _json_array(self.zmp_margin),
                "torque": {n: _json_array(self.torque[:, j]) for j, n in enumerate(self.joint_names)},
            }
        return out


# --------------------------------------------------------------------------------------------- helpers
def _json_float(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _json_array(a: np.ndarray):
    return [_json_float(float(x)) if np.ndim(x) == 0 else _json_array(x) for x in a]


def lie_derivatives(model: pin.Model, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations (m, nv) of configurations (m, nq) sampled every ``dt`` [s].

    Central differences on the Lie group inside, one-sided three-point formulas at the ends (module docstring).
    """
    m = len(q)
    if m < 3:
        raise InvalidInput(f"finite differences need at least 3 samples; got {m}")
    fwd = np.array([pin.difference(model, q[k], q[k + 1]) for k in range(m - 1)])  # at q_k
    bwd = np.array([pin.difference(model, q[k], q[k - 1]) for k in range(1, m)])  # at q_k (k >= 1)
    v = np.empty((m, model.nv))
    a = np.empty((m, model.nv))
    v[1:-1] = (fwd[1:] - bwd[:-1]) / (2 * dt)
    a[1:-1] = (fwd[1:] + bwd[:-1]) / dt**2
    d1, d2 = fwd[0], pin.difference(model, q[0], q[2])
    v[0] = (4 * d1 - d2) / (2 * dt)
    a[0] = (d2 - 2 * d1) / dt**2
    d1, d2 = bwd[-1], pin.difference(model, q[-1], q[-3])
    v[-1] = -(4 * d1 - d2) / (2 * dt)
    a[-1] = (d2 - 2 * d1) / dt**2
    return v, a


def sole_rectangle(robot: RobotModel, foot: str, sole_size: tuple[float, float] | None = None) -> np.ndarray:
    """The sole's contact rectangle in the sole frame: ``[x_min, x_max, y_min, y_max]`` [m].

    From ``sole_size`` = (length along x, width) centred on the sole frame, else from the URDF: the largest
    box of the link that carries the sole frame, centred where that box sits in the sole frame.
    """
    if sole_size is not None:
        length, width = (float(s) for s in sole_size)
        if not (length > 0 and width > 0 and math.isfinite(length + width)):
            raise InvalidInput(f"sole_size = {sole_size!r} must be two positive lengths (x, y) [m]")
        return np.array([-length / 2, length / 2, -width / 2, width / 2])
    hint = "; pass sole_size=(length, width) [m]"
    if robot.urdf_text is None:
        raise ModelLoadError(f'model "{robot.source}" has no URDF text to read the sole size from{hint}')
    try:
        root = ET.fromstring(robot.urdf_text)
    except ET.ParseError as e:
        raise ModelLoadError(f'model "{robot.source}": URDF text does not parse ({e}){hint}') from e

    def xyz_rpy(origin):
        if origin is None:
            return np.zeros(3), np.zeros(3)
        return (
            np.array([float(s) for s in origin.get("xyz", "0 0 0").split()]),
            np.array([float(s) for s in origin.get("rpy", "0 0 0").split()]),
        )

    joint = next(
        (j for j in root.iter("joint") if j.find("child") is not None and j.find("child").get("link") == foot), None
    )
    if joint is None or joint.get("type") != "fixed":
        raise ModelLoadError(f'model "{robot.source}": no fixed joint carries the sole link "{foot}"{hint}')
    parent = joint.find("parent").get("link")
    sole_xyz, sole_rpy = xyz_rpy(joint.find("origin"))
    link = next((lk for lk in root.iter("link") if lk.get("name") == parent), None)
    boxes = []
    for tag in ("collision", "visual"):
        for el in link.findall(tag) if link is not None else []:
            box = el.find("geometry/box")
            if box is not None:
                size = [float(s) for s in box.get("size").split()]
                xyz, rpy = xyz_rpy(el.find("origin"))
                boxes.append((size[0] * size[1], size, xyz, rpy))
        if boxes:
            break
    if not boxes:
        raise ModelLoadError(f'model "{robot.source}": link "{parent}" (carrying "{foot}") has no box geometry{hint}')
    _, size, xyz, rpy = max(boxes, key=lambda b: b[0])
    if np.any(np.abs(rpy) > 1e-12) or np.any(np.abs(sole_rpy) > 1e-12):
        raise ModelLoadError(f'model "{robot.source}": the foot box or the sole frame of "{foot}" is rotated{hint}')
    cx, cy = xyz[0] - sole_xyz[0], xyz[1] - sole_xyz[1]
    return np.array([cx - size[0] / 2, cx + size[0] / 2, cy - size[1] / 2, cy + size[1] / 2])


def hull_margin(points: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Signed distance [m] of 2-D points ``p`` (m, 2) to the convex hull of ``points`` (m, n, 2): > 0 inside.

    Vectorised over the m samples: the hull's edges are the point pairs with every point on one side.
    """
    n = points.shape[1]
    i, j = np.triu_indices(n, 1)
    a, e = points[:, i], points[:, j] - points[:, i]  # (m, E, 2) pair origins and directions
    length = np.linalg.norm(e, axis=2)
    ok = length > 1e-12
    length = np.where(ok, length, 1.0)
    rel = points[:, None, :, :] - a[:, :, None, :]  # (m, E, n, 2)
    side = (e[:, :, None, 0] * rel[..., 1] - e[:, :, None, 1] * rel[..., 0]) / length[:, :, None]
    left, right = (side >= -1e-12).all(axis=2), (side <= 1e-12).all(axis=2)
    edge = ok & (left | right)
    rp = p[:, None, :] - a
    inside = np.where(left, 1.0, -1.0) * (e[..., 0] * rp[..., 1] - e[..., 1] * rp[..., 0]) / length
    d_in = np.where(edge, inside, np.inf).min(axis=1)
    s = np.clip(np.einsum("mek,mek->me", rp, e) / length**2, 0.0, 1.0)
    d_out = np.where(edge, np.linalg.norm(rp - s[..., None] * e, axis=2), np.inf).min(axis=1)
    return np.where(d_in >= 0.0, d_in, -d_out)


def _rotation_angle(R: np.ndarray) -> float:
    return float(np.linalg.norm(pin.log3(R)))


def _check_positive(name: str, value, allow_zero: bool = True) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not a number") from None
    if isinstance(value, bool) or not math.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        raise InvalidInput(f"{name} = {value!r} must be a finite number {'>=' if allow_zero else '>'} 0")
    return x


def _joint_bounds(limits, names: tuple[str, ...], default_lo: np.ndarray, default_hi: np.ndarray):
    if limits is None:
        return default_lo, default_hi
    try:
        lo, hi = (np.asarray(x, dtype=float) for x in limits)
    except (TypeError, ValueError):
        raise InvalidInput("limits must be (lower, upper), each one value per joint [rad]") from None
    if lo.shape != (len(names),) or hi.shape != (len(names),) or np.isnan(lo).any() or np.isnan(hi).any():
        raise InvalidInput(f"limits must be (lower, upper) of shape ({len(names)},) each, for joints {list(names)}")
    return lo, hi


# --------------------------------------------------------------------------------------------- contact split
def _split_backend(name: str | None):
    """The QP backend of the double-support split: ``name``, or DAQP (an exact active-set solver, measured
    2x faster than ProxSuite on these 12-variable QPs; the ``qp`` extra) and else ProxSuite."""
    if name is None:
        try:
            return DaqpBackend()
        except ImportError:
            return ProxSuiteBackend()
    # The direct adapters without make_backend: it lists every backend, importing qpsolvers (1 s) on first use
    if name == "proxsuite":
        return ProxSuiteBackend()
    if name == "daqp_direct":
        return DaqpBackend()
    return make_backend(name)


class _SplitQP:
    """The double-support wrench split (module docstring); variables ``[w_l, w_r]`` (12,), world axes."""

    def __init__(self, rects: list[np.ndarray], effort: np.ndarray, mu: float, backend: str | None):
        self.w2 = 1.0 / effort**2
        m = mu / math.sqrt(2.0)  # inner pyramid of the cone of slope mu
        # Rows of G per foot in sole-axis coefficients: G_f = Cf R^T (force), G_n = Cn R^T (moment).
        self.C = []
        for x0, x1, y0, y1 in rects:
            Cf = np.array(
                [
                    [0, 0, -1],
                    [1, 0, -m],
                    [-1, 0, -m],
                    [0, 1, -m],
                    [0, -1, -m],
                    [0, 0, -x1],
                    [0, 0, x0],
                    [0, 0, -y1],
                    [0, 0, y0],
                ],
                dtype=float,
            )  # normal force >= 0; friction pyramid; CoP x = -n_y/f_z in [x0, x1], y = n_x/f_z in [y0, y1]
            Cn = np.zeros((9, 3))
            Cn[5, 1], Cn[6, 1], Cn[7, 0], Cn[8, 0] = -1.0, 1.0, 1.0, -1.0
            self.C.append((Cf, Cn))
        self.backend = _split_backend(backend)
        self.problem = QPProblem(
            P=np.eye(12), q=np.zeros(12), G=np.zeros((18, 12)), h=np.zeros(18), A=np.zeros((6, 12)), b=np.zeros(6)
        )

    def solve_all(self, tau: np.ndarray, J: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Wrenches (k, 2, 6) of k samples (NaN where no split exists).

        ``tau`` = rnea (k, nv), ``J`` sole Jacobians (k, 2, 6, nv), ``R`` sole rotations (k, 2, 3, 3).
        """
        k = len(tau)
        JT = J.transpose(0, 3, 1, 2)  # (k, nv, 2, 6): generalised force of each sole wrench
        A = JT[:, :6].reshape(k, 6, 12)
        B = JT[:, 6:].reshape(k, -1, 12)  # (k, nj, 12): joint torques of the wrenches
        WB = self.w2[None, :, None] * B
        P = np.einsum("kji,kjl->kil", B, WB)
        P[:, np.arange(12), np.arange(12)] += SPLIT_REGULARISATION
        q = -np.einsum("kji,kj->ki", WB, tau[:, 6:])
        G = np.zeros((k, 18, 12))
        for i, (Cf, Cn) in enumerate(self.C):
            RT = R[:, i].transpose(0, 2, 1)
            G[:, 9 * i : 9 * i + 9, 6 * i : 6 * i + 3] = Cf @ RT
            G[:, 9 * i : 9 * i + 9, 6 * i + 3 : 6 * i + 6] = Cn @ RT
        out = np.full((k, 2, 6), np.nan)
        pb = self.problem
        for s in range(k):
            pb.P, pb.q, pb.G, pb.A, pb.b = P[s], q[s], G[s], A[s], tau[s, :6]
            try:
                out[s] = self.backend.solve(pb).x.reshape(2, 6)
            except SolverFailed:
                pass
        return out


# --------------------------------------------------------------------------------------------- shared samples
@dataclass(frozen=True, eq=False)
class WalkSamples:
    """What the checks read, computed once per walk: Lie-group derivatives, forward kinematics and the inverse
    dynamics of every sample (:func:`walk_samples`). m samples, world frame, SI units, feet in ``FEET`` order.

    Attributes:
        t: (m,) [s]; q: (m, nq) configurations; v, a: (m, nv) velocities and accelerations.
        com: (m, 3) [m]; wrench: (m, 6) total contact wrench: force [N], moment about the CoM [N m].
        tau_id: (m, nv) inverse dynamics without contacts (rnea) [N, N m].
        sole_rotation: (m, 2, 3, 3); sole_position: (m, 2, 3) [m]; sole_jacobian: (m, 2, 6, nv)
            (LOCAL_WORLD_ALIGNED); corner_z: (m, 2, 4) heights of the sole rectangles' corners [m];
            sole_corners: (m, 2, 4, 3) those corners [m].
        pelvis_roll: (m,) [rad]; phases: the support phases; stance: (m, 2) bool, the stance feet;
        stance_label: (m,) those feet's names, e.g. "l_sole+r_sole".
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    a: np.ndarray
    com: np.ndarray
    wrench: np.ndarray
    tau_id: np.ndarray
    sole_rotation: np.ndarray
    sole_position: np.ndarray
    sole_jacobian: np.ndarray
    sole_corners: np.ndarray
    corner_z: np.ndarray
    pelvis_roll: np.ndarray
    phases: list[SupportPhase]
    stance: np.ndarray
    stance_label: np.ndarray


def walk_samples(traj: WalkTrajectory, robot: RobotModel, rects: list[np.ndarray]) -> WalkSamples:
    """The shared kinematics and dynamics of ``traj`` on ``robot`` with sole rectangles ``rects`` (FEET order,
    :func:`sole_rectangle`): one pass of Pinocchio per sample."""
    model = robot.model
    data = model.createData()
    corners = [np.array([[r[i], r[j], 0.0] for i, j in ((0, 2), (1, 2), (1, 3), (0, 3))]) for r in rects]
    fids = [robot.frame_id(f) for f in FEET]
    mass = sum(inertia.mass for inertia in model.inertias)
    gravity = model.gravity.linear.copy()  # [m/s^2] world frame (Pinocchio default: -9.81 z)
    t, q = traj.t, traj.q
    m = len(traj)
    v, a = lie_derivatives(model, q, traj.dt)
    com = np.empty((m, 3))
    wrench = np.empty((m, 6))
    tau_id = np.empty((m, model.nv))
    rot = np.empty((m, 2, 3, 3))
    pos = np.empty((m, 2, 3))
    jac = np.empty((m, 2, 6, model.nv))
    roll = np.empty(m)
    for k in range(m):
        dhg = pin.computeCentroidalMomentumTimeVariation(model, data, q[k], v[k], a[k])
        com[k] = data.com[0]
        wrench[k, :3] = dhg.linear - mass * gravity
        wrench[k, 3:] = dhg.angular
        tau_id[k] = pin.rnea(model, data, q[k], v[k], a[k])
        pin.computeJointJacobians(model, data, q[k])
        for i, fid in enumerate(fids):
            oMf = pin.updateFramePlacement(model, data, fid)
            rot[k, i], pos[k, i] = oMf.rotation, oMf.translation
            jac[k, i] = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
        roll[k] = pin.rpy.matrixToRpy(pin.Quaternion(q[k, 6], q[k, 3], q[k, 4], q[k, 5]).matrix())[0]
    world_corners = np.stack(
        [np.einsum("kij,cj->kci", rot[:, i], corners[i]) + pos[:, i, None, :] for i in range(2)], axis=1
    )  # (m, 2 feet, 4 corners, 3)
    phases = support_phases(traj.phase)
    stance = np.empty((m, 2), dtype=bool)
    for ph in phases:
        stance[ph.start : ph.stop] = [f in ph.stance for f in FEET]
    label = np.array(["+".join(f for f, s in zip(FEET, row) if s) for row in stance])
    return WalkSamples(
        t=t, q=q, v=v, a=a, com=com, wrench=wrench, tau_id=tau_id, sole_rotation=rot, sole_position=pos,
        sole_jacobian=jac, sole_corners=world_corners, corner_z=world_corners[..., 2], pelvis_roll=roll,
        phases=phases, stance=stance, stance_label=label,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------- derived series
def ground_zmp(com: np.ndarray, wrench: np.ndarray) -> np.ndarray:
    """The multibody ZMP on z = 0 (m, 2) [m] of the total contact wrench (m, 6) about the CoM (m, 3) (NaN or
    inf where the vertical force is 0)."""
    fz = wrench[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack(
            [
                com[:, 0] - (wrench[:, 4] + com[:, 2] * wrench[:, 0]) / fz,
                com[:, 1] + (wrench[:, 3] - com[:, 2] * wrench[:, 1]) / fz,
            ],
            axis=1,
        )


def support_margin(zmp: np.ndarray, fz: np.ndarray, stance: np.ndarray, sole_corners: np.ndarray) -> np.ndarray:
    """Signed distance (m,) [m] of the ZMP inside the support polygon (the convex hull of the stance soles'
    corners on the ground); -inf where the vertical contact force ``fz`` is <= 0."""
    margin = np.full(len(zmp), -np.inf)
    for pattern in ((True, False), (False, True), (True, True)):
        rows = np.flatnonzero((stance == pattern).all(axis=1) & (fz > 0))
        if len(rows):
            pts = sole_corners[rows][:, list(pattern)][..., :2].reshape(len(rows), -1, 2)
            margin[rows] = hull_margin(pts, zmp[rows])
    return margin


def contact_runs(stance: np.ndarray) -> list[tuple[int, int, int]]:
    """The contacts (start, stop, foot index): each foot's contiguous runs of stance samples, foot by foot."""
    runs = []
    m = len(stance)
    for i in range(2):
        k = 0
        while k < m:
            if not stance[k, i]:
                k += 1
                continue
            start = k
            while k < m and stance[k, i]:
                k += 1
            runs.append((start, k, i))
    return runs


def stance_slip(s: WalkSamples, runs: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """Per sample and foot, the stance sole's distance [m] and rotation angle [rad] from its pose at the start
    of its contact ``runs``, (m, 2) each (0 for a swing sole)."""
    m = len(s.t)
    slip_p = np.zeros((m, 2))
    slip_r = np.zeros((m, 2))
    pos, rot = s.sole_position, s.sole_rotation
    for start, stop, i in runs:
        R0T = rot[start, i].T
        slip_p[start:stop, i] = np.linalg.norm(pos[start:stop, i] - pos[start, i], axis=1)
        slip_r[start:stop, i] = [_rotation_angle(R0T @ R) for R in rot[start:stop, i]]
    return slip_p, slip_r


def contact_wrenches(
    s: WalkSamples, rects: list[np.ndarray], effort: np.ndarray, mu: float, backend: str | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact wrenches (m, 2, 6) (module docstring; NaN for a swing sole or without a split), the stance sole's
    friction ratio |tangential| / normal in single support (m,) (0 elsewhere, inf for a pulling sole), and
    (m,) whether the double-support split failed."""
    m = len(s.t)
    contact = np.full((m, 2, 6), np.nan)
    friction = np.zeros(m)
    one_foot = s.stance.sum(axis=1) == 1
    for k in np.flatnonzero(one_foot):
        i = int(np.flatnonzero(s.stance[k])[0])
        w = np.linalg.solve(s.sole_jacobian[k, i, :, :6].T, s.tau_id[k, :6])
        contact[k, i] = w
        f_local = s.sole_rotation[k, i].T @ w[:3]
        friction[k] = math.hypot(f_local[0], f_local[1]) / f_local[2] if f_local[2] > 0 else np.inf
    double = np.flatnonzero(~one_foot)
    if len(double):
        split = _SplitQP(rects, effort, mu, backend)
        contact[double] = split.solve_all(s.tau_id[double], s.sole_jacobian[double], s.sole_rotation[double])
    split_failed = ~one_foot & np.isnan(contact).any(axis=(1, 2))
    return contact, friction, split_failed


def joint_torques(s: WalkSamples, contact: np.ndarray, split_failed: np.ndarray) -> np.ndarray:
    """Joint torques (m, nj) [N m]: ``tau = rnea - sum_c J_c^T w_c`` (a swing sole's NaN wrench left out;
    NaN where the split failed)."""
    applied = np.einsum("kcjv,kcj->kv", s.sole_jacobian, np.nan_to_num(contact))
    torque = s.tau_id[:, 6:] - applied[:, 6:]
    torque[split_failed] = np.nan
    return torque


def real_range_bounds(real_range: Mapping[str, tuple[float, float]], names: tuple[str, ...]):
    """(lower, upper) per joint [rad] of ``real_range`` {joint: (lo, hi)} (unbounded for joints it omits)."""
    nj = len(names)
    rlo, rhi = np.full(nj, -np.inf), np.full(nj, np.inf)
    for name, (rl, rh) in real_range.items():
        if name not in names:
            raise UnknownName("joint of real_range", name, names)
        rlo[names.index(name)], rhi[names.index(name)] = float(rl), float(rh)
    return rlo, rhi


# --------------------------------------------------------------------------------------------- the checks
def worst_of(name: str, t, values, limit: float, unit: str, sense: str, where_names=None) -> Check:
    """The check of a series (m,) or (m, n) against ``limit``: its worst value over the samples (and columns,
    named by ``where_names``; NaN ignored), located in time ``t`` (m,) [s] and column."""
    vals = np.asarray(values, dtype=float)
    vals2 = vals.reshape(len(t), -1)
    if sense == "<=":
        flat = np.where(np.isnan(vals2), -np.inf, vals2)
        k, j = np.unravel_index(np.argmax(flat), flat.shape)
        worst = float(flat[k, j])
        ok = worst <= limit
    else:
        flat = np.where(np.isnan(vals2), np.inf, vals2)
        k, j = np.unravel_index(np.argmin(flat), flat.shape)
        worst = float(flat[k, j])
        ok = worst >= limit
    where = where_names[j] if where_names is not None else ""
    return Check(name, bool(ok), worst, float(limit), unit, sense, float(t[k]), where)


def check_joint_limits(t, joints, lower, upper, names, name: str = "joint_limits") -> Check:
    """joint_limits: every joint (m, nj) [rad] within [lower, upper] + ``LIMIT_TOL``; worst = largest excess."""
    return worst_of(name, t, np.maximum(lower - joints, joints - upper), LIMIT_TOL, "rad", "<=", names)


def check_real_range(t, joints, real_range: Mapping[str, tuple[float, float]], names) -> Check:
    """real_range: :func:`check_joint_limits` against the real robot's range {joint: (lo, hi)} [rad]."""
    lower, upper = real_range_bounds(real_range, names)
    return check_joint_limits(t, joints, lower, upper, names, name="real_range")


def check_joint_speed(t, speed_ratio, speed_ratio_max: float, names) -> Check:
    """joint_speed: |qd| / velocity limit (m, nj) <= ``speed_ratio_max`` at every sample."""
    return worst_of("joint_speed", t, speed_ratio, speed_ratio_max, "ratio", "<=", names)


def check_slip_position(t, slip_position, slip_pos: float) -> Check:
    """slip_position: each stance sole within ``slip_pos`` [m] of where its contact started ((m, 2), FEET)."""
    return worst_of("slip_position", t, slip_position, slip_pos, "m", "<=", FEET)


def check_slip_rotation(t, slip_rotation, slip_rot: float) -> Check:
    """slip_rotation: each stance sole within ``slip_rot`` [rad] of its orientation when its contact started."""
    return worst_of("slip_rotation", t, slip_rotation, slip_rot, "rad", "<=", FEET)


def check_clearance(t, corner_z, phases: list[SupportPhase], clearance: float) -> Check:
    """clearance: in every single support the swing sole's lowest corner (``corner_z`` (m, 2, 4) [m]) reaches
    ``clearance`` [m] at some sample; worst = the lowest such peak (passes with +inf without single supports)."""
    single = [ph for ph in phases if len(ph.swing) == 1]
    if not single:
        return Check("clearance", True, math.inf, clearance, "m", ">=", None, "")
    best = []
    for ph in single:
        i = FEET.index(ph.swing[0])
        low = corner_z[ph.start : ph.stop, i].min(axis=1)
        kk = int(np.argmax(low))
        best.append((float(low[kk]), ph.start + kk, ph.swing[0]))
    h, k, foot = min(best)
    return Check("clearance", h >= clearance, h, clearance, "m", ">=", float(t[k]), foot)


def check_touchdown_tilt(t, sole_rotation, runs: list[tuple[int, int, int]], touchdown_tilt: float) -> Check:
    """touchdown_tilt: at the first sample of every contact, the angle between the sole's z and the world's
    (``sole_rotation`` (m, 2, 3, 3)) <= ``touchdown_tilt`` [rad]."""
    tilt, k, i = max((math.acos(min(1.0, sole_rotation[k, i, 2, 2])), k, i) for k, _, i in runs)
    return Check("touchdown_tilt", tilt <= touchdown_tilt, tilt, touchdown_tilt, "rad", "<=", float(t[k]), FEET[i])


def check_touchdown_height(t, corner_z, runs: list[tuple[int, int, int]], touchdown_height: float) -> Check:
    """touchdown_height: at the first sample of every contact, the sole's lowest corner <= ``touchdown_height``
    [m] (the sole lands on the ground, not above it)."""
    h, k, i = max((float(corner_z[k, i].min()), k, i) for k, _, i in runs)
    return Check("touchdown_height", h <= touchdown_height, h, touchdown_height, "m", "<=", float(t[k]), FEET[i])


def check_ground(t, corner_z, ground_tol: float) -> Check:
    """ground: every sole corner (``corner_z`` (m, 2, 4) [m]) at or above -``ground_tol`` at every sample."""
    return worst_of("ground", t, corner_z.min(axis=2), -ground_tol, "m", ">=", FEET)


def check_zmp(t, margin, fz, stance_label, zmp_margin: float) -> Check:
    """zmp: the ZMP's signed distance inside the support polygon (``margin`` (m,) [m], -inf where the vertical
    contact force ``fz`` (m,) [N] is <= 0) >= ``zmp_margin`` at every sample."""
    k = int(np.argmin(margin))
    where = stance_label[k] if fz[k] > 0 else f"{stance_label[k]}: no contact force ({fz[k]:.3g} N)"
    return Check("zmp", bool(margin[k] >= zmp_margin), float(margin[k]), zmp_margin, "m", ">=", float(t[k]), where)


def check_friction(t, friction, stance, stance_label, mu: float) -> Check:
    """friction: the stance sole's |tangential| / normal force (``friction`` (m,)) <= ``mu`` in single support
    (``stance`` (m, 2) bool); passes with 0 without single supports."""
    ss = stance.sum(axis=1) == 1
    if not ss.any():
        return Check("friction", True, 0.0, mu, "ratio", "<=", None, "")
    fr = np.where(ss, friction, -np.inf)
    k = int(np.argmax(fr))
    return Check("friction", bool(fr[k] <= mu), float(fr[k]), mu, "ratio", "<=", float(t[k]), stance_label[k])


def check_contact_split(t, split_failed) -> Check:
    """contact_split: a split of the contact wrench over both soles exists at every double-support sample
    (``split_failed`` (m,) bool); worst = the number of samples without one, located at the first."""
    n_failed = int(split_failed.sum())
    first = float(t[int(np.argmax(split_failed))]) if n_failed else None
    where = "l_sole+r_sole" if n_failed else ""
    return Check("contact_split", n_failed == 0, float(n_failed), 0.0, "samples", "<=", first, where)


def check_torque(t, torque_ratio, torque_ratio_max: float, names) -> Check:
    """torque: |tau| / effort (m, nj) <= ``torque_ratio_max`` at every sample (NaN samples, no split, ignored)."""
    return worst_of("torque", t, torque_ratio, torque_ratio_max, "ratio", "<=", names)


# --------------------------------------------------------------------------------------------- the check
def check_walk(
    traj: WalkTrajectory,
    robot: RobotModel,
    *,
    limits=None,
    real_range: Mapping[str, tuple[float, float]] | None = None,
    zmp_margin: float = 0.0,
    mu: float = 0.5,
    torque_ratio_max: float = 0.7,
    speed_ratio_max: float = 1.0,
    slip_pos: float = 0.5e-3,
    slip_rot: float = math.radians(0.1),
    clearance: float | None = None,
    touchdown_tilt: float = math.radians(1.0),
    touchdown_height: float = 1e-3,
    ground_tol: float = 1e-4,
    sole_size: tuple[float, float] | None = None,
    backend: str | None = None,
) -> WalkReport:
    """Check a written walk against every requirement (module docstring); returns the report, never raises
    for a failed check (call :meth:`WalkReport.raise_if_failed`). Units: m, rad, N, N m, s.

    The kinematics and dynamics are computed once (:func:`walk_samples`, then the series the checks and the
    report share); each requirement is one ``check_*`` function of them.

    Args:
        traj: the walk's samples; robot: its floating-base model (joints, limits, efforts, inertias).
        limits: (lower, upper) per joint [rad] instead of the model's; real_range: {joint: (lo, hi)} [rad].
        zmp_margin: required signed ZMP distance inside the support polygon [m] (may be negative).
        clearance: requested swing clearance [m] (default: ``traj.clearance``, else ``DEFAULT_CLEARANCE``).
        sole_size: (length, width) [m] of the soles instead of the URDF's foot box.
        backend: QP backend name for the double-support split (default: DAQP if installed, else ProxSuite).
    """
    t0 = time.perf_counter()
    traj.check_robot(robot)
    zmp_margin = float(zmp_margin)
    if not math.isfinite(zmp_margin):
        raise InvalidInput(f"zmp_margin = {zmp_margin!r} must be finite [m]")
    mu = _check_positive("mu", mu, allow_zero=False)
    torque_ratio_max = _check_positive("torque_ratio_max", torque_ratio_max)
    speed_ratio_max = _check_positive("speed_ratio_max", speed_ratio_max)
    slip_pos = _check_positive("slip_pos", slip_pos)
    slip_rot = _check_positive("slip_rot", slip_rot)
    touchdown_tilt = _check_positive("touchdown_tilt", touchdown_tilt)
    touchdown_height = _check_positive("touchdown_height", touchdown_height)
    ground_tol = _check_positive("ground_tol", ground_tol)
    if clearance is None:
        clearance = traj.clearance if traj.clearance is not None else DEFAULT_CLEARANCE
    clearance = _check_positive("clearance", clearance)

    model = robot.model
    names = traj.joint_names
    nj = len(names)
    effort = model.effortLimit[6:].copy()
    speed = model.velocityLimit[6:].copy()
    for label, arr in (("effort", effort), ("velocity", speed)):
        bad = [n for n, x in zip(names, arr) if not (math.isfinite(x) and 0 < x < 1e300)]
        if bad:
            raise ModelLoadError(
                f'model "{robot.source}" has no {label} limit for joints {bad}; the walk check needs it'
            )
    lo, hi = _joint_bounds(limits, names, model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    rects = [sole_rectangle(robot, f, sole_size) for f in FEET]

    # ---- computed once, shared by the checks and the report
    s = walk_samples(traj, robot, rects)
    t, joints, stance_label = s.t, s.q[:, 7:], s.stance_label
    fz = s.wrench[:, 2]
    zmp = ground_zmp(s.com, s.wrench)
    margin = support_margin(zmp, fz, s.stance, s.sole_corners)
    contact, friction, split_failed = contact_wrenches(s, rects, effort, mu, backend)
    torque = joint_torques(s, contact, split_failed)
    runs = contact_runs(s.stance)
    slip_p, slip_r = stance_slip(s, runs)
    speed_ratio = np.abs(s.v[:, 6:]) / speed
    ratio = np.abs(torque) / effort

    checks = [check_joint_limits(t, joints, lo, hi, names)]
    if real_range is not None:
        checks.append(check_real_range(t, joints, real_range, names))
    checks += [
        check_joint_speed(t, speed_ratio, speed_ratio_max, names),
        check_slip_position(t, slip_p, slip_pos),
        check_slip_rotation(t, slip_r, slip_rot),
        check_clearance(t, s.corner_z, s.phases, clearance),
        check_touchdown_tilt(t, s.sole_rotation, runs, touchdown_tilt),
        check_touchdown_height(t, s.corner_z, runs, touchdown_height),
        check_ground(t, s.corner_z, ground_tol),
        check_zmp(t, margin, fz, stance_label, zmp_margin),
        check_friction(t, friction, s.stance, stance_label, mu),
        check_contact_split(t, split_failed),
        check_torque(t, ratio, torque_ratio_max, names),
    ]

    valid = ~np.isnan(ratio).any(axis=1)
    rms = np.sqrt(np.mean(ratio[valid] ** 2, axis=0)) if valid.any() else np.full(nj, np.nan)
    peak = np.nanmax(np.where(np.isnan(ratio), -np.inf, ratio), axis=0)
    slips = tuple(
        PhaseSlip(
            ph.kind,
            float(t[ph.start]),
            float(t[ph.stop - 1]),
            float(slip_p[ph.start : ph.stop].max()),
            float(slip_r[ph.start : ph.stop].max()),
        )
        for ph in s.phases
    )
    roll = s.pelvis_roll
    kr = int(np.argmax(np.abs(roll)))
    plan_err = None
    if traj.zmp_plan is not None:
        plan_err = float(np.nanmax(np.linalg.norm(zmp - traj.zmp_plan, axis=1)))
    settings = {
        "zmp_margin": zmp_margin,
        "mu": mu,
        "torque_ratio_max": torque_ratio_max,
        "speed_ratio_max": speed_ratio_max,
        "slip_pos": slip_pos,
        "slip_rot": slip_rot,
        "clearance": clearance,
        "touchdown_tilt": touchdown_tilt,
        "touchdown_height": touchdown_height,
        "ground_tol": ground_tol,
        "sole_rectangles": {f: r.tolist() for f, r in zip(FEET, rects)},
    }
    return WalkReport(
        checks=tuple(checks),
        joint_names=names,
        t=t,
        zmp=zmp,
        com=s.com,
        zmp_margin=margin,
        torque=torque,
        contact_wrench=contact,
        effort=effort,
        peak_torque_ratio=dict(zip(names, peak.tolist())),
        rms_torque_ratio=dict(zip(names, rms.tolist())),
        peak_speed_ratio=dict(zip(names, speed_ratio.max(axis=0).tolist())),
        phase_slip=slips,
        max_pelvis_roll=float(abs(roll[kr])),
        max_pelvis_roll_time=float(t[kr]),
        zmp_plan_error=plan_err,
        elapsed=time.perf_counter() - t0,
        settings=settings,
    )
