"""``poppy-ctrl play``: play a walk CSV or a pypot Move on a robot: pypot's dummy, the MuJoCo model, or a Poppy.

Before moving, the robot's present pose is compared with the file's start pose and a lead-in at a safe speed
brings it there (as the Move's .start.json says); on a real robot (--robot pypot) it asks for confirmation
unless --yes. The walk's gains are set (--p-gain, --i-gain, --torque-limit; default the .start.json's
recommended gains, else P 128) and the previous ones restored at the end, also after a failure or Ctrl-C. Goals
stream at 50 Hz; deadline misses are counted. A motor above --max-temp, a voltage drop, a motor that stops
answering, a tracking error beyond 20 deg, or Ctrl-C abort safely: hold the present pose, settle slowly to the
stand pose, restore the gains; exit 3 for a safety abort, 130 for Ctrl-C, with one line naming the cause.
--log writes every tick (present positions under the walk's joint names, goal_<joint>, temperatures, gains,
IMU, deadline misses; the sim back end adds its pelvis pose, sole forces and fallen flag, so that
`poppy-ctrl view RUN.csv --plan WALK.csv` overlays plan and run), atomically, also after an abort.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from poppy_ctrl.cli.common import UNITS, check_files, check_range
from poppy_ctrl.exceptions import InvalidInput

ROBOTS = ("dummy", "sim", "pypot")
LOOPS = ("open", "closed")
MODELS = ("paper", "real")
REGISTER_MAX = 254  # restated from robot_io.interface (the firmware's registers; checked there too)
MAX_TEMP_RANGE = (20.0, 80.0)  # [C] restated from robot_io.player
DEFAULT_MAX_TEMP = 65.0  # [C]


def add_parser(sub) -> None:
    p = sub.add_parser(
        "play",
        help="play a walk CSV or pypot Move on pypot's dummy, the MuJoCo model or a real Poppy, safely",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("motion", metavar="WALK.csv|MOVE.json", help="a walk CSV (poppy-ctrl walk) or a pypot Move")
    p.add_argument("--robot", choices=ROBOTS, required=True, help="pypot's dummy robot, the MuJoCo model, or a Poppy")
    p.add_argument("--config", metavar="poppy_humanoid.json", help="--robot pypot: the robot's pypot configuration")
    p.add_argument("--loop", choices=LOOPS, default="open", help="open: stream the file; closed: stabilise (open)")
    p.add_argument("--p-gain", type=int, metavar="P", help=f"P register of every motor, 1 to {REGISTER_MAX}")
    p.add_argument("--i-gain", type=int, metavar="I", help=f"I register of every motor, 0 to {REGISTER_MAX} (0)")
    p.add_argument("--torque-limit", type=float, metavar="F", help="torque limit, fraction of the maximum (0, 1] (1)")
    p.add_argument(
        "--max-temp", type=float, default=DEFAULT_MAX_TEMP, metavar="C", help="abort above this motor temperature (65)"
    )
    p.add_argument("--log", metavar="RUN.csv", help="write every tick the robot measured and was sent")
    p.add_argument("--model", choices=MODELS, default="paper", help="the model the file was made for (paper)")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint units of a walk CSV (rad)")
    p.add_argument("--yes", action="store_true", help="--robot pypot: do not ask for confirmation")
    p.set_defaults(func=run)


def _check_args(args) -> None:
    if args.p_gain is not None and not 1 <= args.p_gain <= REGISTER_MAX:
        raise InvalidInput(f"--p-gain {args.p_gain} is outside [1, {REGISTER_MAX}] (the MX firmware's P register)")
    if args.i_gain is not None and not 0 <= args.i_gain <= REGISTER_MAX:
        raise InvalidInput(f"--i-gain {args.i_gain} is outside [0, {REGISTER_MAX}] (the MX firmware's I register)")
    check_range("--torque-limit", args.torque_limit, 0.0, 1.0, "", lo_open=True)
    check_range("--max-temp", args.max_temp, *MAX_TEMP_RANGE, "C")
    if args.config is not None and args.robot != "pypot":
        raise InvalidInput(
            f"--config names a real robot's configuration; it applies to --robot pypot, not {args.robot}"
        )
    suffix = Path(args.motion).suffix.lower()
    if suffix not in (".csv", ".json"):
        raise InvalidInput(f'"{args.motion}" must be a walk CSV (.csv) or a pypot Move (.json)')
    if args.loop == "closed":
        if suffix != ".csv":
            raise InvalidInput("--loop closed stabilises a walk: give a walk CSV (the Move has no plan to track)")
        if args.robot != "sim":
            raise InvalidInput(
                f"--loop closed needs the robot's CoM state; --robot {args.robot} does not measure it (the state "
                "estimator from encoders and IMU is not in this version): use --robot sim or --loop open"
            )
    check_files({"motion": args.motion, "--config": args.config}, {"--log": args.log})


def _gains(args, motion):
    from poppy_ctrl.robot_io.interface import WALK_GAINS, MotorGains

    base = next(iter(motion.gains.values())) if motion.gains else WALK_GAINS
    p = args.p_gain if args.p_gain is not None else base.p
    i = args.i_gain if args.i_gain is not None else base.i
    tl = args.torque_limit if args.torque_limit is not None else base.torque_limit
    return dict.fromkeys(motion.joint_names, MotorGains(p=p, i=i, d=base.d, torque_limit=tl))


def _confirm(args, robot, motion, stop) -> bool:
    import numpy as np

    s = robot.read()
    err = np.abs(s.position - motion.at(0.0))
    worst = int(np.nanargmax(err)) if np.isfinite(err).any() else 0
    print(
        f"play: {motion.source} on the robot ({motion.duration:.1f} s); largest distance to the start pose "
        f"{math.degrees(err[worst]):.1f} deg ({motion.joint_names[worst]}). Is the robot on a stand or in a harness, "
        "with someone at the power switch? [y/N] ",
        end="",
        flush=True,
    )
    stop.raise_now = True  # Ctrl-C at the prompt ends the wait (nothing has moved)
    try:
        answer = sys.stdin.readline().strip().lower()
    finally:
        stop.raise_now = False
    return answer in ("y", "yes")


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    import numpy as np

    from poppy_ctrl.robot_io.motion_file import read_move, read_walk_motion
    from poppy_ctrl.robot_io.player import EXIT_CODES, Limits, Motion, play, sigint_noted
    from poppy_ctrl.robot_io.pypot_move import STAND_POSE_DEG
    from poppy_ctrl.robot_io.run_log import write_run_log

    walk = None
    if Path(args.motion).suffix.lower() == ".csv":
        motion, walk = read_walk_motion(args.motion, args.model, args.units)
    else:
        motion = read_move(args.motion, args.model)
    if args.robot == "sim":
        import os

        # MuJoCo's renderer is never used here; without this, `import mujoco` imports glfw, which runs a Python
        # subprocess to read its library version (0.5 s), whose traceback reaches the terminal when a Ctrl-C ends
        # the command meanwhile (seen twice in 300 interrupted runs).
        os.environ.setdefault("MUJOCO_GL", "disable")
        from poppy_ctrl.sim.model import default_model
        from poppy_ctrl.sim.robot_backend import SimRobot
    else:
        from poppy_ctrl.robot_io.pypot_robot import PypotRobot
    gains = _gains(args, motion)
    limits = Limits(max_temp=args.max_temp)
    with sigint_noted() as stop:  # from here Ctrl-C only sets `stop`: every exit goes through the safe sequence
        if args.robot == "sim":
            sm = default_model(args.model, p_gain=gains[motion.joint_names[0]].p)
            if walk is None:
                raise InvalidInput("--robot sim plays a walk CSV (it needs the pelvis pose to start from)")
            robot = SimRobot(sm, motion.base[0], dict(zip(motion.joint_names, motion.q[0])))
            missing = [j for j in robot.joint_names if j not in motion.joint_names]
            if missing:
                raise InvalidInput(f"the walk does not drive {missing}; was it made for another model?")
            cols = [motion.joint_names.index(j) for j in robot.joint_names]
            motion = Motion(
                t=motion.t,
                joint_names=tuple(robot.joint_names),
                q=motion.q[:, cols],
                phase=motion.phase,
                base=motion.base,
                gains=None,
                source=motion.source,
            )
        else:
            robot = PypotRobot(
                motion.joint_names, simulator="dummy" if args.robot == "dummy" else None, config=args.config
            )
        try:
            controller = None
            if args.loop == "closed":
                controller = robot.stabilizer(walk, args.model)
            if stop:
                return _interrupted()
            if args.robot == "pypot" and not args.yes:
                try:
                    confirmed = _confirm(args, robot, motion, stop)
                except KeyboardInterrupt:
                    return _interrupted()
                if not confirmed:
                    print("poppy-ctrl play: not confirmed; nothing moved", file=sys.stderr)
                    return 1
            motion = Motion(**{**motion.__dict__, "gains": gains})
            stand = np.radians([STAND_POSE_DEG.get(j, 0.0) for j in robot.joint_names])
            result = play(robot, motion, stand, limits, controller=controller, stop=stop)
        finally:
            robot.close()
        if args.log is not None:
            write_run_log(args.log, result.log)
        late_stop = bool(stop) and result.status == "completed"  # Ctrl-C after the last tick (the log is written)
    if late_stop:
        print("poppy-ctrl play: interrupted (Ctrl-C) after the walk had ended; gains restored", file=sys.stderr)
        return 130
    code = EXIT_CODES[result.status]
    misses = f"{result.deadline_misses} deadline miss{'es' if result.deadline_misses != 1 else ''}"
    fell = "" if result.fell is None else ("; FELL" if result.fell else "; stayed up")
    restored = "gains restored" if result.gains_restored else "GAINS NOT RESTORED"
    g = gains[motion.joint_names[0]]
    logged = f"; wrote {args.log}" if args.log else ""
    if result.status == "completed":
        print(
            f"play: {args.motion} on {args.robot} ({args.loop} loop, P {g.p}, I {g.i}, "
            f"torque limit {g.torque_limit:g}): "
            f"done in {len(result.log)} ticks, lead-in {result.lead_in_s:.2f} s, {misses}{fell}; {restored}{logged}"
        )
    else:
        what = "interrupted" if code == 130 else "safety abort"
        print(
            f"poppy-ctrl play: {what}: {result.cause}; held, settled to the stand pose, {restored}{fell}{logged}",
            file=sys.stderr,
        )
    return code


def _interrupted() -> int:
    print("poppy-ctrl play: interrupted (Ctrl-C) before moving; nothing moved", file=sys.stderr)
    return 130
