"""Throughput of `poppy-ctrl sweep` against the number of local Dask workers, in one run, and what a large
study would take.

    .venv/bin/python experiments/sweep_scaling.py --out outputs/sweep_scaling [--workers 1,2,4]
        [--sweep tasks/sweep_scaling_real.toml] [--study outputs/sweep_forward_real.parquet]

Runs the same small sweep on a LocalCluster of each size (`poppy_ctrl.sweep.runner.run_sweep`, as the CLI
does) and prints simulations per second over the whole run (cluster start-up included) and between the first
and the last row (steady state), with their ratio to 1 worker. With `--study` (a finished sweep's Parquet
table) it also prints the measured cost per point and per simulation of that study and the estimated time of
a 7-parameter study (5 values each of length, single, double, knee, CoM height, DCM gain and P gain: 5^7 =
78,125 points, each with the study's simulations) on 1, 10 and 100 machines like this one, at the 2-worker
parallel efficiency measured here.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from poppy_ctrl.scenarios.sweep import load_sweep
from poppy_ctrl.sweep.runner import run_sweep

ROOT = Path(__file__).resolve().parents[1]
STUDY_POINTS = 5**7  # the 7-parameter study, 5 values per parameter
MACHINES = (1, 10, 100)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "outputs" / "sweep_scaling")
    ap.add_argument("--sweep", type=Path, default=ROOT / "tasks" / "sweep_scaling_real.toml")
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--study", type=Path, help="a finished sweep's Parquet table, for the per-task cost")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    sweep = load_sweep(args.sweep)
    runs = []
    for n in (int(w) for w in args.workers.split(",")):
        out = args.out / f"workers_{n}.parquet"
        for p in (out, out.with_suffix(".csv"), out.with_suffix(".meta.json")):
            p.unlink(missing_ok=True)
        o = run_sweep(sweep, out, workers=n, progress=False)
        steady = (o.sims * (o.done - 1) / o.done) / (o.last_s - o.first_s) if o.done > 1 else float("nan")
        import pyarrow.parquet as pq

        cpu = sum(r["cpu_s"] for r in pq.read_table(out).to_pylist()) / max(o.sims, 1)
        runs.append((n, o, o.sims / o.wall_s, steady, cpu))
    base_wall, base_steady = runs[0][2], runs[0][3]
    print(f"sweep {sweep.name}: {sweep.size} points; LocalCluster, 1 thread per worker process")
    print("| workers | points | simulations | wall [s] | to first row [s] | sims/s (wall) | ratio | "
          "sims/s (first -> last row) | ratio | worker CPU per sim [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n, o, wall, steady, cpu in runs:
        print(f"| {n} | {o.done} | {o.sims} | {o.wall_s:.1f} | {o.first_s:.1f} | {wall:.2f} | {wall / base_wall:.2f} | "
              f"{steady:.2f} | {steady / base_steady:.2f} | {cpu:.3f} |")  # fmt: skip
    if args.study is None:
        return
    import pyarrow.parquet as pq

    rows = [r for r in pq.read_table(args.study).to_pylist() if r["status"] == "ok"]
    wall = statistics.mean(r["generation_s"] + r["simulation_s"] for r in rows)
    sims_per_point = statistics.mean(r["sims"] for r in rows)
    cpu = statistics.mean(r["cpu_s"] for r in rows) if "cpu_s" in rows[0] else None
    two = next((s for n, _, _, s, _ in runs if n == 2), None)
    eff = min(1.0, two / base_steady / 2) if two else 1.0
    print(
        f"\nstudy {args.study}: {len(rows)} simulated points, {sims_per_point:.1f} simulations each; per point "
        f"{wall:.2f} s of worker wall time" + (f", {cpu:.2f} s of worker CPU" if cpu is not None else "")
        + f"; 2-worker parallel efficiency measured here {eff:.2f}"
    )  # fmt: skip
    per_point = cpu if cpu is not None else wall
    total = STUDY_POINTS * per_point
    what = "CPU" if cpu is not None else "wall (this machine's load)"
    print(f"7-parameter study, {STUDY_POINTS} points, {total / 3600:.0f} worker-hours ({what}):")
    print("| machines (2 cores, 2 workers each) | hours, linear scaling | hours, at the efficiency measured here |")
    print("|---|---|---|")
    for m in MACHINES:
        print(f"| {m} | {total / (2 * m) / 3600:.2f} | {total / (2 * m * eff) / 3600:.2f} |")


if __name__ == "__main__":
    main()
