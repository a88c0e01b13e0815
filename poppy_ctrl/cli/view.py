"""``poppy-ctrl view``: draw a trajectory file in 3-D (Meshcat), live in a browser or as one HTML file.

Reads every trajectory the project writes (walk CSV, ``simulate`` output, swing CSV, ``ik`` output, IK
iterate paths, Table 4's Figure 2 paths), recognised by its columns. A simulated run is drawn with its
fallen state; with ``--plan WALK.csv`` the walk it replays is drawn too, opaque, with the simulated robot
translucent over it (or beside it, ``--offset``), time-aligned. With ``--html`` it writes a self-contained
animation (no server, no network) and exits. Without it, it starts a Meshcat server on 127.0.0.1 (or --host,
to be watched from another machine), prints the URL (it never opens a browser) and animates at real time (or
``--speed``) in a loop until Ctrl-C (exit 130) or SIGTERM (exit 0), which stop the server and leave no
process or port behind.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

from poppy_ctrl.cli.common import UNITS, StageProgress, check_files, check_range
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model.params import MODELS

POLL = 0.2  # [s] how often server mode checks that its server is alive
LOOPBACK = "127.0.0.1"
EVERY_MAX = 100_000
STYLES = ("boxes", "meshes")
# The most display frames one animation may hold: the HTML grows ~2-4 kB per frame (the 6.7 s forward walk at
# 25 Hz: 168 frames, 1.22 MB of which 0.85 MB is the three.js viewer; its overlay on a sim run 4.1 kB per frame),
# so this bounds an export near 40 MB and a live scene's upload alike. Beyond it: --every N or a lower --rate.
MAX_FRAMES = 10_000
KB_PER_FRAME = 4.1  # [kB] the larger measured figure above (an overlay), for the refusal's size estimate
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
    p.add_argument("--model", choices=MODELS, help="robot model the file is for (default: the file's own, else paper)")
    p.add_argument("--units", choices=UNITS, help="joint angle units of the file (default: the file's own, else rad)")
    p.add_argument("--html", metavar="OUT.html", help="write a self-contained HTML animation and exit (no server)")
    p.add_argument("--port", type=int, metavar="N", help="web port of the live viewer (default: first free from 7000)")
    p.add_argument(
        "--host",
        default=LOOPBACK,
        metavar="ADDR",
        help="interface the live viewer listens on (default 127.0.0.1; 0.0.0.0: every interface, to watch from "
        "another machine)",
    )
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="playback speed, 1 = real time (default 1)")
    p.add_argument(
        "--rate", type=float, default=DISPLAY_RATE, metavar="HZ", help=f"display frame rate (default {DISPLAY_RATE:g})"
    )
    p.add_argument(
        "--style",
        choices=STYLES,
        default="boxes",
        help="boxes: the model's boxes and cylinders (default); meshes: the official Poppy meshes from --meshes",
    )
    p.add_argument(
        "--meshes",
        metavar="DIR",
        help="with --style meshes: your checkout of poppy-project/poppy-humanoid (its STL meshes, CC BY-SA)",
    )
    p.add_argument(
        "--every",
        type=int,
        default=1,
        metavar="N",
        help=f"keep every N-th display frame (1 to {EVERY_MAX}; for a trajectory too long to export)",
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
    if not 1 <= args.every <= EVERY_MAX:
        raise InvalidInput(f"--every {args.every} must be in 1..{EVERY_MAX}")
    if args.port is not None and not 1 <= args.port <= 65535:
        raise InvalidInput(f"--port {args.port} must be in 1..65535")
    if args.html is not None and (args.port is not None or args.host != LOOPBACK):
        raise InvalidInput("--port and --host apply to the live viewer; --html writes a file and starts no server")
    _check_host(args.host)
    if (args.style == "meshes") != (args.meshes is not None):
        raise InvalidInput(
            "--style meshes reads the meshes from --meshes DIR (your poppy-humanoid checkout): give both or neither"
        )
    if not math.isfinite(args.offset):
        raise InvalidInput(f"--offset {args.offset!r} must be a finite number of metres")
    if args.plan is None and args.offset != 0.0:
        raise InvalidInput("--offset places the simulated robot beside its plan; give --plan WALK.csv too")
    check_files({"trajectory": args.trajectory, "--plan": args.plan}, {"--html": args.html})
    progress = StageProgress("view", args.trajectory)
    progress.stage(f"reading {args.trajectory}")
    pelvis_from_plan = args.plan is not None and _is_unmeasured_play_log(args.trajectory)
    if pelvis_from_plan:  # a play log from pypot or its dummy: joints measured, pelvis pose not
        plan_traj = read_trajectory(args.plan, units=args.units, model=args.model)
        traj = _play_log_trajectory(args.trajectory, plan_traj, args.units)
    else:
        traj = read_trajectory(args.trajectory, units=args.units, model=args.model)
    rate = args.rate / args.every
    _check_frames(args, traj, rate)
    if args.plan is not None:
        if traj.kind != "sim":
            raise InvalidInput(
                f"--plan needs a sim CSV (poppy-ctrl simulate) as TRAJECTORY; {args.trajectory} is a {traj.kind} file"
            )
        progress.stage(f"reading {args.plan}")
        plan = plan_traj if pelvis_from_plan else read_trajectory(args.plan, units=args.units, model=args.model)
        progress.stage("building the scene")
        scene = overlay_scene(traj, plan, rate=rate, offset=args.offset)
    else:
        progress.stage("building the scene")
        scene = build_scene(traj, rate=rate)
    if args.style == "meshes":
        from poppy_ctrl.viewer.meshes import load_meshes, with_meshes

        progress.stage(f"reading the meshes in {args.meshes}")
        scene = with_meshes(scene, traj.robot, load_meshes(args.meshes, traj.robot))
    what = traj.kind if args.plan is None else "sim + plan"
    if pelvis_from_plan:
        what = "robot run + plan (the pelvis drawn where the plan has it: a robot does not measure it)"
    if traj.kind == "sim" and not pelvis_from_plan:
        fall = traj.fall_time
        what += ", stayed up" if fall is None else f", fell at {fall:.2f} s"
    if args.html is not None:
        t0 = time.perf_counter()
        progress.stage(f"writing {args.html}")
        size = export_html(scene, args.html, speed=args.speed)
        progress.done()
        print(
            f"view: {what} ({len(traj.t)} samples, {traj.duration:.2f} s) -> {args.html}: "
            f"{size / 1e6:.2f} MB, {len(scene.times)} frames, {time.perf_counter() - t0:.2f} s"
        )
        return 0
    if not _is_loopback(args.host):
        print(
            f"view: warning: the viewer listens on {args.host}: anyone who can reach this machine can watch it",
            file=sys.stderr,
        )
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with MeshcatServer(port=args.port, host=args.host) as server:
            progress.stage("sending the scene to the viewer")
            server.show(scene, speed=args.speed)
            progress.done()
            print(f"view: {what} at {server.web_url} (Ctrl-C to stop)", flush=True)
            while server.alive():
                time.sleep(POLL)
            raise ViewerServerError("the Meshcat server exited unexpectedly")
    except KeyboardInterrupt:
        print("view: interrupted", file=sys.stderr)
        return 130
    except _Stop:
        print("view: stopped", file=sys.stderr)
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)


def _check_host(host: str) -> None:
    """An IP address of this machine's form (IPv4 or IPv6) or a host name; :class:`InvalidInput` otherwise."""
    import ipaddress
    import re

    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if not re.fullmatch(r"[A-Za-z0-9]([A-Za-z0-9.-]{0,252})", host or ""):
        raise InvalidInput(f"--host {host!r} is not an IP address or a host name")


