"""Play a motion on a :class:`~poppy_ctrl.robot_io.interface.Robot`: lead-in, gains, streaming, monitors, safe abort.

The sequence (:func:`play`), every step through the Robot interface only (no vendor library):

1. **Check the start.** The present pose is compared with the motion's first frame; if any joint is further
   than the motion's start tolerance (5 deg, pypot's ``MovePlayer`` rule, from the ``.start.json``), a
   **lead-in** (a quintic, peak speed at most the ``.start.json``'s goto speed, 30 deg/s) brings the robot
   there first.
2. **Gains.** The previous gains are read, the motion's gains written; the previous ones are written back at
   the end whatever happens (``try/finally``; Ctrl-C is noted by a signal handler, never raised mid-write).
3. **Stream** one goal per control period (the motion interpolated at the robot's 50 Hz clock, or a
   closed-loop controller's goal computed from the tick's measurement), counting missed deadlines; then the
   last goal is held ``hold`` seconds.
4. **Monitors**, every tick: a motor above ``max_temp``; the supply below ``min_voltage``; a motor that did
   not answer (NaN position, or :class:`~poppy_ctrl.robot_io.interface.RobotFault` from the back end); a
   joint further than ``max_tracking_error`` from the goal sent on the previous tick; a fall the back end
   reports (the simulator); Ctrl-C.
5. **Safe abort** on any of them: hold the present pose ``ABORT_HOLD_S``, settle slowly to the stand pose
   (quintic, peak ``SETTLE_SPEED``), restore the gains. The :class:`PlayResult` names the cause.

Angles in radians, the robot's joint order; times in seconds from the start of the motion (the lead-in has
negative times). Every tick is logged (:class:`RunLog`).
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains, Robot, RobotFault, Sensors

DEFAULT_MAX_TEMP_C = 65.0  # [C] below pypot-issue-27 territory and poppy-muffin's 70 C abort
MAX_TEMP_RANGE = (20.0, 80.0)  # [C] the MX firmware's own shutdown is at 80 C (Robotis e-manual)
MIN_VOLTAGE = 10.0  # [V] the MX-28 / MX-64 operating range starts at 10 V (Robotis e-manual)
DEFAULT_MAX_TRACKING_ERROR = math.radians(20.0)  # [rad] present vs last goal: a blocked or falling joint
START_TOLERANCE = math.radians(5.0)  # [rad] pypot MovePlayer's rule (the .start.json's start_tolerance_deg)
LEAD_IN_SPEED = math.radians(30.0)  # [rad/s] the .start.json's goto speed (pypot_move.GOTO_SPEED_DPS)
LEAD_IN_MIN_S = 1.0  # [s]
ABORT_HOLD_S = 0.5  # [s] hold the present pose this long before settling
SETTLE_SPEED = math.radians(15.0)  # [rad/s] peak speed of the settle to the stand pose
SETTLE_MIN_S = 2.0  # [s]
END_HOLD_S = 1.0  # [s] the last goal is held this long after the motion (as ``simulate`` holds it)

COMPLETED, INTERRUPTED, ABORTED = "completed", "interrupted", "aborted"
EXIT_CODES = {COMPLETED: 0, INTERRUPTED: 130, ABORTED: 3}


@dataclass(frozen=True)
class Motion:
    """What to play: ``t`` (m,) [s] from 0, increasing; ``q`` (m, n) [rad] in ``joint_names`` order.

    ``phase`` (m,) support phases and ``base`` (m, 7) planned pelvis poses where the motion is a walk (logged);
    ``gains`` the gains it needs (None: leave the robot's); ``start_tolerance`` / ``lead_in_speed`` from its
    ``.start.json``.
    """

    t: np.ndarray
    joint_names: tuple[str, ...]
    q: np.ndarray
    phase: tuple[str, ...] | None = None
    base: np.ndarray | None = None
    gains: Mapping[str, MotorGains] | None = None
    start_tolerance: float = START_TOLERANCE
    lead_in_speed: float = LEAD_IN_SPEED
    source: str = "<motion>"

    def __post_init__(self):
        t, q = np.asarray(self.t, float), np.asarray(self.q, float)
        if t.ndim != 1 or t.size < 1 or q.shape != (t.size, len(self.joint_names)):
            raise InvalidInput(f"motion: t {t.shape} and q {q.shape} must be (m,) and (m, {len(self.joint_names)})")
        if not (np.isfinite(t).all() and np.isfinite(q).all()) or np.any(np.diff(t) <= 0):
            raise InvalidInput("motion: times must be finite and increasing, angles finite")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def at(self, t: float) -> np.ndarray:
        """The pose (n,) [rad] at time ``t`` [s] (linear interpolation, held at both ends, as pypot's Move)."""
        t0 = self.t - self.t[0]
        return np.array([np.interp(t, t0, self.q[:, c]) for c in range(self.q.shape[1])])

    def phase_at(self, t: float) -> str:
        if self.phase is None:
            return ""
        i = int(np.clip(np.searchsorted(self.t - self.t[0], t + 1e-9, side="right") - 1, 0, len(self.t) - 1))
        return self.phase[i]


@dataclass(frozen=True)
class Limits:
    """The monitors' bounds: temperature [C], supply voltage [V], tracking error [rad]."""

    max_temp: float = DEFAULT_MAX_TEMP_C
    min_voltage: float = MIN_VOLTAGE
    max_tracking_error: float = DEFAULT_MAX_TRACKING_ERROR

    def __post_init__(self):
        lo, hi = MAX_TEMP_RANGE
        if not (math.isfinite(self.max_temp) and lo <= self.max_temp <= hi):
            raise InvalidInput(f"max temperature {self.max_temp} C is outside [{lo:g}, {hi:g}] C")
        if not (math.isfinite(self.min_voltage) and 0 <= self.min_voltage <= 15):
            raise InvalidInput(f"minimum voltage {self.min_voltage} V is outside [0, 15] V")
        if not (math.isfinite(self.max_tracking_error) and 0 < self.max_tracking_error <= math.pi):
            raise InvalidInput(f"max tracking error {self.max_tracking_error} rad is outside (0, pi]")


@dataclass
class RunLog:
    """One row per tick: ``t`` [s] (motion time), ``stage`` (lead_in, play, hold, abort_hold, settle), the
    plan's phase and base pose (or None), the sensors, the goals sent, the gains in force, the deadline flag."""

    joint_names: tuple[str, ...]
    t: list[float] = field(default_factory=list)
    stage: list[str] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)
    base: list[np.ndarray | None] = field(default_factory=list)
    sensors: list[Sensors] = field(default_factory=list)
    goal: list[np.ndarray] = field(default_factory=list)
    gains: list[dict[str, MotorGains]] = field(default_factory=list)
    missed: list[bool] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class PlayResult:
    """The outcome: ``status`` (completed, interrupted, aborted), the cause's one-line description, the log,
    the number of missed deadlines, the gains before and during the motion, whether they were restored."""

    status: str
    cause: str | None
    log: RunLog
    deadline_misses: int
    previous_gains: dict[str, MotorGains] | None
    motion_gains: dict[str, MotorGains] | None
    gains_restored: bool
    lead_in_s: float
    start_error: float  # [rad] largest |present - first frame| before the lead-in
    fell: bool | None = None

    @property
    def exit_code(self) -> int:
        return EXIT_CODES[self.status]


class StopFlag:
    """Set by the SIGINT handler of :func:`sigint_noted` (and by anyone who wants the player to stop). While
    ``raise_now`` is set (a blocking prompt), the handler raises KeyboardInterrupt instead."""

    def __init__(self):
        self.hit = False
        self.raise_now = False

    def __bool__(self) -> bool:
        return self.hit


@contextlib.contextmanager
def sigint_noted() -> Iterator[StopFlag]:
    """Inside, SIGINT only sets the yielded flag (no KeyboardInterrupt in the middle of a write to the robot);
    the previous handler is back afterwards. Outside the main thread the flag is never set by a signal."""
    flag = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def note(signum, frame):
        flag.hit = True
        if flag.raise_now:
            raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, note)
    try:
        yield flag
    finally:
        signal.signal(signal.SIGINT, previous)


