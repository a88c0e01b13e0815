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
    p.add_argument(
        "scenario", nargs="?", metavar="SCENARIO.toml", help="walk scenario (tasks/walk_*.toml; tasks/README.md)"
    )
    p.add_argument(
        "--command",
        metavar="T:VX,VY,YAW_RATE;...",
        help="instead of a scenario: velocity commands for the walk engine (T [s], VX VY [m/s], yaw rate [deg/s]), "
        'e.g. "0:0.05,0,0;4:0.05,0,10;8:0,0,0"; the engine is stopped at --duration and comes to rest',
    )
    p.add_argument("--duration", type=float, metavar="S", help="with --command: seconds of commands [s]")
    p.add_argument(
        "--live",
        action="store_true",
        help="with --command: run as a robot's loop would, one tick per control period of the wall clock, the "
        "engine's planner in a process of its own (the report's per-tick times are then the loop's)",
    )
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
    p.add_argument("--model", choices=MODELS, help="override the scenario's model (--command: default paper)")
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
    if (args.scenario is None) == (args.command is None):
        raise InvalidInput("give a SCENARIO.toml or --command (and --duration), not both")
    if args.command is not None and args.duration is None:
        raise InvalidInput("--command needs --duration S [s]")
    if args.command is None and (args.duration is not None or args.live):
        raise InvalidInput("--duration and --live go with --command")
    if args.command is not None and args.stepper not in (None, "qp"):
        raise InvalidInput(f"--stepper {args.stepper}: the walk engine (--command) tracks with the qp stepper only")
    check_outputs(outputs, {} if args.scenario is None else {"scenario": args.scenario})
    return start


def walk_displacement(phases) -> dict[str, float]:
    """The signed displacement of the feet's middle from the first stand to the last, in the start frame (x
    forward, y left) [m], and the total turn [deg] (the feet's mean yaw, last stand minus first)."""
    import math

    def frame(ph):
        yaw = math.atan2(math.sin(ph.left.yaw) + math.sin(ph.right.yaw), math.cos(ph.left.yaw) + math.cos(ph.right.yaw))
        return (ph.left.x + ph.right.x) / 2, (ph.left.y + ph.right.y) / 2, yaw

    (x0, y0, a0), (x1, y1, a1) = frame(phases[0]), frame(phases[-1])
    c, s = math.cos(a0), math.sin(a0)
    dx, dy = x1 - x0, y1 - y0
    return {
        "distance_x_m": c * dx + s * dy,
        "distance_y_m": -s * dx + c * dy,
        "turn_deg": math.degrees(math.remainder(a1 - a0, 2 * math.pi)),
    }


def run(args: argparse.Namespace) -> int:
    from poppy_ctrl.io import atomic_write, staged_outputs
    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.walking.checked import walk_or_refuse

    start = _outputs(args)
    engine_times = None
    if args.command is not None:
        import numpy as np

        from poppy_ctrl.walking.checked import check_generated
        from poppy_ctrl.walking.engine import WalkEngine, parse_commands, run_commands

        commands = parse_commands(args.command)
        with WalkEngine(model=args.model or "paper", planner="process" if args.live else "inline") as engine:
            ticks = run_commands(engine, commands, args.duration, realtime=args.live)
        result = check_generated(engine.walk(ticks))
        if not result.report.passed:  # one line naming the command parameter to change and its limit
            from poppy_ctrl.walking.checked import raise_command_refusal

            raise_command_refusal(args.model or "paper", commands, args.duration, result)
        ms = 1000 * np.array([tk.compute_s for tk in ticks])
        plan = 1000 * np.array(engine.plan_times)
        engine_times = {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max()),
                        "live": bool(args.live), "plan_per_step_median": float(np.median(plan)),
                        "plan_per_step_max": float(plan.max())}  # fmt: skip
        name, stepper = "command", "qp"
    else:
        scenario = load_walk_scenario(args.scenario, model=args.model)  # every model-dependent quantity re-derived
        stepper = args.stepper or scenario.stepper
        result = walk_or_refuse(scenario.spec, stepper)  # or one line naming the parameter to change and its limit
        name = scenario.name
    spec = result.walk.spec
    result.report.raise_if_failed()
    walk, report = result.walk, result.report
    move = None
    if args.move:  # built (and checked against the real robot's range) before anything is written
        from poppy_ctrl.walking.move import walk_move

        move = walk_move(result.trajectory, walk.robot, args.lead_in)
    summary = result.summary(name, stepper)
    from poppy_ctrl.robot_io.interface import WALK_GAINS
    from poppy_ctrl.walking.gains import recommended_gains

    closed_gains = recommended_gains(spec.model)
    summary["recommended_gains"] = {  # the firmware registers play sets (pypot: motor.pid = (P / 8, ...))
        "closed_loop": {"state": "estimated", "per_motor": {j: g.__dict__ for j, g in closed_gains.items()}},
        "open_loop": {"every_motor": WALK_GAINS.__dict__},
    }
    summary.update(walk_displacement(walk.phases))
    if engine_times is not None:
        summary["engine_tick_ms"] = engine_times  # the engine's compute time per tick (replans included)
    paths = [args.out, args.report, args.move, start]
    with staged_outputs(paths) as (out, report_path, move_path, start_path):  # every output or none
        result.trajectory.to_csv(out, walk.robot, units=args.units)
        if move is not None:
            from poppy_ctrl.robot_io.pypot_move import write_move

            write_move(move_path, move, start_path, Path(args.move).name, closed_gains)
        if report_path is not None:
            with atomic_write(report_path) as f:
                json.dump(summary, f, indent=1)
                f.write("\n")
    peak = max(report.peak_torque_ratio.items(), key=lambda kv: kv[1])
    print(
        f"walk {name} ({spec.model}, {stepper}): {summary['steps']} steps, "
        f"x {summary['distance_x_m']:+.3f} m, y {summary['distance_y_m']:+.3f} m, turn {summary['turn_deg']:+.1f} deg "
        f"in {walk.t[-1]:.2f} s; min ZMP margin {1000 * report.min_zmp_margin:.1f} mm, peak torque "
        f"{peak[1]:.2f} of stall ({peak[0]}), generated in {walk.timings['total']:.1f} s; wrote {args.out}"
        + (f", {args.report}" if args.report else "")
        + (f", {args.move} (start pose in its .start.json)" if args.move else "")
        + (
            f"; engine per tick{' (live)' if args.live else ''}: median {engine_times['median']:.2f} ms, "
            f"p99 {engine_times['p99']:.1f} ms, max {engine_times['max']:.1f} ms; planning per step: median "
            f"{engine_times['plan_per_step_median']:.0f} ms"
            if engine_times
            else ""
        )
    )
    return 0