def _is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_frames(args, traj, rate: float) -> None:
    """Refuse, naming its size, a trajectory whose animation would exceed :data:`MAX_FRAMES` display frames."""
    from poppy_ctrl.viewer.scene import display_indices

    n = len(display_indices(traj.t, rate))
    if n > MAX_FRAMES:
        every = math.ceil(n / MAX_FRAMES) * args.every
        raise InvalidInput(
            f"{args.trajectory}: {traj.duration:.1f} s ({len(traj.t)} samples) makes {n} display frames at "
            f"{rate:g} Hz (up to about {n * KB_PER_FRAME / 1e3:.0f} MB of scene); at most {MAX_FRAMES} are drawn: give "
            f"--every {every} (or a lower --rate)"
        )


def _is_unmeasured_play_log(path: str) -> bool:
    """Whether ``path`` is a ``poppy-ctrl play --log`` file without a measured pelvis pose (pypot, dummy)."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8") as f:
            header = next(csv.reader(f), [])
    except (OSError, UnicodeDecodeError):
        return False
    return "stage" in header and any(h.startswith("goal_") for h in header) and "base_x" not in header


def _play_log_trajectory(path: str, plan, units: str):
    """A play log as a run to overlay on ``plan`` (a walk Trajectory): its present joint positions (the goal
    where a motor did not answer), the pelvis pose and phase of the plan at the log's times, nothing fallen."""
    import csv
    import dataclasses

    import numpy as np

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise InvalidInput(f'play log "{path}" has no rows')
    m = plan.robot.model
    joints = [m.names[j] for j in range(1, m.njoints) if m.joints[j].nq == 1]
    missing = [j for j in joints if j not in rows[0] or f"goal_{j}" not in rows[0]]
    if missing:
        raise InvalidInput(f'play log "{path}" has no column(s) {missing} of the plan\'s model')
    try:
        t = np.array([float(r["t"]) for r in rows])
        vals = np.array([[float(r[j] or r[f"goal_{j}"]) for j in joints] for r in rows])
    except ValueError as e:
        raise InvalidInput(f'play log "{path}": {e}') from None
    if units == "deg":
        vals = np.radians(vals)
    t_plan = plan.t - plan.t[0]
    q = np.array([[np.interp(x, t_plan, plan.q[:, c]) for c in range(plan.q.shape[1])] for x in t])
    q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    for k, j in enumerate(joints):
        q[:, m.joints[m.getJointId(j)].idx_q] = vals[:, k]
    idx = np.clip(np.searchsorted(t_plan, t + 1e-9, side="right") - 1, 0, len(t_plan) - 1)
    return dataclasses.replace(
        plan, kind="sim", t=t, q=q, com=None, zmp=None, cop=None, forces=None, soles={},
        phase=[plan.phase[i] for i in idx], fallen=np.zeros(len(t), dtype=bool), source=str(path),
    )  # fmt: skip
