"""``play --log``: one CSV row per control tick of a :class:`~poppy_ctrl.robot_io.player.RunLog`, written atomically.

Columns: ``t`` [s] (0 at the motion's first frame; the lead-in is negative), ``stage`` (lead_in, play, hold,
abort_hold, settle), ``phase`` (the walk's support phase, empty for a Move), the back end's extra measurements
(the simulator: ``base_x .. base_qw`` the pelvis pose, ``l_force_* r_force_*`` the soles' contact forces [N]),
then per joint ``<joint>`` the present position [rad] (empty when the motor did not answer), ``goal_<joint>``
the goal sent at this tick [rad], ``temp_<joint>`` [C] (empty where not measured), ``p_<joint>``, ``i_<joint>``,
``d_<joint>`` (firmware registers) and ``torque_limit_<joint>`` (fraction); then ``voltage`` [V], the IMU
(``imu_qx .. imu_qw`` orientation, ``imu_wx .. imu_wz`` [rad/s]), ``deadline_missed`` (0/1) and, from the
simulator, ``fallen`` (0/1). A sim run's log is therefore a ``sim`` trajectory for ``poppy-ctrl view``.
"""

from __future__ import annotations

import math
from pathlib import Path

from poppy_ctrl.io import write_csv
from poppy_ctrl.robot_io.player import RunLog

IMU_COLUMNS = ("imu_qx", "imu_qy", "imu_qz", "imu_qw", "imu_wx", "imu_wy", "imu_wz")


def _num(v) -> float | str:
    v = float(v)
    return v if math.isfinite(v) else ""


def log_rows(log: RunLog) -> tuple[list[str], list[list]]:
    """(header, rows) of the log (see the module docstring)."""
    names = list(log.joint_names)
    extra_keys: list[str] = []
    for s in log.sensors:
        for k in s.extra:
            if k not in extra_keys:
                extra_keys.append(k)
    has_fallen = any(s.fallen is not None for s in log.sensors)
    header = ["t", "stage", "phase", *extra_keys, *names]
    header += [f"goal_{j}" for j in names] + [f"temp_{j}" for j in names]
    for reg in ("p", "i", "d", "torque_limit"):
        header += [f"{reg}_{j}" for j in names]
    header += ["voltage", *IMU_COLUMNS, "deadline_missed"] + (["fallen"] if has_fallen else [])
    rows = []
    for k in range(len(log)):
        s = log.sensors[k]
        gains = log.gains[k] or {}
        row = [float(log.t[k]), log.stage[k], log.phase[k]]
        row += [_num(s.extra[c]) if c in s.extra else "" for c in extra_keys]
        row += [_num(v) for v in s.position]
        row += [_num(v) for v in log.goal[k]] if log.goal[k] is not None else [""] * len(names)
        row += [_num(v) for v in s.temperature]
        for reg in ("p", "i", "d", "torque_limit"):
            row += [getattr(gains[j], reg) if j in gains else "" for j in names]
        row.append(_num(s.voltage))
        if s.imu is None:
            row += [""] * len(IMU_COLUMNS)
        else:
            row += [_num(v) for v in (*s.imu.orientation, *s.imu.angular_rate)]
        row.append(int(log.missed[k]))
        if has_fallen:
            row.append("" if s.fallen is None else int(s.fallen))
        rows.append(row)
    return header, rows


def write_run_log(path: str | Path, log: RunLog) -> Path:
    """Write the log to ``path`` atomically (all of it or nothing)."""
    header, rows = log_rows(log)
    write_csv(path, header, rows)
    return Path(path)
