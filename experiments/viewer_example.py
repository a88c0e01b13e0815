"""The viewer's showcase: self-contained HTML animations of a swing and of the paper's Figure 2 in 3-D.

Writes to ``--out``: ``swing_left.csv`` (the default swing of ``poppy-ctrl swing``, radians) and
``swing_left.html``; ``figure2_paths.csv`` (the end effector after each iteration of CCD, the paper's
Jacobian method, the QP IK and Placo for the paper's target T1 from the zero pose) and ``figure2.html``
(colour per method, with a workspace cloud); ``walk_forward.csv`` / ``walk_forward.html`` (the shipped
forward walk, ``tasks/walk_forward_paper.toml``, generated and checked as ``poppy-ctrl walk`` does),
``walk_forward_sim.csv`` / ``walk_forward_sim.html`` (that walk replayed closed loop in MuJoCo, drawn translucent
over its plan) and ``viewer_example.md`` with each file's size and export time. Open the HTML files in any
browser: no server, no network.

Usage: ``.venv/bin/python experiments/viewer_example.py --out outputs/viewer_example``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.exceptions import PoppyCtrlError  # noqa: E402
from poppy_ctrl.io import atomic_write  # noqa: E402
from poppy_ctrl.kinematics.robot import RobotModel  # noqa: E402
from poppy_ctrl.scenarios.ik_targets import load_task_file  # noqa: E402
from poppy_ctrl.scenarios.walk import load_walk_scenario  # noqa: E402
from poppy_ctrl.sim.model import default_model  # noqa: E402
from poppy_ctrl.sim.replay import replay  # noqa: E402
from poppy_ctrl.sim.report import write_sim_csv  # noqa: E402
from poppy_ctrl.sim.walk_csv import read_walk  # noqa: E402
from poppy_ctrl.trajopt import SwingPlanner, SwingRequest, default_stance_sole  # noqa: E402
from poppy_ctrl.viewer import build_scene, export_html, figure2_results, figure2_scene, overlay_scene, read_trajectory  # noqa: E402  # noqa: E402
from poppy_ctrl.viewer.trajectory import write_ik_paths  # noqa: E402
from poppy_ctrl.walking.checked import checked_walk  # noqa: E402
from poppy_ctrl.walking.stabilizer import StabilizerGains  # noqa: E402

TASK = REPO / "tasks" / "paper_targets.toml"
FIGURE_TARGET = "T1"  # the target of the paper's Figure 2
WORKSPACE_POINTS = 3000


SIM_P_GAIN = 128  # firmware P register (an integer) of the simulated servos (docs/physics.md)


def _timed_export(scene, path: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    size = export_html(scene, path)
    return size, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=REPO / "outputs" / "viewer_example", help="output folder")
    args = p.parse_args(argv)
    rows = []
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        # A swing, through its CSV as a user would view it.
        stance = default_stance_sole("left")
        step = np.array([0.05, 0.0, 0.0])
        plan = SwingPlanner().plan(SwingRequest("left", stance - step, stance + step, 0.5, 0.03))
        plan.trajectory.to_csv(args.out / "swing_left.csv", rate=100.0)
        t0 = time.perf_counter()
        scene = build_scene(read_trajectory(args.out / "swing_left.csv"))
        build = time.perf_counter() - t0
        rows.append(
            ("swing_left.html", "0.5 s swing, 100 Hz CSV", build, *_timed_export(scene, args.out / "swing_left.html"))
        )
        # Figure 2 in 3-D: every method on the paper's target from the zero pose.
        task = load_task_file(TASK)
        chain = RobotModel.default().chain(task.base, task.tip)
        target = task.target(FIGURE_TARGET).position_m
        t0 = time.perf_counter()
        results = figure2_results(chain, target)
        write_ik_paths(args.out / "figure2_paths.csv", results)
        scene = figure2_scene(chain, target, results=results, workspace_points=WORKSPACE_POINTS)
        build = time.perf_counter() - t0
        label = ", ".join(f"{k}: {r.iterations} it." for k, r in results.items())
        paper = task.target(FIGURE_TARGET).position  # as the paper gives it (its frame, cm)
        rows.append(("figure2.html", f"T1 = {list(paper)} cm (paper frame); {label}", build,
                     *_timed_export(scene, args.out / "figure2.html")))  # fmt: skip
        # The shipped forward walk, generated and checked, as `poppy-ctrl walk` writes it.
        sc = load_walk_scenario(REPO / "tasks" / "walk_forward_paper.toml")
        walk = checked_walk(sc.spec, sc.stepper)
        walk.report.raise_if_failed()
        walk.trajectory.to_csv(args.out / "walk_forward.csv", walk.walk.robot)
        t0 = time.perf_counter()
        scene = build_scene(read_trajectory(args.out / "walk_forward.csv"))
        build = time.perf_counter() - t0
        rows.append(("walk_forward.html", f"{walk.walk.t[-1]:.1f} s forward walk (6 steps), 50 Hz CSV", build,
                     *_timed_export(scene, args.out / "walk_forward.html")))  # fmt: skip
        # The same walk replayed closed loop in MuJoCo (firmware P 128, the simulator's exact state: the estimated
        # one loses walks at that stiffness, docs/physics.md), drawn over its plan (translucent).
        sm = default_model("paper", p_gain=SIM_P_GAIN)
        walk_plan = read_walk(args.out / "walk_forward.csv", "paper")
        sim = replay(sm, walk_plan, closed_loop=StabilizerGains(), state="exact")
        write_sim_csv(args.out / "walk_forward_sim.csv", sim)
        t0 = time.perf_counter()
        scene = overlay_scene(
            read_trajectory(args.out / "walk_forward_sim.csv"),
            read_trajectory(args.out / "walk_forward.csv"),
            title="forward walk: plan vs closed-loop MuJoCo (translucent)",
        )
        build = time.perf_counter() - t0
        fate = "stays up" if sim.fall_time is None else f"falls at {sim.fall_time:.2f} s"
        what = f"the walk replayed closed loop in MuJoCo at P {SIM_P_GAIN} (exact state): {fate}"
        rows.append(("walk_forward_sim.html", what,
                     build, *_timed_export(scene, args.out / "walk_forward_sim.html")))  # fmt: skip
    except PoppyCtrlError as e:
        print(f"viewer_example: error: {e}", file=sys.stderr)
        return 2
    with atomic_write(args.out / "viewer_example.md") as f:
        f.write("# Viewer: self-contained HTML animations\n\n")
        f.write(
            "Open any of them in a browser (no server, no network). `poppy-ctrl view FILE.csv` shows the CSVs live.\n\n"
        )
        f.write("| file | what | read + scene [s] | size [MB] | export [s] |\n|---|---|---|---|---|\n")
        for name, what, build, size, secs in rows:
            f.write(f"| [{name}]({name}) | {what} | {build:.2f} | {size / 1e6:.2f} | {secs:.2f} |\n")
    for name, _, build, size, secs in rows:
        print(f"viewer_example: {name}: {size / 1e6:.2f} MB, scene {build:.2f} s + export {secs:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
