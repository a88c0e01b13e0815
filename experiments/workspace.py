"""The workspace of the left leg (the paper's Figure 3): volume with its convergence, bounds, targets, plots.

    .venv/bin/python experiments/workspace.py --out outputs/workspace          # 4e6 samples, ~30 s
    .venv/bin/python experiments/workspace.py --out /tmp/ws --smoke            # 2e5 samples, a few s

Writes, in this order: the data (CSV), then ``workspace.md`` and the plots derived from it.
- ``volume_convergence.csv``: occupancy volume estimates per voxel size and sample count (limit-weighted
  sampling, the library default), the plain-uniform estimate at the full count, and a calibration on a
  ball of known volume sampled with as many uniform points.
- ``workspace_points.csv``: the first ``--plot-points`` of a plain-uniform draw (itself a uniform draw),
  in the paper's frame [cm] and the pelvis frame [m], with their joint angles [deg].
- ``classification.csv``: the paper's two Table 4 targets and clearly unreachable points: inside or not,
  distance to the nearest sample, and an in-limit witness configuration when one is found.
- ``bounds.csv``: sample bounds and optimised bounds (with their witness configurations) per axis.
- ``workspace.md``, ``workspace_projections.png`` (X-Y, X-Z, Y-Z), ``workspace_3d.png``, paper frame [cm].
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from poppy_ctrl.analysis import (
    batch_fk,
    estimate_volume,
    optimized_bounds,
    reach_witness,
    sample_configurations,
    sample_workspace,
    volume_convergence,
)
from poppy_ctrl.analysis.workspace import CONVERGED_CHANGE, DEFAULT_LIMIT_FRACTION
from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError
from poppy_ctrl.io import atomic_write, read_csv_columns, write_csv
from poppy_ctrl.kinematics.frames import paper_rotation, paper_to_pelvis, pelvis_to_paper
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.params import HIP_YAW_LATERAL

DEFAULT_N = 4_000_000
SMOKE_N = 200_000
VOXELS = (0.04, 0.028, 0.02, 0.014, 0.01)  # [m], steps of sqrt(2)
SMOKE_VOXELS = (0.04, 0.028, 0.02)
COUNT_DIVISORS = (16, 4, 1)  # sample counts N/16, N/4, N
MARGIN_VOXELS = 1
FRESH_N = 200_000  # unseen reachable points per draw for the classifier check
CALIBRATION_CENTRE = np.array([0.0123, 0.0456, -0.0789])  # [m] off the voxel lattice on purpose

# Paper frame [cm]. The two legible Table 4 targets, then points that cannot be reached.
TARGETS_CM = {
    "paper target 1 (Table 4)": (17.0, -14.0, -27.0),
    "paper target 2 (Table 4)": (13.0, -11.0, -25.0),
    "hip centre (leg cannot fold shorter than 20 cm)": (100 * HIP_YAW_LATERAL, 0.0, 0.0),
    "below the straight leg": (100 * HIP_YAW_LATERAL, 0.0, -46.0),
    "far to the side": (60.0, 0.0, -20.0),
    "1 m away on each axis": (100.0, 100.0, 100.0),
}


def _environment() -> list[tuple[str, str]]:
    return machine_environment(("poppy_ctrl", "numpy", "scipy", "pin", "matplotlib"))


def _ball(n: int, radius: float, seed: int) -> np.ndarray:
    """``n`` uniform points [m] in a ball of ``radius`` around CALIBRATION_CENTRE, shape (n, 3)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    r = radius * rng.random(n) ** (1.0 / 3.0)
    return CALIBRATION_CENTRE + d / np.linalg.norm(d, axis=1)[:, None] * r[:, None]


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/workspace", help="output folder (created)")
    p.add_argument("--smoke", action="store_true", help=f"tiny run: {SMOKE_N} samples, coarse voxels")
    p.add_argument("--n", type=int, help=f"sample count (default {DEFAULT_N}; --smoke {SMOKE_N})")
    p.add_argument("--seed", type=int, default=0, help="seed of every draw (default 0)")
    p.add_argument("--plot-points", type=int, default=20_000, help="uniform points written and plotted")
    args = p.parse_args(argv)
    if args.n is None:
        args.n = SMOKE_N if args.smoke else DEFAULT_N
    if args.n < 16 * 1000:
        p.error(f"--n {args.n} is too small: the convergence table uses N/16, so give --n >= 16000")
    if args.plot_points <= 0 or args.plot_points > args.n:
        p.error(f"--plot-points {args.plot_points} must be in [1, --n = {args.n}]")
    if args.seed < 0:
        p.error(f"--seed {args.seed} must be >= 0")
    return args


