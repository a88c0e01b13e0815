"""One control tick of the floating-base lower body: Placo's QP step against ours, on a small squat.

    .venv/bin/python experiments/step_benchmark.py --out outputs/step_benchmark           # ~1 s
    .venv/bin/python experiments/step_benchmark.py --out /tmp/step_bench --smoke          # < 1 s

Scenario (both steppers, closed loop ``q <- step(q, targets)``): the robot stands on flat soles
(hip_y = -0.3, knee_y = 0.6, ankle_y = -0.3 rad), soles held where they are, pelvis upright; the CoM
target moves along a smoothstep from its standing value to the CoM of a deeper stance on the same soles
(hip_y = -0.5, knee_y = 0.9, ankle_y = -0.4 rad: reachable, lower and slightly backward; the report gives
the numbers), then holds. Run at dt = 0.02 s (pypot's 50 Hz) and 0.005 s, repeated ``--reps`` times for the timings.

Writes, in this order: ``steps.csv`` (every tick: wall time of ``step()``, CoM / feet / pelvis tracking
errors after the tick, limit and velocity-limit violations), ``summary.csv`` (per stepper and dt, derived
from ``steps.csv``), then ``step_benchmark.md`` (tables from ``summary.csv``, CPU and package versions).
Our stepper is ``poppy_ctrl.control.qp_stepper.QPStepper``: ``ours`` is its default, the compiled tick, and
``ours (general)`` its general path (``compiled=False``), all interleaved; if it cannot be imported or built,
the report says so and only Placo's rows are filled.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np

from poppy_ctrl.control.api import LowerBodyStepper, StepTargets
from poppy_ctrl.control.placo_stepper import PlacoStepper
from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.kinematics.robot import RobotModel

DTS = (0.02, 0.005)  # [s] pypot's 50 Hz, and 200 Hz
RAMP_S, HOLD_S = 1.0, 0.5  # [s] CoM ramp then hold
SMOKE_RAMP_S, SMOKE_HOLD_S = 0.2, 0.1  # [s]
START = {"hip_y": -0.3, "knee_y": 0.6, "ankle_y": -0.3}  # [rad]
GOAL = {"hip_y": -0.5, "knee_y": 0.9, "ankle_y": -0.4}  # [rad] pitch sum 0: soles stay flat
VIOLATION_TOL = 1e-9  # [rad] slack of the limit checks (the project's safety tolerance)
STEP_COLUMNS = (
    "stepper",
    "dt_s",
    "rep",
    "tick",
    "t_s",
    "step_us",
    "com_err_m",
    "feet_pos_err_m",
    "feet_rot_err_rad",
    "pelvis_rot_err_rad",
    "limit_violations",
    "velocity_violations",
    "status",
)
SUMMARY_COLUMNS = (
    "stepper",
    "dt_s",
    "ticks",
    "median_step_us",
    "p95_step_us",
    "com_err_max_m",
    "com_err_final_m",
    "feet_pos_err_max_m",
    "feet_rot_err_max_rad",
    "pelvis_rot_err_max_rad",
    "limit_violations",
    "velocity_violations",
    "failed_ticks",
    "ratio_median_ours_over_placo",
)


def _environment() -> list[tuple[str, str]]:
    return machine_environment(("poppy_ctrl", "placo", "pin", "numpy", "proxsuite", "qpsolvers"))


# ----------------------------------------------------------------- scenario
def _joint_q(robot: RobotModel, name: str) -> int:
    return robot.model.joints[robot.model.getJointId(name)].idx_q


def stance(robot: RobotModel, pitch: dict[str, float], sole_x: float | None = None) -> np.ndarray:
    """Symmetric flat-foot stance (17,): soles on z = 0 (and their centre at x = sole_x if given)."""
    q = robot.neutral()
    for side in "lr":
        for joint, value in pitch.items():
            q[_joint_q(robot, f"{side}_{joint}")] = value
    p = robot.frame_placement(q, "l_sole").translation
    q[2] -= p[2]
    if sole_x is not None:
        q[0] += sole_x - p[0]
    return q


def com_world(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """Centre of mass [m, world] from the model's link inertias (independent of both steppers)."""
    robot.frame_placement(q, "pelvis")  # runs the forward kinematics into robot.data
    total, acc = 0.0, np.zeros(3)
    for i in range(1, robot.model.njoints):
        inertia, oMi = robot.model.inertias[i], robot.data.oMi[i]
        total += inertia.mass
        acc += inertia.mass * (oMi.rotation @ inertia.lever + oMi.translation)
    return acc / total


