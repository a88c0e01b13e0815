"""Scripted walk generation: the forward walk on both models, written as CSV + JSON report, with its plots.

For each model: ``tasks/walk_forward_<model>.toml`` generated and checked by the independent checker (the
same pipeline as ``poppy-ctrl walk``). Writes ``walk_<model>.csv`` (the walk CSV, radians),
``walk_<model>_report.json``, ``walk_<model>_plan.png`` (footprints, CoM and ZMP from above) and
``walk_<model>_torque.png`` (peak-normalised joint torques over time against 0.7 of stall), and
``walk_example.md`` (the figures of both walks).

Usage: ``.venv/bin/python experiments/walk_example.py --out outputs/walk_example``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.io import atomic_write  # noqa: E402
from poppy_ctrl.model.params import MODELS  # noqa: E402
from poppy_ctrl.scenarios.walk import load_walk_scenario  # noqa: E402
from poppy_ctrl.walking.checked import TORQUE_RATIO_MAX, checked_walk  # noqa: E402


def plots(out: Path, model: str, result) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rep, walk = result.report, result.walk
    g = walk.spec
    fig, ax = plt.subplots(figsize=(8, 4))
    from poppy_ctrl.model.params import GEOMETRIES

    geo = GEOMETRIES[model]
    for pose in [g.left, g.right, *(s.pose for s in g.steps)]:
        c = pose.corners(geo.foot_length, geo.foot_width)
        ax.fill(c[:, 0], c[:, 1], alpha=0.15, color="grey")
    ax.plot(rep.com[:, 0], rep.com[:, 1], label="CoM (multibody)")
    ax.plot(walk.zmp_plan[:, 0], walk.zmp_plan[:, 1], "--", label="ZMP planned")
    ax.plot(rep.zmp[:, 0], rep.zmp[:, 1], ":", label="ZMP multibody (checker)")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"forward walk, {model} model: footprints, CoM, ZMP (min margin {1000 * rep.min_zmp_margin:.1f} mm)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / f"walk_{model}_plan.png", dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(8, 4))
    ratio = np.abs(rep.torque) / walk.robot.model.effortLimit[6:]
    for i, name in enumerate(walk.robot.model.names[2:]):
        ax.plot(walk.t, ratio[:, i], label=name, lw=1)
    ax.axhline(TORQUE_RATIO_MAX, color="k", ls="--", lw=1, label="0.7 of stall")
    ax.axhline(0.2, color="grey", ls=":", lw=1, label="Robotis sustained 1/5")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("|torque| / stall torque")
    ax.legend(fontsize=6, ncol=4)
    fig.tight_layout()
    fig.savefig(out / f"walk_{model}_torque.png", dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/walk_example"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    lines = ["# Walk example: the forward walk on both models", "", "| model | steps | distance [m] | duration [s] | "
             "generation [s] | min ZMP margin [mm] | peak torque / stall | max slip [mm] | checks |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for model in MODELS:
        sc = load_walk_scenario(REPO / "tasks" / f"walk_forward_{model}.toml")
        result = checked_walk(sc.spec, sc.stepper)
        result.report.raise_if_failed()
        result.trajectory.to_csv(args.out / f"walk_{model}.csv", result.walk.robot)
        summary = result.summary(sc.name, sc.stepper)
        with atomic_write(args.out / f"walk_{model}_report.json") as f:
            json.dump(summary, f, indent=1)
        plots(args.out, model, result)
        slip = max(c.worst for c in result.report.checks if c.name == "slip_position")
        peak = max(summary["peak_torque_ratio"].values())
        lines.append(
            f"| {model} | {summary['steps']} | {summary['distance_m']:.3f} | {summary['duration_s']:.2f} | "
            f"{summary['generation_s']:.1f} | {1000 * summary['min_zmp_margin_m']:.1f} | {peak:.2f} | "
            f"{1000 * slip:.3f} | {'all passed' if summary['passed'] else 'FAILED'} |"
        )
        print(lines[-1], flush=True)
    lines += ["", "Environment: " + ", ".join(f"{k} {v}" for k, v in environment(["pin", "casadi", "daqp"])), ""]
    with atomic_write(args.out / "walk_example.md") as f:
        f.write("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