def _fmt(x: float, nd: int = 1) -> str:
    return f"{x:.{nd}f}"


def _plots(out: Path, pts_cm: np.ndarray, marks_cm: np.ndarray, inside: np.ndarray, hip_cm: np.ndarray) -> None:
    """Projections and a 3-D scatter of ``pts_cm`` (N, 3), with the test points ``marks_cm`` (m, 3) [cm]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ("X lateral [cm]", "Y backward [cm]", "Z up [cm]")
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.6), constrained_layout=True)
    for ax, (i, j), title in zip(axes, ((0, 1), (0, 2), (1, 2)), ("top view X-Y", "front view X-Z", "side view Y-Z")):
        ax.scatter(pts_cm[:, i], pts_cm[:, j], s=2.0, alpha=0.25, color="tab:blue", rasterized=True, linewidths=0)
        ax.scatter(hip_cm[i], hip_cm[j], marker="+", s=120, color="black", label="hip centre (zero roll)")
        for sel, marker, color, label in (
            (inside, "*", "tab:green", "classified inside"),
            (~inside, "x", "tab:red", "classified outside"),
        ):
            if sel.any():
                xy = marks_cm[sel]
                ax.scatter(xy[:, i], xy[:, j], marker=marker, s=140, color=color, label=label, zorder=3)
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        ax.set_title(title)
        ax.set_aspect("equal", adjustable="box")
        ax.grid(alpha=0.3)
    # Show the set and the nearby test points; farther ones (1 m away) would squash the set into a corner.
    extent = np.abs(pts_cm).max()
    near = np.abs(marks_cm).max(axis=1)
    lim = 1.1 * max(extent, *near[near < 2 * extent])
    for ax in axes:
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
    axes[0].legend(loc="lower left", fontsize=8, markerscale=0.8)
    fig.suptitle(f"Left-leg ankle workspace, paper frame, {len(pts_cm)} uniform samples")
    with atomic_write(out / "workspace_projections.png", "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)

    fig = plt.figure(figsize=(8, 7.5), constrained_layout=True)
    ax = fig.add_subplot(projection="3d")
    sub = pts_cm[:: max(1, len(pts_cm) // 8000)]
    sc = ax.scatter(sub[:, 0], sub[:, 1], sub[:, 2], s=4, alpha=0.6, c=sub[:, 2], cmap="viridis", linewidths=0)
    fig.colorbar(sc, ax=ax, shrink=0.6, pad=0.08, label="Z up [cm]")
    for p in marks_cm[inside]:
        ax.scatter(*p, marker="*", s=160, color="tab:red", depthshade=False)
    ax.scatter(*hip_cm, marker="+", s=160, color="black", depthshade=False)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_zlabel(names[2])
    ax.set_box_aspect(np.ptp(sub, axis=0))
    ax.view_init(elev=18, azim=-60)
    ax.set_title(f"Left-leg ankle workspace, paper frame\n{len(sub)} uniform samples; stars: targets inside")
    with atomic_write(out / "workspace_3d.png", "wb") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


def _volume_study(chain, n: int, seed: int, voxels, timings: dict):
    """Limit-weighted and uniform samples, the convergence table and the ball calibration."""
    counts = [n // d for d in COUNT_DIVISORS]
    t = time.perf_counter()
    ws = sample_workspace(chain, n=n, seed=seed, voxel_size=voxels[0], margin_voxels=MARGIN_VOXELS)
    q_uniform = sample_configurations(chain, n, seed=seed, limit_fraction=0.0)
    uniform_pts = batch_fk(chain, q_uniform)
    timings["sampling + FK (2 x N)"] = time.perf_counter() - t
    t = time.perf_counter()
    by = {(r.voxel_size, r.n_samples): r for r in volume_convergence(ws.points, voxels, counts)}
    uniform = {h: estimate_volume(uniform_pts, h) for h in voxels}
    timings["convergence table"] = time.perf_counter() - t
    changes = {h: (by[h, n].volume - by[h, counts[1]].volume) / by[h, n].volume for h in voxels}
    converged = [h for h in voxels if abs(changes[h]) <= CONVERGED_CHANGE]
    h_star = min(converged) if converged else max(voxels)
    # Calibration: a ball of about the same volume, sampled with as many (uniform) points.
    radius = (3 * by[h_star, n].volume / (4 * math.pi)) ** (1 / 3)
    t = time.perf_counter()
    ball_pts = _ball(n, radius, seed + 1)
    ball = {h: estimate_volume(ball_pts, h) for h in voxels}
    timings["ball calibration"] = time.perf_counter() - t
    study = {
        "counts": counts,
        "by": by,
        "uniform": uniform,
        "changes": changes,
        "h_star": h_star,
        "ball": ball,
        "ball_radius": radius,
        "ball_true": 4 / 3 * math.pi * radius**3,
    }
    return ws, (q_uniform, uniform_pts), study


def _volume_rows(voxels, s: dict) -> list[list]:
    rows = []
    n = s["counts"][-1]
    for h in voxels:
        for m in s["counts"]:
            r = s["by"][h, m]
            rows.append(["limit-weighted", h, m, r.occupied, r.interior, r.inner, r.volume, r.outer, ""])
        u = s["uniform"][h]
        rows.append(["uniform", h, n, u.occupied, u.interior, u.inner, u.volume, u.outer, ""])
        b = s["ball"][h]
        rows.append(["ball", h, n, b.occupied, b.interior, b.inner, b.volume, b.outer, s["ball_true"]])
    return rows


def _classify(ws) -> list[list]:
    """One row per TARGETS_CM entry: name, X, Y, Z [cm], inside, nearest [cm], found, error [cm], q [deg]."""
    names = list(TARGETS_CM)
    targets_cm = np.array([TARGETS_CM[s] for s in names])
    targets_m = paper_to_pelvis(targets_cm)
    inside, dist = ws.contains(targets_m, return_distance=True)
    rows = []
    for s, p, ins, d, w in zip(names, targets_cm, inside, dist, reach_witness(ws, targets_m)):
        q_deg = np.degrees(w.q) if w.reached else np.full(ws.chain.n, np.nan)
        rows.append([s, *p, bool(ins), d * 100, bool(w.reached), w.error_m * 100, *q_deg])
    return rows


def _fresh_check(ws, n: int, seed: int) -> list[list]:
    """Reachable points the model has not seen (another seed): the share it classifies inside."""
    rows = []
    for f in (0.0, 0.3):
        q = sample_configurations(ws.chain, n, seed=seed, limit_fraction=f)
        rows.append([f, seed, n, float(ws.contains(batch_fk(ws.chain, q)).mean())])
    return rows


def _bounds(ws) -> list[list]:
    """Per paper axis: sample min/max, optimised min/max [cm], witness angles [deg] of both."""
    ob = optimized_bounds(ws)
    sample = ws.to_paper().bounds_cm
    R = paper_rotation("left")  # paper axis a = sign * pelvis axis src
    rows = []
    for a, name in enumerate(("X", "Y", "Z")):
        src = int(np.argmax(np.abs(R[a])))
        sign = R[a, src]
        lo, hi = sorted((sign * ob.lower[src], sign * ob.upper[src]))
        q_lo, q_hi = (ob.q_lower[src], ob.q_upper[src]) if sign > 0 else (ob.q_upper[src], ob.q_lower[src])
        rows.append([name, sample[0, a], sample[1, a], lo * 100, hi * 100, *np.degrees(q_lo), *np.degrees(q_hi)])
    return rows


def run(args: argparse.Namespace, command: str) -> int:
    t_start = time.perf_counter()
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InvalidInput(f'output folder "{out}" cannot be created: {e}') from e
    n, seed = args.n, args.seed
    voxels = SMOKE_VOXELS if args.smoke else VOXELS
    chain = RobotModel.default().chain("pelvis", "l_ankle")
    timings: dict[str, float] = {}

    # ---- data: volume study, points, classification, bounds (CSV first)
    ws_coarse, (q_uniform, uniform_pts), study = _volume_study(chain, n, seed, voxels, timings)
    h_star = study["h_star"]
    ws = ws_coarse.with_voxels(h_star)  # classification at the chosen voxel size
    t = time.perf_counter()
    hull = ws.convex_hull_volume()
    timings["convex hull"] = time.perf_counter() - t
    header = ["sampling", "voxel_m", "n_samples", "occupied", "interior", "inner_m3", "estimate_m3", "outer_m3"]
    write_csv(out / "volume_convergence.csv", [*header, "true_m3"], _volume_rows(voxels, study))

    k = args.plot_points  # a prefix of the uniform draw is itself a uniform draw
    plot_m, plot_q = uniform_pts[:k], q_uniform[:k]
    plot_cm = pelvis_to_paper(plot_m)
    write_csv(
        out / "workspace_points.csv",
        ["X_cm", "Y_cm", "Z_cm", "x_m", "y_m", "z_m", *[f"{j}_deg" for j in chain.joint_names]],
        [[*plot_cm[i], *plot_m[i], *np.degrees(plot_q[i])] for i in range(k)],
    )

    t = time.perf_counter()
    cls_rows = _classify(ws)
    fresh_rows = _fresh_check(ws, min(n, FRESH_N), seed + 1000)
    timings["classification + witnesses + fresh check"] = time.perf_counter() - t
    write_csv(out / "fresh_check.csv", ["limit_fraction", "seed", "n_points", "inside_fraction"], fresh_rows)
    cls_header = ["name", "X_cm", "Y_cm", "Z_cm", "inside", "nearest_sample_cm", "witness_found", "witness_error_cm"]
    write_csv(out / "classification.csv", cls_header + [f"witness_{j}_deg" for j in chain.joint_names], cls_rows)

    t = time.perf_counter()
    bound_rows = _bounds(ws)
    timings["optimised bounds"] = time.perf_counter() - t
    b_header = ["axis", "sample_min_cm", "sample_max_cm", "optimised_min_cm", "optimised_max_cm"]
    b_header += [f"min_{j}_deg" for j in chain.joint_names] + [f"max_{j}_deg" for j in chain.joint_names]
    write_csv(out / "bounds.csv", b_header, bound_rows)

    # ---- plots and report, from the data written above
    t = time.perf_counter()
    pts_cm = read_csv_columns(out / "workspace_points.csv", ["X_cm", "Y_cm", "Z_cm"])
    marks = read_csv_columns(out / "classification.csv", ["X_cm", "Y_cm", "Z_cm"])
    inside = [r[4] for r in cls_rows]  # the "inside" column of classification.csv (True/False text)
    _plots(out, pts_cm, marks, np.array(inside), pelvis_to_paper(np.array([0.0, HIP_YAW_LATERAL, 0.0])))
    timings["plots"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    report = _report(args, command, voxels, study, hull, cls_rows, fresh_rows, bound_rows, chain.joint_names, timings)
    with atomic_write(out / "workspace.md") as f:
        f.write(report)

    best = study["by"][h_star, n]
    verdicts = ", ".join(f"{r[0].split(' (')[0]}: {'in' if r[4] else 'out'}" for r in cls_rows)
    print(
        f"workspace: volume {best.volume * 1e3:.1f} L (h = {h_star * 100:g} cm, bracket "
        f"[{best.inner * 1e3:.1f}, {best.outer * 1e3:.1f}] L); {verdicts}; {timings['total']:.1f} s; wrote {out}"
    )
    return 0


def _report(args, command, voxels, s, hull, cls_rows, fresh_rows, bound_rows, joint_names, timings) -> str:
    counts, by, h_star = s["counts"], s["by"], s["h_star"]
    n = counts[-1]
    best = by[h_star, n]
    coarser = [h for h in voxels if h > h_star]
    trend = abs(best.volume - by[min(coarser), n].volume) if coarser else None
    bias = abs(s["ball"][h_star].volume / s["ball_true"] - 1.0) * best.volume
    unc = max(trend or 0.0, bias)
    L = 1e3  # m^3 -> litres (dm^3); 1 L = 1000 cm^3
    trend_text = f"{trend * L:.1f} L" if trend is not None else "none: no coarser voxel"
    lines = [
        "# Workspace of the left leg (the paper's Figure 3)",
        "",
        f"Chain pelvis -> l_ankle (the paper's end effector, the ankle point), joint limits of Table 1. "
        f"N = {n} seeded (seed {args.seed}) in-limit configurations with limit-weighted sampling (each joint "
        f"at its lower and at its upper limit with probability {DEFAULT_LIMIT_FRACTION} each, else uniform; "
        "the library default, which covers the extremes that need several joints at a limit) for the volume, "
        "bounds and classification; a plain-uniform draw of N for the plots and the uniform column. "
        "Paper frame (X lateral, Y backward, Z up), cm, unless stated.",
        "",
        "## Volume",
        "",
        f"**Estimate: {best.volume * L:.1f} L ± {unc * L:.1f} L** ({best.volume * 1e6:.4g} cm³) at voxel "
        f"h = {h_star * 100:g} cm, the finest voxel whose estimate moved by at most {CONVERGED_CHANGE:.0%} from "
        f"N/4 to N samples. Bracket at that voxel [inner, outer] = [{best.inner * L:.1f}, "
        f"{best.outer * L:.1f}] L. The ± is the larger of (a) the change from the next coarser voxel "
        f"({trend_text}) and (b) the estimator's error on a ball of the same volume (radius "
        f"{s['ball_radius'] * 100:.1f} cm) sampled with N uniform points, at that voxel ({bias * L:.1f} L). "
        f"Convex hull of the samples: {hull * L:.1f} L (an upper bound: the set is a thick, hollow shell, the "
        "leg cannot fold shorter than 20 cm).",
        "",
        "Estimator (poppy_ctrl.analysis.voxels): outer = occupied voxels, inner = voxels whose 26 neighbours "
        "are occupied, estimate = (inner + outer) / 2, shown as estimate [inner, outer] in litres. "
        "N/4 -> N is the sample-count check; the uniform column shows what plain uniform sampling gives.",
        "",
        "| voxel h [cm] | "
        + " | ".join(f"N = {m}" for m in counts)
        + " | N/4 -> N | uniform, N | ball estimate / true |",
        "|---|" + "---|" * (len(counts) + 3),
    ]
    for h in voxels:
        cells = [f"{by[h, m].volume * L:.1f} [{by[h, m].inner * L:.1f}, {by[h, m].outer * L:.1f}]" for m in counts]
        lines.append(
            f"| {h * 100:g} | " + " | ".join(cells) + f" | {s['changes'][h]:+.1%} | {s['uniform'][h].volume * L:.1f} | "
            f"{s['ball'][h].volume / s['ball_true']:.3f} |"
        )
    lines += [
        "",
        "## Bounds (paper frame, cm)",
        "",
        "Sample bounds lie inside the true ones; the optimised bounds push the most extreme samples outward "
        "with a bounded optimiser (L-BFGS-B inside the joint limits) and are each reached by an in-limit "
        "configuration (bounds.csv).",
        "",
        "| axis | sample min | sample max | optimised min | optimised max |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {r[0]} | {r[1]:.2f} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} |" for r in bound_rows]
    lines += [
        "",
        "## Targets",
        "",
        f"Inside = the target's voxel is occupied after a {MARGIN_VOXELS}-voxel dilation at h = {h_star * 100:g} "
        f"cm: every point within {MARGIN_VOXELS * h_star * 100:g} cm (per axis) of a sample is inside, and no "
        f"point farther than {(MARGIN_VOXELS + 1) * h_star * math.sqrt(3) * 100:.2f} cm from every sample is. "
        "Witness: an in-limit configuration reaching the target within 1e-4 cm, searched by bounded least "
        "squares from the 8 nearest samples (found = proof of reachability; not found = evidence only).",
        "",
        "Check on reachable points the model has not seen (fresh_check.csv): "
        + "; ".join(
            f"{int(r[2])} FK points of seed {int(r[1])} drawn with limit_fraction {r[0]:g}: {r[3]:.4%} inside"
            for r in fresh_rows
        )
        + ".",
        "",
        f"| point | X, Y, Z [cm] | inside | nearest sample [cm] | witness | witness angles [deg] "
        f"({', '.join(joint_names)}) |",
        "|---|---|---|---|---|---|",
    ]
    for r in cls_rows:
        q = ", ".join(f"{a:.1f}" for a in r[8:]) if r[6] else "-"
        wit = f"found (error {r[7]:.1e} cm)" if r[6] else f"none (closest {r[7]:.2f} cm)"
        lines.append(
            f"| {r[0]} | {r[1]:g}, {r[2]:g}, {r[3]:g} | {'yes' if r[4] else 'no'} | {r[5]:.2f} | {wit} | {q} |"
        )
    lines += [
        "",
        "## Plots",
        "",
        f"`workspace_projections.png` (X-Y, X-Z, Y-Z) and `workspace_3d.png`: the first {args.plot_points} "
        "points of the uniform draw (`workspace_points.csv`), with the targets above.",
        "",
        "## Run",
        "",
        f"`{command}`",
        "",
        "| step | time [s] |",
        "|---|---|",
    ]
    lines += [f"| {k} | {t:.2f} |" for k, t in timings.items()]
    lines += ["", "| environment | |", "|---|---|"]
    lines += [f"| {k} | {val} |" for k, val in _environment()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parse(argv)
    command = " ".join([".venv/bin/python experiments/workspace.py", *argv])
    try:
        return run(args, command)
    except PoppyCtrlError as e:
        print(f"workspace: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