def _angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle [rad] of the rotation between ``R_a`` and ``R_b``."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return math.acos(min(1.0, max(-1.0, c)))


class Scenario:
    """The squat of the module docstring: start configuration and the targets of every tick."""

    def __init__(self, robot: RobotModel, dt: float, ramp_s: float, hold_s: float):
        self.robot, self.dt = robot, dt
        self.q0 = stance(robot, START)
        sole_x = robot.frame_placement(self.q0, "l_sole").translation[0]
        goal = stance(robot, GOAL, sole_x=sole_x)
        self.soles = {f: robot.frame_placement(self.q0, f).homogeneous for f in ("l_sole", "r_sole")}
        for f, T in self.soles.items():  # the goal keeps the soles: its CoM is a reachable target
            if np.abs(robot.frame_placement(goal, f).homogeneous - T).max() > 1e-12:
                raise RuntimeError(f"internal error: goal stance moves {f}")
        self.com0, self.com_goal = com_world(robot, self.q0), com_world(robot, goal)
        n_ramp, n_hold = round(ramp_s / dt), round(hold_s / dt)
        self.n = n_ramp + n_hold
        s = np.clip(np.arange(1, self.n + 1) / n_ramp, 0.0, 1.0)
        self.com = self.com0 + (3 * s**2 - 2 * s**3)[:, None] * (self.com_goal - self.com0)  # (n, 3)

    def targets(self, k: int) -> StepTargets:
        return StepTargets(
            left_sole=self.soles["l_sole"],
            right_sole=self.soles["r_sole"],
            com=self.com[k],
            pelvis_rotation=np.eye(3),
        )


# ----------------------------------------------------------------- steppers
def _make_ours(dt: float, robot: RobotModel) -> tuple[LowerBodyStepper | None, str]:
    """Our QPStepper, or None and the reason it is unavailable."""
    try:
        from poppy_ctrl.control.qp_stepper import QPStepper
    except ImportError as e:
        return None, f"poppy_ctrl.control.qp_stepper.QPStepper is missing ({type(e).__name__}: {e})"
    try:
        try:
            return QPStepper(dt, robot), ""
        except TypeError:
            return QPStepper(dt), ""
    except Exception as e:  # report, do not hide: the Placo rows are still worth having
        return None, f"QPStepper({dt}) could not be built ({type(e).__name__}: {e})"


def run(stepper: LowerBodyStepper, name: str, sc: Scenario, rep: int) -> list[list]:
    """Drive ``stepper`` through the scenario once; one row of STEP_COLUMNS per tick."""
    robot = sc.robot
    model = robot.model
    lower, upper = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    vmax = model.velocityLimit[6:]
    q = sc.q0.copy()
    rows = []
    try:  # one untimed tick: first calls pay one-off allocations
        stepper.step(q, sc.targets(0))
    except Exception:  # the timed ticks below record the failure
        pass
    for k in range(sc.n):
        targets = sc.targets(k)
        t0 = time.perf_counter()
        try:
            result = stepper.step(q, targets)
            status = result.status
        except Exception as e:  # a failing tick is a result to report, not a reason to stop
            status = f"error: {type(e).__name__}: {e}"
            result = None
        elapsed = time.perf_counter() - t0
        if result is None:
            rows.append([name, sc.dt, rep, k, (k + 1) * sc.dt, elapsed * 1e6, *[math.nan] * 4, 0, 0, status])
            continue
        q_next = np.asarray(result.q, dtype=float)
        joints = q_next[7:]
        limit_viol = int(((joints < lower - VIOLATION_TOL) | (joints > upper + VIOLATION_TOL)).sum())
        vel_viol = int((np.abs(joints - q[7:]) > vmax * sc.dt + VIOLATION_TOL).sum())
        feet = [robot.frame_placement(q_next, f) for f in ("l_sole", "r_sole")]
        feet_pos = max(float(np.linalg.norm(P.translation - sc.soles[f][:3, 3])) for P, f in zip(feet, sc.soles))
        feet_rot = max(_angle(P.rotation, sc.soles[f][:3, :3]) for P, f in zip(feet, sc.soles))
        pelvis_rot = _angle(robot.frame_placement(q_next, "pelvis").rotation, np.eye(3))
        com_err = float(np.linalg.norm(com_world(robot, q_next) - targets.com))
        errors = [com_err, feet_pos, feet_rot, pelvis_rot]
        rows.append([name, sc.dt, rep, k, (k + 1) * sc.dt, elapsed * 1e6, *errors, limit_viol, vel_viol, status])
        q = q_next
    return rows


