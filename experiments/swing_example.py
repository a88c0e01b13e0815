"""Scripted trajectory generation: one optimised swing per leg, written for the robot and for plotting.

For each leg: the default step (10 cm forward through the crouched stance, 0.5 s, 3 cm clearance), planned
by :class:`poppy_ctrl.trajopt.SwingPlanner` and validated independently with Pinocchio. Writes
``swing_<side>.csv`` (t, sole position [m, pelvis frame], joints [deg] at 100 Hz), ``swing_<side>_move.json``
(a pypot Move file, 50 Hz, [deg, deg/s], both legs), ``swing_<side>_from_stand_move.json`` (the same with a
lead-in from pypot's stand pose), each with its start pose in ``<move>.start.json``, ``swing_example.md``
(what each plan achieved) and ``swing_example.png`` (side view of the sole paths and the joint speeds against
the motor limits).

Usage: ``.venv/bin/python experiments/swing_example.py --out outputs/swing_example [--smoke]``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.exceptions import PoppyCtrlError  # noqa: E402
from poppy_ctrl.io import atomic_write  # noqa: E402
from poppy_ctrl.model.params import SIDES  # noqa: E402
from poppy_ctrl.trajopt import SwingPlanner, SwingRequest, default_stance_sole  # noqa: E402
from poppy_ctrl.trajopt.pypot_move import write_pypot_move  # noqa: E402

STEP = np.array([0.10, 0.0, 0.0])  # [m] sole displacement, pelvis frame
DURATION = 0.5  # [s]
CLEARANCE = 0.03  # [m]
CSV_RATE = 100.0  # [Hz]


def plan_both(planner: SwingPlanner):
    plans = {}
    for side in SIDES:
        stance = default_stance_sole(side)
        plans[side] = planner.plan(SwingRequest(side, stance - STEP / 2, stance + STEP / 2, DURATION, CLEARANCE))
    return plans


def write_outputs(out: Path, plans: dict) -> None:
    rows = []
    for side, plan in plans.items():
        plan.trajectory.to_csv(out / f"swing_{side}.csv", rate=CSV_RATE, units="deg")
        write_pypot_move(out / f"swing_{side}_move.json", plan.trajectory)
        write_pypot_move(out / f"swing_{side}_from_stand_move.json", plan.trajectory, lead_in="stand")
        rep = plan.report  # the independent 1 kHz Pinocchio validation
        figures = (1e3 * rep.mid_height, np.degrees(rep.max_tilt), rep.peak_speed_ratio)
        rows.append((side, "yes" if rep.ok else "NO", *(f"{v:.4g}" for v in figures)))
    with atomic_write(out / "swing_example.md") as f:
        f.write("# Scripted swings, one per leg\n\n")
        f.write(
            f"Default step: {100 * STEP[0]:.0f} cm forward through the crouched stance, {DURATION} s, "
            f"{100 * CLEARANCE:.0f} cm clearance. Files: `swing_<side>.csv` ({CSV_RATE:.0f} Hz, degrees), "
            "`swing_<side>_move.json` (pypot Move, 50 Hz, both legs: the stance leg held at the default stance) "
            "and `swing_<side>_from_stand_move.json` (the same after a lead-in from pypot's stand_position); "
            "each Move's start pose, which the robot must be in (within 5 deg per joint) before playing, and how "
            "to reach it are in `<move>.start.json` next to it.\n\n"
        )
        f.write("| leg | validated | mid-swing clearance [mm] | max tilt [deg] | peak speed / limit |\n")
        f.write("|---|---|---|---|---|\n")
        for r in rows:
            f.write("| " + " | ".join(r) + " |\n")
        f.write("\n" + ", ".join(f"{k}: {v}" for k, v in environment(("casadi", "pin", "numpy"))) + "\n")
    _plot(out / "swing_example.png", plans)


def _plot(path: Path, plans: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
    for side, plan in plans.items():
        traj = plan.trajectory
        t = np.linspace(0.0, traj.duration, 501)
        p = traj.sole_positions(t)
        ax0.plot(100 * p[:, 0], 100 * (p[:, 2] - p[0, 2]), label=f"{side} sole")
        qd = traj.qd(t) / traj.chain.velocity_limit
        for k, name in enumerate(traj.joint_names):
            ax1.plot(t, qd[:, k], label=name)
    ax0.axhline(0.0, color="k", lw=0.8)
    ax0.axhline(100 * CLEARANCE, color="grey", ls=":", label="clearance at mid-swing")
    ax0.set(xlabel="x forward [cm]", ylabel="height above the ground [cm]", title="sole centre, side view")
    ax0.set_aspect("equal")
    ax0.legend(fontsize=8)
    ax1.axhline(1.0, color="r", ls="--", lw=0.8)
    ax1.axhline(-1.0, color="r", ls="--", lw=0.8)
    ax1.set(xlabel="t [s]", ylabel="joint speed / motor limit", title="joint speeds (both legs)")
    ax1.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "outputs" / "swing_example", help="output folder")
    parser.add_argument("--smoke", action="store_true", help="same run (it is already small)")
    args = parser.parse_args(argv)
    try:
        plans = plan_both(SwingPlanner())
        args.out.mkdir(parents=True, exist_ok=True)
        write_outputs(args.out, plans)
    except PoppyCtrlError as e:
        print(f"swing_example: error: {e}", file=sys.stderr)
        return 2
    for side, plan in plans.items():
        print(f"swing_example: {side} swing validated={plan.report.ok} -> {args.out}/swing_{side}.csv")
    return 0


if __name__ == "__main__":
    sys.exit(main())
