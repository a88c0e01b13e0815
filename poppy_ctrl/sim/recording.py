"""Recordings of a real Poppy made with poppy-muffin's ``PoppyWrapper.goto_position`` (garrettkatz/poppy-muffin,
MIT licence; ``scripts/poppy_wrapper.py`` writes them, ``scripts/walkscratch.py`` reads them), as arrays.

The file is a pickle (protocol 0, written by Python 2) of ``(motor_names, bufs)``: ``bufs`` is a list of phases,
each a list of moves ``(success, buffers, time_elapsed)``; ``buffers`` maps ``position``, ``speed``, ``load``,
``voltage``, ``temperature`` and ``target`` to (samples, motors) arrays (pypot's ``present_*`` registers and
``goal_position``: degrees, deg/s, % of the maximum torque, V, deg C) and ``time_elapsed`` (samples,) is the
time [s] of each sample since the move's ``goto_position`` call. A move starts when the previous one's last
sample was taken (``walkscratch.py``'s time line).

**Safety.** A pickle can run any code while it loads. :func:`load_recording` never calls ``pickle.load``: it
uses :class:`RestrictedUnpickler`, whose ``find_class`` returns only numpy's array reconstruction
(``numpy.core.multiarray._reconstruct``, ``numpy.ndarray``, ``numpy.dtype``, also under numpy 2's
``numpy._core``) and refuses every other global with :class:`~poppy_ctrl.exceptions.InvalidInput`.

**Goals.** pypot's ``goto_position`` (its default ``dummy`` behaviour) writes the motor's moving speed
``|goal - present| / duration`` and the goal itself once; the MX firmware then moves its set-point toward the
goal at that speed. So the recorded ``target`` is a step per move, and two goal streams are derived:

- ``step``: the recorded targets, one row per sample (what pypot reports as ``goal_position``);
- ``ramp``: the firmware's set-point, ASSUMED a constant-speed ramp from the first sample's position to the
  target at the moving speed pypot wrote (the move's duration is taken as its last sample's time, which is
  the requested duration when the sampling loop keeps up; speed quantised to the register's 0.114 rpm steps,
  0 = the motor's no-load speed), sampled on pypot's 20 ms loop and at every sample time.
"""

from __future__ import annotations

import importlib
import io
import math
import pickle
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model import params as P

REGISTERS = ("position", "speed", "load", "voltage", "temperature", "target")
# Globals a recording may name: numpy's array pickling (numpy 1 and numpy 2 module names). Nothing else.
ALLOWED_GLOBALS = frozenset(
    {
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
    }
)
SPEED_UNIT_DPS = 0.114 * 360.0 / 60.0  # [deg/s] one step of the MX moving-speed register (0.114 rpm)
LOOP_PERIOD = 0.02  # [s] pypot's synchronisation loop
TIME_TOL = 1e-6  # [s] two goal rows closer than this are one row
SOURCE = "garrettkatz/poppy-muffin, scripts/scratchbuf.real.pkl (MIT licence)"


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler that builds numpy arrays and plain Python containers only (``ALLOWED_GLOBALS``)."""

    def find_class(self, module: str, name: str):
        if (module, name) not in ALLOWED_GLOBALS:
            raise InvalidInput(
                f"the recording asks for {module}.{name}, which a recording never needs; refused (a pickle can "
                f"run code); allowed: {sorted('.'.join(g) for g in ALLOWED_GLOBALS)}"
            )
        if module.endswith("multiarray"):
            mod = importlib.import_module("numpy._core.multiarray" if hasattr(np, "_core") else "numpy.core.multiarray")
            return getattr(mod, name)
        return getattr(np, name)


def restricted_loads(data: bytes):
    """Unpickle ``data`` with :class:`RestrictedUnpickler` (Python 2 strings read as latin-1 bytes)."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load()
    except InvalidInput:
        raise
    except Exception as e:  # a truncated or corrupt pickle raises many types (UnpicklingError, EOFError, ...)
        raise InvalidInput(f"the recording is not a readable pickle: {type(e).__name__}: {e}") from None


