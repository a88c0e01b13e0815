"""Every trajectory file the project writes, read into one :class:`Trajectory` (recognised by its columns).

Kinds and the columns that identify them (see ``read_trajectory``):

- ``walk``: ``t, phase, base_x .. base_qw``, one column per joint of the floating lumped model, optionally
  ``com_*``, ``zmp_x, zmp_y``, ``l_sole_*``, ``r_sole_*`` (world frame, metres; ground z = 0).
- ``sim``: a walk CSV's columns plus ``l_force_*``, ``r_force_*`` (contact force on each sole [N, world]) and
  ``fallen`` (0/1), as ``poppy-ctrl simulate`` writes it; its ``zmp_x, zmp_y`` are the measured CoP, empty
  when no sole touches the floor. Its ``t`` is 0 at the walk's first row.
- ``swing``: ``t, foot_x, foot_y, foot_z`` + the five joints of one leg (pelvis fixed; sole in the pelvis
  frame). The pelvis is drawn lifted so that the first sole position is on the ground (z = 0); the other leg
  holds the mirror image of the swing leg's first pose.
- ``ik``: ``x, y, z, <chain joints>, converged, error_m, iterations`` (one frame per target, pelvis at the
  origin).
- ``ik_paths``: ``method, iteration, target_x, target_y, target_z, x, y, z, <chain joints>`` (written by
  :func:`write_ik_paths`; metres in the pelvis frame, radians): the tip after each iteration per method.
- ``figure2``: ``start, run, iteration, X_cm, Y_cm, Z_cm`` (experiments/table4.py's ``figure2_paths.csv``,
  the paper's frame in cm, left leg).

Angles are radians unless ``units="deg"``; joint values outside the model's limits are refused with a
message suggesting the other unit. The sole columns of a walk or sim file must agree with the chosen model's
FK (``SOLE_FK_TOL``): a file made for the other model is refused with a hint at ``--model``.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.io import check_row_count, read_text, resolve_meta, split_meta, write_csv
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.urdf_gen import MODELS

UNITS = ("rad", "deg")
LIMIT_SLACK = 1e-6  # [rad] rounding allowed on joint values read from a file
MEASURED_LIMIT_SLACK = 0.035  # [rad] (2 deg) a simulated joint may pass its limit by this: MuJoCo's joint limits are
# soft, as a servo's mechanical stop is not exact, and a fall presses a knee on its stop (a goal never passes it)
IK_FRAME_TIME = 1.0  # [s] an ik CSV is shown one target per second
PATH_FRAME_TIME = 0.05  # [s] per displayed iterate of an ik_paths file
WALK_BASE = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")
FORCES = ("l_force_x", "l_force_y", "l_force_z", "r_force_x", "r_force_y", "r_force_z")
# [m] a file's sole columns vs the model's FK of its joints. Measured: a walk agrees to 0; a MuJoCo run's sole
# sites to <= 2 mm (also once fallen); the same rows under the other model's FK are >= 28 mm off.
SOLE_FK_TOL = 0.01
KINDS: dict[str, tuple[str, ...]] = {  # kind -> the columns that identify it; the first match wins
    "sim": ("t", "phase", *WALK_BASE, *FORCES, "fallen"),
    "walk": ("t", "phase", *WALK_BASE),
    "swing": ("t", "foot_x", "foot_y", "foot_z"),
    "ik": ("x", "y", "z", "converged", "error_m", "iterations"),
    "ik_paths": ("method", "iteration", "target_x", "target_y", "target_z", "x", "y", "z"),
    "figure2": ("start", "run", "iteration", "X_cm", "Y_cm", "Z_cm"),
}
PHASES = ("double", "left", "right")


@dataclass
class Trajectory:
    """A trajectory in the world frame (x forward, y left, z up, metres), ready to be drawn.

    Attributes:
        kind: one of :data:`KINDS`.
        robot: the model whose configurations ``q`` are.
        t: frame times [s], shape (F,), increasing.
        q: full Pinocchio configurations, shape (F, nq).
        root: world placement of the model's root (4x4) for a fixed-base model (identity if floating).
        com: centre of mass [m, world], shape (F, 3), or None.
        zmp: planned ZMP [m, world, ground], shape (F, 2), or None.
        cop: measured centre of pressure [m, world, ground], shape (F, 2), NaN where nothing touches (sim).
        fallen: whether the simulated robot has fallen, shape (F,) bool (sim), else None.
        forces: contact force on each sole [N, world], shape (F, 2, 3) (left, right) (sim), else None.
        soles: sole-centre positions per sole frame name [m, world], each (F, 3).
        phase: support phase per frame ("double", "left", "right") or None.
        targets: IK targets [m, world], shape (K, 3), or None; ``target_ok`` (K,) whether each was reached.
        paths: tip path per IK method label [m, world], each (N, 3).
        ground: whether a ground plane (z = 0) belongs to the scene.
        source: where it came from (a path or a description).
    """

    kind: str
    robot: RobotModel
    t: np.ndarray
    q: np.ndarray
    root: np.ndarray = field(default_factory=lambda: np.eye(4))
    com: np.ndarray | None = None
    zmp: np.ndarray | None = None
    cop: np.ndarray | None = None
    fallen: np.ndarray | None = None
    forces: np.ndarray | None = None
    soles: dict[str, np.ndarray] = field(default_factory=dict)
    phase: list[str] | None = None
    targets: np.ndarray | None = None
    target_ok: np.ndarray | None = None
    paths: dict[str, np.ndarray] = field(default_factory=dict)
    ground: bool = True
    source: str = ""

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0

    @property
    def fall_time(self) -> float | None:
        """Time [s] of the first fallen row of a sim file, None if it stayed up (or is not a sim file)."""
        if self.fallen is None or not self.fallen.any():
            return None
        return float(self.t[int(np.argmax(self.fallen))])


# ------------------------------------------------------------------------------------------------ models
def default_robot(variant: str, floating: bool, model: str = "paper") -> RobotModel:
    """The project's generated model ``variant`` of ``model`` ("paper" or "real")."""
    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    return RobotModel.default(variant, floating=floating, model=model)


