"""The paper's balance question in physics, open vs closed loop, on every shipped walk (MuJoCo).

    .venv/bin/python experiments/closed_loop_benchmark.py --out outputs/closed_loop_benchmark   # ~10 min
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb --smoke                # < 1 min
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb --walk walk_forward_real --direction inward

For each shipped walk (tasks/walk_*.toml, generated and checked as ``poppy-ctrl walk`` does), firmware P gain
(32 = pypot's default, 128) and loop mode (open: the walk's joints streamed at 50 Hz; closed:
:class:`poppy_ctrl.walking.stabilizer.WalkStabilizer` fed with the simulated CoM state every tick):
whether the robot stays up and when it falls, and the real-time factor (simulated s / wall s, median over
``--reps`` runs; ``loop``: the stepping loop only, ``total``: with the closed loop's set-up, i.e. the servo
compensation's inverse dynamics and the CoM-shift maps). Then, at P 128, the largest push survived at the
middle of the second single support (0.1 s on the pelvis; forward, backward, outward, inward; the search of
:func:`poppy_ctrl.sim.robustness.largest_push`), open vs closed loop: the robustness figure.

Writes ``runs.csv`` (every replay), ``pushes.csv`` (every push search), then ``closed_loop_benchmark.md``
(tables from them, CPU and package versions).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.replay import replay
from poppy_ctrl.sim.robustness import DIRECTIONS, PUSH_DURATION, RESOLUTION, largest_push
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
P_GAINS = (32, 128)
PUSH_P_GAIN = 128
LOOPS = ("open", "closed")
SMOKE_WALKS = ("walk_in_place_paper",)
RUN_COLUMNS = ("walk", "model", "p_gain", "loop", "rep", "simulated_s", "loop_wall_s", "total_wall_s", "fell",
               "fall_time_s")  # fmt: skip
PUSH_COLUMNS = ("walk", "model", "loop", "direction", "t_s", "phase", "survived_n", "fell_n", "runs")


def _gains(loop: str) -> StabilizerGains | None:
    return StabilizerGains() if loop == "closed" else None


def generate(names) -> dict:
    """name -> (model, PlannedWalk) of each shipped walk, generated and checked (a failed check stops here)."""
    out = {}
    for name in names:
        sc = load_walk_scenario(ROOT / "tasks" / f"{name}.toml")
        cw = checked_walk(sc.spec)
        cw.report.raise_if_failed()
        out[name] = (sc.spec.model, planned_walk(cw.trajectory, cw.walk.robot))
        print(f"generated {name} ({cw.walk.t[-1]:.1f} s)", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--reps", type=int, default=3, help="repeats per configuration for the timing medians")
    ap.add_argument("--smoke", action="store_true", help="one walk, one repeat, one push direction, coarse search")
    ap.add_argument("--no-pushes", action="store_true", help="skip the push searches")
    ap.add_argument("--walk", action="append", metavar="NAME", help="a shipped walk (tasks/NAME.toml); repeatable")
    ap.add_argument("--direction", action="append", choices=DIRECTIONS, help="push direction; repeatable (all)")
    args = ap.parse_args(argv)
    shipped = sorted(p.stem for p in (ROOT / "tasks").glob("walk_*.toml"))
    unknown = [w for w in args.walk or () if w not in shipped]
    if unknown:
        ap.error(f"--walk {unknown[0]} is not a shipped walk; choose from {shipped}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.walk or (SMOKE_WALKS if args.smoke else shipped)
    reps = 1 if args.smoke else max(1, args.reps)
    walks = generate(names)

    runs = []
    for name, (model, walk) in walks.items():
        for p in P_GAINS:
            sm = default_model(model, p_gain=p)
            for loop in LOOPS:
                for rep in range(reps):
                    t0 = time.perf_counter()
                    r = replay(sm, walk, closed_loop=_gains(loop), model=model)
                    total = time.perf_counter() - t0
                    fell = r.fall_time is not None
                    runs.append([name, model, p, loop, rep, float(r.t[-1]), r.wall_time, total, int(fell),
                                 r.fall_time if fell else ""])  # fmt: skip
            print(f"replayed {name} at P {p}", flush=True)
    write_csv(out / "runs.csv", RUN_COLUMNS, runs)

    pushes = []
    if not args.no_pushes:
        directions = args.direction or (DIRECTIONS[:1] if args.smoke else DIRECTIONS)
        resolution = 4.0 if args.smoke else RESOLUTION
        for name, (model, walk) in walks.items():
            sm = default_model(model, p_gain=PUSH_P_GAIN)
            for loop in LOOPS:
                for d in directions:
                    res = largest_push(sm, walk, d, closed_loop=_gains(loop), model=model, resolution=resolution)
                    fell = "" if res.fell is None else res.fell
                    pushes.append([name, model, loop, d, res.t, res.phase, res.survived, fell, res.runs])
            print(f"pushed {name}", flush=True)
        write_csv(out / "pushes.csv", PUSH_COLUMNS, pushes)

    text = report(runs, pushes, names, reps)
    with atomic_write(out / "closed_loop_benchmark.md") as f:
        f.write(text)
    print(text)
    return 0


def report(runs: list, pushes: list, names, reps: int) -> str:
    lines = ["# Open vs closed loop in MuJoCo, shipped walks", ""]
    lines += [f"Real-time factor = simulated s / wall s, median of {reps} run(s); closed-loop gains: "
              f"{StabilizerGains()}.", ""]  # fmt: skip
    lines += ["| walk | P | loop | stays up | fall time [s] | RTF loop | RTF total |", "|---|---|---|---|---|---|---|"]
    for name in names:
        for p in P_GAINS:
            for loop in LOOPS:
                rows = [r for r in runs if r[0] == name and r[2] == p and r[3] == loop]
                rtf_loop = statistics.median(r[5] / r[6] for r in rows)
                rtf_total = statistics.median(r[5] / r[7] for r in rows)
                fell = rows[0][8]
                when = f"{rows[0][9]:.2f}" if fell else "-"
                lines.append(f"| {name} | {p} | {loop} | {'no' if fell else 'yes'} | {when} | "
                             f"{rtf_loop:.1f} | {rtf_total:.1f} |")  # fmt: skip
    for p in P_GAINS:
        for loop in LOOPS:
            up = sum(1 for n in names if not next(r for r in runs if r[0] == n and r[2] == p and r[3] == loop)[8])
            lines.append(f"\nP {p}, {loop} loop: {up} of {len(names)} walks stay up.")
    if pushes:
        lines += ["", f"Largest push survived at mid single support (P {PUSH_P_GAIN}, {PUSH_DURATION} s on the pelvis, "
                  "force [N]; impulse = force x duration); ratio = closed / open:", ""]  # fmt: skip
        dirs = [d for d in DIRECTIONS if any(r[3] == d for r in pushes)]
        lines += ["| walk | " + " | ".join(f"{d} open | {d} closed" for d in dirs) + " | median ratio |"]
        lines += ["|---|" + "---|---|" * len(dirs) + "---|"]
        for name in names:
            cells, ratios = [], []
            for d in dirs:
                o = next(r[6] for r in pushes if r[0] == name and r[2] == "open" and r[3] == d)
                c = next(r[6] for r in pushes if r[0] == name and r[2] == "closed" and r[3] == d)
                cells += [f"{o:.1f}", f"{c:.1f}"]
                ratios.append(c / o if o > 0 else float("inf"))
            lines.append(f"| {name} | " + " | ".join(cells) + f" | {statistics.median(ratios):.1f} |")
    lines += ["", "| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in machine_environment(["mujoco", "numpy", "pin"])]
    load = os.getloadavg()
    lines.append(f"| load average at the end (1/5/15 min) | {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
