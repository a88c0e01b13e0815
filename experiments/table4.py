"""Reproduce the paper's Table 4 and Figure 2: CCD vs the Jacobian method on the paper's two targets.

Reads the scenario from ``tasks/paper_targets.toml`` (targets in the paper's frame, stop rule, starts,
solver settings, the gamma sweep), runs every (start, target, setting), and writes to ``--out``:

- ``table4.csv``: one row per run (``kind = table``) and per gamma-sweep point (``kind = sweep``);
- ``figure2_paths.csv``: the end-effector position after each iteration for the figure's target;
- ``table4.md`` and ``figure2.png``, both derived from the two CSV files (plus CPU/package versions).

Usage: ``.venv/bin/python experiments/table4.py --out outputs/table4 [--smoke]``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # runnable as a script from a checkout
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment as machine_environment  # noqa: E402
from poppy_ctrl.exceptions import PoppyCtrlError  # noqa: E402
from poppy_ctrl.ik import make_solver  # noqa: E402
from poppy_ctrl.ik.jacobian import PAPER_GAMMA  # noqa: E402
from poppy_ctrl.io import atomic_write, write_csv  # noqa: E402
from poppy_ctrl.kinematics.frames import M_PER_CM, pelvis_to_paper  # noqa: E402
from poppy_ctrl.kinematics.robot import RobotModel  # noqa: E402
from poppy_ctrl.scenarios.ik_targets import TaskFile, load_task_file  # noqa: E402

DEFAULT_TASK = REPO / "tasks" / "paper_targets.toml"
FIGURE_TARGET = "T1"  # the paper's Figure 2 shows (17, -14, -27)
FIGURE_RUNS = ("jacobian_paper", "ccd")  # paper: Jacobian on the left, CCD on the right
SMOKE_SWEEP = (0.005, 0.05, 1.0)  # gamma values kept by --smoke (T2 only)
SMOKE_SWEEP_TARGET = "T2"  # the target --smoke keeps in the sweep (the paper gives 560 for it)


def get_argument_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/table4", metavar="DIR", help="output folder (created)")
    p.add_argument("--smoke", action="store_true", help="fast run: 1 timing repeat, a 3-value sweep on T2 only")
    p.add_argument("--task", default=str(DEFAULT_TASK), metavar="TOML", help="scenario file")
    return p


# ------------------------------------------------------------------------------------------- running
def _solve(task: TaskFile, chain, solver_name: str, options: dict, target, q0, repeats: int):
    solver = make_solver(solver_name, chain, tol=task.stop.tol_m, max_iter=task.stop.max_iter, **options)
    results = [solver.solve(target.position_m, q0) for _ in range(repeats)]
    return results[0], float(np.median([r.time_s for r in results]))


def _row(kind, task, chain, start, target, run_name, label, solver, options, res, t_med, paper_col):
    paper = target.paper.get(paper_col) if paper_col else None
    row = {
        "kind": kind,
        "start": start.name,
        "target": target.name,
        "X_cm": target.position[0] if task.frame == "paper" else pelvis_to_paper(target.position_m)[0],
        "Y_cm": target.position[1] if task.frame == "paper" else pelvis_to_paper(target.position_m)[1],
        "Z_cm": target.position[2] if task.frame == "paper" else pelvis_to_paper(target.position_m)[2],
        "run": run_name,
        "label": label,
        "solver": solver,
        "options": json.dumps(options, sort_keys=True),
        "gamma": float(options.get("gamma", math.nan)),
        "converged": int(res.converged),
        "status": res.status,
        "iterations": res.iterations,
        "error_cm": res.error_m / M_PER_CM,
        "best_error_cm": res.extra.get("best_error_m", res.error_m) / M_PER_CM,
        "start_distance_cm": float(np.linalg.norm(res.tip_path[0] - res.target)) / M_PER_CM,
        "time_s": t_med,
        "paper_column": paper_col or "",
        "paper_iterations": "" if paper is None or paper.iterations is None else paper.iterations,
        "paper_note": "" if paper is None else paper.note,
    }
    for j, v in zip(chain.joint_names, np.degrees(res.q)):
        row[f"{j}_deg"] = float(v)
    row["at_limit"] = ";".join(
        j
        for j, q, lo, hi in zip(chain.joint_names, res.q, chain.lower, chain.upper)
        if q <= lo + 1e-9 or q >= hi - 1e-9
    )
    return row


def run_all(task: TaskFile, smoke: bool):
    """Every table and sweep run -> (rows, figure paths)."""
    chain = RobotModel.default().chain(task.base, task.tip)
    repeats = 1 if smoke else 3
    rows, paths = [], []
    for start in task.starts:
        q0 = chain.clamp(start.q(chain.joint_names))
        for target in task.targets:
            for run in task.runs:
                res, t_med = _solve(task, chain, run.solver, run.options, target, q0, repeats)
                rows.append(
                    _row("table", task, chain, start, target, run.name, run.label, run.solver, run.options, res, t_med,
                         run.paper_column)
                )  # fmt: skip
                if target.name == FIGURE_TARGET and run.name in FIGURE_RUNS:
                    tips_cm = pelvis_to_paper(res.tip_path, task.side)
                    paths += [[start.name, run.name, i, *p] for i, p in enumerate(tips_cm.tolist())]
    for sweep in task.sweeps:
        base = task.run(sweep.run)
        values = [v for v in sweep.values if v in SMOKE_SWEEP] if smoke else list(sweep.values)
        targets = [SMOKE_SWEEP_TARGET] if smoke else list(sweep.targets)
        for start_name in sweep.starts:
            start = task.start(start_name)
            q0 = chain.clamp(start.q(chain.joint_names))
            for tname in targets:
                target = task.target(tname)
                for v in values:
                    opts = {**base.options, sweep.option: v}
                    res, t_med = _solve(task, chain, base.solver, opts, target, q0, 1)
                    name = f"{base.name}[{sweep.option}={v:g}]"
                    rows.append(
                        _row("sweep", task, chain, start, target, name, base.label, base.solver, opts, res, t_med,
                             base.paper_column)
                    )  # fmt: skip
    return chain, rows, paths


# ------------------------------------------------------------------------------------------- reporting
def _read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _environment() -> dict[str, str]:
    rows = dict(machine_environment(("numpy", "pin", "matplotlib")))
    return {"cpu": rows.pop("CPU"), **rows}


def _fmt_paper(r: dict[str, str]) -> str:
    return r["paper_iterations"] or r["paper_note"] or "-"


def _ours(r: dict[str, str]) -> str:
    it = int(r["iterations"])
    return f"{it}" if r["converged"] == "1" else f"not found ({it}, {r['status']})"


def write_markdown(out: Path, task: TaskFile, table: list[dict], smoke: bool, env: dict, chain) -> None:
    rows = [r for r in table if r["kind"] == "table"]
    sweep = [r for r in table if r["kind"] == "sweep"]
    by = {(r["start"], r["target"], r["run"]): r for r in rows}
    starts = {s.name: s for s in task.starts}
    knees = [j for j in chain.joint_names if "knee" in j]
    knee = knees[0] if knees else ""
    knee_lower_deg = float(np.degrees(chain.lower[chain.joint_names.index(knee)])) if knee else math.nan
    L = []
    L.append("# Table 4 / Figure 2 reproduction: CCD vs the Jacobian method")
    L.append("")
    L.append(
        f"Scenario `{Path(task.source).name}`: left leg, base `{task.base}`, tip `{task.tip}` (the ankle point, the "
        f"paper's end effector); targets in the paper's frame [cm]; stop rule = the paper's: {task.stop.max_iter} "
        f"iterations or distance < {task.stop.tol_m / M_PER_CM:g} cm. Every iterate stays inside Table 1's joint "
        "limits (each update is clamped). *Iterations* = number of updates applied (for CCD: sweeps from the last "
        "joint to the first); 0 would mean the start already met the tolerance." + (" **Smoke run.**" if smoke else "")
    )
    L.append("")
    L.append("Start configurations:")
    L.append("")
    L.extend(f"- `{s.name}`: {s.doc}" for s in task.starts)
    L.append("")
    L.append("## Table 4, side by side with the paper")
    L.append("")
    L.append("| target (cm) | start | method | ours: iterations | final distance (cm) | time (ms) | paper |")
    L.append("|---|---|---|---|---|---|---|")
    for r in rows:
        tgt = f"({float(r['X_cm']):g}, {float(r['Y_cm']):g}, {float(r['Z_cm']):g})"
        L.append(
            f"| {tgt} | {r['start']} | {r['label']} | {_ours(r)} | {float(r['error_cm']):.3f} | "
            f"{1e3 * float(r['time_s']):.1f} | {_fmt_paper(r)} |"
        )
    L.append("")
    L.append("Final joint angles (deg) and the joints that ended on a limit:")
    L.append("")
    joints = [k[:-4] for k in rows[0] if k.endswith("_deg")]
    L.append("| target | start | method | " + " | ".join(joints) + " | on a limit |")
    L.append("|---|---|---|" + "---|" * len(joints) + "---|")
    for r in rows:
        qs = " | ".join(f"{float(r[j + '_deg']):.1f}" for j in joints)
        L.append(f"| {r['target']} | {r['start']} | {r['run']} | {qs} | {r['at_limit'] or '-'} |")
    L.append("")

    if sweep:
        L.append("## Gamma sweep (Jacobian, pinv): which fixed step reproduces the paper's count?")
        L.append("")
        L.append("| start | target | gamma | converged | iterations | final distance (cm) | predicted N | paper |")
        L.append("|---|---|---|---|---|---|---|---|")
        for r in sweep:  # predicted N = ln(d0 / tol) / -ln(1 - gamma), the small-step pinv contraction
            g, d0 = float(r["gamma"]), float(r["start_distance_cm"])
            pred = math.log(d0 / (task.stop.tol_m / M_PER_CM)) / -math.log(1 - g) if g < 1 else math.nan
            L.append(
                f"| {r['start']} | {r['target']} | {g:g} | {r['converged']} | {r['iterations']} | "
                f"{float(r['error_cm']):.3f} | {pred:.0f} | {_fmt_paper(r)} |"
            )
        L.append("")

    L.append("## What matches the paper, what does not, and why")
    L.append("")
    L.extend(_findings(task, by, sweep, starts, knee, knee_lower_deg))
    L.append("")
    L.append("## Figure 2")
    L.append("")
    L.append(
        f"![Figure 2](figure2.png) End-effector position after each iteration for {FIGURE_TARGET}, paper's frame "
        "(cm), Jacobian (paper setting) left, CCD right as in the paper; one row per start. Data: `figure2_paths.csv`."
    )
    L.append("")
    L.append("## Environment")
    L.append("")
    L.append(
        "Times are wall-clock medians of "
        + ("1 run" if smoke else "3 runs")
        + " on a shared 2-core machine (noisy). "
        + ", ".join(f"{k}: {v}" for k, v in env.items())
    )
    L.append("")
    with atomic_write(out / "table4.md") as f:
        f.write("\n".join(L))


def _findings(task, by, sweep, starts, knee: str, knee_lower_deg: float) -> list[str]:
    """Sentences computed from the data; each claim is only written when the data shows it."""
    out = []
    tol_cm = task.stop.tol_m / M_PER_CM

    def get(start, target, run):
        return by.get((start, target, run))

    def pinned(r) -> bool:  # the knee ended on its hyperextension limit
        return knee in r["at_limit"].split(";") and abs(float(r[knee + "_deg"]) - knee_lower_deg) < 1e-6

    t1, t2 = (t.name for t in task.targets[:2])
    z, k = task.starts[0].name, task.starts[-1].name
    c1, c2 = get(z, t1, "ccd"), get(z, t2, "ccd")
    if c1 and c2:
        text = f"- **CCD, {t1}** from `{z}`: {_ours(c1)} sweeps vs the paper's {_fmt_paper(c1)}."
        if pinned(c1):
            text += (
                " The first sweep turns the shin towards the target, which lies in front of the leg: that is knee "
                f"hyperextension, clamped at {knee_lower_deg:g} deg; CCD then gets there with an almost straight knee "
                "by rolling and yawing the hip, which takes many more sweeps. We never run without the limits (the "
                "project never leaves them); the paper's much smaller count suggests its CCD did not clamp the knee."
            )
        out.append(text)
        text = (
            f"- **CCD, {t2}** from `{z}`: {_ours(c2)}, final distance {float(c2['error_cm']):.2f} cm "
            f"(best {float(c2['best_error_cm']):.2f} cm), on a limit: {c2['at_limit'] or 'none'}."
        )
        if c2["converged"] == "0":
            text += f' Like the paper ("{_fmt_paper(c2)}"): CCD is stuck in a local minimum'
            text += ", here made by the knee limit." if pinned(c2) else "."
        out.append(text)
    jz1, jz2 = get(z, t1, "jacobian_paper"), get(z, t2, "jacobian_paper")
    jk1, jk2 = get(k, t1, "jacobian_paper"), get(k, t2, "jacobian_paper")
    if jz1 and jz2 and jk1 and jk2:
        text = (
            f"- **Jacobian, paper setting, from `{z}`**: {t1}: {_ours(jz1)}, {t2}: {_ours(jz2)} (final "
            f"{float(jz1['error_cm']):.1f} / {float(jz2['error_cm']):.1f} cm, on a limit: {jz2['at_limit'] or '-'})."
        )
        if pinned(jz1) and pinned(jz2):
            text += (
                " The zero pose has a straight knee, a singular configuration: the pseudo-inverse's first steps bend "
                "the knee backwards (hyperextension) because the targets are in front; the knee hits its limit and, "
                "with the knee pinned, the clamped pseudo-inverse steps drive the other joints to their limits. The "
                "paper's Matlab code most likely did not enforce Table 1's limits (its Figure 5 shows odd leg "
                "configurations)."
            )
        out.append(text)
        text = (
            f"- **Jacobian, paper setting, from `{k}`**: {t1}: {_ours(jk1)}, {t2}: {_ours(jk2)} vs the paper's "
            f"{_fmt_paper(jk1)} / {_fmt_paper(jk2)}."
        )
        if jk1["converged"] == jk2["converged"] == "1" and jz2["converged"] == "0":
            text += (
                f" {starts[k].doc.split(':')[0]}: the straight-knee singularity is then behind the leg, the knee "
                "flexes the right way and the method behaves as the paper reports."
            )
        if jk1["converged"] == "1" and 100 <= int(jk1["iterations"]) < 1000:
            text += f' The paper\'s illegible "08" for {t1} fits a three-digit count like ours.'
        out.append(text)
    tz2, tk2, tk1 = get(z, t2, "jacobian_tuned"), get(k, t2, "jacobian_tuned"), get(k, t1, "jacobian_tuned")
    if tz2 and tk2 and tk1:
        out.append(
            f"- **Jacobian, tuned step** (gamma = 1, Newton-like): from `{k}` {t1}: {_ours(tk1)}, {t2}: {_ours(tk2)}; "
            f"from `{z}` {t2}: {_ours(tz2)}."
        )
    for start in dict.fromkeys(r["start"] for r in sweep):
        rows2 = [r for r in sweep if r["start"] == start and r["target"] == t2]
        paper = next((r["paper_iterations"] for r in rows2 if r["paper_iterations"]), "")
        if not rows2 or not paper:
            continue
        ok = [r for r in rows2 if r["converged"] == "1"]
        if not ok:
            out.append(f"- **Gamma sweep, `{start}`**: no gamma in the sweep converges on {t2} from this start.")
            continue
        best = min(ok, key=lambda r: abs(int(r["iterations"]) - int(paper)))
        d0 = float(best["start_distance_cm"])
        implied = 1 - (tol_cm / d0) ** (1 / int(paper))
        out.append(
            f"- **Gamma sweep, `{start}`**: gamma = {float(best['gamma']):g} gives {best['iterations']} iterations on "
            f"{t2} (paper: {paper}). With the pseudo-inverse and a small gamma the distance shrinks by (1 - gamma) "
            f"per step, so N = ln(d0 / {tol_cm:g} cm) / -ln(1 - gamma); the paper's {paper} from d0 = {d0:.1f} cm "
            f"implies gamma = {implied:.4f} (the solver's default `PAPER_GAMMA` is {PAPER_GAMMA:g})."
        )
    out.append("- The paper's third target is illegible in the source and is left out (no target is invented).")
    return out


def write_figure(out: Path, paths: list[dict[str, str]], task: TaskFile, table: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = task.target(FIGURE_TARGET)
    tgt = np.array(target.position) if task.frame == "paper" else pelvis_to_paper(target.position_m)
    starts = list(dict.fromkeys(p["start"] for p in paths))
    labels = {r["run"]: r["label"] for r in table if r["kind"] == "table"}
    colours = {"jacobian_paper": "tab:blue", "ccd": "tab:red"}
    fig = plt.figure(figsize=(16, 5.2 * len(starts)))
    for i, start in enumerate(starts):
        series = {}
        for run in FIGURE_RUNS:
            pts = [p for p in paths if p["start"] == start and p["run"] == run]
            series[run] = (
                np.array([int(p["iteration"]) for p in pts]),
                np.array([[float(p["X_cm"]), float(p["Y_cm"]), float(p["Z_cm"])] for p in pts]),
            )
        for j, run in enumerate(FIGURE_RUNS):
            ax = fig.add_subplot(len(starts), 3, 3 * i + j + 1, projection="3d")
            it, xyz = series[run]
            ax.plot(*xyz.T, "-", color=colours[run], lw=1)
            step = max(1, len(xyz) // 60)  # markers on at most ~60 iterates, so long runs stay legible
            ax.scatter(*xyz[::step].T, s=8, color=colours[run])
            ax.scatter(*xyz[0], s=40, color="k", marker="s", label="start")
            ax.scatter(*xyz[-1], s=40, color=colours[run], edgecolor="k", marker="o", label="final")
            ax.scatter(*tgt, s=120, color="gold", edgecolor="k", marker="*", label="target", zorder=5)
            box = np.vstack([xyz, tgt])  # show the whole path and the target, with a margin
            lo, hi = box.min(axis=0), box.max(axis=0)
            pad = 0.08 * max(float(np.max(hi - lo)), 1.0)
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_zlim(lo[2] - pad, hi[2] + pad)
            ax.set_xlabel("X (cm)")
            ax.set_ylabel("Y (cm)")
            ax.set_zlabel("Z (cm)")
            final = np.linalg.norm(xyz[-1] - tgt)
            ax.set_title(
                f"{labels.get(run, run)}\nstart {start}: {len(it) - 1} iterations, final distance {final:.2f} cm",
                fontsize=9,
            )
            ax.legend(fontsize=8, loc="upper left")
        ax = fig.add_subplot(len(starts), 3, 3 * i + 3)
        for run, ls in zip(FIGURE_RUNS, ("-", "--")):
            it, xyz = series[run]
            for c, (name, col) in enumerate(zip("XYZ", ("tab:green", "tab:purple", "tab:orange"))):
                ax.plot(it, xyz[:, c], ls, color=col, lw=1.3, label=f"{name}, {run}")
        for c, col in enumerate(("tab:green", "tab:purple", "tab:orange")):
            ax.axhline(tgt[c], color=col, lw=0.6, ls=":")
        ax.set_xscale("symlog", linthresh=1)
        ax.set_xlim(left=0)
        ax.set_xlabel("iteration (symlog)")
        ax.set_ylabel("end-effector coordinate (cm)")
        ax.set_title(f"per axis vs iteration, start {start} (dotted: target)", fontsize=9)
        ax.legend(fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Figure 2 reproduction: end effector after each iteration, target {tuple(tgt.tolist())} cm")
    fig.tight_layout()
    with atomic_write(out / "figure2.png", "wb") as f:
        fig.savefig(f, format="png", dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = get_argument_parser().parse_args(argv)
    out = Path(args.out)
    try:
        task = load_task_file(args.task)
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        chain, rows, paths = run_all(task, args.smoke)
        write_csv(out / "table4.csv", list(rows[0]), [list(r.values()) for r in rows])
        write_csv(out / "figure2_paths.csv", ["start", "run", "iteration", "X_cm", "Y_cm", "Z_cm"], paths)
        table = _read_csv(out / "table4.csv")  # the reports are derived from the written data
        path_rows = _read_csv(out / "figure2_paths.csv")
        env = _environment()
        write_markdown(out, task, table, args.smoke, env, chain)
        write_figure(out, path_rows, task, table)
    except PoppyCtrlError as e:
        print(f"table4: error: {e}", file=sys.stderr)
        return 2
    print(f"table4: {len(rows)} runs in {time.perf_counter() - t0:.1f} s -> {out}/table4.csv, table4.md, figure2.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