def sole_frames(robot: RobotModel) -> list[str]:
    """Names of the model's sole frames (``*_sole``), left first."""
    return sorted((f.name for f in robot.model.frames if f.name.endswith("_sole")), key=lambda n: n != "l_sole")


def _joint_q_index(robot: RobotModel) -> dict[str, int]:
    """1-DOF joint name -> its index in q."""
    m = robot.model
    return {m.names[j]: m.joints[j].idx_q for j in range(1, m.njoints) if m.joints[j].nq == 1}


def _check_limits(
    robot: RobotModel, names: Sequence[str], values: np.ndarray, units: str, path: str, slack: float = LIMIT_SLACK
) -> None:
    """Refuse joint values more than ``slack`` [rad] outside the limits, naming the first and suggesting the other
    unit."""
    idx = _joint_q_index(robot)
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    for k, name in enumerate(names):
        i = idx[name]
        bad = np.flatnonzero((values[:, k] < lo[i] - slack) | (values[:, k] > hi[i] + slack))
        if bad.size:
            other = "deg" if units == "rad" else "rad"
            v = values[bad[0], k]
            shown = math.degrees(v) if units == "deg" else v
            raise InvalidInput(
                f"{path}: joint {name} = {shown:.6g} {units} (data row {bad[0] + 1}) is outside its limits "
                f"[{_show(lo[i], units)}, {_show(hi[i], units)}] {units}; if the file is in {other}, "
                f"read it with --units {other}"
            )


def _show(v: float, units: str) -> str:
    return f"{math.degrees(v):.6g}" if units == "deg" else f"{v:.6g}"


# ------------------------------------------------------------------------------------------------ CSV input
def _read_table(path: Path) -> tuple[dict[str, str], list[str], list[list[str]], int]:
    """The file's metadata ({} without its line), header, data rows and the file line of the first data row."""
    text = read_text(path, "trajectory file")  # a directory, a device, a missing or non-UTF-8 file: named
    meta, body = split_meta(text, path)
    first = 2 + int(len(body) < len(text))  # lines are numbered in the file, its metadata line included
    try:
        lines = [(k, r) for k, r in enumerate(csv.reader(io.StringIO(body, newline="")), start=first - 1)]
    except csv.Error as e:
        raise InvalidInput(f'trajectory file "{path}" cannot be read as CSV: {e}') from None
    lines = [(k, r) for k, r in lines if r and any(c.strip() for c in r)]
    if not lines:
        raise InvalidInput(f'trajectory file "{path}" is empty; expected a CSV header')
    header = [h.strip() for h in lines[0][1]]
    if len(lines) < 2:
        raise InvalidInput(f'trajectory file "{path}" has a header but no data rows')
    for k, r in lines[1:]:
        if len(r) != len(header):
            raise InvalidInput(f'trajectory file "{path}", line {k}: {len(r)} cells, expected {len(header)}')
    check_row_count(meta, len(lines) - 1, path, "trajectory file")
    return meta, header, [r for _, r in lines[1:]], first


