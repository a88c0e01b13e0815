"""A goal stream replayed in MuJoCo: the position goals a robot was sent, held between rows, as pypot holds them.

GOALS.csv has a column ``t`` [s] (strictly increasing) and one column per joint, named as pypot names the
motors (``l_knee_y``, ``abs_x``, ...), in radians or degrees (``units``). Row ``k``'s goals are the ones sent
at ``t[k]``; pypot's synchronisation loop writes the latest goals to the motors every 20 ms, so the goals in
force at time ``s`` are those of the last row with ``t <= `` the last loop tick at or before ``s`` (zero-order
hold on the 20 ms grid that starts at the first row). Columns the model lacks (the arms, the head, the torso
pitch of the lumped models) are reported in :attr:`GoalStream.ignored` and not simulated; the model's joints
the stream lacks are held at 0 (:attr:`GoalStream.held`).

Start: the robot is placed at rest in the first row's pose, its lower sole level and touching the floor,
centred on the world origin between its soles, and settles for ``settle`` s holding the first goals; that
instant is the first row's ``t``. The result has one record per row, at the row's ``t`` (the physics step
nearest to it): the joint angles, the base pose, the actuator torques and ``fallen``. The servos are the
model's (:meth:`SimModel.firmware`: the firmware loop of its servo model and registers, every physics step).

Fallen (latched): a body part other than a sole touches the floor, or the pelvis drops below
``FALL_HEIGHT_FRACTION`` of its starting height. A stream has no planned pelvis pose to compare with, unlike
a walk's replay, and its poses may tilt the pelvis far from the vertical on purpose (a crouch with 70 deg of
knee flexion), so there is no tilt criterion: a tipping robot is caught when its body reaches the floor.

Frames: world (x forward, y left, z up, floor z = 0); SI units inside; quaternions (x, y, z, w) in the CSV.
"""

from __future__ import annotations

import csv
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import read_text, write_csv
from poppy_ctrl.sim.model import FLOOR, ROOT_JOINT, SimModel
from poppy_ctrl.sim.replay import GOAL_PERIOD, SETTLE
from poppy_ctrl.walking.trajectory import BASE_COLUMNS, UNITS

FALL_HEIGHT_FRACTION = 0.5  # pelvis below this fraction of its starting height = fallen
LIMIT_TOL = 1e-9  # [rad] a goal this close outside a joint limit is on it (round-off of a degree file)
TIME_COL = "t"
MAX_DURATION = 3600.0  # [s] longest stream simulated (an hour of goals; the recording of docs/sim_to_real.md is 37 s)


@dataclass
class GoalStream:
    """N rows of goals. t (N,) [s] strictly increasing; q (N, n) [rad] in ``joint_names`` order (the model's
    joints, every one of them: ``held`` ones are 0); ``ignored``: the stream's columns the model lacks."""

    t: np.ndarray
    joint_names: list[str]
    q: np.ndarray
    ignored: list[str] = field(default_factory=list)
    held: list[str] = field(default_factory=list)


@dataclass
class GoalReplay:
    """The simulated run, one record per stream row. t (N,) [s]; q (N, n) [rad] present positions; goal (N, n)
    [rad] the goals in force just before the row; torque (N, n) [N m] actuator torques of the last physics
    step; base (N, 7) [x, y, z, qx, qy, qz, qw]; fallen (N,) bool."""

    stream: GoalStream
    joint_names: list[str]
    t: np.ndarray
    q: np.ndarray
    goal: np.ndarray
    torque: np.ndarray
    stall_torque: np.ndarray  # (n,) [N m] each joint's servo stall torque at 12 V
    base: np.ndarray
    fallen: np.ndarray
    fall_time: float | None
    fall_cause: str | None
    timestep: float
    wall_time: float


def _limits(sm: SimModel) -> dict[str, tuple[float, float]]:
    m = sm.model
    out = {}
    for j in sm.joint_names:
        lo, hi = m.jnt_range[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, j)]
        out[j] = (float(lo), float(hi))
    return out


