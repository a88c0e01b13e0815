"""``poppy-ctrl simulate``: replay a walk CSV in MuJoCo, open or closed loop, and write what the robot did.

The walk's joint angles are streamed as position goals every 20 ms (pypot's loop, held in between) to
MuJoCo position actuators modelled on the Dynamixels, physics at --timestep; the robot starts at rest in the
walk's first pose, and the last goal is held --hold seconds after the walk. The output CSV has, per 20 ms
tick, the walk columns (t, phase, base pose, joints, CoM, zmp_* = the CoP measured from the contact forces,
sole positions) plus each sole's contact force and a fallen flag. The report (JSON) says whether and when
the robot fell, sole slip per support phase, joint tracking error, actuator saturation time per joint and the
CoM/ZMP deviation from the plan. With --loop closed the goals are corrected every tick from the CoM state
(DCM feedback, --dcm-gain; the swing sole's touchdown moved by the sagittal DCM error, --no-step to leave it
out; --step-lateral K also sideways, off by default) and compensate the servos' compliance
(--no-servo-feedforward to leave it out; --friction-feedforward C and --friction-release R add the servos'
gearbox friction to that compensation, off by default) and cancel the servos' I register from the goals
(--no-integral-cancel to leave the firmware's integral acting; nothing to cancel at I = 0);
the state is estimated from the joint encoders (and a pelvis IMU with --imu) by default, or MuJoCo's exact
one with --state exact. Servos: --servo m1|m6 (Rhoban BAM's MX-64 models), the firmware's P/I/D registers and
torque limit. Needs the `sim` extra (mujoco).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from poppy_ctrl.cli.common import UNITS, StageProgress, check_files, check_range, check_vector_ranges, parse_vector
from poppy_ctrl.exceptions import InvalidInput

MODELS = ("paper", "real")
TIMESTEP_RANGE = (0.001, 0.002)  # [s] the physics step the issue allows
DEFAULT_TIMESTEP = 0.002  # [s]
REGISTER_MAX = 254  # the MX firmware's P, I and D registers hold integers 0-254 (Robotis e-manual)
LOOPS = ("open", "closed")
SERVO_MODELS = ("m1", "m6")  # restated from poppy_ctrl.sim.servo (checked there too)
STATES = ("estimated", "exact")
IMU_SEED_MAX = 2**32 - 1
DCM_GAIN_MAX = 5.0  # restated from poppy_ctrl.walking.stabilizer (checked there too)
DEFAULT_DCM_GAIN = 0.2
STEP_LATERAL_MAX = 5.0  # restated from poppy_ctrl.walking.stabilizer (checked there too)
FRICTION_FEEDFORWARD_MAX = 2.0  # restated from poppy_ctrl.walking.stabilizer (checked there too)
FRICTION_RELEASE_MAX = 1.0
MAX_HOLD = 60.0  # [s] longest hold of the last goal after the walk
MAX_PUSH_TIME = 3600.0  # [s] latest push start and longest push
MAX_PUSH_FORCE = 1000.0  # [N] largest push force component (the robot weighs about 35 N)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="replay a walk CSV in MuJoCo, open or closed loop (simulated CSV + report)",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument(
        "walk", nargs="?", metavar="WALK.csv", help="walk trajectory CSV (t, phase, base_*, joints, com, zmp, soles)"
    )
    p.add_argument(
        "--goals",
        metavar="GOALS.csv",
        help="instead of a walk: a goal stream (t [s] and a column per pypot joint name, held between rows); "
        "--out then has t, the base pose, every joint and fallen at each row (poppy_ctrl/sim/goal_stream.py)",
    )
    p.add_argument("--out", required=True, metavar="SIM.csv", help="simulated trajectory CSV")
    p.add_argument("--model", choices=MODELS, help="robot model variant (default: the walk file's, else paper)")
    p.add_argument(
        "--units", choices=UNITS, help="joint units of the walk CSV and of --out (default: the file's, else rad)"
    )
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
        "--servo",
        choices=SERVO_MODELS,
        default="m1",
        help="servo model: m1 (Coulomb friction) or m6 (BAM's load-dependent Stribeck friction) (m1)",
    )
    p.add_argument(
        "--p-gain",
        default="32",
        metavar="P",
        help="every servo's firmware P register, an integer 0 to 254 (default 32 = pypot's pid Kp 4, the default)",
    )
    p.add_argument("--i-gain", default="0", metavar="I", help="firmware I register, an integer 0 to 254 (0)")
    p.add_argument("--d-gain", default="0", metavar="D", help="firmware D register, an integer 0 to 254 (0)")
    p.add_argument(
        "--torque-limit",
        type=float,
        default=1.0,
        metavar="F",
        help="torque limit as a fraction of the stall torque, 0 to 1 (default 1; poppy-humanoid's stand uses 0.7)",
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
        help=f"closed loop: CoM shift per DCM error [m/m], 0 to {DCM_GAIN_MAX:g} (default {DEFAULT_DCM_GAIN:g}; "
        "on the encoders alone scaled by min(1, 48 / P))",
    )
    p.add_argument(
        "--state",
        choices=STATES,
        default=None,
        help="closed loop: the state it reads, estimated from the sensors or MuJoCo's exact one (estimated)",
    )
    p.add_argument(
        "--imu",
        action="store_true",
        help="closed loop, estimated state: the robot has a pelvis IMU (BNO055-like noise and bias)",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help=f"IMU noise seed, 0 to {IMU_SEED_MAX} (0)")
    p.add_argument(
        "--no-servo-feedforward",
        action="store_true",
        help="closed loop: do not add the servo compensation (tau + d qd) / kp to the goals",
    )
    p.add_argument(
        "--no-integral-cancel",
        action="store_true",
        help="closed loop: do not cancel the servos' I register (the goal minus the firmware's integral, estimated)",
    )
    p.add_argument(
        "--no-step",
        action="store_true",
        help="closed loop: do not move the touchdowns by the DCM error (no step adjustment; the loop before it)",
    )
    p.add_argument(
        "--step-lateral",
        type=float,
        default=None,
        metavar="K",
        help=f"closed loop: also move the touchdowns sideways by K x the lateral DCM error, 0 to {STEP_LATERAL_MAX:g} "
        "(default 0, off: on the shipped walks it trades pushes, docs/physics.md)",
    )
    p.add_argument(
        "--friction-feedforward",
        type=float,
        default=None,
        metavar="C",
        help=f"closed loop: add C x BAM's nominal gearbox friction (m6) in the planned direction of motion to the "
        f"servo compensation, 0 to {FRICTION_FEEDFORWARD_MAX:g} (default 0, off; poppy_ctrl/sim/README.md)",
    )
    p.add_argument(
        "--friction-release",
        type=float,
        default=None,
        metavar="R",
        help=f"closed loop: take R x the nominal friction that holds a joint at rest off its servo compensation where "
        f"the plan holds it still, 0 to {FRICTION_RELEASE_MAX:g} (default 0, off; poppy_ctrl/sim/README.md)",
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


def parse_register(name: str, text: str) -> int:
    """A firmware register from the command line: an integer in [0, REGISTER_MAX] (a float is refused)."""
    try:
        v = int(str(text), 10)
    except ValueError:
        raise InvalidInput(
            f"{name} {text!r} is not an integer; allowed: integers 0 to {REGISTER_MAX} (the firmware's register)"
        ) from None
    if not 0 <= v <= REGISTER_MAX:
        raise InvalidInput(
            f"{name} {v} is out of range; allowed: integers 0 to {REGISTER_MAX} (the firmware's register)"
        )
    return v


def run(args: argparse.Namespace) -> int:
    if (args.walk is None) == (args.goals is None):
        raise InvalidInput("give either a walk file (WALK.csv) or --goals GOALS.csv, not both or neither")
    if args.goals is not None:
        return run_goals(args)
    check_files({"walk": args.walk}, {"--out": args.out, "--save-model": args.save_model, "--report": args.report})
    lo, hi = TIMESTEP_RANGE
    if not (math.isfinite(args.timestep) and lo - 1e-12 <= args.timestep <= hi + 1e-12):
        raise InvalidInput(f"--timestep {args.timestep} s is outside [{lo}, {hi}] s")
    check_range("--hold", args.hold, 0.0, MAX_HOLD, "s")
    p_gain = parse_register("--p-gain", args.p_gain)
    i_gain = parse_register("--i-gain", args.i_gain)
    d_gain = parse_register("--d-gain", args.d_gain)
    check_range("--torque-limit", args.torque_limit, 0.0, 1.0)
    if not 0 <= args.seed <= IMU_SEED_MAX:
        raise InvalidInput(f"--seed {args.seed} is out of range; allowed: integers 0 to {IMU_SEED_MAX}")
    from poppy_ctrl.io import file_meta, resolve_meta

    meta = file_meta(args.walk, "walk file")  # the file's own model and units: no --model needed
    args.model = resolve_meta(meta, "model", args.model, "paper", args.walk, "--model")
    args.units = resolve_meta(meta, "units", args.units, "rad", args.walk, "--units")
    pushes = [parse_push(s) for s in args.push]
    if args.loop == "open" and (
        args.dcm_gain is not None
        or args.no_servo_feedforward
        or args.no_integral_cancel
        or args.no_step
        or args.step_lateral is not None
        or args.friction_feedforward is not None
        or args.friction_release is not None
        or args.state is not None
        or args.imu
    ):
        raise InvalidInput(
            "--dcm-gain, --no-servo-feedforward, --no-integral-cancel, --no-step, --step-lateral, "
            "--friction-feedforward, --friction-release, --state and --imu apply to --loop closed only"
        )
    state = args.state or "estimated"
    if args.imu and state != "estimated":
        raise InvalidInput("--imu applies to --state estimated only (the exact state reads no sensor)")
    gains = None
    if args.loop == "closed":
        from poppy_ctrl.walking.stabilizer import StabilizerGains

        k = DEFAULT_DCM_GAIN if args.dcm_gain is None else args.dcm_gain
        if not (math.isfinite(k) and 0 <= k <= DCM_GAIN_MAX):
            raise InvalidInput(f"--dcm-gain {k} is outside [0, {DCM_GAIN_MAX:g}] m/m")
        gains = StabilizerGains(
            dcm=k, servo_feedforward=not args.no_servo_feedforward, cancel_integral=not args.no_integral_cancel
        )
        if args.no_step:
            gains = dataclasses.replace(gains, step=0.0)
        if args.step_lateral is not None:
            kl = args.step_lateral
            if not (math.isfinite(kl) and 0 <= kl <= STEP_LATERAL_MAX):
                raise InvalidInput(f"--step-lateral {kl} is outside [0, {STEP_LATERAL_MAX:g}] m/m")
            gains = dataclasses.replace(gains, step_lateral=kl)
        for flag, field, hi in (
            ("--friction-feedforward", "friction_feedforward", FRICTION_FEEDFORWARD_MAX),
            ("--friction-release", "friction_release", FRICTION_RELEASE_MAX),
        ):
            v = getattr(args, field)
            if v is None:
                continue
            if not (math.isfinite(v) and 0 <= v <= hi):
                raise InvalidInput(f"{flag} {v} is outside [0, {hi:g}]")
            if args.no_servo_feedforward and v > 0:
                raise InvalidInput(f"{flag} {v:g} is part of the servo compensation: not with --no-servo-feedforward")
            gains = dataclasses.replace(gains, **{field: v})

    from poppy_ctrl.io import staged_outputs
    from poppy_ctrl.robot_io.interface import MotorGains
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.replay import replay
    from poppy_ctrl.sim.report import build_report, write_report, write_sim_csv
    from poppy_ctrl.sim.sensors import ImuSpec
    from poppy_ctrl.sim.walk_csv import read_walk

    motor = MotorGains(p=p_gain, i=i_gain, d=d_gain, torque_limit=float(args.torque_limit))
    progress = StageProgress("simulate", args.walk)  # a long walk's stages on a terminal
    progress.stage("building the MuJoCo model")
    sm = default_model(args.model, timestep=args.timestep, servo_model=args.servo, gains=motor)
    progress.stage(f"reading {args.walk}")
    walk = read_walk(args.walk, args.model, args.units)
    progress.stage(f"simulating {walk.t[-1] - walk.t[0] + args.hold:.0f} s ({args.loop} loop)")
    result = replay(
        sm,
        walk,
        pushes=pushes,
        hold=args.hold,
        closed_loop=gains,
        model=args.model,
        state=state,
        imu=ImuSpec() if args.imu else None,
        seed=args.seed,
    )
    report = build_report(result, source=args.walk, model=args.model, sm=sm, stance=args.report is not None)
    progress.stage(f"writing {args.out}")
    with staged_outputs([args.out, args.report, args.save_model]) as (out, report_path, model_path):
        write_sim_csv(out, result, args.units, args.model)  # every output or none
        if report_path is not None:
            write_report(report_path, report)
        if model_path is not None:
            sm.save(model_path)
    progress.done("done")
    fell = f"FELL at {result.fall_time:.2f} s ({report['fall_cause']})" if report["fell"] else "stayed up"
    loop = "open loop" if args.loop == "open" else f"closed loop, {state} state{' with IMU' if args.imu else ''}"
    wrote = ", ".join(p for p in (args.out, args.report, args.save_model) if p is not None)
    print(
        f"{args.walk}: {report['simulated_s']:.2f} s simulated ({loop}, {args.model} model, servo {args.servo}, "
        f"P {p_gain} I {i_gain} D {d_gain}, torque limit {args.torque_limit:g}, "
        f"{args.timestep * 1e3:g} ms steps, "
        f"{report['real_time_factor']:.0f}x real time): {fell}; max tracking error "
        f"{math.degrees(report['max_tracking_error_rad']):.1f} deg; wrote {wrote}"
    )
    return 0


def run_goals(args: argparse.Namespace) -> int:
    """``simulate --goals``: replay a goal stream (:mod:`poppy_ctrl.sim.goal_stream`) with the walk's servo options."""
    import sys

    args.model, args.units = args.model or "paper", args.units or "rad"  # a goals file names neither
    check_files({"goals": args.goals}, {"--out": args.out, "--save-model": args.save_model})
    walk_only = (
        ("--push", args.push),
        ("--report", args.report),
        ("--loop closed", args.loop != "open"),
        ("--dcm-gain", args.dcm_gain is not None),
        ("--no-servo-feedforward", args.no_servo_feedforward),
        ("--no-integral-cancel", args.no_integral_cancel),
        ("--no-step", args.no_step),
        ("--step-lateral", args.step_lateral is not None),
        ("--friction-feedforward", args.friction_feedforward is not None),
        ("--friction-release", args.friction_release is not None),
        ("--state", args.state is not None),
        ("--imu", args.imu),
    )
    unused = [o for o, v in walk_only if v]
    if unused:
        raise InvalidInput(f"{', '.join(unused)} apply to a walk, not to --goals")
    lo, hi = TIMESTEP_RANGE
    if not (math.isfinite(args.timestep) and lo - 1e-12 <= args.timestep <= hi + 1e-12):
        raise InvalidInput(f"--timestep {args.timestep} s is outside [{lo}, {hi}] s")
    p_gain = parse_register("--p-gain", args.p_gain)
    i_gain = parse_register("--i-gain", args.i_gain)
    d_gain = parse_register("--d-gain", args.d_gain)
    check_range("--torque-limit", args.torque_limit, 0.0, 1.0)
    from poppy_ctrl.robot_io.interface import MotorGains
    from poppy_ctrl.sim.goal_stream import simulate_goals_file
    from poppy_ctrl.sim.model import default_model

    motor = MotorGains(p=p_gain, i=i_gain, d=d_gain, torque_limit=float(args.torque_limit))
    sm = default_model(args.model, timestep=args.timestep, servo_model=args.servo, gains=motor)
    result, summary = simulate_goals_file(args.goals, args.out, sm, args.units, args.save_model)
    if result.stream.ignored:
        print(
            f"{args.goals}: ignored (not in the {args.model} model): {', '.join(result.stream.ignored)}",
            file=sys.stderr,
        )
    if result.stream.held:
        print(f"{args.goals}: not in the file, held at 0: {', '.join(result.stream.held)}", file=sys.stderr)
    print(f"{summary} (servo {args.servo}, P {p_gain} I {i_gain} D {d_gain}, torque limit {args.torque_limit:g})")
    return 0