def detect_kind(header: Sequence[str], path: str = "<file>") -> str:
    """The trajectory kind whose identifying columns are all in ``header``, else :class:`InvalidInput`."""
    have = set(header)
    for kind, cols in KINDS.items():
        if set(cols) <= have:
            return kind
    # Name what is missing for the kind the file resembles most.
    best = max(KINDS, key=lambda k: len(set(KINDS[k]) & have))
    missing = [c for c in KINDS[best] if c not in have]
    known = "; ".join(f"{k}: {','.join(c)}" for k, c in KINDS.items())
    raise InvalidInput(
        f"{path}: not a trajectory the viewer reads; closest is a {best} file, which lacks the column(s) "
        f"{','.join(missing)} (identifying columns: {known})"
    )


class _Columns:
    """Numeric access to named columns of a CSV, with messages naming the file, line and column."""

    def __init__(self, path: str, header: list[str], rows: list[list[str]], first: int = 2):
        self.path, self.header, self.rows = path, header, rows
        self.first = first  # the file line of rows[0]

    def require(self, names: Sequence[str], what: str) -> None:
        missing = [n for n in names if n not in self.header]
        if missing:
            raise InvalidInput(f"{self.path}: {what} lacks the column(s) {','.join(missing)}")

    def text(self, name: str) -> list[str]:
        i = self.header.index(name)
        return [r[i].strip() if i < len(r) else "" for r in self.rows]

    def numbers(self, names: Sequence[str], empty_nan: bool = False) -> np.ndarray:
        """The columns as floats; with ``empty_nan`` an empty cell is NaN (else refused)."""
        out = np.empty((len(self.rows), len(names)))
        for k, name in enumerate(names):
            for r, cell in enumerate(self.text(name)):
                if empty_nan and cell == "":
                    out[r, k] = np.nan
                    continue
                try:
                    v = float(cell)
                except ValueError:
                    where = f"{self.path}: line {r + self.first}, column {name}"
                    raise InvalidInput(f'{where}: "{cell}" is not a number') from None
                if not math.isfinite(v):
                    raise InvalidInput(f'{self.path}: line {r + self.first}, column {name}: "{cell}" is not finite')
                out[r, k] = v
        return out

    def times(self) -> np.ndarray:
        t = self.numbers(["t"])[:, 0]
        if len(t) > 1 and not np.all(np.diff(t) > 0):
            r = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1 + self.first
            raise InvalidInput(f"{self.path}: line {r}, column t: times must increase")
        return t


def read_trajectory(path: str | Path, units: str | None = None, model: str | None = None) -> Trajectory:
    """Read any trajectory file the project writes (kind recognised by its columns); see the module doc.

    ``units`` and ``model`` default to the file's own (its metadata line, :mod:`poppy_ctrl.io`), else "rad"
    and "paper"; a value other than the file's is refused naming the file's.
    """
    if units is not None and units not in UNITS:
        raise UnknownName("units", units, UNITS)
    if model is not None and model not in MODELS:
        raise UnknownName("model", model, MODELS)
    if not isinstance(path, str | Path):
        raise InvalidInput(f"path must be a file path (str or pathlib.Path); got {type(path).__name__}")
    path = Path(path)
    meta, header, rows, first = _read_table(path)
    units = resolve_meta(meta, "units", units, "rad", path, "units")
    model = resolve_meta(meta, "model", model, "paper", path, "model")
    if units not in UNITS or model not in MODELS:
        raise InvalidInput(f'"{path}": its metadata names units {units}, model {model}; expected {UNITS}, {MODELS}')
    kind = detect_kind(header, str(path))
    cols = _Columns(str(path), header, rows, first)
    reader = {"sim": _sim, "walk": _walk, "swing": _swing, "ik": _ik, "ik_paths": _ik_paths, "figure2": _figure2}[kind]
    traj = reader(cols, units, model)
    traj.source = str(path)
    return traj