def quintic(start: np.ndarray, end: np.ndarray, speed: float, min_s: float, period: float) -> np.ndarray:
    """Goals (k, n) [rad] from ``start`` to ``end`` (the last row = ``end``), zero speed and acceleration at both
    ends, peak speed ``15/8 |delta| / T`` at most ``speed`` [rad/s] on every joint, ``T >= min_s``."""
    delta = end - start
    T = max(min_s, 15 / 8 * float(np.max(np.abs(delta), initial=0.0)) / speed)
    k = max(1, math.ceil(T / period - 1e-9))
    s = (np.arange(1, k + 1) / k)[:, None]
    return start + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)


Controller = Callable[[int, float, Sensors], np.ndarray]  # (tick, motion time [s], sensors) -> goals (n,) [rad]


class _Abort(Exception):
    def __init__(self, status: str, cause: str):
        super().__init__(cause)
        self.status, self.cause = status, cause


def _check(sensors: Sensors, last_goal: np.ndarray | None, names: Sequence[str], limits: Limits, stop) -> None:
    """Raise :class:`_Abort` naming the first monitor that trips."""
    if stop:
        raise _Abort(INTERRUPTED, "interrupted (Ctrl-C)")
    lost = [names[i] for i in np.flatnonzero(~np.isfinite(sensors.position))]
    if lost:
        raise _Abort(ABORTED, f"motor {', '.join(lost)} stopped answering at t = {sensors.t:.2f} s")
    temp = np.asarray(sensors.temperature, float)
    hot = np.flatnonzero(np.nan_to_num(temp, nan=-math.inf) > limits.max_temp)
    if hot.size:
        i = int(hot[np.argmax(temp[hot])])
        raise _Abort(ABORTED, f"motor {names[i]} at {temp[i]:.1f} C, above --max-temp {limits.max_temp:g} C")
    if math.isfinite(sensors.voltage) and sensors.voltage < limits.min_voltage:
        raise _Abort(ABORTED, f"supply voltage {sensors.voltage:.1f} V, below {limits.min_voltage:g} V")
    if sensors.fallen:
        raise _Abort(ABORTED, f"the robot fell at t = {sensors.t:.2f} s")
    if last_goal is not None:
        err = np.abs(sensors.position - last_goal)
        i = int(np.argmax(err))
        if err[i] > limits.max_tracking_error:
            raise _Abort(
                ABORTED,
                f"{names[i]} is {math.degrees(err[i]):.1f} deg from its goal at t = {sensors.t:.2f} s "
                f"(bound {math.degrees(limits.max_tracking_error):.0f} deg)",
            )