def goal_stream(sm: SimModel, t, columns: dict[str, object], units: str = "rad", source: str = "goals") -> GoalStream:
    """Check and build a stream from ``t`` (N,) [s] and ``columns`` (pypot joint name -> N goals in ``units``).

    Raises :class:`InvalidInput` (naming the value) for: fewer than one row, non-finite or non-increasing t,
    a non-finite goal, no joint of the model, a goal outside the joint's limits in the model ``sm``."""
    if units not in UNITS:
        raise InvalidInput(f'units "{units}" is not one of {list(UNITS)}')
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 1:
        raise InvalidInput(f"{source}: t must be a list of at least one time, got shape {t.shape}")
    bad = np.flatnonzero(~np.isfinite(t))
    if bad.size:
        raise InvalidInput(f"{source}: row {bad[0] + 1}: t = {t[bad[0]]} is not finite")
    dec = np.flatnonzero(np.diff(t) <= 0)
    if dec.size:
        k = dec[0]
        raise InvalidInput(f"{source}: row {k + 2}: t = {t[k + 1]!r} s is not after the previous row's {t[k]!r} s")
    if t[-1] - t[0] > MAX_DURATION:
        raise InvalidInput(
            f"{source}: the stream lasts {t[-1] - t[0]:g} s (t from {t[0]!r} to {t[-1]!r}); at most {MAX_DURATION:g} s"
        )
    known = [j for j in sm.joint_names if j in columns]
    ignored = [c for c in columns if c not in sm.joint_names]
    if not known:
        raise InvalidInput(
            f"{source}: no column names a joint of the model (columns {list(columns)}; the model's joints "
            f"{list(sm.joint_names)})"
        )
    limits = _limits(sm)
    q = np.zeros((t.size, len(sm.joint_names)))
    for i, j in enumerate(sm.joint_names):
        if j not in columns:
            continue
        v = np.asarray(columns[j], dtype=float)
        if v.shape != t.shape:
            raise InvalidInput(f"{source}: column {j} has {v.size} values for {t.size} times")
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise InvalidInput(f"{source}: row {bad[0] + 1}, column {j}: {v[bad[0]]} is not finite")
        rad = np.radians(v) if units == "deg" else v
        lo, hi = limits[j]
        out = np.flatnonzero((rad < lo - LIMIT_TOL) | (rad > hi + LIMIT_TOL))
        if out.size:
            k = out[0]
            f = math.degrees if units == "deg" else float
            raise InvalidInput(
                f"{source}: row {k + 1}, {j} = {v[k]:g} {units} is outside its limits [{f(lo):g}, {f(hi):g}] {units}"
            )
        q[:, i] = np.clip(rad, lo, hi)
    return GoalStream(
        t=t,
        joint_names=list(sm.joint_names),
        q=q,
        ignored=ignored,
        held=[j for j in sm.joint_names if j not in columns],
    )


def read_goals(path: str | Path, sm: SimModel, units: str = "rad") -> GoalStream:
    """Read GOALS.csv (a ``t`` column and one column per pypot joint name) and check it (:func:`goal_stream`)."""
    path = Path(path)
    text = read_text(path)
    if "\x00" in text:
        raise InvalidInput(f'goals file "{path}" contains NUL bytes: it is not a CSV text file')
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if not rows:
        raise InvalidInput(f'goals file "{path}" is empty; expected a header with t and joint columns')
    header = [h.strip() for h in rows[0]]
    if TIME_COL not in header:
        raise InvalidInput(f'goals file "{path}" has no column "t" (header {",".join(header)!r})')
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise InvalidInput(f'goals file "{path}": column {dup[0]!r} appears more than once')
    data = []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise InvalidInput(f"{path}: line {lineno} has {len(row)} cells for {len(header)} columns")
        vals = []
        for name, cell in zip(header, row):
            try:
                v = float(cell)
            except ValueError:
                raise InvalidInput(f'{path}: line {lineno}, column {name}: "{cell.strip()}" is not a number') from None
            if not math.isfinite(v):
                raise InvalidInput(f'{path}: line {lineno}, column {name}: "{cell.strip()}" is not finite (NaN/inf)')
            vals.append(v)
        data.append(vals)
    if not data:
        raise InvalidInput(f'goals file "{path}" has a header but no data rows')
    a = np.array(data)
    cols = {h: a[:, i] for i, h in enumerate(header) if h != TIME_COL}
    return goal_stream(sm, a[:, header.index(TIME_COL)], cols, units, source=str(path))


