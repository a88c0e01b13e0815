"""``poppy-ctrl simulate``: replay a walk CSV open loop in MuJoCo and write what the simulated robot did.

The walk's joint angles are streamed as position goals every 20 ms (pypot's loop, held in between) to
MuJoCo position actuators modelled on the Dynamixels, physics at --timestep; the robot starts at rest in the
walk's first pose, and the last goal is held --hold seconds after the walk. The output CSV has, per 20 ms
tick, the walk columns (t, phase, base pose, joints, CoM, zmp_* = the CoP measured from the contact forces,
sole positions) plus each sole's contact force and a fallen flag. The report (JSON) says whether and when
the robot fell, sole slip per support phase, joint tracking error, actuator saturation time per joint and the
CoM/ZMP deviation from the plan. Needs the `sim` extra (mujoco).
"""

from __future__ import annotations

import argparse
import math

from poppy_ctrl.cli.common import UNITS, check_files, check_range, check_vector_ranges, parse_vector
from poppy_ctrl.exceptions import InvalidInput

MODELS = ("paper", "real")
TIMESTEP_RANGE = (0.001, 0.002)  # [s] the physics step the issue allows
DEFAULT_TIMESTEP = 0.002  # [s]
P_GAIN_MAX = 254  # the MX firmware's P gain register is one byte (0-254)
MAX_HOLD = 60.0  # [s] longest hold of the last goal after the walk
MAX_PUSH_TIME = 3600.0  # [s] latest push start and longest push
MAX_PUSH_FORCE = 1000.0  # [N] largest push force component (the robot weighs about 35 N)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="open-loop replay of a walk CSV in MuJoCo (simulated CSV + report)",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("walk", metavar="WALK.csv", help="walk trajectory CSV (t, phase, base_*, joints, com, zmp, soles)")
    p.add_argument("--out", required=True, metavar="SIM.csv", help="simulated trajectory CSV")
    p.add_argument("--model", choices=MODELS, default="paper", help="robot model variant (default: paper)")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint units of the walk CSV and of --out (rad)")
    p.add_argument(
        "--push",
        action="append",
        default=[],
        metavar="T,FX,FY,DURATION",
        help="a horizontal force [N, world axes] on the pelvis from T for DURATION [s]; repeatable",
    )
    p.add_argument("--hold", type=float, default=1.0, metavar="S", help="hold the last goal after the walk [s] (1)")
    p.add_argument(
        "--timestep",
        type=float,
        default=DEFAULT_TIMESTEP,
        metavar="S",
        help=f"physics timestep [s], {TIMESTEP_RANGE[0]} to {TIMESTEP_RANGE[1]} (default {DEFAULT_TIMESTEP})",
    )
    p.add_argument(
        "--p-gain",
        type=float,
        default=32.0,
        metavar="P",
        help="servo firmware P register, 1 to 254 (default 32 = pypot's pid Kp 4 x 8, the firmware default)",
    )
    p.add_argument("--save-model", metavar="MODEL.xml", help="also write the generated MuJoCo model (MJCF)")
    p.add_argument("--report", metavar="REPORT.json", help="also write the report as JSON")
    p.set_defaults(func=run)


def parse_push(text: str):
    from poppy_ctrl.sim.replay import Push

    values = parse_vector(text, "--push", 4)
    check_vector_ranges(
        f'--push "{text}"',
        values,
        [
            ("T", 0.0, MAX_PUSH_TIME, "s", False),
            ("FX", -MAX_PUSH_FORCE, MAX_PUSH_FORCE, "N", False),
            ("FY", -MAX_PUSH_FORCE, MAX_PUSH_FORCE, "N", False),
            ("DURATION", 0.0, MAX_PUSH_TIME, "s", True),
        ],
    )
    t, fx, fy, dur = (float(v) for v in values)
    return Push(t, fx, fy, dur)


def run(args: argparse.Namespace) -> int:
    check_files({"walk": args.walk}, {"--out": args.out, "--save-model": args.save_model, "--report": args.report})
    lo, hi = TIMESTEP_RANGE
    if not (math.isfinite(args.timestep) and lo - 1e-12 <= args.timestep <= hi + 1e-12):
        raise InvalidInput(f"--timestep {args.timestep} s is outside [{lo}, {hi}] s")
    check_range("--hold", args.hold, 0.0, MAX_HOLD, "s")
    if not (math.isfinite(args.p_gain) and 1 <= args.p_gain <= P_GAIN_MAX):
        raise InvalidInput(f"--p-gain {args.p_gain} is outside [1, {P_GAIN_MAX}] (the MX firmware's P register)")
    pushes = [parse_push(s) for s in args.push]

    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.replay import replay
    from poppy_ctrl.sim.report import build_report, write_report, write_sim_csv
    from poppy_ctrl.sim.walk_csv import read_walk

    sm = default_model(args.model, timestep=args.timestep, p_gain=args.p_gain)
    walk = read_walk(args.walk, args.model, args.units)
    result = replay(sm, walk, pushes=pushes, hold=args.hold)
    report = build_report(result, source=args.walk, model=args.model, p_gain=args.p_gain)
    write_sim_csv(args.out, result, args.units)
    if args.report:
        write_report(args.report, report)
    if args.save_model:
        sm.save(args.save_model)
    fell = f"FELL at {result.fall_time:.2f} s ({result.fall_cause})" if report["fell"] else "stayed up"
    print(
        f"{args.walk}: {report['simulated_s']:.2f} s simulated ({args.model} model, P {args.p_gain:g}, "
        f"{args.timestep * 1e3:g} ms steps, "
        f"{report['real_time_factor']:.0f}x real time): {fell}; max tracking error "
        f"{math.degrees(report['max_tracking_error_rad']):.1f} deg; wrote {args.out}"
    )
    return 0