def play(
    robot: Robot,
    motion: Motion,
    stand_pose: np.ndarray,
    limits: Limits | None = None,
    controller: Controller | None = None,
    stop: StopFlag | None = None,
    hold: float = END_HOLD_S,
) -> PlayResult:
    """Play ``motion`` on ``robot`` (see the module docstring). ``stand_pose`` (n,) [rad] is where a safe abort
    settles; ``controller`` replaces the open-loop goals during the motion (closed loop); ``stop`` a flag that
    ends the motion safely when set (:func:`sigint_noted`'s, for Ctrl-C)."""
    limits = Limits() if limits is None else limits
    stop = StopFlag() if stop is None else stop
    names = tuple(robot.joint_names)
    if tuple(motion.joint_names) != names:
        raise InvalidInput(f"motion joints {list(motion.joint_names)} are not the robot's {list(names)}")
    stand_pose = np.asarray(stand_pose, float)
    period = float(robot.period)
    log = RunLog(names)
    state = {"gains": None, "last_goal": None, "misses": 0, "base": None}
    previous = motion_gains = None
    restored = False
    lead_s, start_error = 0.0, 0.0

    def tick(t: float, stage: str, goal: np.ndarray, sensors: Sensors, base=None) -> None:
        robot.write_goals(goal)
        log.t.append(t)
        log.stage.append(stage)
        log.phase.append(motion.phase_at(t) if t >= 0 else (motion.phase_at(0.0) if motion.phase else ""))
        log.base.append(base)
        log.sensors.append(sensors)
        log.goal.append(np.array(goal, float))
        log.gains.append(state["gains"])
        state["last_goal"] = np.array(goal, float)
        on_time = robot.wait_tick()
        log.missed.append(not on_time)
        state["misses"] += not on_time

    def base_at(t: float):
        if motion.base is None:
            return None
        t0 = motion.t - motion.t[0]
        return np.array([np.interp(t, t0, motion.base[:, c]) for c in range(7)])

    status, cause = COMPLETED, None
    try:
        try:
            previous = robot.gains()
            state["gains"] = previous
            sensors = robot.read()
            _check(sensors, None, names, limits, stop)
            first = motion.at(0.0)
            start_error = float(np.max(np.abs(sensors.position - first)))
            if motion.gains is not None:
                robot.set_gains(motion.gains)
                motion_gains = robot.gains()
                state["gains"] = motion_gains
            if start_error > motion.start_tolerance:
                goals = quintic(sensors.position, first, motion.lead_in_speed, LEAD_IN_MIN_S, period)
                lead_s = len(goals) * period
                for i, g in enumerate(goals):
                    t = (i - len(goals)) * period
                    tick(t, "lead_in", g, sensors)
                    sensors = robot.read()
                    _check(sensors, state["last_goal"], names, limits, stop)
            n_play = math.floor(motion.duration / period + 1e-9) + 1
            n_hold = round(hold / period)
            for k in range(n_play + n_hold):
                t = k * period
                stage = "play" if k < n_play else "hold"
                if controller is not None:  # the closed loop also holds the end
                    goal = np.asarray(controller(k, t, sensors), float)
                else:
                    goal = motion.at(min(t, motion.duration))
                tick(t, stage, goal, sensors, base_at(t))
                sensors = robot.read()
                _check(sensors, state["last_goal"], names, limits, stop)
            # the state after the last tick
            log_final(log, motion, sensors, state, (n_play + n_hold) * period, "hold")
        except _Abort as e:
            status, cause = e.status, e.cause
        except RobotFault as e:
            status, cause = ABORTED, str(e)
        if status != COMPLETED:
            _safe_stop(robot, log, state, stand_pose, period, motion, tick)
    finally:
        if previous is not None:
            try:
                robot.set_gains(previous)
                restored = True
            except RobotFault as e:  # the bus is gone: nothing more can be written
                if cause is None:
                    status, cause = ABORTED, f"{e} (gains not restored)"
    fell = None
    falls = [s.fallen for s in log.sensors if s.fallen is not None]
    if falls:
        fell = any(falls)
    return PlayResult(status, cause, log, state["misses"], previous, motion_gains, restored, lead_s, start_error, fell)