def _angles(cols: _Columns, robot: RobotModel, names: list[str], units: str, slack: float = LIMIT_SLACK) -> np.ndarray:
    vals = cols.numbers(names)
    rad = np.radians(vals) if units == "deg" else vals
    _check_limits(robot, names, rad, units, cols.path, slack)
    return rad


def _walk(cols: _Columns, units: str, model: str, kind: str = "walk") -> Trajectory:
    robot = default_robot("lumped", True, model)
    joints = [n for n in robot.joint_names if robot.model.joints[robot.model.getJointId(n)].nq == 1]
    cols.require(joints, f"a {kind} CSV of the {model} lumped model (joints {','.join(joints)})")
    t = cols.times()
    phase = cols.text("phase")
    bad = [(i, p) for i, p in enumerate(phase) if p not in PHASES]
    if bad:
        line = bad[0][0] + cols.first
        raise InvalidInput(f'{cols.path}: line {line}, column phase: "{bad[0][1]}" is not one of {PHASES}')
    base = cols.numbers(WALK_BASE)
    norms = np.linalg.norm(base[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        r = int(np.argmax(np.abs(norms - 1.0)))
        line = r + cols.first
        raise InvalidInput(f"{cols.path}: line {line}: base quaternion has norm {norms[r]:.6g}; it must be a unit one")
    q = np.tile(robot.neutral(), (len(t), 1))
    q[:, :3] = base[:, :3]
    q[:, 3:7] = base[:, 3:] / norms[:, None]
    idx = _joint_q_index(robot)
    slack = MEASURED_LIMIT_SLACK if kind == "sim" else LIMIT_SLACK  # a simulation's present positions
    q[:, [idx[n] for n in joints]] = _angles(cols, robot, joints, units, slack)
    traj = Trajectory(kind, robot, t, q, phase=phase)
    if {"com_x", "com_y", "com_z"} <= set(cols.header):
        traj.com = cols.numbers(["com_x", "com_y", "com_z"])
    if {"zmp_x", "zmp_y"} <= set(cols.header):
        if kind == "sim":  # the measured CoP: empty while no sole touches the floor
            traj.cop = cols.numbers(["zmp_x", "zmp_y"], empty_nan=True)
            traj.cop[np.isnan(traj.cop).any(axis=1)] = np.nan
        else:
            traj.zmp = cols.numbers(["zmp_x", "zmp_y"])
    for frame in sole_frames(robot):
        names = [f"{frame}_{a}" for a in "xyz"]
        if set(names) <= set(cols.header):
            traj.soles[frame] = cols.numbers(names)
    _check_soles(traj, cols.path, model)
    _complete(traj)
    return traj


def _sim(cols: _Columns, units: str, model: str) -> Trajectory:
    """A ``poppy-ctrl simulate`` CSV: the simulated walk plus sole forces and the fallen flag."""
    traj = _walk(cols, units, model, kind="sim")
    flags = cols.text("fallen")
    bad = [(i, f) for i, f in enumerate(flags) if f not in ("0", "1")]
    if bad:
        raise InvalidInput(f'{cols.path}: line {bad[0][0] + cols.first}, column fallen: "{bad[0][1]}" is not 0 or 1')
    traj.fallen = np.array([f == "1" for f in flags])
    traj.forces = cols.numbers(FORCES).reshape(-1, 2, 3)
    return traj


def _check_soles(traj: Trajectory, path: str, model: str) -> None:
    """Refuse a file whose sole columns are not the FK of its joints on ``model`` (made for the other model)."""
    robot, m = traj.robot, traj.robot.model
    d = m.createData()
    fids = {f: robot.frame_id(f) for f in traj.soles}
    worst, row, frame = 0.0, 0, ""
    for k, q in enumerate(traj.q):
        pin.forwardKinematics(m, d, q)
        for f, fid in fids.items():
            err = float(np.abs(pin.updateFramePlacement(m, d, fid).translation - traj.soles[f][k]).max())
            if err > worst:
                worst, row, frame = err, k, f
    if worst > SOLE_FK_TOL:
        others = [x for x in MODELS if x != model]
        raise InvalidInput(
            f"{path}: column {frame}_* (line {row + 2}) is {worst * 1e3:.1f} mm from the {model} model's forward "
            f"kinematics of the file's joints (allowed {SOLE_FK_TOL * 1e3:g} mm); was it made for another model "
            f"(--model {' or '.join(others)})?"
        )


def _leg_joints(robot: RobotModel, header: Sequence[str]) -> list[str]:
    return [h for h in header if h in _joint_q_index(robot)]


def mirror_configuration(robot: RobotModel, q: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    """The mirror image (through the pelvis x-z plane) of the joints ``names`` at ``q`` (full configuration).

    Returns the other leg's joint values (``l_`` <-> ``r_``). Each sign comes from the joint axes: a rotation
    by theta about axis a mirrors to a rotation by -theta about M a (M = diag(1, -1, 1)).
    """
    m, d = robot.model, robot.model.createData()
    pin.computeJointJacobians(m, d, robot.neutral())
    idx = _joint_q_index(robot)
    out = {}
    for name in names:
        other = ("r_" + name[2:]) if name.startswith("l_") else ("l_" + name[2:]) if name.startswith("r_") else None
        if other is None or other not in idx:
            continue
        a = d.J[3:, m.joints[m.getJointId(name)].idx_v]
        b = d.J[3:, m.joints[m.getJointId(other)].idx_v]
        s = -float(np.sign(np.dot(b, a * np.array([1.0, -1.0, 1.0])))) or 1.0
        out[other] = s * float(q[idx[name]])
    return out


def _swing(cols: _Columns, units: str, model: str) -> Trajectory:
    robot = default_robot("legs", False, model)
    joints = _leg_joints(robot, cols.header)
    if not joints:
        legs = sorted(_joint_q_index(robot))
        raise InvalidInput(f"{cols.path}: a swing CSV lacks the joint columns of one leg (any of {legs})")
    t = cols.times()
    idx = _joint_q_index(robot)
    q = np.tile(robot.neutral(), (len(t), 1))
    q[:, [idx[n] for n in joints]] = _angles(cols, robot, joints, units)
    for other, v in mirror_configuration(robot, q[0], joints).items():  # the stance leg: a mirror pose
        if other not in joints:
            lo, hi = robot.model.lowerPositionLimit[idx[other]], robot.model.upperPositionLimit[idx[other]]
            q[:, idx[other]] = min(max(v, lo), hi)
    foot = cols.numbers(["foot_x", "foot_y", "foot_z"])
    root = np.eye(4)
    root[2, 3] = -foot[0, 2]  # the first sole position is on the ground
    traj = Trajectory("swing", robot, t, q, root=root)
    _complete(traj)
    return traj


def _ik(cols: _Columns, units: str, model: str) -> Trajectory:
    robot = default_robot("legs", False, model)
    joints = _leg_joints(robot, cols.header)
    if not joints:
        raise InvalidInput(f"{cols.path}: an ik CSV lacks joint columns of the legs model")
    idx = _joint_q_index(robot)
    ang = _angles(cols, robot, joints, units)
    q = np.tile(robot.neutral(), (len(ang), 1))
    q[:, [idx[n] for n in joints]] = ang
    traj = Trajectory("ik", robot, np.arange(len(ang)) * IK_FRAME_TIME, q, ground=False)
    traj.targets = cols.numbers(["x", "y", "z"])
    traj.target_ok = cols.numbers(["converged"])[:, 0] > 0.5
    _complete(traj)
    return traj


def _ik_paths(cols: _Columns, units: str, model: str) -> Trajectory:
    robot = default_robot("legs", False, model)
    joints = _leg_joints(robot, cols.header)
    methods = cols.text("method")
    tips = cols.numbers(["x", "y", "z"])
    targets = cols.numbers(["target_x", "target_y", "target_z"])
    order = list(dict.fromkeys(methods))
    paths = {m: tips[[i for i, x in enumerate(methods) if x == m]] for m in order}
    q = np.tile(robot.neutral(), (len(methods), 1))
    if joints:
        q[:, [_joint_q_index(robot)[n] for n in joints]] = _angles(cols, robot, joints, units)
    return paths_trajectory(robot, paths, np.unique(targets, axis=0), q_paths={m: q[[i for i, x in enumerate(
        methods) if x == m]] for m in order} if joints else None)  # fmt: skip


def _figure2(cols: _Columns, units: str, model: str) -> Trajectory:
    from poppy_ctrl.kinematics.frames import paper_to_pelvis

    robot = default_robot("legs", False, model)
    labels = [f"{r} ({s})" for r, s in zip(cols.text("run"), cols.text("start"))]
    tips = paper_to_pelvis(cols.numbers(["X_cm", "Y_cm", "Z_cm"]))
    order = list(dict.fromkeys(labels))
    paths = {m: tips[[i for i, x in enumerate(labels) if x == m]] for m in order}
    traj = paths_trajectory(robot, paths, None)
    traj.kind = "figure2"
    return traj


def paths_trajectory(
    robot: RobotModel,
    paths: dict[str, np.ndarray],
    targets: np.ndarray | None,
    q_paths: dict[str, np.ndarray] | None = None,
    max_frames_per_path: int = 60,
) -> Trajectory:
    """IK tip paths per method [m, pelvis frame]; the robot steps through each method's iterates in turn.

    ``q_paths`` (full configurations per method, same lengths as ``paths``) is subsampled to at most
    ``max_frames_per_path`` frames per method (first and last kept); without it the robot stays at zero.
    """
    frames = []
    if q_paths:
        for m in paths:
            qp = q_paths[m]
            keep = np.unique(np.linspace(0, len(qp) - 1, min(len(qp), max_frames_per_path)).round().astype(int))
            frames.append(qp[keep])
    q = np.vstack(frames) if frames else robot.neutral()[None, :]
    traj = Trajectory("ik_paths", robot, np.arange(len(q)) * PATH_FRAME_TIME, q, ground=False)
    traj.paths = {m: np.asarray(p, dtype=float) for m, p in paths.items()}
    if targets is not None:
        traj.targets = np.atleast_2d(np.asarray(targets, dtype=float))
        traj.target_ok = np.ones(len(traj.targets), dtype=bool)
    _complete(traj)
    return traj


def write_ik_paths(path: str | Path, results: dict[str, object]) -> None:
    """Write IK iterate paths as an ``ik_paths`` CSV: one row per (method, iteration), see the module doc.

    ``results`` maps a method label to an :class:`~poppy_ctrl.ik.IKResult` (``tip_path``, ``q_path``,
    ``target``, ``joint_names``); all must share the joint names.
    """
    names = None
    rows = []
    for label, r in results.items():
        if names is None:
            names = list(r.joint_names)
        elif list(r.joint_names) != names:
            raise InvalidInput(f'method "{label}" has joints {list(r.joint_names)}; expected {names}')
        for i, (tip, q) in enumerate(zip(r.tip_path, r.q_path)):
            rows.append([label, i, *map(float, r.target), *map(float, tip), *map(float, q)])
    write_csv(path, [*KINDS["ik_paths"], *(names or [])], rows)


def _complete(traj: Trajectory) -> None:
    """Fill the CoM and the sole paths from the model's FK where the file did not give them (world frame)."""
    robot, m = traj.robot, traj.robot.model
    d = m.createData()
    R, p = traj.root[:3, :3], traj.root[:3, 3]
    fids = {f: robot.frame_id(f) for f in sole_frames(robot) if f not in traj.soles}
    com = np.empty((len(traj.q), 3))
    soles = {f: np.empty((len(traj.q), 3)) for f in fids}
    for k, q in enumerate(traj.q):
        com[k] = R @ pin.centerOfMass(m, d, q) + p  # also runs the forward kinematics
        for f, fid in fids.items():
            soles[f][k] = R @ pin.updateFramePlacement(m, d, fid).translation + p
    if traj.com is None:
        traj.com = com
    traj.soles.update(soles)


def swing_trajectory(trajectory, rate: float = 100.0, model: str = "paper") -> Trajectory:
    """A planned swing (a :class:`~poppy_ctrl.trajopt.trajectory.JointTrajectory`) as the viewer reads its CSV.

    Sampled at ``rate`` [Hz] exactly as ``to_csv`` writes it, then read by the swing CSV reader.
    """
    s = trajectory.sample(rate)
    header = ["t", "foot_x", "foot_y", "foot_z", *trajectory.joint_names]
    rows = [[repr(float(v)) for v in (t, *trajectory.chain.fk(q), *q)] for t, q in zip(s.t, s.q)]
    traj = _swing(_Columns("<swing trajectory>", header, rows), "rad", model)
    traj.source = "planned swing"
    return traj
