"""What ``experiments/closed_loop_benchmark.py`` measures, computed here: minimum P, verdicts, heat, speed.

- :func:`min_p_gain`: the smallest firmware P register (every joint the same, I = D = 0) at which a walk
  stays up: an upward scan of ``P_SCAN`` to the first P that stays up, then a bisection on integers between
  it and the scan's previous P (staying up is not monotone in P over the whole range: the closed loop on
  the estimated state loses walks again at high P, so a bisection over [8, 254] would answer the wrong
  question).
- :func:`heat`: RMS winding torque ``kt I`` / stall torque per joint over the walk (before any fall), every
  physics step: the RMS current over the stall current. Robotis advise a sustained load <= 1/5 of stall; the
  issue's target is a worst knee <= 0.30.
- :func:`timed_replay`: a replay with its wall time including the closed loop's set-up (servo
  compensation, CoM-shift maps, estimator), for the real-time factors.
- :func:`with_p_registers`: per-joint gains with the P register of some joint kinds replaced (e.g. stiffer
  stance ankles, ``{"ankle_y": 128}``), to measure a gain table other than the recommended one.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import SimResult, replay
from poppy_ctrl.sim.walk_csv import PlannedWalk
from poppy_ctrl.walking.stabilizer import StabilizerGains

P_MIN, P_MAX = 8, 254  # the P register's range searched
P_SCAN = (16, 24, 32, 40, 48, 64, 96, 128, 192, 254)  # the upward scan before the bisection


@dataclass(frozen=True)
class MinP:
    """The smallest P that stays up (``p``; None if even ``hi`` falls), the largest tried that fell, the runs."""

    p: int | None
    fell_at: int | None
    runs: int


def stays_up(
    walk: PlannedWalk, model: str, servo: str, gains, closed_loop: StabilizerGains | None, state: str
) -> SimResult:
    sm = default_model(model, servo_model=servo, gains=gains)
    return replay(sm, walk, closed_loop=closed_loop, model=model, state=state)


def min_p_gain(
    walk: PlannedWalk,
    model: str,
    servo: str,
    closed_loop: StabilizerGains | None,
    state: str = "estimated",
    lo: int = P_MIN,
    hi: int = P_MAX,
) -> MinP:
    """The smallest P in [lo, hi] at which ``walk`` stays up, found by scan then bisection (module docstring);
    ``MinP.fell_at`` is the largest P below it that was tried and fell."""
    if not (isinstance(lo, int) and isinstance(hi, int) and 0 <= lo < hi <= P_MAX):
        raise InvalidInput(f"P bracket [{lo}, {hi}] must be integers with 0 <= lo < hi <= {P_MAX}")
    runs = 0

    def up(p: int) -> bool:
        nonlocal runs
        runs += 1
        return stays_up(walk, model, servo, MotorGains(p=p), closed_loop, state).fall_time is None

    grid = [p for p in P_SCAN if lo < p < hi]
    prev = lo
    if up(lo):
        return MinP(lo, None, runs)
    for p in [*grid, hi]:
        if up(p):
            a, b = prev, p  # a falls, b stays up
            while b - a > 1:
                mid = (a + b) // 2
                a, b = (a, mid) if up(mid) else (mid, b)
            return MinP(b, a, runs)
        prev = p
    return MinP(None, hi, runs)


HEAT_QUANTITIES = ("winding", "tick_duty")
HEAT_WINDOWS = ("walk", "run")


def heat(r: SimResult, stall: dict[str, float], quantity: str = "winding", window: str = "walk") -> dict[str, float]:
    """Joint -> RMS torque / stall torque over the run's ticks before any fall.

    ``quantity`` "winding" (default): the winding torque ``kt I`` of every physics step
    (``SimResult.winding_torque_sq``), so the figure is the RMS current over the stall current, the thermal
    load (copper loss ``R I^2``); "tick_duty": the duty torque (the firmware's output, back-EMF included) sampled
    once per 20 ms tick, at the last physics step before each goal update, what this figure was before (it
    counts the back-EMF of a fast swing as load and misses the torque peak after each goal update).
    ``window`` "walk" (default): the walk's ticks only; "run": the hold after the walk too."""
    if quantity not in HEAT_QUANTITIES:
        raise InvalidInput(f'heat quantity "{quantity}" is not one of {list(HEAT_QUANTITIES)}')
    if window not in HEAT_WINDOWS:
        raise InvalidInput(f'heat window "{window}" is not one of {list(HEAT_WINDOWS)}')
    sq = r.winding_torque_sq if quantity == "winding" else r.torque
    if sq is None:
        raise InvalidInput(f"the run has no {quantity} torque record")
    end = float(r.walk.t[-1] - r.walk.t[0]) if window == "walk" else math.inf
    if r.fall_time is not None:
        end = min(end, r.fall_time)
    # tick k's physics covers [t_k, t_k+1); the last tick has none
    n = max(1, min(len(r.t) - 1, int(np.searchsorted(r.t, end - 1e-9, side="right"))))
    ms = sq[:n] if quantity == "winding" else sq[:n] ** 2
    return {j: float(math.sqrt(np.mean(ms[:, i])) / stall[j]) for i, j in enumerate(r.joint_names)}


def timed_replay(walk: PlannedWalk, model: str, servo: str, gains, closed_loop, state: str = "estimated", imu=None):
    """(result, total wall time [s] including the model build and the closed loop's set-up); ``imu``: an
    :class:`~poppy_ctrl.sim.sensors.ImuSpec` for the closed loop's estimator (closed loop only)."""
    t0 = time.perf_counter()
    sm = default_model(model, servo_model=servo, gains=gains)
    r = replay(sm, walk, closed_loop=closed_loop, model=model, state=state, imu=imu if closed_loop else None)
    return r, time.perf_counter() - t0, sm


def with_p_registers(gains: dict, p_registers: dict) -> dict:
    """``gains`` (joint -> MotorGains) with the P register of every joint of each kind in ``p_registers`` (kind: the
    joint name without its side prefix, e.g. ``ankle_y``, or ``abs_x``; value: an integer 0-254) replaced."""
    kind_of = {j: j[2:] if j[:2] in ("l_", "r_") else j for j in gains}
    kinds = sorted(set(kind_of.values()))
    out = dict(gains)
    for kind, p in p_registers.items():
        if kind not in kinds:
            raise InvalidInput(f"joint kind {kind!r} is not one of {kinds}")
        if isinstance(p, bool) or not isinstance(p, int) or not (0 <= p <= P_MAX):
            raise InvalidInput(f"P register {p!r} for {kind} must be an integer in [0, {P_MAX}]")
        for j in gains:
            if kind_of[j] == kind:
                out[j] = dataclasses.replace(gains[j], p=p)
    return out
