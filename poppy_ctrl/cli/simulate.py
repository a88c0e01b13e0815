"""``poppy-ctrl simulate``: replay a walk CSV in MuJoCo, open or closed loop, and write what the robot did.

The walk's joint angles are streamed as position goals every 20 ms (pypot's loop, held in between) to
MuJoCo position actuators modelled on the Dynamixels, physics at --timestep; the robot starts at rest in the
walk's first pose, and the last goal is held --hold seconds after the walk. The output CSV has, per 20 ms
tick, the walk columns (t, phase, base pose, joints, CoM, zmp_* = the CoP measured from the contact forces,
sole positions) plus each sole's contact force and a fallen flag. The report (JSON) says whether and when
the robot fell, sole slip per support phase, joint tracking error, actuator saturation time per joint and the
CoM/ZMP deviation from the plan. With --loop closed the goals are corrected every tick from the simulated
CoM state (DCM feedback, --dcm-gain) and compensate the servos' compliance (--no-servo-feedforward to leave
it out); see poppy_ctrl/walking/stabilizer.py. Needs the `sim` extra (mujoco).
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
LOOPS = ("open", "closed")
DCM_GAIN_MAX = 5.0  # restated from poppy_ctrl.walking.stabilizer (checked there too)
DEFAULT_DCM_GAIN = 0.2
MAX_HOLD = 60.0  # [s] longest hold of the last goal after the walk
MAX_PUSH_TIME = 3600.0  # [s] latest push start and longest push
MAX_PUSH_FORCE = 1000.0  # [N] largest push force component (the robot weighs about 35 N)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="replay a walk CSV in MuJoCo, open or closed loop (simulated CSV + report)",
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
    p.add_argument(
        "--loop",
        choices=LOOPS,
        default="open",
        help="open: stream the walk's joints; closed: correct them each tick from the simulated state (open)",
    )
    p.add_argument(
        "--dcm-gain",
        type=float,
        default=None,
        metavar="K",
        help=f"closed loop: CoM shift per DCM error [m/m], 0 to {DCM_GAIN_MAX:g} (default {DEFAULT_DCM_GAIN:g})",
    )
    p.add_argument(
        "--no-servo-feedforward",
        action="store_true",
        help="closed loop: do not add the servo compensation (tau + d qd) / kp to the goals",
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
    if args.loop == "open" and (args.dcm_gain is not None or args.no_servo_feedforward):
        raise InvalidInput("--dcm-gain and --no-servo-feedforward apply to --loop closed only")
    gains = None
    if args.loop == "closed":
        from poppy_ctrl.walking.stabilizer import StabilizerGains

        k = DEFAULT_DCM_GAIN if args.dcm_gain is None else args.dcm_gain
        if not (math.isfinite(k) and 0 <= k <= DCM_GAIN_MAX):
            raise InvalidInput(f"--dcm-gain {k} is outside [0, {DCM_GAIN_MAX:g}] m/m")
        gains = StabilizerGains(dcm=k, servo_feedforward=not args.no_servo_feedforward)

    from poppy_ctrl.io import staged_outputs
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.replay import replay
    from poppy_ctrl.sim.report import build_report, write_report, write_sim_csv
    from poppy_ctrl.sim.walk_csv import read_walk

    sm = default_model(args.model, timestep=args.timestep, p_gain=args.p_gain)
    walk = read_walk(args.walk, args.model, args.units)
    result = replay(sm, walk, pushes=pushes, hold=args.hold, closed_loop=gains, model=args.model)
    report = build_report(result, source=args.walk, model=args.model, p_gain=args.p_gain)
    with staged_outputs([args.out, args.report, args.save_model]) as (out, report_path, model_path):
        write_sim_csv(out, result, args.units)  # every output or none
        if report_path is not None:
            write_report(report_path, report)
        if model_path is not None:
            sm.save(model_path)
    fell = f"FELL at {result.fall_time:.2f} s ({result.fall_cause})" if report["fell"] else "stayed up"
    print(
        f"{args.walk}: {report['simulated_s']:.2f} s simulated ({args.loop} loop, {args.model} model, "
        f"P {args.p_gain:g}, "
        f"{args.timestep * 1e3:g} ms steps, "
        f"{report['real_time_factor']:.0f}x real time): {fell}; max tracking error "
        f"{math.degrees(report['max_tracking_error_rad']):.1f} deg; wrote {args.out}"
    )
    return 0
