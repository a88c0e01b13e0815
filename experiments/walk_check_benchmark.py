"""Wall time of the independent walk checker (``poppy_ctrl.walking.check_walk``) on 10 s walks at 50 Hz.

    .venv/bin/python experiments/walk_check_benchmark.py                 # ~30 s, prints the table
    .venv/bin/python experiments/walk_check_benchmark.py --reps 2 --seconds 2   # smoke run

Walks (the tests' synthetic ones, ``tests/walk_scenarios.py``, 501 samples each for 10 s):
``double``: double support all along, CoM swaying forward/back 1 cm (a contact-split QP every sample, the
checker's worst case); ``single``: single support with a 2 cm swing, then 1 s of double support.
Each walk is checked ``--reps`` times per model (paper, real); the first call (imports, QP workspace) is
timed separately. Prints one row per walk and model: median, min and first-call time, time per sample.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the synthetic walks of the tests

import walk_scenarios as ws

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.walking import check_walk


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=7, help="timed checks per walk (default 7)")
    parser.add_argument("--seconds", type=float, default=10.0, help="walk duration [s] (default 10)")
    args = parser.parse_args(argv)
    rows = []
    for model in ws.MODELS:
        r = ws.robot(model)
        walks = {
            "double": ws.sway(r, amplitude=0.01, period=args.seconds / 5, cycles=5),
            "single": ws.one_leg(r, swing_s=args.seconds - 1.0, tail_s=1.0),
        }
        for name, traj in walks.items():
            t0 = time.perf_counter()
            report = check_walk(traj, r)
            first = time.perf_counter() - t0
            times = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                check_walk(traj, r)
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            rows.append((model, name, len(traj), med, min(times), first, med / len(traj), report.passed))
    print("| model | walk | samples | median [ms] | min [ms] | first call [ms] | per sample [us] | passed |")
    print("|---|---|---|---|---|---|---|---|")
    for model, name, n, med, lo, first, per, ok in rows:
        ms = f"{med * 1e3:.0f} | {lo * 1e3:.0f} | {first * 1e3:.0f}"
        print(f"| {model} | {name} | {n} | {ms} | {per * 1e6:.0f} | {ok} |")
    print(f"\n{args.reps} timed runs per row")
    for item, value in machine_environment(["pin", "proxsuite", "numpy"]):
        print(f"- {item}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
