"""One point of a sweep: generate -> check -> simulate -> pushes, as a pure function of its :class:`PointTask`.

This module imports no Dask: a point runs the same in a worker, in a test or at a prompt. It goes through the
public API the CLI uses (the walk loader, :func:`poppy_ctrl.walking.checked.checked_walk`,
:func:`poppy_ctrl.sim.model.default_model`, :func:`poppy_ctrl.sim.replay.replay`,
:mod:`poppy_ctrl.sim.robustness`). What is costly to build and does not depend on the point (the walk
generator with its compiled tick function and swing cache, the lumped robot, the MuJoCo model of each P gain
and timestep) is built once per process and kept (:func:`cached_generator`, :func:`cached_sim_model`): a Dask
worker process builds it on its first point and reuses it for every later one.

A point that cannot be walked (a value the walk loader refuses, a walk that fails a check, a push support the
walk does not have) is a row with ``status = "infeasible"`` and the reason; an unexpected error is a row with
``status = "error"`` (the exception's type and message), so one bad point never stops a sweep.

Nothing in a point draws random numbers today (generation, MuJoCo and the closed loop are deterministic); each
task still carries its seed (from the sweep's seed and the point's index), recorded in its row, for models
that will.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass

from poppy_ctrl.exceptions import PoppyCtrlError

STATUSES = ("ok", "infeasible", "error")


@dataclass(frozen=True)
class PointTask:
    """What a worker needs for one point: the base walk's data and file, the point's values, the settings."""

    index: int
    seed: int
    values: dict
    base: dict
    base_path: str
    simulate: dict
    pushes: dict | None
    command: dict | None = None  # a velocity-command base (poppy_ctrl.walking.engine) instead of a walk file


@functools.lru_cache(maxsize=8)
def cached_generator(model: str, stepper: str):
    """The process's walk generator of ``model`` and ``stepper`` (compiled tick function, swing cache)."""
    from poppy_ctrl.walking.generator import WalkGenerator

    return WalkGenerator(model, stepper=stepper)


@functools.lru_cache(maxsize=4)
def cached_robot(model: str):
    from poppy_ctrl.sim.walk_csv import walk_robot

    return walk_robot(model)


@functools.lru_cache(maxsize=32)
def cached_sim_model(model: str, timestep: float, p_gain: int, servo: str = "m1"):
    """The process's MuJoCo model of ``model`` at ``timestep`` [s], firmware P register ``p_gain`` and servo
    model ``servo``."""
    from poppy_ctrl.sim.model import default_model

    return default_model(model, timestep=timestep, p_gain=p_gain, servo_model=servo)


def steady_speed(t, phase, com, plan_com) -> float | None:
    """Mean CoM speed [m/s] along the walk's direction (the planned CoM's start -> end; +x for a walk in
    place) from the first to the last single-support tick (None without two): the stepping, without the
    stands at both ends and without the sideways sway."""
    idx = [k for k, p in enumerate(phase) if p != "double"]
    if len(idx) < 2 or t[idx[-1]] <= t[idx[0]]:
        return None
    a, b = idx[0], idx[-1]
    d = plan_com[-1, :2] - plan_com[0, :2]
    n = math.hypot(*d)
    u = d / n if n > 1e-6 else (1.0, 0.0)
    return float((com[b, 0] - com[a, 0]) * u[0] + (com[b, 1] - com[a, 1]) * u[1]) / float(t[b] - t[a])


def _engine_walk(task: PointTask):
    """The walk engine steered by the point's velocity command (as ``poppy-ctrl walk --command``), checked."""
    from poppy_ctrl.walking.checked import check_generated
    from poppy_ctrl.walking.engine import DEFAULT_TIMING, WalkEngine, run_commands
    from poppy_ctrl.walking.footsteps import Timing

    c = {**task.command, **{k.split(".", 1)[1]: v for k, v in task.values.items() if k.startswith("command.")}}
    timing = {f: getattr(DEFAULT_TIMING, f) for f in ("single", "double", "start", "end")}
    timing.update({k.split(".", 1)[1]: v for k, v in task.values.items() if k.startswith("timing.")})
    with WalkEngine(model=c["model"], timing=Timing(**timing)) as engine:
        ticks = run_commands(engine, [(0.0, c["vx"], c["vy"], math.radians(c["yaw_rate_deg"]))], c["duration"])
        return check_generated(engine.walk(ticks))


def run_point(task: PointTask) -> dict:
    """The row of one point (columns: :func:`poppy_ctrl.sweep.results.columns`; absent keys are empty)."""
    row: dict = {"point": task.index, "seed": task.seed, **task.values, "status": "ok", "reason": ""}
    cpu0 = time.process_time()
    try:
        _run(task, row)
    except PoppyCtrlError as e:
        row.update(status="infeasible", reason=f"{type(e).__name__}: {e}")
    except Exception as e:  # a bug in one point is reported in its row, not raised into the sweep
        row.update(status="error", reason=f"{type(e).__name__}: {e}")
    row["cpu_s"] = time.process_time() - cpu0  # the worker process's CPU time: the cost on a free core
    return row


