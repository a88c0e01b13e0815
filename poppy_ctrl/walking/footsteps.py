"""Footsteps and the support sequence of a walk.

World frame: x forward, y left, z up, ground at z = 0. A sole pose on the ground is (x, y, yaw) of the sole
centre [m, m, rad]. A walk starts and ends standing on both feet; each step lifts one foot (single support
on the other) and puts it down at its footstep, then both feet carry the robot (double support).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput

SIDES = ("left", "right")
OTHER = {"left": "right", "right": "left"}


def rz(yaw: float) -> np.ndarray:
    """The rotation (3, 3) about z by ``yaw`` [rad]."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class SolePose:
    """A sole on the ground: centre (x, y) [m] and yaw [rad] in the world frame."""

    x: float
    y: float
    yaw: float

    def homogeneous(self) -> np.ndarray:
        """4x4 pose of the sole frame (flat on the ground, z = 0)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3], T[1, 3] = self.x, self.y
        return T

    def corners(self, length: float, width: float, margin: float = 0.0) -> np.ndarray:
        """The sole rectangle's corners (4, 2) [m], shrunk by ``margin`` on every side."""
        hl, hw = length / 2 - margin, width / 2 - margin
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
        return local @ np.array([[c, s], [-s, c]]) + [self.x, self.y]


@dataclass(frozen=True)
class Footstep:
    """Put the ``side`` foot down at ``pose``."""

    side: str
    pose: SolePose


@dataclass(frozen=True)
class Phase:
    """One interval of the support sequence.

    ``kind``: "double", "left" or "right" (the supporting sole); ``feet``: both soles' ground poses during
    the phase (for a single-support phase, the swing foot's pose is its lift-off pose and ``swing_to`` its
    touchdown pose).
    """

    kind: str
    t0: float  # [s]
    t1: float  # [s]
    left: SolePose
    right: SolePose
    swing_to: SolePose | None = None

    @property
    def duration(self) -> float:
        return self.t1 - self.t0

    @property
    def swing_side(self) -> str | None:
        return None if self.kind == "double" else OTHER[self.kind]

    def stance(self) -> list[SolePose]:
        if self.kind == "double":
            return [self.left, self.right]
        return [self.left if self.kind == "left" else self.right]


@dataclass(frozen=True)
class Timing:
    """Durations [s]: single support (one swing), double support between steps, first and last stand."""

    single: float
    double: float
    start: float
    end: float


def walk_command(
    steps: int, length: float, width: float, turn: float = 0.0, lateral: float = 0.0, first: str = "left"
) -> tuple[SolePose, SolePose, list[Footstep]]:
    """Footsteps of a regular walk: start and end with the feet side by side, ``width`` apart.

    Each step moves the walk's frame (the middle between the feet) by ``length`` forward and ``turn`` [rad]
    about z, and puts the swing foot beside it; the last step only brings the feet together. Stepping in
    place: ``length = lateral = turn = 0``.

    Sideways (``lateral`` [m] per pair of steps, + = left): the soles can never stand wider apart than the
    zero-pose width (the legs and the pelvis form a linkage at full stretch there), so each pair first
    brings the trailing foot ``lateral`` closer, then moves the leading foot out; ``first`` is ignored and the
    trailing foot goes first. Returns (left start, right start, steps).
    """
    if steps < 1:
        raise InvalidInput(f"steps = {steps} must be >= 1")
    if first not in SIDES:
        raise InvalidInput(f'first = "{first}" must be one of {list(SIDES)}')
    half = width / 2
    frame = (0.0, 0.0, 0.0)
    left0, right0 = place_beside(frame, "left", half), place_beside(frame, "right", half)
    out = []
    side = first if lateral == 0.0 else ("right" if lateral > 0 else "left")
    trailing = side
    for k in range(steps):
        frame, pose = next_step(frame, side, length, turn, lateral, trailing, half, closing=k == steps - 1)
        out.append(Footstep(side, pose))
        side = OTHER[side]
    return left0, right0, out


def place_beside(frame: tuple[float, float, float], side: str, half: float, shift: float = 0.0) -> SolePose:
    """The ``side`` sole beside the walk frame ``(x, y, yaw)`` [m, m, rad], ``half`` [m] out from its middle
    and then ``shift`` [m] further along the frame's y axis."""
    fx, fy, fyaw = frame
    s = 1.0 if side == "left" else -1.0
    c, sn = math.cos(fyaw), math.sin(fyaw)
    off = s * half + shift  # along the frame's y axis
    return SolePose(fx - sn * off, fy + c * off, fyaw)


def next_step(
    frame: tuple[float, float, float],
    side: str,
    length: float,
    turn: float,
    lateral: float,
    trailing: str,
    half: float,
    closing: bool = False,
) -> tuple[tuple[float, float, float], SolePose]:
    """One step of a walk command (:func:`walk_command`): the walk frame ``(x, y, yaw)`` after it and the
    ``side`` foot's footstep. The frame moves ``length`` [m] along its heading and turns ``turn`` [rad]
    (``closing``: it stays, the step brings the feet side by side); sideways (``lateral`` [m] per pair of steps)
    the ``trailing`` foot closes in by ``lateral`` and the other foot's step moves the frame by it."""
    x, y, yaw = frame
    shift = 0.0
    if lateral != 0.0:
        if side == trailing:
            shift = lateral  # the trailing foot closes in by |lateral|
        else:
            c, s = math.cos(yaw), math.sin(yaw)
            x, y = x - s * lateral, y + c * lateral  # the leading foot opens out: the frame moves
    if not closing:
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, yaw = x + c * length, y + s * length, yaw + turn
    return (x, y, yaw), place_beside((x, y, yaw), side, half, shift)


def support_sequence(left: SolePose, right: SolePose, steps: list[Footstep], timing: Timing) -> list[Phase]:
    """The phases of the walk: stand (double), then per step a swing and a double support, then stand."""
    phases = [Phase("double", 0.0, timing.start, left, right)]
    t = timing.start
    feet = {"left": left, "right": right}
    for k, step in enumerate(steps):
        stance = OTHER[step.side]
        phases.append(Phase(stance, t, t + timing.single, feet["left"], feet["right"], swing_to=step.pose))
        t += timing.single
        feet[step.side] = step.pose
        dur = timing.end if k == len(steps) - 1 else timing.double
        phases.append(Phase("double", t, t + dur, feet["left"], feet["right"]))
        t += dur
    return phases