@dataclass
class Recording:
    """S samples of n motors. t (S,) [s] since the first move's start; move (S,) the 0-based move of each
    sample; registers (S, n): target, position [deg, pypot user angles], speed [deg/s], load [% of max torque],
    voltage [V], temperature [deg C]; move_start, move_duration (M,) [s]."""

    motor_names: list[str]
    t: np.ndarray
    move: np.ndarray
    target: np.ndarray
    position: np.ndarray
    speed: np.ndarray
    load: np.ndarray
    voltage: np.ndarray
    temperature: np.ndarray
    move_start: np.ndarray
    move_duration: np.ndarray
    success: list[bool]

    @property
    def n_moves(self) -> int:
        return len(self.move_start)

    def column(self, register: str, joint: str) -> np.ndarray:
        return getattr(self, register)[:, self.motor_names.index(joint)]


def parse_recording(obj) -> Recording:
    """The arrays of an unpickled ``(motor_names, bufs)``; :class:`InvalidInput` naming what is malformed."""
    if not (isinstance(obj, tuple | list) and len(obj) == 2):
        raise InvalidInput("the recording must be a pair (motor_names, bufs)")
    names, phases = obj
    if not (isinstance(names, tuple | list) and names and all(isinstance(n, str) for n in names)):
        raise InvalidInput("the recording's motor_names must be a non-empty list of names")
    names = list(names)
    moves = []
    for p, phase in enumerate(phases if isinstance(phases, list | tuple) else [None]):
        if not isinstance(phase, list | tuple):
            raise InvalidInput(f"the recording's phase {p} must be a list of moves")
        moves.extend(phase)
    if not moves:
        raise InvalidInput("the recording has no moves")
    cols = {r: [] for r in REGISTERS}
    t, move, starts, durations, success = [], [], [], [], []
    start = 0.0
    for b, mv in enumerate(moves):
        if not (isinstance(mv, tuple | list) and len(mv) == 3 and isinstance(mv[1], dict)):
            raise InvalidInput(f"move {b + 1} must be (success, buffers, time_elapsed)")
        ok, bufs, elapsed = mv
        missing = [r for r in REGISTERS if r not in bufs]
        if missing:
            raise InvalidInput(f"move {b + 1} has no {missing[0]!r} buffer")
        arrs = {r: np.asarray(bufs[r], dtype=float) for r in REGISTERS}
        m = arrs["position"].shape[0]
        for r, a in arrs.items():
            if a.ndim != 2 or a.shape != (m, len(names)):
                raise InvalidInput(f"move {b + 1}: buffer {r!r} has shape {a.shape}, expected ({m}, {len(names)})")
        el = np.asarray(elapsed, dtype=float).ravel()[:m]
        if m == 0 or el.size != m or not np.all(np.isfinite(el)) or np.any(np.diff(el) <= 0):
            raise InvalidInput(f"move {b + 1}: time_elapsed must give {m} increasing finite times")
        for r in REGISTERS:
            cols[r].append(arrs[r])
        t.append(start + el)
        move.append(np.full(m, b))
        starts.append(start)
        durations.append(float(el[-1]))
        success.append(bool(ok))
        start += float(el[-1])
    return Recording(
        motor_names=names,
        t=np.concatenate(t),
        move=np.concatenate(move),
        **{r: np.vstack(cols[r]) for r in REGISTERS},
        move_start=np.array(starts),
        move_duration=np.array(durations),
        success=success,
    )


