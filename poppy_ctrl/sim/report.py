"""What a simulated run says: the per-tick CSV and the JSON report (fall, slip, tracking, saturation, CoM/ZMP).

Metrics other than the fall itself are taken over the ticks before the fall (all ticks if the robot stays up):
after a fall they would measure the fall, not the walk.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.sim.replay import FALL_HEIGHT_DROP, FALL_TILT, SimResult, legs_p_register
from poppy_ctrl.walking.servo_integral import soft_servo_dcm_scale
from poppy_ctrl.walking.stabilizer import encoder_only_dcm_scale
from poppy_ctrl.walking.trajectory import BASE_COLUMNS, COM_COLUMNS, SOLE_COLUMNS, UNITS, ZMP_COLUMNS

FORCE_COLUMNS = ("l_force_x", "l_force_y", "l_force_z", "r_force_x", "r_force_y", "r_force_z")
# Run columns (the same on every row): servo model, firmware registers and torque limit (or "per-joint", then
# the report has them), the closed loop's state source ("none" open loop) and the fall's cause (empty if none);
# then per tick the joints whose torque reached the limit (space-separated).
RUN_COLUMNS = ("servo_model", "p_gain", "i_gain", "d_gain", "torque_limit", "state", "fall_cause", "saturated")
SUPPORT = {"double": (0, 1), "left": (0,), "right": (1,)}
SOLE_NAMES = ("l_sole", "r_sole")


def sim_header(joint_names) -> list[str]:
    """Columns of the simulation CSV: a walk CSV (zmp_* = the measured CoP) plus contact forces and ``fallen``."""
    return [
        "t",
        "phase",
        *BASE_COLUMNS,
        *joint_names,
        *COM_COLUMNS,
        *ZMP_COLUMNS,
        *SOLE_COLUMNS,
        *FORCE_COLUMNS,
        "fallen",
        *RUN_COLUMNS,
    ]


def write_sim_csv(path: str | Path, r: SimResult, units: str = "rad", model: str | None = None) -> None:
    """One row per goal tick. zmp_x/zmp_y are empty when no sole touches the floor. The first line is the
    metadata comment (``kind=sim``, ``model`` when given, ``units``; see :mod:`poppy_ctrl.io`)."""
    assert units in UNITS
    q = np.degrees(r.q) if units == "deg" else r.q
    gains = list(r.motor_gains.values())
    if gains and all(g == gains[0] for g in gains):
        g = gains[0]
        regs = [g.p, g.i, g.d, float(g.torque_limit)]
    else:
        regs = ["per-joint"] * 4
    run = [r.servo_model, *regs, r.state or "none", fall_cause(r) or ""]
    sat = r.saturated if r.saturated is not None else np.zeros((len(r.t), len(r.joint_names)), dtype=bool)
    rows = []
    for k in range(len(r.t)):
        cop = ["", ""] if np.isnan(r.cop[k, 0]) else [float(r.cop[k, 0]), float(r.cop[k, 1])]
        rows.append(
            [
                float(r.t[k]),
                r.phase[k],
                *map(float, r.base[k]),
                *map(float, q[k]),
                *map(float, r.com[k]),
                *cop,
                *map(float, r.soles[k].ravel()),
                *map(float, r.force[k].ravel()),
                int(r.fallen[k]),
                *run,
                " ".join(j for i, j in enumerate(r.joint_names) if sat[k, i]),
            ]
        )
    write_csv(path, sim_header(r.joint_names), rows, meta={"kind": "sim", "model": model, "units": units})


def _segments(phase: list[str], n: int) -> list[tuple[str, int, int]]:
    """Contiguous runs of one phase over the first ``n`` ticks: (phase, first, last) tick indices."""
    out, start = [], 0
    for k in range(1, n + 1):
        if k == n or phase[k] != phase[start]:
            out.append((phase[start], start, k - 1))
            start = k
    return out


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"max_m": None, "rms_m": None}
    return {"max_m": float(np.max(err)), "rms_m": float(math.sqrt(np.mean(err**2)))}


def _closed_loop_record(r, sm) -> dict | None:
    """The closed loop's gains, and the DCM gain actually applied: while an I register is cancelled (scaled up below
    P 48), and on the encoders alone (scaled down above P 48)."""
    if r.gains is None:
        return None
    out = dataclasses.asdict(r.gains)
    dcm = r.gains.dcm
    if r.gains.cancel_integral and r.gains.soft_dcm_scale and any(sm.ki(j) > 0 for j in sm.joint_names):
        dcm = dcm * soft_servo_dcm_scale(legs_p_register(sm))  # the I register cancelled: P servos
        out["dcm_applied_integral_cancelled"] = dcm
    if r.state == "estimated" and not r.imu:
        out["dcm_applied_encoders_only"] = dcm * encoder_only_dcm_scale(legs_p_register(sm))
    return out


def _gains_record(sm) -> dict:
    """The firmware registers and torque limit: one entry if every joint has the same, else per joint."""
    if sm is None:
        return {}
    g = {j: dataclasses.asdict(v) for j, v in sm.gains.items()}
    values = list(g.values())
    same = all(v == values[0] for v in values)
    return {"servo_model": sm.servo_model, "gains": values[0] if same else g, "backlash": sm.backlash,
            "encoder_quantised": sm.quantise}  # fmt: skip


def fall_cause(r: SimResult) -> str | None:
    """The fall as one phrase: the criterion, the tilt direction and the joints saturated just before it."""
    if r.fall_time is None:
        return None
    text = r.fall_cause or "fall"
    if r.fall_tilt_direction:
        text += f", tipping {r.fall_tilt_direction}"
    if r.fall_saturated:
        text += f", saturated: {' '.join(r.fall_saturated)}"
    return text


def build_report(r: SimResult, source: str = "", model: str = "", sm=None, stance: bool = False) -> dict:
    """The run's report (see the module docstring). ``sm``: the SimModel it ran on (servo model, gains);
    ``stance``: also the linearised growth rate of the walk's first (double-support) stance
    (:func:`poppy_ctrl.sim.stability.stance_growth_rate`), and where the closed loop cancels an I register
    also with that cancellation in it (``stance_integral_cancelled``)."""
    n = len(r.t) if r.fall_time is None else int(np.searchsorted(r.t, r.fall_time))
    n = max(n, 1)
    slip = []
    for phase, a, b in _segments(r.phase, n):
        entry = {"phase": phase, "t_start": float(r.t[a]), "t_end": float(r.t[b])}
        for s, name in enumerate(SOLE_NAMES):
            if s in SUPPORT[phase]:
                d = np.linalg.norm(r.soles[a : b + 1, s, :2] - r.soles[a, s, :2], axis=1)
                entry[f"{name}_slip_m"] = float(d.max())
            else:
                entry[f"{name}_slip_m"] = None
        slip.append(entry)
    slips = [v for e in slip for k, v in e.items() if k.endswith("_slip_m") and v is not None]
    err = r.q[:n] - r.plan_q[:n]
    tracking = {
        j: {"max_rad": float(np.max(np.abs(err[:, i]))), "rms_rad": float(math.sqrt(np.mean(err[:, i] ** 2)))}
        for i, j in enumerate(r.joint_names)
    }
    com_err = np.linalg.norm(r.com[:n] - r.plan_com[:n], axis=1)
    com_xy = np.linalg.norm(r.com[:n, :2] - r.plan_com[:n, :2], axis=1)
    has_cop = ~np.isnan(r.cop[:n, 0])
    zmp_err = np.linalg.norm(r.cop[:n][has_cop] - r.plan_zmp[:n][has_cop], axis=1)
    est = None
    if r.est_com is not None:
        ok = ~np.isnan(r.est_com[: n - 1, 0])
        e = np.linalg.norm(r.est_com[: n - 1][ok, :2] - r.com[: n - 1][ok, :2], axis=1)
        est = {"com_xy_error": _stats(e), "ticks": int(ok.sum())}
    out = {
        "input": source,
        "model": model,
        **_gains_record(sm),
        "loop": r.loop,
        "state": r.state,
        "imu": r.imu,
        "closed_loop": _closed_loop_record(r, sm),
        "estimator": est,
        "timestep_s": r.timestep,
        "goal_period_s": r.goal_period,
        "simulated_s": float(r.t[-1]),
        "walk_duration_s": r.walk.duration,
        "fell": r.fall_time is not None,
        "fall_time_s": r.fall_time,
        "fall_cause": fall_cause(r),
        "fall_criterion": r.fall_cause,
        "fall_tilt_direction": r.fall_tilt_direction,
        "fall_saturated_joints": r.fall_saturated,
        "fall_criteria": {
            "pelvis_below_plan_m": FALL_HEIGHT_DROP,
            "pelvis_tilt_from_plan_deg": math.degrees(FALL_TILT),
            "non_sole_floor_contact": True,
        },
        "metrics_until_s": float(r.t[n - 1]),
        "sole_slip": slip,
        "max_sole_slip_m": max(slips) if slips else None,
        "joint_tracking": tracking,
        "max_tracking_error_rad": float(np.max(np.abs(err))),
        "saturation_s": r.saturation_time,
        "com_deviation": {"3d": _stats(com_err), "xy": _stats(com_xy)},
        "zmp_deviation_xy": {**_stats(zmp_err), "ticks_with_contact": int(has_cop.sum())},
        "pushes": [{"t_s": p.t, "fx_n": p.fx, "fy_n": p.fy, "duration_s": p.duration} for p in r.pushes],
        "real_time_factor": r.real_time_factor,
    }
    if stance:
        from poppy_ctrl.sim.stability import stance_growth_rate

        st = stance_growth_rate(sm, r.walk)
        out["stance"] = dataclasses.asdict(st)
        if r.gains is not None and r.gains.cancel_integral and any(sm.ki(j) > 0 for j in sm.joint_names):
            # the run's loop cancels the I register: the stance with that cancellation (the other goals held)
            cancelled = stance_growth_rate(sm, r.walk, cancel_integral=True)
            out["stance_integral_cancelled"] = dataclasses.asdict(cancelled)
    return out


def write_report(path: str | Path, report: dict) -> None:
    with atomic_write(path) as f:
        json.dump(report, f, indent=2)
        f.write("\n")