def _place_on_floor(sm: SimModel, d: mujoco.MjData, root_q: int) -> None:
    """Rotate and move the free base so that the lower sole is level, touches z = 0, and the soles' midpoint
    is above the origin (the joints are already set)."""
    m = sm.model
    d.qpos[root_q : root_q + 7] = [0, 0, 1, 1, 0, 0, 0]
    mujoco.mj_kinematics(m, d)
    sites = sm.sole_sites
    low = min(sites, key=lambda s: d.site_xpos[s][2])
    z_axis = d.site_xmat[low].reshape(3, 3)[:, 2]
    # The rotation taking the sole's z axis onto the world's z axis (axis z_axis x ez, angle between them).
    quat = np.zeros(4)
    axis = np.cross(z_axis, [0.0, 0.0, 1.0])
    s = np.linalg.norm(axis)
    if s > 1e-12:
        mujoco.mju_axisAngle2Quat(quat, axis / s, math.atan2(s, z_axis[2]))
    else:
        quat[:] = [1, 0, 0, 0]
    d.qpos[root_q + 3 : root_q + 7] = quat
    mujoco.mj_kinematics(m, d)
    half = np.array([sm.sole_size[0] / 2, sm.sole_size[1] / 2])
    zmin = math.inf
    for site in sites:
        r = d.site_xmat[site].reshape(3, 3)
        for sx in (-1, 1):
            for sy in (-1, 1):
                zmin = min(zmin, float((d.site_xpos[site] + r[:, :2] @ (half * [sx, sy]))[2]))
    mid = (d.site_xpos[sites[0]] + d.site_xpos[sites[1]]) / 2
    d.qpos[root_q : root_q + 3] -= [mid[0], mid[1], zmin]
    mujoco.mj_forward(m, d)


def replay_goals(
    sm: SimModel, stream: GoalStream, settle: float = SETTLE, goal_period: float = GOAL_PERIOD
) -> GoalReplay:
    """Simulate ``stream`` on ``sm`` (see the module docstring); one record per row."""
    if list(stream.joint_names) != list(sm.joint_names):
        raise InvalidInput(f"the stream's joints {stream.joint_names} are not the model's {sm.joint_names}")
    m = sm.model
    dt = float(m.opt.timestep)
    substeps = round(goal_period / dt)
    if substeps < 1 or abs(substeps * dt - goal_period) > 1e-9:
        raise InvalidInput(f"goal period {goal_period} s is not a multiple of the timestep {dt} s")
    if not (math.isfinite(settle) and settle >= 0):
        raise InvalidInput(f"settle {settle} s must be a finite number >= 0")
    d = mujoco.MjData(m)
    root_q = sm.qpos_index(ROOT_JOINT)
    qadr = np.array([sm.qpos_index(j) for j in sm.joint_names])
    d.qpos[qadr] = stream.q[0]
    _place_on_floor(sm, d, root_q)
    fw = sm.firmware(d)  # the servos' firmware loops (poppy_ctrl.sim.firmware), run before every physics step
    fw.reset(stream.q[0])
    for _ in range(round(settle / dt)):
        fw.apply()
        mujoco.mj_step(m, d)

    t_rel = stream.t - stream.t[0]
    row_step = np.rint(t_rel / dt).astype(np.int64)  # the physics step at which each row is recorded
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
    sole_geoms = set(sm.sole_geoms)
    n, nj = len(stream.t), len(sm.joint_names)
    q = np.zeros((n, nj))
    goal = np.zeros((n, nj))
    torque = np.zeros((n, nj))
    base = np.zeros((n, 7))
    fallen = np.zeros(n, dtype=bool)
    fall_time = fall_cause = None
    z0 = float(d.qpos[root_q + 2])
    current = stream.q[0].copy()
    next_row = 0  # the first row whose goals have not been sent yet
    k = 0  # the next row to record
    step = 0
    wall0 = time.perf_counter()
    while k < n:
        if step % substeps == 0:  # a loop tick: send the latest row's goals at or before it
            while next_row < n and t_rel[next_row] <= step * dt + 1e-9:
                next_row += 1
            current = stream.q[next_row - 1]
            fw.set_goal(current)
        while k < n and row_step[k] == step:
            qw, qx, qy, qz = d.qpos[root_q + 3 : root_q + 7]
            base[k] = [*d.qpos[root_q : root_q + 3], qx, qy, qz, qw]
            q[k] = d.qpos[qadr]
            goal[k] = current
            torque[k] = d.actuator_force
            if fall_time is None:
                cause = _fall_cause(m, d, floor, sole_geoms, base[k], z0)
                if cause is not None:
                    fall_time, fall_cause = float(stream.t[k]), cause
            fallen[k] = fall_time is not None
            k += 1
        if k >= n:
            break
        fw.apply()
        mujoco.mj_step(m, d)
        step += 1
    return GoalReplay(
        stream=stream,
        joint_names=list(sm.joint_names),
        t=stream.t.copy(),
        q=q,
        goal=goal,
        torque=torque,
        stall_torque=np.array([sm.servos[j].stall_torque for j in sm.joint_names]),
        base=base,
        fallen=fallen,
        fall_time=fall_time,
        fall_cause=fall_cause,
        timestep=dt,
        wall_time=time.perf_counter() - wall0,
    )


