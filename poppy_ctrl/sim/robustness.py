"""How much a walk can take: the largest push it survives at mid single support, open or closed loop.

A push is a horizontal force on the pelvis for ``PUSH_DURATION`` (0.1 s), centred on the middle of a single
support phase of the walk. Directions are named in the walk's frame at that instant: ``forward`` / ``backward``
along world x (the walks here head along +x; a turn's heading changes by at most its total turn), ``outward`` =
away from the stance foot's side (left support: +y), ``inward`` = toward the swing foot's side.

The search: a coarse scan doubling the force from ``PUSH_START`` until the robot falls (or ``push_max``),
then a bisection between the last force survived and the first that fell, to ``resolution``. It assumes that
surviving is monotone in the force near the threshold (the scan guards against a first fall far above it).
The figure is the largest force [N] survived (impulse = force x duration). Falls use the replay's criteria
(:mod:`poppy_ctrl.sim.replay`): a run survives if it never falls, the hold after the walk included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.sim.model import SimModel
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.walk_csv import PlannedWalk
from poppy_ctrl.walking.stabilizer import StabilizerGains
from poppy_ctrl.walking.trajectory import support_phases

PUSH_DURATION = 0.1  # [s]
PUSH_START = 2.0  # [N] first force of the scan
PUSH_MAX = 64.0  # [N] the scan stops here (the robot weighs ~50 N)
RESOLUTION = 0.5  # [N]
DIRECTIONS = ("forward", "backward", "outward", "inward")


@dataclass(frozen=True)
class PushResult:
    """The largest force [N] survived (``survived``) and the smallest that fell (``fell``, None if none did up
    to ``push_max``), ``runs`` simulations, for one walk, phase instant and direction."""

    direction: str
    t: float
    phase: str
    survived: float
    fell: float | None
    runs: int
    unpushed_fell: bool

    @property
    def impulse(self) -> float:
        """[N s] of the largest push survived."""
        return self.survived * PUSH_DURATION


def single_support_middles(walk: PlannedWalk) -> list[tuple[str, float]]:
    """(phase, time [s] from the walk's start) of the middle of each single-support phase, in time order."""
    t = walk.t - walk.t[0]
    return [(p.kind, 0.5 * (t[p.start] + t[p.stop - 1])) for p in support_phases(walk.phase) if p.kind != "double"]


def push_vector(direction: str, phase: str, force: float) -> tuple[float, float]:
    """(fx, fy) [N, world] of a push of ``force`` in ``direction`` during ``phase`` (left or right support)."""
    if direction not in DIRECTIONS:
        raise UnknownName("push direction", direction, DIRECTIONS)
    if phase not in ("left", "right"):
        raise InvalidInput(f"pushes are applied in single support (left or right), not {phase!r}")
    side = 1.0 if phase == "left" else -1.0  # +y is outward of the left foot
    return {
        "forward": (force, 0.0),
        "backward": (-force, 0.0),
        "outward": (0.0, side * force),
        "inward": (0.0, -side * force),
    }[direction]


def largest_push(
    sm: SimModel,
    walk: PlannedWalk,
    direction: str,
    *,
    support: int = 1,
    closed_loop: StabilizerGains | None = None,
    model: str = "paper",
    push_max: float = PUSH_MAX,
    resolution: float = RESOLUTION,
    state: str = "estimated",
    imu=None,
) -> PushResult:
    """The largest push in ``direction`` at the middle of the walk's single support number ``support``
    (0-based; default the second, once the walk is under way) that the robot survives (module docstring).
    ``state`` / ``imu``: the closed loop's state source and IMU (:func:`poppy_ctrl.sim.replay.replay`)."""
    from poppy_ctrl import arguments as arg
    from poppy_ctrl.sim.replay import check_replay_args

    check_replay_args(sm, walk, closed_loop, model)
    arg.one_of("push direction", direction, DIRECTIONS)
    arg.integer("support", support)
    arg.real("push_max", push_max, unit="N")
    arg.real("resolution", resolution, unit="N")
    middles = single_support_middles(walk)
    if not middles:
        raise InvalidInput("the walk has no single-support phase to push in")
    if not (0 <= support < len(middles)):
        raise InvalidInput(f"support {support} is outside [0, {len(middles) - 1}] (the walk's single supports)")
    if not (math.isfinite(push_max) and push_max > PUSH_START):
        raise InvalidInput(f"push_max {push_max} N must be > {PUSH_START} N")
    if not (math.isfinite(resolution) and resolution > 0):
        raise InvalidInput(f"resolution {resolution} N must be > 0")
    phase, t_mid = middles[support]
    t0 = max(0.0, t_mid - PUSH_DURATION / 2)
    runs = 0

    def survives(force: float) -> bool:
        nonlocal runs
        runs += 1
        pushes = [] if force == 0 else [Push(t0, *push_vector(direction, phase, force), PUSH_DURATION)]
        r = replay(sm, walk, pushes=pushes, closed_loop=closed_loop, model=model, state=state, imu=imu)
        return r.fall_time is None

    if not survives(0.0):
        return PushResult(direction, t0, phase, 0.0, 0.0, runs, True)
    lo, hi, f = 0.0, None, PUSH_START
    while hi is None and f <= push_max:
        if survives(f):
            lo, f = f, 2 * f
        else:
            hi = f
    if hi is None:
        return PushResult(direction, t0, phase, lo, None, runs, False)
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if survives(mid) else (lo, mid)
    return PushResult(direction, t0, phase, lo, hi, runs, False)


TARGET_PUSH = 5.0  # [N] the target A push (0.1 s on the pelvis at mid single support)


@dataclass(frozen=True)
class Verdict:
    """Does a walk stay up (``up``; else ``fall_time`` [s] and ``fall_cause``), and does it survive a push of
    ``force`` [N] for ``PUSH_DURATION`` at mid single support in each direction (``pushes``: direction -> bool)?"""

    up: bool
    fall_time: float | None
    fall_cause: str | None
    force: float
    pushes: dict

    @property
    def passed(self) -> bool:
        return self.up and all(self.pushes.values())


def verdict(
    sm: SimModel,
    walk: PlannedWalk,
    *,
    closed_loop: StabilizerGains | None = None,
    model: str = "paper",
    state: str = "estimated",
    imu=None,
    force: float = TARGET_PUSH,
    directions=DIRECTIONS,
    support: int = 1,
) -> Verdict:
    """The walk unpushed, then (if it stays up) pushed with ``force`` in each of ``directions`` at the middle of
    single support number ``support`` (see :func:`largest_push`)."""
    return verdict_runs(sm, walk, closed_loop=closed_loop, model=model, state=state, imu=imu, force=force,
                        directions=directions, support=support)[0]  # fmt: skip


def verdict_runs(
    sm: SimModel,
    walk: PlannedWalk,
    *,
    closed_loop: StabilizerGains | None = None,
    model: str = "paper",
    state: str = "estimated",
    imu=None,
    force: float = TARGET_PUSH,
    directions=DIRECTIONS,
    support: int = 1,
    stop_early: bool = False,
    push_if=None,
):
    """:func:`verdict`, with (verdict, the unpushed replay's SimResult, simulations run). ``stop_early``: no push
    after the first that fells the robot (the verdict then lists the directions tried); ``push_if(unpushed)``:
    when it returns False for a run that stayed up, no push is run and the verdict is None."""
    from poppy_ctrl.sim.report import fall_cause

    if not (math.isfinite(force) and force > 0):
        raise InvalidInput(f"push force {force} N must be > 0")
    loop = {"closed_loop": closed_loop, "model": model, "state": state, "imu": imu}
    r = replay(sm, walk, **loop)
    if r.fall_time is not None:
        return Verdict(False, r.fall_time, fall_cause(r), force, {}), r, 1
    if push_if is not None and not push_if(r):
        return None, r, 1
    middles = single_support_middles(walk)
    if not middles:
        return Verdict(True, None, None, force, {}), r, 1
    phase, t_mid = middles[min(support, len(middles) - 1)]
    t0 = max(0.0, t_mid - PUSH_DURATION / 2)
    out, runs = {}, 1
    for d in directions:
        p = Push(t0, *push_vector(d, phase, force), PUSH_DURATION)
        out[d] = replay(sm, walk, pushes=[p], **loop).fall_time is None
        runs += 1
        if stop_early and not out[d]:
            break
    return Verdict(True, None, None, force, out), r, runs
