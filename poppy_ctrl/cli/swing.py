"""``poppy-ctrl swing``: an optimised swing-foot trajectory for one leg, written as CSV (and pypot Move).

Positions are sole positions (the l_sole/r_sole frame, the sole centre) in metres in the pelvis frame
(x forward, y left, z up); the pelvis is fixed; the ground is the plane of the start sole. Defaults: a
10 cm step of the left leg through the default stance (under the hip, 0.365 m below the pelvis, knees
bent about 46 deg), 0.5 s, 3 cm clearance. The CSV has the columns t, foot_x, foot_y, foot_z, then one
per leg joint (named by the joint) in --units. Nothing is written unless the swing was found and passed
the independent validation.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from poppy_ctrl.cli.common import UNITS, add_model_arg, check_range, parse_vector, robot_from_args
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model.params import SIDES

if TYPE_CHECKING:
    import numpy as np

    from poppy_ctrl.trajopt.request import SwingRequest

# Restated from the trajopt modules (they import CasADi and numpy); tests/test_cli_startup.py checks them.
LEAD_IN_POSES = ("stand", "stance")  # trajopt.pypot_move.LEAD_IN_POSES
DEFAULT_TILT_TOL = math.radians(2.0)  # [rad] trajopt.request.DEFAULT_TILT_TOL
SOLVERS = ("ipopt", "fatrop")  # trajopt.transcription.SOLVERS
DEFAULT_SOLVER = "fatrop"  # trajopt.swing.SwingOptions.solver

DEFAULT_STEP = 0.10  # [m] default step length through the stance
DEFAULT_DURATION = 0.5  # [s]
DEFAULT_CLEARANCE = 0.03  # [m]
DEFAULT_RATE = 100.0  # [Hz]
MAX_POINT = 2.0  # [m] largest |coordinate| of --from/--to/--step-edge (the leg is under half a metre long)
MAX_CLEARANCE = 1.0  # [m]


def add_parser(sub) -> None:
    p = sub.add_parser(
        "swing",
        help="optimised swing-foot trajectory of one leg (CSV, optional pypot Move)",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("--side", choices=SIDES, default="left", help="swing leg (default: left)")
    add_model_arg(p)
    p.add_argument("--from", dest="start", metavar="X,Y,Z", help="start sole position [m] (default: stance - 5 cm x)")
    p.add_argument("--to", dest="end", metavar="X,Y,Z", help="end sole position [m] (default: stance + 5 cm x)")
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION, metavar="S", help="swing time [s] (0.5)")
    p.add_argument(
        "--clearance", type=float, default=DEFAULT_CLEARANCE, metavar="M", help="mid-swing clearance [m] (0.03)"
    )
    p.add_argument("--rate", type=float, default=DEFAULT_RATE, metavar="HZ", help="CSV sample rate [Hz] (100)")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint angle units of the CSV (default: rad)")
    p.add_argument("--out", required=True, metavar="SWING.csv", help="output CSV")
    p.add_argument(
        "--pypot",
        metavar="MOVE.json",
        help="also write a pypot Move file (50 Hz, degrees; both legs, the stance leg held) and its start pose "
        "(MOVE.start.json); refused (exit 2, nothing written) if a frame leaves the model's limits or the real "
        "robot's range",
    )
    p.add_argument(
        "--lead-in",
        choices=LEAD_IN_POSES,
        help="start the Move in a named pose and lead from it to the swing: stand (pypot's stand_position) or "
        "stance (both legs at the default stance)",
    )
    p.add_argument("--from-yaw", type=float, metavar="DEG", help="start sole yaw [deg] (default: free)")
    p.add_argument("--to-yaw", type=float, metavar="DEG", help="end sole yaw [deg] (default: free)")
    p.add_argument(
        "--obstacle",
        action="append",
        default=[],
        metavar="X0,X1,H",
        help="a bar across the path: x from X0 to X1 [m, pelvis frame], top H [m] above the start ground "
        "(X1 may be inf); repeatable",
    )
    p.add_argument("--step-edge", type=float, metavar="X", help="x [m] of the edge when start and end heights differ")
    p.add_argument(
        "--tilt-tol",
        type=float,
        default=math.degrees(DEFAULT_TILT_TOL),
        metavar="DEG",
        help="flatness: max angle between the sole normal and the pelvis z axis [deg] (2)",
    )
    p.add_argument("--solver", choices=SOLVERS, default=DEFAULT_SOLVER, help="NLP solver (fatrop)")
    p.set_defaults(func=run)


def _point(text: str, name: str) -> np.ndarray:
    p = parse_vector(text, name, 3)
    for v in p:
        check_range(name, v, -MAX_POINT, MAX_POINT, "m")
    return p


def request_from_args(args: argparse.Namespace) -> SwingRequest:
    import numpy as np

    from poppy_ctrl.trajopt.request import Obstacle, SwingRequest, default_stance_sole

    stance = default_stance_sole(args.side, args.model or "paper")
    half = np.array([DEFAULT_STEP / 2, 0.0, 0.0])
    start = stance - half if args.start is None else _point(args.start, "--from")
    end = stance + half if args.end is None else _point(args.end, "--to")
    check_range("--clearance", args.clearance, 0.0, MAX_CLEARANCE, "m")
    tilt = check_range("--tilt-tol", args.tilt_tol, 0.0, 89.0, "deg", lo_open=True)
    from_yaw = check_range("--from-yaw", args.from_yaw, -180.0, 180.0, "deg")
    to_yaw = check_range("--to-yaw", args.to_yaw, -180.0, 180.0, "deg")
    step_edge = check_range("--step-edge", args.step_edge, -MAX_POINT, MAX_POINT, "m")
    return SwingRequest(
        args.side,
        start,
        end,
        args.duration,
        args.clearance,
        start_yaw=None if from_yaw is None else math.radians(from_yaw),
        end_yaw=None if to_yaw is None else math.radians(to_yaw),
        obstacles=tuple(Obstacle.parse(o) for o in args.obstacle),
        step_edge=step_edge,
        tilt_tol=math.radians(tilt),
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from poppy_ctrl.io import check_outputs, staged_outputs
    from poppy_ctrl.robot_io.pypot_move import companion_path, write_move
    from poppy_ctrl.trajopt.pypot_move import swing_move
    from poppy_ctrl.trajopt.swing import SwingOptions, SwingPlanner
    from poppy_ctrl.trajopt.trajectory import check_rate

    rate = check_rate(args.rate)
    start = companion_path(args.pypot) if args.pypot else None
    check_outputs({"--out": args.out, "--pypot": args.pypot, "--pypot start file": start})
    if args.lead_in and not args.pypot:
        raise InvalidInput(f"--lead-in {args.lead_in} shapes the pypot Move; give --pypot MOVE.json too")
    request = request_from_args(args)
    if request.step_edge is not None and request.rise == 0.0:
        raise InvalidInput(
            f"--step-edge {request.step_edge} applies only to a step up or down (start and end heights differ); "
            f"here both are at z = {request.start[2]:.4f} m"
        )
    planner = SwingPlanner(robot_from_args(args), options=SwingOptions(solver=args.solver))
    plan = planner.plan(request)
    move = swing_move(plan.trajectory, lead_in=args.lead_in) if args.pypot else None  # checked before any write
    with staged_outputs([args.out, args.pypot, start]) as (out, pypot, start_tmp):
        plan.trajectory.to_csv(out, rate, args.units)
        if move is not None:
            write_move(pypot, move, start_tmp, Path(args.pypot).name)
    r = plan.report
    print(
        f"{request.side} swing {np.round(request.start, 4).tolist()} -> {np.round(request.end, 4).tolist()} m, "
        f"{request.duration} s: solved by {plan.solver} (NLP {plan.timings['nlp'] * 1e3:.0f} ms); "
        f"mid-swing {r.mid_height * 1000:.1f} mm above the ground, max tilt {math.degrees(r.max_tilt):.2f} deg, "
        f"peak speed {100 * r.peak_speed_ratio:.0f} % of the motor limit; wrote {args.out}"
        + (f" and {args.pypot} (start pose in {companion_path(args.pypot)})" if args.pypot else "")
    )
    return 0
