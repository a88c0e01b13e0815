"""Walk generators compared on the same footsteps: the project generator with its QP tracker ("qp") and with
the Placo tracker ("placo"), and Placo's own walk pattern generator ("placo_wpg").

For each model and walk (forward steps of ``--length`` at the nominal width, 0.6 s single / 0.3 s double
support, 2 cm clearance), :func:`poppy_ctrl.walking.placo_walk.compare_trackers` runs every generator
``--repeats`` times; the table has the median generation time [s] and its ratio to "qp", and (from the last
run, the samples only) the CoM distance to the walk's own plan, the CoM distance to the "qp" walk, the
largest stance-sole slip, the planned-vs-multibody ZMP error and the smallest ZMP margin [mm], and the checks
of :func:`poppy_ctrl.walking.check_walk` that failed.

Usage: ``.venv/bin/python experiments/placo_walk_benchmark.py [--steps 2 4] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics

from poppy_ctrl.model import params as P
from poppy_ctrl.walking.footsteps import Timing, walk_command
from poppy_ctrl.walking.generator import WalkSpec
from poppy_ctrl.walking.placo_walk import GENERATORS, compare_trackers

TIMING = Timing(single=0.6, double=0.3, start=0.6, end=0.6)


def get_argument_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, nargs="+", default=[2, 4], help="steps per walk")
    p.add_argument("--length", type=float, default=0.04, help="step length [m]")
    p.add_argument("--repeats", type=int, default=3, help="runs per generator (median time)")
    p.add_argument("--models", nargs="+", default=list(P.MODELS), choices=P.MODELS)
    return p


def mm(x) -> str:
    return "-" if x is None else f"{1e3 * x:.3f}"


def main(argv: list[str] | None = None) -> int:
    args = get_argument_parser().parse_args(argv)
    head = "| model | steps | generator | time [s] | / qp | CoM-plan [mm] | CoM-qp [mm] | slip [mm] |"
    head += " ZMP plan err [mm] | min ZMP margin [mm] | failed checks |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for model in args.models:
        for steps in args.steps:
            left, right, fs = walk_command(steps, args.length, 2 * P.GEOMETRIES[model].sole_lateral)
            spec = WalkSpec(left, right, tuple(fs), TIMING, clearance=0.02, model=model)
            times: dict[str, list[float]] = {g: [] for g in GENERATORS}
            for _ in range(args.repeats):
                out = compare_trackers(spec)
                for g in GENERATORS:
                    times[g].append(out[g]["time_s"])
            med = {g: statistics.median(v) for g, v in times.items()}
            for g in GENERATORS:
                f = out[g]
                print(
                    f"| {model} | {steps} | {g} | {med[g]:.3f} | {med[g] / med['qp']:.2f} | {mm(f['com_error_m'])} "
                    f"| {mm(f['com_vs_qp_m'])} | {mm(f['slip_m'])} | {mm(f['zmp_plan_error_m'])} "
                    f"| {mm(f['min_zmp_margin_m'])} | {', '.join(f['failed']) or 'none'} |",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
