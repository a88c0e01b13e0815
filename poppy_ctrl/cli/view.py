"""``poppy-ctrl view``: draw a trajectory file in 3-D (Meshcat), live in a browser or as one HTML file.

Reads every trajectory the project writes (walk CSV, ``simulate`` output, swing CSV, ``ik`` output, IK
iterate paths, Table 4's Figure 2 paths), recognised by its columns. A simulated run is drawn with its
fallen state; with ``--plan WALK.csv`` the walk it replays is drawn too, opaque, with the simulated robot
translucent over it (or beside it, ``--offset``), time-aligned. With ``--html`` it writes a self-contained
animation (no server, no network) and exits. Without it, it starts a Meshcat server on 127.0.0.1, prints the URL (it
never opens a browser) and animates at real time (or ``--speed``) in a loop until Ctrl-C or SIGTERM, which
stop the server and leave no process or port behind.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

from poppy_ctrl.cli.common import UNITS, check_files, check_range
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model.params import MODELS

POLL = 0.2  # [s] how often server mode checks that its server is alive
SPEED_RANGE = (0.01, 100.0)  # playback speed, 1 = real time
RATE_RANGE = (0.1, 1000.0)  # [Hz] display frame rate (a file's own rate is at most its control rate)
DISPLAY_RATE = 25.0  # [Hz] restated from poppy_ctrl.viewer.scene (Pinocchio); tests/test_cli_startup.py checks it


def add_parser(sub) -> None:
    p = sub.add_parser(
        "view",
        help="3-D view of a trajectory file (Meshcat): live on 127.0.0.1 or a self-contained HTML file",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("trajectory", metavar="TRAJECTORY.csv", help="walk, sim (simulate), swing, ik or IK-path CSV")
    p.add_argument(
        "--plan",
        metavar="WALK.csv",
        help="with a sim CSV: also draw the walk it replays (opaque; the simulated robot translucent), time-aligned",
    )
    p.add_argument(
        "--offset",
        type=float,
        default=0.0,
        metavar="M",
        help="with --plan: move the simulated robot M metres along y (left) to stand beside the plan (default 0: "
        "overlaid)",
    )
    p.add_argument("--model", choices=MODELS, default="paper", help="robot model the file is for (default: paper)")
    p.add_argument("--units", choices=UNITS, default="rad", help="joint angle units of the file (default: rad)")
    p.add_argument("--html", metavar="OUT.html", help="write a self-contained HTML animation and exit (no server)")
    p.add_argument("--port", type=int, metavar="N", help="web port of the live viewer (default: first free from 7000)")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="playback speed, 1 = real time (default 1)")
    p.add_argument(
        "--rate", type=float, default=DISPLAY_RATE, metavar="HZ", help=f"display frame rate (default {DISPLAY_RATE:g})"
    )
    p.set_defaults(func=run)


class _Stop(Exception):
    pass


def _on_sigterm(signum, frame):
    raise _Stop


def run(args: argparse.Namespace) -> int:
    from poppy_ctrl.viewer import (
        MeshcatServer,
        ViewerServerError,
        build_scene,
        export_html,
        overlay_scene,
        read_trajectory,
    )

    check_range("--speed", args.speed, *SPEED_RANGE)
    check_range("--rate (display rate)", args.rate, *RATE_RANGE, "Hz")
    if args.port is not None and not 1 <= args.port <= 65535:
        raise InvalidInput(f"--port {args.port} must be in 1..65535")
    if args.html is not None and args.port is not None:
        raise InvalidInput("--port applies to the live viewer; --html writes a file and starts no server")
    if not math.isfinite(args.offset):
        raise InvalidInput(f"--offset {args.offset!r} must be a finite number of metres")
    if args.plan is None and args.offset != 0.0:
        raise InvalidInput("--offset places the simulated robot beside its plan; give --plan WALK.csv too")
    check_files({"trajectory": args.trajectory, "--plan": args.plan}, {"--html": args.html})
    traj = read_trajectory(args.trajectory, units=args.units, model=args.model)
    if args.plan is not None:
        if traj.kind != "sim":
            raise InvalidInput(
                f"--plan needs a sim CSV (poppy-ctrl simulate) as TRAJECTORY; {args.trajectory} is a {traj.kind} file"
            )
        plan = read_trajectory(args.plan, units=args.units, model=args.model)
        scene = overlay_scene(traj, plan, rate=args.rate, offset=args.offset)
    else:
        scene = build_scene(traj, rate=args.rate)
    what = traj.kind if args.plan is None else "sim + plan"
    if traj.kind == "sim":
        fall = traj.fall_time
        what += ", stayed up" if fall is None else f", fell at {fall:.2f} s"
    if args.html is not None:
        t0 = time.perf_counter()
        size = export_html(scene, args.html, speed=args.speed)
        print(
            f"view: {what} ({len(traj.t)} samples, {traj.duration:.2f} s) -> {args.html}: "
            f"{size / 1e6:.2f} MB, {len(scene.times)} frames, {time.perf_counter() - t0:.2f} s"
        )
        return 0
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with MeshcatServer(port=args.port) as server:
            server.show(scene, speed=args.speed)
            print(f"view: {what} at {server.web_url} (Ctrl-C to stop)", flush=True)
            while server.alive():
                time.sleep(POLL)
            raise ViewerServerError("the Meshcat server exited unexpectedly")
    except (KeyboardInterrupt, _Stop):
        print("view: stopped", file=sys.stderr)
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)