def log_final(log: RunLog, motion: Motion, sensors: Sensors, state: dict, t: float, stage: str) -> None:
    """Append the measurement after the last goal (no goal sent: the last one is repeated)."""
    log.t.append(t)
    log.stage.append(stage)
    log.phase.append(motion.phase_at(t))
    log.base.append(None if motion.base is None else motion.base[-1].copy())
    log.sensors.append(sensors)
    log.goal.append(state["last_goal"])
    log.gains.append(state["gains"])
    log.missed.append(False)


def _safe_stop(robot: Robot, log: RunLog, state: dict, stand_pose: np.ndarray, period: float, motion, tick) -> None:
    """Hold the present pose, then settle slowly to ``stand_pose``; reading or writing stops if the robot fails.
    Further Ctrl-C are noted and ignored here: the sequence is bounded (hold + settle, a few seconds)."""
    last = log.t[-1] if log.t else 0.0
    try:
        sensors = robot.read()
        pose = np.array(sensors.position, float)
        fallback = state["last_goal"] if state["last_goal"] is not None else stand_pose
        pose = np.where(np.isfinite(pose), pose, fallback)  # a lost motor keeps its last goal
        t = last
        for _ in range(round(ABORT_HOLD_S / period)):
            t += period
            tick(t, "abort_hold", pose, sensors)
            sensors = robot.read()
        for g in quintic(pose, stand_pose, SETTLE_SPEED, SETTLE_MIN_S, period):
            t += period
            tick(t, "settle", g, sensors)
            sensors = robot.read()
        log_final(log, motion, sensors, state, t + period, "settle")
    except RobotFault:
        pass
