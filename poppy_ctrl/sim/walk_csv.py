"""A minimal reader/writer of the walk trajectory CSV (the format of the project's walks).

Columns: ``t, phase, base_x, base_y, base_z, base_qx, base_qy, base_qz, base_qw, <joints...>, com_x, com_y,
com_z, zmp_x, zmp_y, l_sole_x, l_sole_y, l_sole_z, r_sole_x, r_sole_y, r_sole_z``; one row per control tick;
metres, seconds, a unit quaternion (x, y, z, w), joints in radians (``units="deg"``: degrees). Joint columns are
the ones between ``base_qw`` and ``com_x``. Extra columns after the last sole column are allowed.

NOTE: the walk CSV reader of :mod:`poppy_ctrl.walking` is being written in parallel; until it is on main the
simulator reads walks with this module (same format, same checks).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation, UnknownName
from poppy_ctrl.io import write_csv

BASE_COLUMNS = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")
COM_COLUMNS = ("com_x", "com_y", "com_z")
ZMP_COLUMNS = ("zmp_x", "zmp_y")
SOLE_COLUMNS = ("l_sole_x", "l_sole_y", "l_sole_z", "r_sole_x", "r_sole_y", "r_sole_z")
PHASES = ("double", "left", "right")
UNITS = ("rad", "deg")
QUAT_NORM_TOL = 1e-6  # |q| - 1 allowed in a file (12 significant digits are written)
LIMIT_TOL = 1e-9  # [rad] rounding allowed on a joint limit


@dataclass
class WalkTrajectory:
    """A walk: N ticks. Shapes: t (N,), base (N, 7) pinocchio order [x, y, z, qx, qy, qz, qw], q (N, n_joints)
    [rad], com (N, 3), zmp (N, 2), soles (N, 2, 3) (left, right) [m, world]."""

    t: np.ndarray
    phase: list[str]
    base: np.ndarray
    joint_names: list[str]
    q: np.ndarray
    com: np.ndarray
    zmp: np.ndarray
    soles: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def _number(path: Path, lineno: int, column: str, cell: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        raise InvalidInput(f'{path}: line {lineno}, column {column}: "{cell}" is not a number') from None
    if not math.isfinite(v):
        raise InvalidInput(f'{path}: line {lineno}, column {column}: "{cell}" is not finite (NaN/inf)')
    return v


def read_walk_csv(
    path: str | Path, units: str = "rad", limits: Mapping[str, tuple[float, float]] | None = None
) -> WalkTrajectory:
    """Read and check a walk CSV. ``limits`` (joint -> (lower, upper) [rad]) refuses out-of-limit angles.

    Raises :class:`InvalidInput` naming the bad file, line, column or value.
    """
    if units not in UNITS:
        raise UnknownName("units", units, UNITS)
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f'walk file "{path}" does not exist')
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as e:
        raise InvalidInput(f'walk file "{path}" cannot be read: {e}') from e
    if not rows:
        raise InvalidInput(f'walk file "{path}" is empty')
    header = [h.strip() for h in rows[0]]
    required = ("t", "phase", *BASE_COLUMNS, *COM_COLUMNS, *ZMP_COLUMNS, *SOLE_COLUMNS)
    missing = [c for c in required if c not in header]
    if missing:
        raise InvalidInput(f'"{path}" is not a walk CSV: columns {missing} are missing')
    joints = header[header.index("base_qw") + 1 : header.index("com_x")]
    if not joints:
        raise InvalidInput(f'"{path}" has no joint columns between base_qw and com_x')
    numeric = ["t", *BASE_COLUMNS, *joints, *COM_COLUMNS, *ZMP_COLUMNS, *SOLE_COLUMNS]
    idx = [header.index(c) for c in numeric]
    i_phase = header.index("phase")
    values, phases = [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        cells = [row[i].strip() if i < len(row) else "" for i in idx]
        values.append([_number(path, lineno, c, cell) for c, cell in zip(numeric, cells)])
        phase = row[i_phase].strip() if i_phase < len(row) else ""
        if phase not in PHASES:
            raise InvalidInput(f'{path}: line {lineno}: phase "{phase}" is not one of {list(PHASES)}')
        phases.append(phase)
    if not values:
        raise InvalidInput(f'walk file "{path}" has a header but no data rows')
    a = np.array(values)
    t = a[:, 0]
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        bad = int(np.argmax(np.diff(t) <= 0)) + 3 if t[0] >= 0 else 2
        raise InvalidInput(f"{path}: line {bad}: t must start at >= 0 s and increase strictly")
    base = a[:, 1:8]
    norm_err = np.abs(np.linalg.norm(base[:, 3:], axis=1) - 1.0)
    if np.any(norm_err > QUAT_NORM_TOL):
        line = int(np.argmax(norm_err > QUAT_NORM_TOL)) + 2
        raise InvalidInput(f"{path}: line {line}: base_qx..base_qw is not a unit quaternion")
    nj = len(joints)
    q = a[:, 8 : 8 + nj]
    if units == "deg":
        q = np.radians(q)
    if limits is not None:
        _check_limits(path, joints, q, limits, units)
    rest = a[:, 8 + nj :]
    return WalkTrajectory(
        t=t,
        phase=phases,
        base=base,
        joint_names=joints,
        q=q,
        com=rest[:, 0:3],
        zmp=rest[:, 3:5],
        soles=rest[:, 5:11].reshape(-1, 2, 3),
    )


def _check_limits(path: Path, joints, q: np.ndarray, limits, units: str) -> None:
    for k, name in enumerate(joints):
        if name not in limits:
            continue
        lo, hi = limits[name]
        bad = (q[:, k] < lo - LIMIT_TOL) | (q[:, k] > hi + LIMIT_TOL)
        if np.any(bad):
            i = int(np.argmax(bad))
            shown = math.degrees(q[i, k]) if units == "deg" else q[i, k]
            other = "deg" if units == "rad" else "rad"
            raise JointLimitViolation(
                f"{path}: line {i + 2}: {name} = {shown:.6g} {units} is outside its limits "
                f"[{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg; if the file is in {other}, pass --units {other}"
            )


def walk_header(joint_names) -> list[str]:
    return ["t", "phase", *BASE_COLUMNS, *joint_names, *COM_COLUMNS, *ZMP_COLUMNS, *SOLE_COLUMNS]


def write_walk_csv(path: str | Path, walk: WalkTrajectory, units: str = "rad") -> None:
    """Write ``walk`` atomically in the walk CSV format."""
    if units not in UNITS:
        raise UnknownName("units", units, UNITS)
    q = np.degrees(walk.q) if units == "deg" else walk.q
    rows = []
    for k in range(len(walk.t)):
        rows.append(
            [
                float(walk.t[k]),
                walk.phase[k],
                *map(float, walk.base[k]),
                *map(float, q[k]),
                *map(float, walk.com[k]),
                *map(float, walk.zmp[k]),
                *map(float, walk.soles[k].ravel()),
            ]
        )
    write_csv(path, walk_header(walk.joint_names), rows)