# ----------------------------------------------------------------- report
def summarize(step_rows: list[dict]) -> list[list]:
    """SUMMARY_COLUMNS rows per (stepper, dt) from the rows of ``steps.csv`` (read back as dicts)."""
    groups: dict[tuple[str, float], list[dict]] = {}
    for r in step_rows:
        groups.setdefault((r["stepper"], float(r["dt_s"])), []).append(r)
    medians = {}
    out = []
    for (name, dt), rows in groups.items():
        ok = [r for r in rows if not r["status"].startswith("error")]
        times = np.array([float(r["step_us"]) for r in ok]) if ok else np.array([math.nan])

        def col(key, rs=ok):
            return np.array([float(r[key]) for r in rs]) if rs else np.array([math.nan])

        last_rep = max(int(r["rep"]) for r in rows)
        final = [r for r in ok if int(r["rep"]) == last_rep]
        medians[(name, dt)] = float(np.median(times))
        out.append(
            [
                name,
                dt,
                len(rows),
                float(np.median(times)),
                float(np.percentile(times, 95)),
                float(col("com_err_m").max()),
                float(col("com_err_m", final[-1:]).max()) if final else math.nan,
                float(col("feet_pos_err_m").max()),
                float(col("feet_rot_err_rad").max()),
                float(col("pelvis_rot_err_rad").max()),
                int(sum(int(r["limit_violations"]) for r in rows)),
                int(sum(int(r["velocity_violations"]) for r in rows)),
                len(rows) - len(ok),
            ]
        )
    for row in out:
        name, dt = row[0], row[1]
        base = medians.get(("placo", dt), math.nan)
        row.append(medians[(name, dt)] / base if name != "placo" and base > 0 else math.nan)
    return out


def _fmt(x, kind: str) -> str:
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    if kind == "us":
        return f"{x:.1f}"
    if kind == "m":
        return f"{x:.2e}"
    if kind == "ratio":
        return f"{x:.2f}"
    return str(x)