def _fall_cause(m, d, floor: int, sole_geoms: set[int], base: np.ndarray, z0: float) -> str | None:
    for i in range(d.ncon):
        g1, g2 = d.contact[i].geom[0], d.contact[i].geom[1]
        other = g2 if g1 == floor else g1 if g2 == floor else -1
        if other >= 0 and other not in sole_geoms:
            return "body contact"
    if base[2] < FALL_HEIGHT_FRACTION * z0:
        return "pelvis height"
    return None


def sim_header(joint_names) -> list[str]:
    """Columns of the goal stream's simulation CSV."""
    return [TIME_COL, *BASE_COLUMNS, *joint_names, "fallen"]


def write_goal_sim_csv(path: str | Path, r: GoalReplay, units: str = "rad") -> None:
    """SIM.csv: one row per stream row (t, base pose, every joint's present position in ``units``, fallen)."""
    if units not in UNITS:
        raise InvalidInput(f'units "{units}" is not one of {list(UNITS)}')
    q = np.degrees(r.q) if units == "deg" else r.q
    rows = [[float(r.t[k]), *map(float, r.base[k]), *map(float, q[k]), int(r.fallen[k])] for k in range(len(r.t))]
    write_csv(path, sim_header(r.joint_names), rows)


def simulate_goals_file(goals: str, out: str, sm: SimModel, units: str = "rad", save_model: str | None = None):
    """``poppy-ctrl simulate --goals``: read, simulate, write (all outputs or none). Returns (result, summary)."""
    from poppy_ctrl.io import staged_outputs

    stream = read_goals(goals, sm, units)
    result = replay_goals(sm, stream)
    with staged_outputs([out, save_model]) as (out_path, model_path):
        write_goal_sim_csv(out_path, result, units)
        if model_path is not None:
            sm.save(model_path)
    fell = f"FELL at {result.fall_time:.2f} s ({result.fall_cause})" if result.fall_time is not None else "stayed up"
    dur = float(stream.t[-1] - stream.t[0])
    rtf = dur / result.wall_time if result.wall_time > 0 else math.inf
    summary = (
        f"{goals}: {len(stream.t)} goal rows over {dur:.2f} s simulated ({rtf:.0f}x real time): {fell}; wrote {out}"
    )
    return result, summary
