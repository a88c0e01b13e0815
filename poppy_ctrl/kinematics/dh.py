"""The paper's forward kinematics: Table 3 in Craig's modified DH convention, in the paper's frame.

T_i = Rot_x(alpha_(i-1)) Trans_x(a_(i-1)) Rot_z(theta_i + offset_i) Trans_z(d_i); the chain ends at the
ankle (origin of frame 5). Lengths here are metres; :func:`poppy_ctrl.kinematics.frames` converts to
the paper's centimetres.

Angles are Poppy's joint angles (chain order hip_x, hip_z, hip_y, knee_y, ankle_y); the DH angles are
``DH_SIGNS * q``: the table's yaw axis is -Z, and a positive Poppy hip_z turns the toes outward (+Z).
"""

from __future__ import annotations

import numpy as np

from poppy_ctrl.model.params import DH_ROWS, DH_SIGNS, DHRow


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float = 0.0, z: float = 0.0) -> np.ndarray:
    T = np.eye(4)
    T[0, 3], T[2, 3] = x, z
    return T


def dh_link(row: DHRow, theta: float) -> np.ndarray:
    """4x4 transform from frame i-1 to frame i for joint angle ``theta`` [rad]."""
    return _rot_x(row.alpha_prev) @ _trans(x=row.a_prev) @ _rot_z(theta + row.theta_offset) @ _trans(z=row.d)


def dh_frames(q: np.ndarray, rows: tuple[DHRow, ...] = DH_ROWS) -> list[np.ndarray]:
    """Transforms base -> frame i (i = 1..5) in the paper's frame, metres. ``q`` shape (5,), Poppy's angles [rad]."""
    q = np.asarray(q, dtype=float)
    if rows is DH_ROWS and q.shape == (len(rows),):
        q = q * np.asarray(DH_SIGNS)
    if q.shape != (len(rows),):
        raise ValueError(f"q has shape {q.shape}, expected ({len(rows)},)")
    T = np.eye(4)
    out = []
    for row, theta in zip(rows, q):
        T = T @ dh_link(row, theta)
        out.append(T)
    return out


def dh_ankle(q: np.ndarray) -> np.ndarray:
    """Ankle position (origin of DH frame 5) in the paper's frame, metres, shape (3,)."""
    return dh_frames(q)[-1][:3, 3].copy()