def write_report(out: Path, summary_path: Path, notes: list[str], args: argparse.Namespace, sc: Scenario) -> None:
    with summary_path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    lines = [
        "# One control tick: Placo vs our QP stepper (small squat)",
        "",
        "Closed loop `q <- step(q, targets)` on the floating-base lower body: soles held flat where they stand,",
        f"pelvis upright, CoM ramped (smoothstep, {args.ramp:g} s) to the CoM of a deeper stance on the same soles,",
        f"then held {args.hold:g} s; {args.reps} repetition(s) per stepper and dt. Step time is the wall time of one",
        "`step()` call (validation, QP build and solve, state mapping). Errors are measured after each tick with",
        "Pinocchio's kinematics, independent of both steppers. Violations count joints outside their limits or",
        f"moving more than v_max * dt in a tick (slack {VIOLATION_TOL:g} rad).",
        "",
        f"CoM start {np.round(sc.com0, 4).tolist()} m, goal {np.round(sc.com_goal, 4).tolist()} m "
        f"(move {np.linalg.norm(sc.com_goal - sc.com0) * 100:.2f} cm).",
        "",
        "| stepper | dt [s] | ticks | median step [us] | p95 step [us] | ours/placo (median) | CoM err max [m] "
        "| CoM err final [m] | feet pos err max [m] | feet rot err max [rad] | pelvis rot err max [rad] "
        "| limit viol. | velocity viol. | failed ticks |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        f = {k: (float(v) if k not in ("stepper",) else v) for k, v in r.items()}
        lines.append(
            f"| {r['stepper']} | {f['dt_s']:g} | {int(f['ticks'])} | {_fmt(f['median_step_us'], 'us')} "
            f"| {_fmt(f['p95_step_us'], 'us')} | {_fmt(f['ratio_median_ours_over_placo'], 'ratio')} "
            f"| {_fmt(f['com_err_max_m'], 'm')} | {_fmt(f['com_err_final_m'], 'm')} "
            f"| {_fmt(f['feet_pos_err_max_m'], 'm')} | {_fmt(f['feet_rot_err_max_rad'], 'm')} "
            f"| {_fmt(f['pelvis_rot_err_max_rad'], 'm')} | {int(f['limit_violations'])} "
            f"| {int(f['velocity_violations'])} | {int(f['failed_ticks'])} |"
        )
    lines += ["", "## Notes", ""]
    lines += [f"- {n}" for n in notes] or ["- none"]
    lines += ["", "## Environment", "", "| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in _environment()]
    lines += ["", f"Command: `{' '.join([Path(sys.argv[0]).name, *args.argv])}`", ""]
    with atomic_write(out / "step_benchmark.md") as f:
        f.write("\n".join(lines))


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="outputs/step_benchmark", help="output folder (created)")
    p.add_argument("--smoke", action="store_true", help="tiny run: short ramp and hold, one repetition")
    p.add_argument("--reps", type=int, help="repetitions per stepper and dt (default 5; --smoke 1)")
    args = p.parse_args(argv)
    args.argv = list(argv) if argv is not None else sys.argv[1:]
    args.reps = (1 if args.smoke else 5) if args.reps is None else args.reps
    if args.reps < 1:
        p.error(f"--reps {args.reps} must be >= 1")
    args.ramp, args.hold = (SMOKE_RAMP_S, SMOKE_HOLD_S) if args.smoke else (RAMP_S, HOLD_S)
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"error: cannot create output folder {out}: {e}", file=sys.stderr)
        return 2
    robot = RobotModel.default("legs", floating=True)
    notes: list[str] = []
    steppers: dict[float, dict[str, LowerBodyStepper]] = {}
    for dt in DTS:
        steppers[dt] = {"placo": PlacoStepper(dt, robot)}
        ours, why = _make_ours(dt, robot)
        note = f"ours: {why}; only Placo was measured."
        if ours is None:
            if note not in notes:
                notes.append(note)
        else:
            steppers[dt]["ours"] = ours  # the compiled tick (QPStepper's default)
            if getattr(ours, "compiled", False):
                from poppy_ctrl.control.qp_stepper import QPStepper

                steppers[dt]["ours (general)"] = QPStepper(dt, robot, compiled=False)
            else:
                notes.append(f"ours at dt = {dt:g} s: the compiled tick is not in use (the general path ran)")
    rows: list[list] = []
    for dt in DTS:
        sc = Scenario(robot, dt, args.ramp, args.hold)  # the same CoM start and goal at every dt
        for rep in range(args.reps):
            for name, stepper in steppers[dt].items():  # interleaved so machine load hits both alike
                rows += run(stepper, name, sc, rep)
    write_csv(out / "steps.csv", STEP_COLUMNS, rows)
    with (out / "steps.csv").open(newline="") as f:
        summary = summarize(list(csv.DictReader(f)))
    write_csv(out / "summary.csv", SUMMARY_COLUMNS, summary)
    failed = [r for r in summary if r[SUMMARY_COLUMNS.index("failed_ticks")]]
    for r in failed:
        first = next(x for x in rows if x[0] == r[0] and x[1] == r[1] and str(x[-1]).startswith("error"))
        notes.append(f"{r[0]} at dt = {r[1]:g} s failed {r[-2]} tick(s); first: {first[-1]}")
    write_report(out, out / "summary.csv", notes, args, sc)
    print((out / "step_benchmark.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
