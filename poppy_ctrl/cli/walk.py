"""``poppy-ctrl walk``: a whole lower-body walk from a scenario file, checked, written as CSV (+ report).

The walk is generated (footsteps -> CoM/ZMP plan -> swing feet -> whole-body tracking at the control rate),
then checked by the independent checker on the samples that will be written (joint limits, motor speeds,
stance-sole slip, clearance, flat touchdown, multibody ZMP inside the support polygon, torques against the
motors' stall torques). A walk that fails a check exits 2 naming the check, the time and the joint or foot,
and nothing is written. Every output path is checked before any work starts.
"""

from __future__ import annotations

import argparse
import json

from poppy_ctrl.cli.common import UNITS
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import atomic_write, check_output_path
from poppy_ctrl.model.params import MODELS


def add_parser(sub) -> None:
    p = sub.add_parser(
        "walk",
        help="whole lower-body walk from a scenario file (CSV, JSON report), independently checked",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="walk scenario (tasks/walk_*.toml; tasks/README.md)")
    p.add_argument("--out", required=True, metavar="WALK.csv", help="output CSV, one row per control tick")
    p.add_argument("--report", metavar="REPORT.json", help="also write the checker's report as JSON")
    p.add_argument("--model", choices=MODELS, help="override the scenario's model")
    p.add_argument("--stepper", choices=("qp", "placo"), help="override the scenario's whole-body tracker")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint angle units of the CSV (default: rad)")
    p.set_defaults(func=run)


def _outputs(args) -> list[tuple[str, str]]:
    outs = [("--out", args.out)] + ([("--report", args.report)] if args.report else [])
    seen = {}
    from pathlib import Path

    for label, path in outs:
        p = check_output_path(path, label)
        key = p.resolve()
        if key == Path(args.scenario).resolve():
            raise InvalidInput(f'{label} "{path}" is the scenario file; give another output file')
        if key in seen:
            raise InvalidInput(f'{label} "{path}" is also {seen[key]}; give each output its own file')
        seen[key] = label
    return outs


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.walking.checked import checked_walk

    _outputs(args)
    scenario = load_walk_scenario(args.scenario)
    spec = scenario.spec
    if args.model is not None and args.model != spec.model:
        spec = dataclasses.replace(spec, model=args.model)
    stepper = args.stepper or scenario.stepper
    result = checked_walk(spec, stepper)
    result.report.raise_if_failed()
    walk, report = result.walk, result.report
    result.trajectory.to_csv(args.out, walk.robot, units=args.units)
    summary = result.summary(scenario.name, stepper)
    if args.report:
        with atomic_write(args.report) as f:
            json.dump(summary, f, indent=1)
            f.write("\n")
    peak = max(report.peak_torque_ratio.items(), key=lambda kv: kv[1])
    print(
        f"walk {scenario.name} ({spec.model}, {stepper}): {summary['steps']} steps, {summary['distance_m']:.3f} m in "
        f"{walk.t[-1]:.2f} s; min ZMP margin {1000 * report.min_zmp_margin:.1f} mm, peak torque "
        f"{peak[1]:.2f} of stall ({peak[0]}), generated in {walk.timings['total']:.1f} s; wrote {args.out}"
        + (f" and {args.report}" if args.report else "")
    )
    return 0
