"""Walk engine benchmark: the per-tick compute time of :class:`poppy_ctrl.walking.engine.WalkEngine` on a
velocity-command walk, with the planner inline (each window planned in the tick that starts it: the offline
``walk --command``) and in a process of its own with the ticks paced at the control rate (a robot's loop:
``walk --command --live``), in one run. Target: p99 <= 2 ms per 20 ms tick for the live loop.

Each engine first walks a short warm-up walk (not measured: the planner process' start, the swing NLP's first
solves), then the measured command. Per model and planner: ticks, per-tick median, p99, max [ms], planning
time per step (median, max [ms]) and whether the walk passed every independent check. Prints the table (with
the environment) and writes it to ``OUT/walk_engine_benchmark.md``.

Usage: ``.venv/bin/python experiments/walk_engine_benchmark.py --out outputs/walk_engine [--model real]
[--command "0:0.05,0,0;4:0.05,0,10;8:0,0,0"] [--duration 10]``
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.walking.checked import check_generated  # noqa: E402
from poppy_ctrl.walking.engine import WalkEngine, parse_commands, run_commands  # noqa: E402

WARM_UP = "0:0.03,0,5"  # a short arc, not measured
WARM_UP_S = 2.0


def measure(model: str, planner: str, command: str, duration: float) -> dict:
    with WalkEngine(model=model, planner=planner) as engine:
        run_commands(engine, parse_commands(WARM_UP), WARM_UP_S)
        n_plans = len(engine.plan_times)
        ticks = run_commands(engine, parse_commands(command), engine.t + duration, realtime=planner == "process")
        ms = 1000 * np.array([tk.compute_s for tk in ticks])
        plan = 1000 * np.array(engine.plan_times[n_plans:])
        passed = check_generated(engine.walk(ticks)).report.passed
    return {"model": model, "planner": planner, "ticks": len(ticks), "median": np.median(ms),
            "p99": np.percentile(ms, 99), "max": ms.max(), "plan_median": np.median(plan), "plan_max": plan.max(),
            "passed": passed}  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--model", action="append", choices=("paper", "real"), help="repeatable (default: both)")
    ap.add_argument("--command", default="0:0.05,0,0;4:0.05,0,10;8:0,0,0", help="T:VX,VY,YAW_RATE;...")
    ap.add_argument("--duration", type=float, default=10.0, help="[s] of commands")
    args = ap.parse_args(argv)
    rows = [measure(m, p, args.command, args.duration) for m in args.model or ["paper", "real"]
            for p in ("inline", "process")]  # fmt: skip
    lines = [
        f"Walk engine per-tick compute time, command `{args.command}` for {args.duration} s (then stop), after a "
        "warm-up walk; `process`: the planner in its own process, ticks paced at the control rate.",
        "",
        "| model | planner | ticks | tick median [ms] | tick p99 [ms] | tick max [ms] "
        "| plan per step median / max [ms] | checks |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['model']} | {r['planner']} | {r['ticks']} | {r['median']:.2f} | {r['p99']:.2f} | {r['max']:.1f} | "
            f"{r['plan_median']:.0f} / {r['plan_max']:.0f} | {'pass' if r['passed'] else 'FAIL'} |"
        )
    lines += ["", "Environment: " + ", ".join(f"{k} {v}" for k, v in environment(["pin", "casadi", "daqp"]))]
    text = "\n".join(lines) + "\n"
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "walk_engine_benchmark.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
