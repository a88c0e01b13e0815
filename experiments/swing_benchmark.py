"""Swing-foot trajectory optimisation benchmark: solve rate, cold/warm solve times, and the optimised
swings against the IK-tracked baseline swing on the same steps.

Grid: ``tasks/swing_grid.toml`` (steps 0-15 cm long, lateral offsets, clearances 1-6 cm, durations
0.3-1 s, plus obstacle/step cases). For every step:

- **cold** solve: a fresh :meth:`SwingPlanner.plan` from the baseline initial guess (flat-foot IK of
  the endpoints + the baseline curve tracked at the knots + the NLP on the prebuilt parametric solver;
  the one-off CasADi build is excluded and reported separately). Median of ``--repeats`` runs.
- **warm** solve: the same step re-planned with ``warm_from`` = the plan of its grid neighbour (same
  duration, clearance and lateral offset, the previous step length, 5 cm shorter; the shortest step uses
  the next one): endpoint IK started from the neighbour's endpoints, the NLP started from the
  neighbour's solution and multipliers on the same prebuilt solver. Median of ``--repeats`` runs.
- times exclude the independent validation (reported separately); every returned plan passed it.
- **baselines**: the baseline curve tracked at ``--baseline-rate`` Hz by the project's QP IK
  (``baseline_qp``) and by the flat-foot IK (``baseline_flat``), derivatives by finite differences,
  checked by the same validator.

Writes ``swing_benchmark.csv`` (one row per step) and then ``swing_benchmark.md`` derived from it (with
CPU and package versions). Usage: ``.venv/bin/python experiments/swing_benchmark.py --out DIR [--smoke]``.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # runnable as a script from a checkout
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment as machine_environment  # noqa: E402
from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError  # noqa: E402
from poppy_ctrl.io import atomic_write, write_csv  # noqa: E402
from poppy_ctrl.scenarios.swing_grid import DEFAULT_GRID, GridStep, load_grid  # noqa: E402
from poppy_ctrl.trajopt.baseline import SwingCurve, Tracker, track, yaw_of  # noqa: E402
from poppy_ctrl.trajopt.swing import SwingOptions, SwingPlanner  # noqa: E402
from poppy_ctrl.trajopt.trajectory import SampledTrajectory  # noqa: E402
from poppy_ctrl.trajopt.validate import validate_samples  # noqa: E402

TARGET_DURATION = 0.5  # [s] the timing targets are for 0.5 s swings
TARGET_WARM_MS = 10.0
TARGET_COLD_MS = 50.0

COLUMNS = [
    "step",
    "length_m",
    "lateral_m",
    "clearance_m",
    "duration_s",
    "status",
    "reason",
    "solver",
    "cold_ms",
    "cold_nlp_ms",
    "cold_iterations",
    "attempts",
    "warm_ms",
    "warm_nlp_ms",
    "warm_iterations",
    "warm_from",
    "warm_start_used",
    "validation_ms",
    "opt_failed_checks",
    "opt_peak_speed_ratio",
    "opt_peak_acc",
    "opt_peak_jerk",
    "opt_jerk_l2",
    "opt_max_tilt_deg",
    "opt_min_ground_gap_mm",
    "opt_mid_height_mm",
]
for _b in ("baseline_qp", "baseline_flat"):
    COLUMNS += [
        f"{_b}_failed_checks",
        f"{_b}_peak_speed_ratio",
        f"{_b}_peak_acc",
        f"{_b}_peak_jerk",
        f"{_b}_jerk_l2",
        f"{_b}_max_tilt_deg",
        f"{_b}_joint_limit_violation",
        f"{_b}_speed_violation",
        f"{_b}_clearance_violation",
    ]


def get_argument_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/swing_benchmark", metavar="DIR", help="output folder (created)")
    p.add_argument("--smoke", action="store_true", help="tiny grid, 1 repeat, coarse baseline")
    p.add_argument("--grid", default=str(DEFAULT_GRID), metavar="TOML", help="grid file")
    p.add_argument("--solver", default=SwingOptions.solver, choices=("fatrop", "ipopt"))
    p.add_argument("--fallback", default=SwingOptions.fallback, choices=("fatrop", "ipopt", "none"))
    p.add_argument("--intervals", type=int, default=SwingOptions.intervals)
    p.add_argument("--checkpoints", type=int, default=SwingOptions.checkpoints)
    p.add_argument("--tracker", default=SwingOptions.tracker, choices=("qp", "flat"), help="cold-start tracker")
    p.add_argument("--repeats", type=int, default=3, help="timing repeats per step (median)")
    p.add_argument("--baseline-rate", type=float, default=500.0, help="baseline tracking rate [Hz]")
    p.add_argument("--report-only", action="store_true", help="rewrite the Markdown from --out's existing CSV")
    return p


def _baseline_row(planner: SwingPlanner, step: GridStep, plan, kind: str, rate: float) -> dict:
    req = plan.request
    chain = planner.chain(req.side)
    curve = SwingCurve.for_request(
        req, yaw_of(chain.placement(plan.q_start).rotation), yaw_of(chain.placement(plan.q_end).rotation)
    )
    n = max(round(req.duration * rate), 4)
    dt = req.duration / n
    times = np.arange(n + 1) * dt
    qs = track(curve, times, Tracker(chain, kind), plan.q_start)
    samples = SampledTrajectory(chain, dt, qs).native_samples()
    rep = validate_samples(chain, samples, req, plan.q_start, plan.q_end)
    b = f"baseline_{kind}"
    return {
        f"{b}_failed_checks": ";".join(c.name for c in rep.failed),
        f"{b}_peak_speed_ratio": rep.peak_speed_ratio,
        f"{b}_peak_acc": rep.peak_acceleration,
        f"{b}_peak_jerk": rep.peak_jerk,
        f"{b}_jerk_l2": _jerk_l2(samples),
        f"{b}_max_tilt_deg": math.degrees(rep.max_tilt),
        f"{b}_joint_limit_violation": rep.check("joint limits").value,
        f"{b}_speed_violation": max(rep.peak_speed_ratio - 1.0, 0.0),
        f"{b}_clearance_violation": max(req.clearance - rep.mid_height, 0.0),
    }


def _jerk_l2(samples) -> float:
    """Integral over the swing of the squared jerk summed over joints [rad^2/s^5] (trapezoid rule)."""
    j2 = np.sum(samples.jerk**2, axis=1)
    return float(np.sum(0.5 * (j2[1:] + j2[:-1]) * np.diff(samples.t)))


def _neighbours(steps: list[GridStep]) -> dict[int, int]:
    """Grid step index -> index of its warm-start neighbour (previous length, or next for the first)."""
    rows: dict[tuple, list[int]] = {}
    for i, s in enumerate(steps):
        if not math.isnan(s.length):
            rows.setdefault((s.lateral, s.clearance, s.duration), []).append(i)
    out = {}
    for idx in rows.values():
        idx.sort(key=lambda i: steps[i].length)
        for k, i in enumerate(idx):
            if len(idx) > 1:
                out[i] = idx[k - 1] if k > 0 else idx[1]
    return out


def run(args) -> list[dict]:
    grid = load_grid(args.grid)
    steps = grid.steps(smoke=args.smoke)
    fallback = None if args.fallback == "none" else args.fallback
    options = SwingOptions(
        intervals=args.intervals,
        checkpoints=args.checkpoints,
        solver=args.solver,
        fallback=fallback,
        tracker=args.tracker,
    )
    planner = SwingPlanner(options=options)
    repeats = 1 if args.smoke else max(1, args.repeats)
    rate = 100.0 if args.smoke else args.baseline_rate
    rows, plans = [], {}
    for i, step in enumerate(tqdm(steps, desc="swings", disable=None)):  # a progress bar on a TTY
        row = {c: "" for c in COLUMNS}
        row.update(
            step=step.name,
            length_m=step.length,
            lateral_m=step.lateral,
            clearance_m=step.clearance,
            duration_s=step.duration,
        )
        try:
            runs = [planner.plan(step.request) for _ in range(repeats)]
        except InvalidInput as e:
            row.update(status="invalid", reason=str(e))
            rows.append(row)
            continue
        except PoppyCtrlError as e:
            row.update(status="failed", reason=f"{type(e).__name__}: {e}")
            rows.append(row)
            continue
        plan = runs[-1]
        plans[i] = plan
        r = plan.report
        row.update(
            status="solved",
            solver=plan.solver,
            cold_ms=1e3 * float(np.median([p.timings["total"] for p in runs])),
            cold_nlp_ms=1e3 * float(np.median([p.timings["nlp"] for p in runs])),
            cold_iterations=sum(a.iterations for a in plan.attempts),
            attempts=" ".join(f"{a.solver}:{a.start}:{'ok' if a.success else 'fail'}" for a in plan.attempts),
            validation_ms=1e3 * plan.timings["validation"],
            opt_failed_checks=";".join(c.name for c in r.failed),
            opt_peak_speed_ratio=r.peak_speed_ratio,
            opt_peak_acc=r.peak_acceleration,
            opt_peak_jerk=r.peak_jerk,
            opt_jerk_l2=_jerk_l2(plan.trajectory.sample(1000.0)),
            opt_max_tilt_deg=math.degrees(r.max_tilt),
            opt_min_ground_gap_mm=1e3 * r.min_ground_gap,
            opt_mid_height_mm=1e3 * r.mid_height,
        )
        for kind in ("qp", "flat"):
            row.update(_baseline_row(planner, step, plan, kind, rate))
        rows.append(row)
        print(f"[{i + 1}/{len(steps)}] {step.name}: cold {row['cold_ms']:.1f} ms", flush=True)
    # Warm pass: every solved step re-planned from its neighbour's plan.
    for i, j in _neighbours(steps).items():
        if i not in plans or j not in plans:
            continue
        row = rows[i]
        try:
            runs = [planner.plan(steps[i].request, warm_from=plans[j]) for _ in range(repeats)]
        except PoppyCtrlError as e:
            row["reason"] = f"warm: {type(e).__name__}: {e}"
            continue
        plan = runs[-1]
        row.update(
            warm_ms=1e3 * float(np.median([p.timings["total"] for p in runs])),
            warm_nlp_ms=1e3 * float(np.median([p.timings["nlp"] for p in runs])),
            warm_iterations=sum(a.iterations for a in plan.attempts),
            warm_from=steps[j].name,
            warm_start_used=int(plan.attempts[0].start == "warm" and plan.attempts[0].success),
        )
    return rows


# ------------------------------------------------------------------------------------------- report
def _versions() -> str:
    cpu, _platform, python, *pkgs = machine_environment(("casadi", "pin", "numpy", "proxsuite", "qpsolvers"))
    return f"CPU: {cpu[1]}; Python {python[1]}; " + ", ".join(f"{k} {v}" for k, v in pkgs)


def _f(rows, key) -> np.ndarray:
    vals = [r[key] for r in rows if r[key] not in ("", None)]
    return np.array([float(v) for v in vals], dtype=float)


def _stat(a: np.ndarray, q: float) -> str:
    return f"{np.percentile(a, q):.1f}" if a.size else "-"


def report(rows: list[dict], args, build_s: float) -> str:
    solved = [r for r in rows if r["status"] == "solved"]
    invalid = [r for r in rows if r["status"] == "invalid"]
    failed = [r for r in rows if r["status"] == "failed"]
    attempted = len(rows) - len(invalid)
    lines = [
        "# Swing trajectory optimisation benchmark",
        "",
        f"Grid `{Path(args.grid).name}`{' (smoke)' if args.smoke else ''}: {len(rows)} steps; solver "
        f"{args.solver} (fallback {args.fallback}), N = {args.intervals} intervals, {args.checkpoints} "
        f"checkpoint(s) per interval, cold-start tracker `{args.tracker}`, {1 if args.smoke else args.repeats} "
        "timing repeat(s) per step (median).",
        "",
        _versions(),
        "",
        "Definitions. **cold** = a fresh plan from the baseline initial guess (endpoint flat-foot IK + baseline "
        "curve tracked at the knots + NLP on the prebuilt parametric solver); **warm** = the same step re-planned "
        "from the plan of its grid neighbour (5 cm shorter step, same duration/clearance/lateral; the shortest "
        "uses the next): endpoint IK and NLP started from the neighbour's endpoints and NLP solution (both solvers "
        "use the primal only: fatrop's CasADi interface initialises the duals itself, and IPOPT's warm-start mode "
        "was slower). "
        "Times exclude the 1 kHz independent validation. One-off NLP build (CasADi + solver setup) for one "
        f"structure: {build_s * 1e3:.0f} ms."
        if math.isfinite(build_s)
        else "Times exclude the validation.",
        "",
        "## Solve rate",
        "",
        "| steps | invalid input (up front) | attempted | solved | failed | solve rate |",
        "|---|---|---|---|---|---|",
        f"| {len(rows)} | {len(invalid)} | {attempted} | {len(solved)} | {len(failed)} | "
        f"{100.0 * len(solved) / max(attempted, 1):.1f} % |",
        "",
    ]
    repaired = [r for r in solved if "repair" in r["attempts"]]
    fell_back = [r for r in solved if ":fail" in r["attempts"]]
    lines += [
        f"Cold plans needing a fallback solve after a failed one: {len(fell_back)}; needing a re-solve with larger "
        f"margins after a validation failure between checkpoints: {len(repaired)}.",
        "",
    ]
    if failed or invalid:
        lines += ["Not solved:", ""]
        lines += [f"- `{r['step']}` ({r['status']}): {r['reason']}" for r in failed + invalid]
        lines.append("")
    lines += [
        "## Solve times [ms] (median / p95)",
        "",
        "| subset | steps | cold median | cold p95 | warm median | warm p95 | cold NLP median | warm NLP median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    grid_rows = [r for r in solved if r["length_m"] not in ("", "nan")]
    named = [r for r in solved if r["length_m"] in ("", "nan")]
    subsets = [("all solved", solved)]
    for T in sorted({float(r["duration_s"]) for r in grid_rows}):
        subsets.append((f"grid, T = {T:g} s", [r for r in grid_rows if float(r["duration_s"]) == T]))
    if named:
        subsets.append(("named cases (" + ", ".join(r["step"] for r in named) + ")", named))
    for name, sub in subsets:
        c, w = _f(sub, "cold_ms"), _f(sub, "warm_ms")
        cn, wn = _f(sub, "cold_nlp_ms"), _f(sub, "warm_nlp_ms")
        lines.append(
            f"| {name} | {len(sub)} | {_stat(c, 50)} | {_stat(c, 95)} | {_stat(w, 50)} | {_stat(w, 95)} | "
            f"{_stat(cn, 50)} | {_stat(wn, 50)} |"
        )
    t05 = [r for r in grid_rows if float(r["duration_s"]) == TARGET_DURATION]
    c05, w05 = _f(t05, "cold_ms"), _f(t05, "warm_ms")
    if c05.size:
        lines += [
            "",
            f"Targets (0.5 s swings): warm median {np.median(w05) if w05.size else float('nan'):.1f} ms "
            f"(target <= {TARGET_WARM_MS:g}), cold median {np.median(c05):.1f} ms (target <= {TARGET_COLD_MS:g}).",
        ]
    lines += [
        "",
        "## Optimised swing vs baseline (same steps)",
        "",
        "Peaks over all joints and samples (optimised: exact derivatives at 1 kHz; baselines: finite differences "
        "of the tracked samples). Ratios are optimised / baseline per step, median over the solved steps.",
        "",
        "| quantity | optimised median | baseline_qp median | baseline_flat median | "
        "opt/qp median ratio | opt/flat median ratio |",
        "|---|---|---|---|---|---|",
    ]
    for label, key in (
        ("peak speed / limit", "peak_speed_ratio"),
        ("peak acceleration [rad/s^2]", "peak_acc"),
        ("peak jerk [rad/s^3]", "peak_jerk"),
        ("integral of squared jerk [rad^2/s^5]", "jerk_l2"),
        ("max tilt [deg]", "max_tilt_deg"),
    ):
        o = _f(solved, f"opt_{key}")
        bq, bf = _f(solved, f"baseline_qp_{key}"), _f(solved, f"baseline_flat_{key}")
        rq = o / np.where(bq > 0, bq, np.nan) if o.size == bq.size else np.array([])
        rf = o / np.where(bf > 0, bf, np.nan) if o.size == bf.size else np.array([])
        lines.append(
            f"| {label} | {np.median(o):.3g} | {np.median(bq):.3g} | {np.median(bf):.3g} | "
            f"{np.nanmedian(rq):.3g} | {np.nanmedian(rf):.3g} |"
        )
    jq = (_f(solved, "opt_peak_jerk") < _f(solved, "baseline_qp_peak_jerk")).sum()
    jf = (_f(solved, "opt_peak_jerk") < _f(solved, "baseline_flat_peak_jerk")).sum()
    lines += [
        "",
        f"Lower peak jerk than the baseline on {jq}/{len(solved)} steps (qp) and {jf}/{len(solved)} (flat).",
        "",
        "| violations (steps with at least one) | optimised | baseline_qp | baseline_flat |",
        "|---|---|---|---|",
    ]
    for check in ("joint limits", "speed limits", "flatness", "ground", "sole corners", "obstacles", "clearance"):
        o = sum(check in r["opt_failed_checks"].split(";") for r in solved)
        q = sum(check in r["baseline_qp_failed_checks"].split(";") for r in solved)
        f = sum(check in r["baseline_flat_failed_checks"].split(";") for r in solved)
        lines.append(f"| {check} | {o} | {q} | {f} |")
    lines += [
        "",
        "Baseline checks use the same validator; its `rest at the ends` check is left out above (finite "
        "differences of a tracked curve are never exactly 0).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = get_argument_parser().parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        csv_path = out / "swing_benchmark.csv"
        if not csv_path.is_file():
            print(f"{csv_path} does not exist: run the benchmark first", file=sys.stderr)
            return 2
        with open(csv_path, newline="") as f:
            text = report(list(csv.DictReader(f)), args, math.nan)
        with atomic_write(out / "swing_benchmark.md") as f:
            f.write(text)
        print(text)
        return 0
    # One-off build time of one NLP structure (what a fresh planner pays once).
    tb = time.perf_counter()
    from poppy_ctrl.kinematics.robot import RobotModel
    from poppy_ctrl.trajopt.transcription import SwingNLP

    SwingNLP(
        RobotModel.default().chain("pelvis", "l_sole"),
        intervals=args.intervals,
        checkpoints=args.checkpoints,
        solver=args.solver,
    )
    build_s = time.perf_counter() - tb
    rows = run(args)
    write_csv(out / "swing_benchmark.csv", COLUMNS, [[r[c] for c in COLUMNS] for r in rows])
    # The report is derived from the CSV just written (not from the in-memory rows).
    with open(out / "swing_benchmark.csv", newline="") as f:
        data = list(csv.DictReader(f))
    text = report(data, args, build_s)
    with atomic_write(out / "swing_benchmark.md") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