def _run(task: PointTask, row: dict) -> None:
    from poppy_ctrl.scenarios.sweep import with_walk_values
    from poppy_ctrl.scenarios.walk import walk_scenario_from_dict
    from poppy_ctrl.walking.checked import checked_walk

    t0 = time.perf_counter()
    if task.command is not None:
        result, name, stepper = _engine_walk(task), "command", "qp"
    else:
        scenario = walk_scenario_from_dict(with_walk_values(task.base, task.values), task.base_path)
        name, stepper = scenario.name, scenario.stepper
        result = checked_walk(scenario.spec, stepper, generator=cached_generator(scenario.spec.model, stepper))
    spec = result.walk.spec
    row["generation_s"] = time.perf_counter() - t0
    report = result.report
    failed = [c.name for c in report.failed]
    row["generated"] = not failed
    row["failed_checks"] = ";".join(failed)
    summary = result.summary(name, stepper)
    row["duration_s"] = summary["duration_s"]
    row["distance_m"] = summary["distance_m"]
    row["plan_speed_m_s"] = summary["speed_m_s"]
    row["min_zmp_margin_m"] = float(report.min_zmp_margin)
    joint, peak = max(report.peak_torque_ratio.items(), key=lambda kv: kv[1])
    row["peak_torque_ratio"], row["peak_torque_joint"] = float(peak), joint
    for j, v in report.rms_torque_ratio.items():
        row[f"rms_torque_ratio_{j}"] = float(v)
    if failed:
        row.update(status="infeasible", reason="the walk fails its checks: " + ", ".join(failed))
        return

    from poppy_ctrl.sim.replay import Push, replay
    from poppy_ctrl.sim.robustness import PUSH_DURATION, largest_push, push_vector, single_support_middles
    from poppy_ctrl.sim.walk_csv import planned_walk
    from poppy_ctrl.walking.stabilizer import StabilizerGains

    settings = {**task.simulate, **{k.split(".", 1)[1]: v for k, v in task.values.items() if k.startswith("simulate.")}}
    model = spec.model
    sm = cached_sim_model(model, float(settings["timestep"]), round(settings["p_gain"]), settings["servo"])
    walk = planned_walk(result.trajectory, cached_robot(model))
    gains = None
    if settings["loop"] == "closed":
        gains = StabilizerGains(dcm=float(settings["dcm_gain"]), servo_feedforward=bool(settings["servo_feedforward"]))
    hold = float(settings["hold"])
    imu = None
    if settings.get("imu", False):
        from poppy_ctrl.sim.sensors import ImuSpec

        imu = ImuSpec()
    sims, sim_s = 0, 0.0

    def simulate(pushes=()):
        nonlocal sims, sim_s
        loop = {} if gains is None else {"state": settings["state"], "seed": task.seed, "imu": imu}
        r = replay(sm, walk, pushes=pushes, hold=hold, closed_loop=gains, model=model, **loop)
        sims, sim_s = sims + 1, sim_s + r.wall_time
        return r

    sim = simulate()
    fell = sim.fall_time is not None
    row.update(fell=fell, fall_time_s=sim.fall_time, fall_cause=sim.fall_cause or "")
    row["steady_speed_m_s"] = None if fell else steady_speed(sim.t, sim.phase, sim.com, sim.plan_com)
    if task.pushes is not None:
        p = task.pushes
        middles = single_support_middles(walk)
        support = int(p["support"])
        if support >= len(middles):
            from poppy_ctrl.exceptions import InvalidInput

            raise InvalidInput(f"pushes.support = {support}: the walk has {len(middles)} single supports")
        margins = {}
        for d in p["directions"]:
            if fell:
                margins[d] = 0.0
            elif p["mode"] == "threshold":
                phase, t_mid = middles[support]
                t_push = max(0.0, t_mid - PUSH_DURATION / 2)
                margins[d] = 0.0
                for force in p["forces"]:  # increasing: stop at the first that falls
                    push = Push(t_push, *push_vector(d, phase, float(force)), PUSH_DURATION)
                    if simulate([push]).fall_time is not None:
                        break
                    margins[d] = float(force)
            else:
                t1 = time.perf_counter()
                res = largest_push(sm, walk, d, support=support, closed_loop=gains, model=model,
                                   push_max=float(p["push_max"]), resolution=float(p["resolution"]),
                                   state=settings["state"], imu=imu)  # fmt: skip
                sims, sim_s = sims + res.runs, sim_s + (time.perf_counter() - t1)
                margins[d] = float(res.survived)
            row[f"push_{d}_n"] = margins[d]
        row["min_push_n"] = min(margins.values())
    row["sims"], row["simulation_s"] = sims, sim_s
