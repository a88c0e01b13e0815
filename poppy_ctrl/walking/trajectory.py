"""A whole lower-body walk as written samples, and its CSV file (the format of the walk CSV).

:class:`WalkTrajectory` holds what a walk generator outputs and what every consumer (the independent
checker, pypot replay, plots) reads: the time grid ``t`` (m,) [s], the support ``phase`` per sample
(``"double"``, ``"left"`` = left single support / right foot swinging, ``"right"``), the Pinocchio
free-flyer configurations ``q`` (m, nq) = ``[x, y, z, qx, qy, qz, qw, joints...]`` (world frame: x forward,
y left, z up, ground at z = 0; metres, radians), the joint names in model order and the planned ZMP
(m, 2) [m, world].

CSV columns: ``t, phase, base_x .. base_qw, <joints>, com_x, com_y, com_z, zmp_x, zmp_y, l_sole_x .. r_sole_z``
(one row per sample; CoM and sole centres by forward kinematics when written). Joints are in radians, or in
degrees with ``units="deg"``. The header is followed by a comment line naming the model and the units, e.g.
``# poppy_ctrl: kind=walk model=real units=rad rows=251`` (:mod:`poppy_ctrl.io`): numpy and pandas skip it
(``comments="#"``, ``comment="#"``); the reader takes the units from it and refuses another model's robot or a
file with another number of rows (a truncated file). Files without it read as before.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation
from poppy_ctrl.io import check_row_count, read_text, resolve_meta, split_meta, write_csv
from poppy_ctrl.kinematics.robot import RobotModel

PHASES = ("double", "left", "right")
FEET = ("l_sole", "r_sole")
STANCE = {"double": FEET, "left": ("l_sole",), "right": ("r_sole",)}  # stance soles of each phase
UNITS = ("rad", "deg")
BASE_COLUMNS = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")
COM_COLUMNS = ("com_x", "com_y", "com_z")
ZMP_COLUMNS = ("zmp_x", "zmp_y")
SOLE_COLUMNS = tuple(f"{foot[0]}_sole_{a}" for foot in FEET for a in "xyz")
QUATERNION_TOL = 1e-6  # max |norm - 1| of the pelvis quaternion
TIME_TOL = 1e-6  # relative deviation of a time step from the mean step
LIMIT_TOL = 1e-9  # [rad] slack on the joint limits when reading or writing
FK_TOL = 1e-6  # [m] a file's com/sole columns must match the FK of its configurations to this


@dataclass(frozen=True)
class SupportPhase:
    """Samples ``start .. stop - 1`` (a contiguous run of one phase kind) and their stance soles."""

    kind: str
    start: int
    stop: int
    stance: tuple[str, ...]

    @property
    def swing(self) -> tuple[str, ...]:
        return tuple(f for f in FEET if f not in self.stance)


def support_phases(phase) -> list[SupportPhase]:
    """Split a phase sequence (m,) into contiguous support phases, in time order."""
    out: list[SupportPhase] = []
    start = 0
    for k in range(1, len(phase) + 1):
        if k == len(phase) or phase[k] != phase[start]:
            out.append(SupportPhase(str(phase[start]), start, k, STANCE[str(phase[start])]))
            start = k
    return out


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class WalkTrajectory:
    """The written samples of a walk (see the module docstring); validated and read-only once built.

    Attributes:
        t: sample times (m,) [s], uniform, increasing.
        phase: support phase per sample (m,), each one of ``PHASES``.
        q: floating-base configurations (m, nq), unit pelvis quaternions.
        joint_names: the model's joint names in configuration order (``robot.model.names[2:]``).
        zmp_plan: the generator's planned ZMP (m, 2) [m, world], or ``None``.
        clearance: the swing clearance [m] the generator was asked for, or ``None``.
    """

    t: np.ndarray
    phase: tuple[str, ...]
    q: np.ndarray
    joint_names: tuple[str, ...]
    zmp_plan: np.ndarray | None = None
    clearance: float | None = None

    def __post_init__(self) -> None:
        t = _frozen(self.t)
        q = _frozen(self.q)
        phase = tuple(str(p) for p in self.phase)
        names = tuple(str(n) for n in self.joint_names)
        m = t.shape[0] if t.ndim == 1 else -1
        if m < 3:
            raise InvalidInput(f"a walk needs at least 3 samples on a 1-D time axis; got t of shape {t.shape}")
        if q.ndim != 2 or q.shape != (m, 7 + len(names)):
            raise InvalidInput(
                f"q has shape {q.shape}; expected ({m}, {7 + len(names)}) = (samples, 7 base + {len(names)} joints)"
            )
        if len(phase) != m:
            raise InvalidInput(f"phase has {len(phase)} entries; expected one per sample ({m})")
        bad = [(k, p) for k, p in enumerate(phase) if p not in PHASES]
        if bad:
            raise InvalidInput(f'phase "{bad[0][1]}" at sample {bad[0][0]} is not one of {list(PHASES)}')
        for name, arr in (("t", t), ("q", q)):
            if not np.isfinite(arr).all():
                k = int(np.argwhere(~np.isfinite(arr))[0][0])
                raise InvalidInput(f"{name} at sample {k} contains NaN or inf")
        k = _nonuniform_step(t)
        if k is not None:
            raise InvalidInput(f"t is not uniform and increasing at sample {k} (t = {t[k]!r}, previous {t[k - 1]!r})")
        k = _bad_quaternion(q)
        if k is not None:
            raise InvalidInput(
                f"pelvis quaternion {q[k, 3:7].tolist()} at sample {k} is not a unit quaternion "
                f"(|norm - 1| > {QUATERNION_TOL})"
            )
        zmp = None
        if self.zmp_plan is not None:
            zmp = _frozen(self.zmp_plan)
            if zmp.shape != (m, 2) or not np.isfinite(zmp).all():
                raise InvalidInput(f"zmp_plan must be finite with shape ({m}, 2); got shape {zmp.shape}")
        clearance = None
        if self.clearance is not None:
            clearance = float(self.clearance)
            if not (math.isfinite(clearance) and clearance >= 0.0):
                raise InvalidInput(f"clearance = {self.clearance!r} must be a finite number >= 0 [m]")
        for attr, value in (("t", t), ("q", q), ("phase", phase), ("joint_names", names), ("zmp_plan", zmp)):
            object.__setattr__(self, attr, value)
        object.__setattr__(self, "clearance", clearance)

    # ----------------------------------------------------------------- properties
    def __len__(self) -> int:
        return self.t.shape[0]

    @property
    def dt(self) -> float:
        """The sample period [s]."""
        return float((self.t[-1] - self.t[0]) / (len(self) - 1))

    def phases(self) -> list[SupportPhase]:
        return support_phases(self.phase)

    def check_robot(self, robot: RobotModel) -> None:
        """:class:`InvalidInput` unless ``robot`` is a floating model with exactly these joints in this order."""
        names = tuple(robot.model.names[2:])
        if not robot.floating or robot.model.nq != self.q.shape[1] or names != self.joint_names:
            raise InvalidInput(
                f'the walk has joints {list(self.joint_names)}; model "{robot.source}" '
                f"({'floating' if robot.floating else 'fixed base'}) has {list(names)}: "
                "use the floating-base model the walk was made for"
            )

    # ----------------------------------------------------------------- CSV
    def to_csv(self, path: str | Path, robot: RobotModel, units: str = "rad") -> None:
        """Write the walk CSV atomically (CoM and soles by FK); joints in ``units`` ("rad" or "deg").

        Raises :class:`JointLimitViolation` (nothing written) if a sample leaves the model's joint limits,
        :class:`InvalidInput` for another model, an unknown unit or a walk without a planned ZMP.
        """
        _check_units(units)
        self.check_robot(robot)
        if self.zmp_plan is None:
            raise InvalidInput("the walk has no planned ZMP (zmp_plan = None); the walk CSV needs zmp_x, zmp_y")
        joints = self.q[:, 7:]
        lo, hi = robot.model.lowerPositionLimit[7:], robot.model.upperPositionLimit[7:]
        out = (joints < lo - LIMIT_TOL) | (joints > hi + LIMIT_TOL)
        if out.any():
            k, j = (int(i) for i in np.argwhere(out)[0])
            raise JointLimitViolation(
                f"joint {self.joint_names[j]} = {joints[k, j]:.6g} rad at t = {self.t[k]:.4g} s is outside "
                f"[{lo[j]:.6g}, {hi[j]:.6g}] rad; nothing written"
            )
        com, soles = forward_positions(robot, self.q)
        shown = np.degrees(joints) if units == "deg" else joints
        header = ["t", "phase", *BASE_COLUMNS, *self.joint_names, *COM_COLUMNS, *ZMP_COLUMNS, *SOLE_COLUMNS]
        rows = [
            [float(self.t[k]), self.phase[k], *self.q[k, :7], *shown[k], *com[k], *self.zmp_plan[k], *soles[k]]
            for k in range(len(self))
        ]
        write_csv(path, header, rows, meta={"kind": "walk", "model": robot.model_name, "units": units})

    @classmethod
    def read_csv(cls, path: str | Path, robot: RobotModel, units: str | None = None) -> WalkTrajectory:
        """Read and validate a walk CSV for ``robot`` (the walk's floating-base model); ``units`` default: the
        file's (its metadata line), else "rad".

        Raises :class:`InvalidInput` naming the file, line and column for: a missing or unknown column, a
        non-numeric or non-finite cell, a row of the wrong length, an unknown phase, a non-uniform time axis, a
        non-unit quaternion, a joint outside the model's limits (suggesting the other unit), com/sole columns
        that differ from the forward kinematics of the configuration by more than ``FK_TOL`` (another model's
        file); with a metadata line also for another model than the file's, other ``units`` than the file's and
        a row count other than the file's (a truncated file).
        """
        if units is not None:
            _check_units(units)
        if not isinstance(robot, RobotModel):
            got = type(robot).__name__
            raise InvalidInput(f"robot must be a RobotModel (the walk's floating-base model); got {got}")
        path = Path(path)
        text = read_text(path, "walk file")  # a directory, a device, a missing or non-UTF-8 file: named
        meta, body = split_meta(text, path)
        skip = len(text) > len(body)  # lines are numbered in the file, its metadata line included
        text = body
        if robot.model_name is not None:
            resolve_meta(meta, "model", robot.model_name, "paper", path, "model")
        units = resolve_meta(meta, "units", units, "rad", path, "units")
        _check_units(units)
        names = tuple(robot.model.names[2:])
        if not robot.floating:
            raise InvalidInput(f'model "{robot.source}" is fixed-base; a walk needs the floating-base model')
        numeric = ("t", *BASE_COLUMNS, *names, *COM_COLUMNS, *ZMP_COLUMNS, *SOLE_COLUMNS)
        with io.StringIO(text, newline="") as f:
            reader = csv.reader(f)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise InvalidInput(f'walk file "{path}" is empty; expected a header t,phase,base_x,...') from None
            expected = ("phase", *numeric)
            missing = [c for c in expected if c not in header]
            if missing:
                raise InvalidInput(
                    f'walk file "{path}", line 1: missing column(s) {missing} (joints of the model: {list(names)})'
                )
            unknown = [c for c in header if c not in expected]
            if unknown:
                raise InvalidInput(
                    f'walk file "{path}", line 1: unknown column(s) {unknown}; expected {list(expected)}'
                )
            idx = [header.index(c) for c in numeric]
            iphase = header.index("phase")
            values, phases, lines = [], [], []
            for lineno, row in enumerate(reader, start=2 + skip):
                if not row or all(not c.strip() for c in row):
                    continue
                if len(row) != len(header):
                    raise InvalidInput(f'walk file "{path}", line {lineno}: {len(row)} cells, expected {len(header)}')
                p = row[iphase].strip()
                if p not in PHASES:
                    raise InvalidInput(
                        f'walk file "{path}", line {lineno}, column phase: "{p}" is not one of {list(PHASES)}'
                    )
                vals = []
                for c, i in zip(numeric, idx):
                    cell = row[i].strip()
                    try:
                        v = float(cell)
                    except ValueError:
                        raise InvalidInput(
                            f'walk file "{path}", line {lineno}, column {c}: "{cell}" is not a number'
                        ) from None
                    if not math.isfinite(v):
                        raise InvalidInput(f'walk file "{path}", line {lineno}, column {c}: "{cell}" is not finite')
                    vals.append(v)
                values.append(vals)
                phases.append(p)
                lines.append(lineno)
        check_row_count(meta, len(values), path, "walk file")
        if len(values) < 3:
            raise InvalidInput(f'walk file "{path}" has {len(values)} data rows; a walk needs at least 3')
        data = np.array(values)
        col = {c: k for k, c in enumerate(numeric)}
        where = f'walk file "{path}"'
        t = data[:, col["t"]]
        k = _nonuniform_step(t)
        if k is not None:
            raise InvalidInput(
                f"{where}, line {lines[k]}, column t: {t[k]!r} breaks the uniform increasing time axis "
                f"(previous {t[k - 1]!r}, relative tolerance {TIME_TOL})"
            )
        q = data[:, [col[c] for c in (*BASE_COLUMNS, *names)]]
        k = _bad_quaternion(q)
        if k is not None:
            norm = float(np.linalg.norm(q[k, 3:7]))
            raise InvalidInput(
                f"{where}, line {lines[k]}, columns base_qx..base_qw: quaternion norm {norm!r} is not 1 "
                f"(tolerance {QUATERNION_TOL})"
            )
        if units == "deg":
            q[:, 7:] = np.radians(q[:, 7:])
        lo, hi = robot.model.lowerPositionLimit[7:], robot.model.upperPositionLimit[7:]
        out = (q[:, 7:] < lo - LIMIT_TOL) | (q[:, 7:] > hi + LIMIT_TOL)
        if out.any():
            k, j = (int(i) for i in np.argwhere(out)[0])
            other = "deg" if units == "rad" else "rad"
            raise InvalidInput(
                f"{where}, line {lines[k]}, column {names[j]}: {data[k, col[names[j]]]!r} {units} is outside the "
                f"joint limits [{lo[j]:.6g}, {hi[j]:.6g}] rad; is the file in {other}? (units={other})"
            )
        com, soles = forward_positions(robot, q)
        for cols, fk in ((COM_COLUMNS, com), (SOLE_COLUMNS, soles)):
            err = np.abs(data[:, [col[c] for c in cols]] - fk)
            if err.max() > FK_TOL:
                k, j = (int(i) for i in np.unravel_index(np.argmax(err), err.shape))
                raise InvalidInput(
                    f"{where}, line {lines[k]}, column {cols[j]}: differs from the forward kinematics of the "
                    f"configuration by {err[k, j]:.3g} m (> {FK_TOL} m); was it written for another model?"
                )
        zmp = data[:, [col[c] for c in ZMP_COLUMNS]]
        return cls(t=t, phase=tuple(phases), q=q, joint_names=names, zmp_plan=zmp)


def forward_positions(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CoM (m, 3) and sole centres (m, 6) = ``[l_x, l_y, l_z, r_x, r_y, r_z]`` [m, world] of configurations (m, nq)."""
    model, data = robot.model, robot.data
    fids = [robot.frame_id(f) for f in FEET]
    com = np.empty((len(q), 3))
    soles = np.empty((len(q), 6))
    for k, qk in enumerate(q):
        com[k] = pin.centerOfMass(model, data, qk)  # also runs the forward kinematics
        for i, fid in enumerate(fids):
            soles[k, 3 * i : 3 * i + 3] = pin.updateFramePlacement(model, data, fid).translation
    return com, soles


def _check_units(units: str) -> None:
    if units not in UNITS:
        raise InvalidInput(f'units "{units}" is not one of {list(UNITS)}')


def _nonuniform_step(t: np.ndarray) -> int | None:
    """Index of the first sample whose step differs from the mean step (or a non-increasing axis), else None."""
    steps = np.diff(t)
    mean = (t[-1] - t[0]) / (len(t) - 1)
    if not mean > 0.0:
        return 1
    bad = np.abs(steps - mean) > TIME_TOL * mean
    return int(np.argmax(bad)) + 1 if bad.any() else None


def _bad_quaternion(q: np.ndarray) -> int | None:
    err = np.abs(np.linalg.norm(q[:, 3:7], axis=1) - 1.0)
    return int(np.argmax(err > QUATERNION_TOL)) if (err > QUATERNION_TOL).any() else None
