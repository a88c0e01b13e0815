"""Speed and outcome of the MuJoCo open-loop replay on the synthetic scenarios (walks do not exist yet).

    .venv/bin/python experiments/simulate_benchmark.py --out outputs/simulate_benchmark     # ~1-2 min
    .venv/bin/python experiments/simulate_benchmark.py --out /tmp/sim_bench --smoke         # a few s

For each model (paper, real), physics timestep (2 ms default, 1 ms) and scenario of
:mod:`poppy_ctrl.sim.scenarios` (stand, squat, lean; 5 s each + 1 s hold): the real-time factor of
``poppy_ctrl.sim.replay.replay`` (simulated seconds per wall-clock second, median over ``--reps`` runs, the
whole replay including recording), whether the robot fell and when, and the largest push it survives
standing (a 0.2 s sideways push on the pelvis at t = 1 s, bisection on the force). Also the firmware P gain
needed to hold each scenario (the servo model's stiffness is the limiting factor, see poppy_ctrl/sim/README.md).
Loop mode: open loop only (closed loop needs walks and a controller).

Writes ``runs.csv`` (every run), then ``simulate_benchmark.md`` (tables from it, CPU and package versions).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.sim.model import MODELS, default_model
from poppy_ctrl.sim.replay import Push, replay
from poppy_ctrl.sim.scenarios import SCENARIOS, synthesize

TIMESTEPS = (0.002, 0.001)  # [s]
DURATION, SMOKE_DURATION = 5.0, 1.0  # [s] per scenario
PUSH_T, PUSH_DURATION = 1.0, 0.2  # [s]
PUSH_MAX = 80.0  # [N] upper end of the bisection
PUSH_ITERS, SMOKE_PUSH_ITERS = 6, 2
P_GAINS = (32, 40, 48, 64)  # firmware P registers tried for "P needed"
RUN_COLUMNS = ("model", "timestep_s", "scenario", "rep", "simulated_s", "wall_s", "rtf", "fell", "fall_time_s")


def largest_push(model: str, timestep: float, iters: int, duration: float) -> float:
    """The largest sideways force [N] (0.2 s at t = 1 s) the standing robot survives, by bisection."""
    sm = default_model(model, timestep=timestep)
    stand = synthesize(sm, "stand", duration)
    lo, hi = 0.0, PUSH_MAX
    if replay(sm, stand, hold=0.0).fall_time is not None:
        return 0.0
    for _ in range(iters):
        mid = (lo + hi) / 2
        r = replay(sm, stand, pushes=[Push(PUSH_T, 0.0, mid, PUSH_DURATION)], hold=0.0)
        lo, hi = (mid, hi) if r.fall_time is None else (lo, mid)
    return lo


def p_needed(model: str, scenario: str, duration: float) -> str:
    for p in P_GAINS:
        sm = default_model(model, p_gain=p)
        if replay(sm, synthesize(sm, scenario, duration)).fall_time is None:
            return str(p)
    return f"> {P_GAINS[-1]}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--reps", type=int, default=5, help="repeats per configuration for the timing medians")
    ap.add_argument("--smoke", action="store_true", help="1 s scenarios, 1 repeat, coarse push search")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    duration = SMOKE_DURATION if args.smoke else DURATION
    reps = 1 if args.smoke else max(1, args.reps)

    runs = []
    for model in MODELS:
        for ts in TIMESTEPS:
            sm = default_model(model, timestep=ts)
            for scenario in SCENARIOS:
                walk = synthesize(sm, scenario, duration)
                for rep in range(reps):
                    r = replay(sm, walk)
                    fell = r.fall_time is not None
                    ft = r.fall_time if fell else ""
                    runs.append(
                        [model, ts, scenario, rep, float(r.t[-1]), r.wall_time, r.real_time_factor, int(fell), ft]
                    )
    write_csv(out / "runs.csv", RUN_COLUMNS, runs)

    lines = ["# MuJoCo open-loop replay benchmark", ""]
    lines += [
        "Loop mode: open loop (50 Hz zero-order-hold goals). Real-time factor = simulated s / wall s, median.",
        "",
    ]
    lines += [
        "| model | timestep | scenario | RTF median | RTF min | fell | fall time [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for model in MODELS:
        for ts in TIMESTEPS:
            for scenario in SCENARIOS:
                rows = [r for r in runs if r[0] == model and r[1] == ts and r[2] == scenario]
                rtf = [r[6] for r in rows]
                fell = rows[0][7]
                lines.append(
                    f"| {model} | {ts * 1e3:g} ms | {scenario} | {statistics.median(rtf):.1f} | {min(rtf):.1f} | "
                    f"{'yes' if fell else 'no'} | {rows[0][8] if fell else '-'} |"
                )
    iters = SMOKE_PUSH_ITERS if args.smoke else PUSH_ITERS
    lines += ["", f"Largest sideways push survived standing ({PUSH_DURATION} s at t = {PUSH_T} s, bisection):", ""]
    lines += ["| model | timestep | force [N] | impulse [N s] |", "|---|---|---|---|"]
    for model in MODELS:
        for ts in TIMESTEPS:
            f = largest_push(model, ts, iters, max(duration, 2.0))
            lines.append(f"| {model} | {ts * 1e3:g} ms | {f:.1f} | {f * PUSH_DURATION:.2f} |")
    lines += ["", "Lowest firmware P gain (of " + ", ".join(map(str, P_GAINS)) + ") that holds each scenario:", ""]
    lines += ["| model | " + " | ".join(SCENARIOS) + " |", "|---|" + "---|" * len(SCENARIOS)]
    for model in MODELS:
        lines.append(f"| {model} | " + " | ".join(p_needed(model, s, duration) for s in SCENARIOS) + " |")
    lines += ["", "| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in machine_environment(["mujoco", "numpy"])]
    load = os.getloadavg()
    lines.append(f"| load average at the end (1/5/15 min) | {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} |")
    text = "\n".join(lines) + "\n"
    with atomic_write(out / "simulate_benchmark.md") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
