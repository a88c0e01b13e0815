"""Walks for the simulator: read/written with the project's walk CSV (:mod:`poppy_ctrl.walking.trajectory`).

:class:`PlannedWalk` is what the replay needs from a walk, as arrays: N ticks, t (N,) [s], phase (N,),
base (N, 7) = [x, y, z, qx, qy, qz, qw] (world), joint names and angles q (N, n) [rad], the planned CoM
(N, 3), ZMP (N, 2) and sole centres (N, 2, 3) (left, right) [m, world]. CoM and soles come from the
project's (Pinocchio) forward kinematics of the lumped floating model, as the walk CSV writes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.io import file_meta, resolve_meta
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.params import MODELS
from poppy_ctrl.walking.trajectory import WalkTrajectory, forward_positions


@dataclass
class PlannedWalk:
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

    def head(self, n: int) -> PlannedWalk:
        """The walk's first ``n`` rows (every per-row field cut, the joint names kept)."""
        return PlannedWalk(self.t[:n], self.phase[:n], self.base[:n], self.joint_names, self.q[:n], self.com[:n],
                           self.zmp[:n], self.soles[:n])  # fmt: skip


def walk_robot(model: str = "paper") -> RobotModel:
    """The model walks are made for: the lumped floating-base robot of ``model``."""
    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    return RobotModel.default("lumped", floating=True, model=model)


def planned_walk(walk: WalkTrajectory, robot: RobotModel) -> PlannedWalk:
    """The arrays of a project walk (CoM and soles by forward kinematics of ``robot``)."""
    walk.check_robot(robot)
    q = np.array(walk.q)
    com, soles = forward_positions(robot, q)
    zmp = com[:, :2].copy() if walk.zmp_plan is None else np.array(walk.zmp_plan)
    return PlannedWalk(
        t=np.array(walk.t),
        phase=list(walk.phase),
        base=q[:, :7].copy(),
        joint_names=list(walk.joint_names),
        q=q[:, 7:].copy(),
        com=com,
        zmp=zmp,
        soles=soles.reshape(-1, 2, 3),
    )


def read_walk(path: str | Path, model: str | None = None, units: str | None = None) -> PlannedWalk:
    """Read a walk CSV with the project's reader (checks columns, units, limits, FK consistency, row count).

    ``model`` and ``units`` default to the file's own (its metadata line, :mod:`poppy_ctrl.io`), else "paper"
    and "rad"; a value other than the file's is refused naming the file's.
    """
    if model is not None and model not in MODELS:
        raise UnknownName("model", model, MODELS)
    model = resolve_meta(file_meta(path, "walk file"), "model", model, "paper", path, "model")
    robot = walk_robot(model)
    return planned_walk(WalkTrajectory.read_csv(path, robot, units), robot)


def write_walk(path: str | Path, walk: PlannedWalk, model: str = "paper", units: str = "rad") -> None:
    """Write ``walk`` with the project's walk CSV writer (CoM and soles by its forward kinematics)."""
    robot = walk_robot(model)
    names = list(robot.model.names[2:])
    cols = [walk.joint_names.index(n) for n in names]
    q = np.hstack([walk.base, walk.q[:, cols]])
    WalkTrajectory(t=walk.t, phase=walk.phase, q=q, joint_names=names, zmp_plan=walk.zmp).to_csv(path, robot, units)