def load_recording(path: str | Path) -> Recording:
    """Read a poppy-muffin recording with the restricted unpickler (never ``pickle.load``)."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(
            f'recording "{path}" does not exist; get scripts/scratchbuf.real.pkl from garrettkatz/poppy-muffin '
            "(MIT licence) and give its path"
        )
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InvalidInput(f'recording "{path}" cannot be read: {e.strerror}') from None
    return parse_recording(restricted_loads(data))


def _no_load_speed_dps(joint: str) -> float:
    motor = P.TORSO_MOTOR if joint == P.TORSO_JOINT else P.JOINT_MOTORS.get(joint[2:], P.MX28)
    return math.degrees(motor.no_load_speed)


def goal_columns(
    rec: Recording, joints: list[str], profile: str = "ramp", first_move: int = 0
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The goal stream of ``joints`` (pypot names in the recording) as (t (N,) [s], joint -> goals (N,) [deg]),
    from the start of move ``first_move`` (0-based) to the last sample.

    ``profile``: ``step`` (the recorded targets at the sample times) or ``ramp`` (the firmware's set-point, see
    the module docstring)."""
    missing = [j for j in joints if j not in rec.motor_names]
    if missing:
        raise InvalidInput(f"the recording has no motor {missing[0]!r}; it has {rec.motor_names}")
    if not 0 <= first_move < rec.n_moves:
        raise InvalidInput(f"first move {first_move} is outside [0, {rec.n_moves - 1}]")
    idx = [rec.motor_names.index(j) for j in joints]
    sel = rec.move >= first_move
    if profile == "step":
        return rec.t[sel].copy(), {j: rec.target[sel, i].copy() for j, i in zip(joints, idx)}
    if profile != "ramp":
        raise InvalidInput(f'goal profile "{profile}" is not one of ["ramp", "step"]')
    start = rec.move_start[first_move]
    t = np.union1d(start + np.arange(0.0, rec.t[-1] - start + TIME_TOL, LOOP_PERIOD), rec.t[sel])
    keep = np.concatenate([[True], np.diff(t) > TIME_TOL])
    t = t[keep]
    move_of_t = np.clip(np.searchsorted(rec.move_start, t + TIME_TOL, side="right") - 1, 0, rec.n_moves - 1)
    first = np.array([np.flatnonzero(rec.move == b)[0] for b in range(rec.n_moves)])
    out = {}
    for j, i in zip(joints, idx):
        p0 = rec.position[first, i]  # (M,) present position when each move's goto was called
        goal = rec.target[first, i]
        dp = np.abs(goal - p0)
        speed = np.round(dp / np.maximum(rec.move_duration, TIME_TOL) / SPEED_UNIT_DPS) * SPEED_UNIT_DPS
        speed = np.where(speed <= 0, _no_load_speed_dps(j), np.minimum(speed, _no_load_speed_dps(j)))
        b = move_of_t
        travelled = speed[b] * (t - rec.move_start[b])
        out[j] = np.where(travelled >= dp[b], goal[b], p0[b] + np.sign(goal[b] - p0[b]) * travelled)
    return t, out


def write_goals_csv(path: str | Path, t: np.ndarray, columns: dict[str, np.ndarray]) -> None:
    """GOALS.csv in degrees: ``t`` and one column per joint (read by ``poppy-ctrl simulate --goals``)."""
    from poppy_ctrl.io import write_csv

    names = list(columns)
    write_csv(path, ["t", *names], [[float(t[k]), *(float(columns[n][k]) for n in names)] for k in range(len(t))])


# ============================================================================ the comparison with a simulation
FIRST_HALF_END = 30  # moves 1-30 (0-based 0..29) are the first half, 31-61 the second (the split)
COMPARED_JOINTS = (*P.leg_joint_names("left"), *P.leg_joint_names("right"), P.TORSO_JOINT)
RECORDING_P_GAIN = 160  # pypot Kp 20 (poppy-muffin's walkscratch.py sets pid (20, 0, 0)); the register is 8 Kp
TARGET_RATIO = 0.6  # the issue: sim RMS <= 0.6 x the perfect-servo RMS on knees and ankles ...
TARGET_MIN_LAG_DEG = 1.0  # ... whose real lag in the second half is over 1 deg RMS
SAMPLE_TOL = 1e-6  # [s] a simulated row is at a sample's time within this


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if x.size else math.nan


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    if a.size < 3 or np.std(a) == 0 or np.std(b) == 0:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def load_sign(joint: str) -> float:
    """ASSUMED: pypot reports ``present_load`` in the motor's raw direction (it flips positions and speeds of
    ``indirect`` motors, not the load), so the load in the joint's user direction is this sign x the register."""
    cfg = P.REAL_MOTOR_CONFIG.get(joint)
    return -1.0 if cfg is not None and cfg.orientation == "indirect" else 1.0


