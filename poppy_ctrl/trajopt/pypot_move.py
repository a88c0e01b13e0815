"""Export a joint trajectory as a pypot Move file (what a Poppy owner replays with ``MovePlayer``).

Format (FACTS.md section 2)::

    {"framerate": 50, "positions": {"0.0": {"l_hip_y": [deg, deg_per_s], ...}, "0.02": {...}, ...}}

Keys are elapsed seconds as strings, uniformly spaced by ``1 / framerate``; values are
``[position in degrees, speed in deg/s]`` per motor. The samples run from 0 to the first multiple of
``1 / framerate`` at or after the end; past the end the final pose is held at zero speed, so the move
ends at rest on the grid. Angles are the model's joint angles, whose signs follow pypot's rules
(pitch joints the same on both legs, roll and yaw mirrored; ``urdf/README.md``); no offset is applied.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import atomic_write
from poppy_ctrl.trajopt.trajectory import JointTrajectory

PYPOT_FRAMERATE = 50  # [Hz] pypot's motor sync loop
MAX_GAP_S = 0.2  # pypot's player fails on gaps over 0.2 s between keys


def _key(t: float) -> str:
    """Elapsed seconds as pypot writes them: the shortest decimal of the rounded float."""
    return repr(round(float(t), 9))


def pypot_move(trajectory: JointTrajectory, framerate: int = PYPOT_FRAMERATE) -> dict:
    """The Move as a JSON-ready dict (see the module docstring)."""
    if isinstance(framerate, bool) or not isinstance(framerate, int | np.integer) or framerate <= 0:
        raise InvalidInput(f"framerate = {framerate!r} must be a positive integer (frames per second)")
    if 1.0 / framerate > MAX_GAP_S:
        raise InvalidInput(
            f"framerate = {framerate} Hz leaves {1 / framerate:.2f} s gaps; pypot needs <= {MAX_GAP_S} s"
        )
    T = trajectory.duration
    m = math.ceil(T * framerate - 1e-9)
    times = np.arange(m + 1) / framerate
    q, qd, _, _ = trajectory.evaluate(np.minimum(times, T))
    qd[times > T] = 0.0  # held final pose
    names = trajectory.joint_names
    deg, dps = np.degrees(q), np.degrees(qd)
    positions = {
        _key(t): {name: [float(deg[i, k]), float(dps[i, k])] for k, name in enumerate(names)}
        for i, t in enumerate(times)
    }
    return {"framerate": int(framerate), "positions": positions}


def write_pypot_move(path: str | Path, trajectory: JointTrajectory, framerate: int = PYPOT_FRAMERATE) -> None:
    """Write :func:`pypot_move` as JSON to ``path`` (atomically)."""
    move = pypot_move(trajectory, framerate)
    with atomic_write(path) as f:
        json.dump(move, f, indent=1)
        f.write("\n")
