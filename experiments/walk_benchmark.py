"""Walk benchmark: every shipped walk scenario, generated and checked, in one run.

Per scenario and whole-body tracker (ours, ``qp``, and Placo's): walk duration, generation time and its
ratio to real time (target: >= 50x faster than real time), both wall time (the checked run) and CPU time
(``time.process_time``, median of ``--repeat`` generations with the warm generator: wall time on a shared
machine counts the other processes' load; the repeated generations also re-use the CoM plan's QP structure,
~15 ms of a forward walk's), min multibody ZMP margin, peak torque ratio
(joint), max stance slip, CoM tracking error (the multibody CoM of the written samples against the plan) and
whether every check passed. Writes
``walk_benchmark.csv`` (the data) then ``walk_benchmark.md`` (the table, with the environment).

Usage: ``.venv/bin/python experiments/walk_benchmark.py --out outputs/walk_benchmark [--smoke] [--scenario NAME]
[--repeat 3]``
(``--smoke``: the two in-place walks only; ``--scenario forward_real``: ``tasks/walk_forward_real.toml`` only,
repeatable).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.io import atomic_write, write_csv  # noqa: E402
from poppy_ctrl.scenarios.walk import load_walk_scenario  # noqa: E402
from poppy_ctrl.walking.checked import STEPPERS, checked_walk  # noqa: E402
from poppy_ctrl.walking.generator import WalkGenerator  # noqa: E402

COLUMNS = ["scenario", "model", "stepper", "duration_s", "generation_s", "real_time_factor", "generation_cpu_s",
           "real_time_factor_cpu", "min_zmp_margin_mm", "peak_torque_ratio", "peak_torque_joint", "max_slip_mm",
           "com_tracking_mm", "passed"]  # fmt: skip


def row(path: Path, stepper: str, repeat: int = 3) -> list:
    sc = load_walk_scenario(path)
    gen = WalkGenerator(sc.spec.model, stepper=stepper)
    r = checked_walk(sc.spec, stepper, gen)
    cpu = []
    for _ in range(repeat):  # the generator is warm now (the swing optimiser built, the first walk done)
        t0 = time.process_time()
        gen.generate(sc.spec)
        cpu.append(time.process_time() - t0)
    cpu_s = float(np.median(cpu))
    w, rep = r.walk, r.report
    joint, peak = max(rep.peak_torque_ratio.items(), key=lambda kv: kv[1])
    slip = max(c.worst for c in rep.checks if c.name == "slip_position")
    com_err = float(np.max(np.linalg.norm(rep.com - w.com_plan, axis=1)))
    return [sc.name, sc.spec.model, stepper, float(w.t[-1]), w.timings["total"], float(w.t[-1]) / w.timings["total"],
            cpu_s, float(w.t[-1]) / cpu_s, 1000 * rep.min_zmp_margin, peak, joint, 1000 * slip, 1000 * com_err,
            int(rep.passed)]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("outputs/walk_benchmark"))
    p.add_argument("--smoke", action="store_true", help="the in-place walks only")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME",
                   help="only tasks/walk_NAME.toml (repeatable)")  # fmt: skip
    p.add_argument("--repeat", type=int, default=3, help="CPU-timed generations per walk (median; default 3)")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat {args.repeat} must be >= 1")
    paths = sorted((REPO / "tasks").glob("walk_in_place_*.toml" if args.smoke else "walk_*.toml"))
    if args.scenario:
        known = {q.stem.removeprefix("walk_"): q for q in paths}
        unknown = [n for n in args.scenario if n not in known]
        if unknown:
            p.error(f"unknown scenario {unknown[0]!r}; shipped: {sorted(known)}")
        paths = [known[n] for n in args.scenario]
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in tqdm(paths, desc="walks", disable=None):  # a progress bar on a TTY
        for stepper in STEPPERS:
            rows.append(row(path, stepper, args.repeat))
            print("walk_benchmark:", ", ".join(f"{c}={v:.3g}" if isinstance(v, float) else f"{c}={v}"
                                          for c, v in zip(COLUMNS, rows[-1])), flush=True)  # fmt: skip
    write_csv(args.out / "walk_benchmark.csv", COLUMNS, rows)
    with (args.out / "walk_benchmark.csv").open(newline="") as f:
        data = list(csv.DictReader(f))
    lines = ["# Walk benchmark", "", "| scenario | model | stepper | duration [s] | generation wall [s] | "
             "real time / wall | generation CPU [s] | real time / CPU | min ZMP margin [mm] | peak torque / stall | "
             "max slip [mm] | CoM tracking [mm] | checks |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for d in data:
        lines.append(
            f"| {d['scenario']} | {d['model']} | {d['stepper']} | {float(d['duration_s']):.1f} | "
            f"{float(d['generation_s']):.1f} | "
            f"{float(d['real_time_factor']):.2f} | {float(d['generation_cpu_s']):.3f} | "
            f"{float(d['real_time_factor_cpu']):.1f} | {float(d['min_zmp_margin_mm']):.1f} | "
            f"{float(d['peak_torque_ratio']):.2f} ({d['peak_torque_joint']}) | {float(d['max_slip_mm']):.4f} | "
            f"{float(d['com_tracking_mm']):.2f} | {'passed' if d['passed'] == '1' else 'FAILED'} |"
        )
    lines += [
        "",
        f"CPU time: median of {args.repeat} generations per walk, warm generator.",
        "",
        "Environment: " + ", ".join(f"{k} {v}" for k, v in environment(["pin", "casadi", "daqp"])),
        "",
    ]
    with atomic_write(args.out / "walk_benchmark.md") as f:
        f.write("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