def sample_index(sim_t: np.ndarray, rec_t: np.ndarray) -> np.ndarray:
    """Index of the simulated row at each sample time (every sample must be a row: the goal streams of
    :func:`goal_columns` contain the sample times)."""
    i = np.clip(np.searchsorted(sim_t, rec_t - SAMPLE_TOL), 0, len(sim_t) - 1)
    if not np.all(np.abs(sim_t[i] - rec_t) <= SAMPLE_TOL):
        raise InvalidInput("the simulation has no row at some sample times; simulate a stream from goal_columns")
    return i


def compare(rec: Recording, sim_t, sim_q_deg, sim_tau_frac, sim_fallen, joint_names, first_move: int = 0) -> dict:
    """Per half and joint: the RMS [deg] of the simulated position against the measured one, of the recorded
    target against the measured one (what a perfect servo predicts), of the firmware ramp against the measured
    one, their ratio, whether the simulation was up during the whole half; and per joint, over the samples
    before the simulated fall, the correlation of the recorded load [% of max] with the simulated actuator
    torque over stall [%]. Arrays: sim_t (N,) [s], sim_q_deg (N, n), sim_tau_frac (N, n) torque / stall,
    sim_fallen (N,), columns in ``joint_names`` order."""
    sim_t = np.asarray(sim_t, dtype=float)
    sel = rec.move >= first_move
    ti = sample_index(sim_t, rec.t[sel])
    moves = rec.move[sel]
    fallen = np.asarray(sim_fallen, dtype=bool)[ti]
    ramp_t, ramp = goal_columns(rec, list(COMPARED_JOINTS), "ramp", first_move)
    halves = [("first", max(first_move, 0), FIRST_HALF_END), ("second", FIRST_HALF_END, rec.n_moves)]
    rows, loads = [], []
    for j in COMPARED_JOINTS:
        c = list(joint_names).index(j)
        meas = rec.column("position", j)[sel]
        target = rec.column("target", j)[sel]
        ramp_at = np.interp(rec.t[sel], ramp_t, ramp[j])
        simq = np.asarray(sim_q_deg)[ti, c]
        for half, a, b in halves:
            h = (moves >= a) & (moves < b)
            real = _rms(target[h] - meas[h])
            simr = _rms(simq[h] - meas[h])
            rows.append(
                {
                    "half": half,
                    "moves": f"{a + 1}-{b}",
                    "joint": j,
                    "samples": int(h.sum()),
                    "perfect_servo_rms_deg": real,
                    "ramp_rms_deg": _rms(ramp_at[h] - meas[h]),
                    "sim_rms_deg": simr,
                    "ratio": simr / real if real > 0 else math.nan,
                    "sim_up": bool(h.any() and not fallen[h].any()),
                }
            )
        up = ~fallen
        load = load_sign(j) * rec.column("load", j)[sel][up]
        tau = 100.0 * np.asarray(sim_tau_frac)[ti, c][up]
        loads.append(
            {
                "joint": j,
                "samples": int(up.sum()),
                "load_rms_pct": _rms(load),
                "sim_torque_rms_pct": _rms(tau),
                "corr_signed": _corr(load, tau),
                "corr_abs": _corr(np.abs(load), np.abs(tau)),
            }
        )
    return {"joints": rows, "loads": loads}


def meets_target(rows: list[dict]) -> dict[str, bool | None]:
    """Per knee and ankle: True/False where the issue's target applies (second half, real lag over 1 deg RMS:
    sim RMS <= 0.6 x the perfect-servo RMS and the simulated robot up), None where it does not apply."""
    out = {}
    for r in rows:
        if r["half"] != "second" or not r["joint"].endswith(("knee_y", "ankle_y")):
            continue
        if not r["perfect_servo_rms_deg"] > TARGET_MIN_LAG_DEG:
            out[r["joint"]] = None
        else:
            out[r["joint"]] = bool(r["sim_up"] and r["ratio"] <= TARGET_RATIO)
    return out
