"""The one transform between the URDF's pelvis frame and the paper's frame.

URDF (pelvis frame): x forward, y left, z up, metres.
Paper (Table 3 base frame, the left leg): X lateral (to the leg's side), Y sagittal (backward, so that
the frame is right-handed), Z up, centimetres. For the left leg: X = y, Y = -x, Z = z.

The paper models one leg; its frame is the left leg's. For the right leg the lateral axis points to the
right (X = -y), which mirrors the frame; ``side="right"`` applies that mirror so the same numbers describe
the mirrored target.
"""

from __future__ import annotations

import numpy as np

M_PER_CM = 0.01

# Rows: paper axes (X, Y, Z) expressed in URDF axes (x, y, z).
_R_PAPER_FROM_URDF = {
    "left": np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "right": np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
}


def _matrix(side: str) -> np.ndarray:
    if side not in _R_PAPER_FROM_URDF:
        from poppy_ctrl.exceptions import UnknownName

        raise UnknownName("side", side, _R_PAPER_FROM_URDF)
    return _R_PAPER_FROM_URDF[side]


def pelvis_to_paper(p_m, side: str = "left") -> np.ndarray:
    """URDF pelvis-frame point(s) [m], shape (..., 3) -> the paper's frame [cm]."""
    return np.asarray(p_m, dtype=float) @ _matrix(side).T / M_PER_CM


def paper_to_pelvis(p_cm, side: str = "left") -> np.ndarray:
    """The paper's frame point(s) [cm], shape (..., 3) -> URDF pelvis frame [m]."""
    return np.asarray(p_cm, dtype=float) @ _matrix(side) * M_PER_CM


def paper_rotation(side: str = "left") -> np.ndarray:
    """Rotation (or mirror, for the right leg) taking URDF pelvis axes to the paper's axes."""
    return _matrix(side).copy()
