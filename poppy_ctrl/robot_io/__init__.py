"""Files for the real robot: :mod:`pypot_move` writes every pypot Move the project produces, safety-checked."""

from poppy_ctrl.robot_io.pypot_move import (
    LEG_JOINTS,
    STAND_POSE_DEG,
    PypotMove,
    allowed_range_deg,
    build_move,
    companion_path,
    write_move,
)

__all__ = [
    "LEG_JOINTS",
    "STAND_POSE_DEG",
    "PypotMove",
    "allowed_range_deg",
    "build_move",
    "companion_path",
    "write_move",
]
