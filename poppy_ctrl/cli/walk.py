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
from pathlib import Path

from poppy_ctrl.cli.common import UNITS
from poppy_ctrl.exceptions import InvalidInput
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
    p.add_argument(
        "--move",
        metavar="MOVE.json",
        help="also write a pypot Move (50 Hz, degrees; every walked joint; its start pose in MOVE.start.json)",
    )
    p.add_argument(
        "--lead-in",
        choices=("stand", "stance"),
        help="with --move: start the Move in pypot's stand_position or the project's stance and move smoothly "
        "to the walk's first pose",
    )
    p.add_argument("--model", choices=MODELS, help="override the scenario's model")
    p.add_argument("--stepper", choices=("qp", "placo"), help="override the scenario's whole-body tracker")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint angle units of the CSV (default: rad)")
    p.set_defaults(func=run)


def _outputs(args) -> Path | None:
    """Check every output before any work; the Move's start-pose file (or None)."""
    from poppy_ctrl.io import check_outputs
    from poppy_ctrl.robot_io.pypot_move import companion_path

    start = companion_path(args.move) if args.move else None
    if args.lead_in and not args.move:
        raise InvalidInput(f"--lead-in {args.lead_in} shapes the pypot Move; give --move MOVE.json too")
    outputs = {"--out": args.out, "--report": args.report, "--move": args.move, "--move start file": start}
    check_outputs(outputs, {"scenario": args.scenario})
    return start


def run(args: argparse.Namespace) -> int:
    import dataclasses

    from poppy_ctrl.io import atomic_write, staged_outputs
    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.walking.checked import checked_walk

    start = _outputs(args)
    scenario = load_walk_scenario(args.scenario)
    spec = scenario.spec
    if args.model is not None and args.model != spec.model:
        spec = dataclasses.replace(spec, model=args.model)
    stepper = args.stepper or scenario.stepper
    result = checked_walk(spec, stepper)
    result.report.raise_if_failed()
    walk, report = result.walk, result.report
    move = None
    if args.move:  # built (and checked against the real robot's range) before anything is written
        from poppy_ctrl.walking.move import walk_move

        move = walk_move(result.trajectory, walk.robot, args.lead_in)
    summary = result.summary(scenario.name, stepper)
    paths = [args.out, args.report, args.move, start]
    with staged_outputs(paths) as (out, report_path, move_path, start_path):  # every output or none
        result.trajectory.to_csv(out, walk.robot, units=args.units)
        if move is not None:
            from poppy_ctrl.robot_io.pypot_move import write_move

            write_move(move_path, move, start_path, Path(args.move).name)
        if report_path is not None:
            with atomic_write(report_path) as f:
                json.dump(summary, f, indent=1)
                f.write("\n")
    peak = max(report.peak_torque_ratio.items(), key=lambda kv: kv[1])
    print(
        f"walk {scenario.name} ({spec.model}, {stepper}): {summary['steps']} steps, {summary['distance_m']:.3f} m in "
        f"{walk.t[-1]:.2f} s; min ZMP margin {1000 * report.min_zmp_margin:.1f} mm, peak torque "
        f"{peak[1]:.2f} of stall ({peak[0]}), generated in {walk.timings['total']:.1f} s; wrote {args.out}"
        + (f", {args.report}" if args.report else "")
        + (f", {args.move} (start pose in its .start.json)" if args.move else "")
    )
    return 0
