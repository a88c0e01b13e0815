"""Walks on the robot's own servos in MuJoCo: stance stability, minimum P, verdicts, heat and speed.

    .venv/bin/python experiments/closed_loop_benchmark.py --out outputs/closed_loop_benchmark   # ~30 min
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb --smoke                # ~1 min
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb --walk walk_forward_real --servo m6
    .venv/bin/python experiments/closed_loop_benchmark.py --out outputs/clb_imu --no-min-p --imu  # with the IMU
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb_a --no-min-p --imu --p-register ankle_y=128
    .venv/bin/python experiments/closed_loop_benchmark.py --out /tmp/clb_f --no-min-p --friction-release 1
    .venv/bin/python experiments/closed_loop_benchmark.py --out outputs/fastest --fastest  # ~18 min

For each shipped walk (tasks/walk_*.toml, generated and checked as ``poppy-ctrl walk`` does) and servo model
(BAM's m1 and m6, ``poppy_ctrl.sim.servo``):

1. the linearised growth rate of the walk's first (double-support) stance (``poppy_ctrl.sim.stability``) at
   P 32, at P 32 / I 4 (poppy-humanoid's stand registers, target B) and at the recommended gains;
2. the minimum firmware P (every joint, I = D = 0) that keeps the walk up (upward scan, then bisection), open
   loop and closed loop on the estimated state (encoders only);
3. the verdict at poppy-humanoid's stand settings (P 32, I 4, 70 % torque) and at the recommended gains
   (``poppy_ctrl.walking.gains``): closed loop, estimated state, unpushed and with a 5 N, 0.1 s pelvis push
   at mid single support forward, backward, outward and inward (target A at the recommended gains);
4. heat at the recommended gains: RMS winding current / stall current per joint over the walk, every physics
   step (``poppy_ctrl.sim.benchmark.heat``; worst over the walks; target: knees <= 0.30);
5. real-time factors at the recommended gains: open loop, closed loop with the estimator, set-up included.

Writes ``stance.csv``, ``min_p.csv``, ``verdicts.csv``, ``heat.csv``, ``speed.csv`` and
``closed_loop_benchmark.md`` (the tables, the command line, CPU, package versions and load). ``--p-register
KIND=P`` replaces the recommended P register of one joint kind (``poppy_ctrl.sim.benchmark.with_p_registers``) in
every "recommended" row. ``--step-lateral K``, ``--friction-feedforward C`` and ``--friction-release R`` set those
closed-loop gains (``StabilizerGains``; all off by default) in every closed-loop row.

``--fastest`` runs only the fastest-robust-walk search instead (``poppy_ctrl.sweep.fastest``): the real forward
walk's gaits, fastest planned first, for the fastest simulated walk that takes every push at 6 N under both servo
models with its knees within the heat target, encoders only and with the IMU; then the shipped
``tasks/walk_fast_real.toml``'s target A (every 5 N push, both servo models, both sensings). Writes ``fastest.csv``
and ``fastest.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.benchmark import heat, min_p_gain, timed_replay, with_p_registers
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.robustness import DIRECTIONS, TARGET_PUSH, verdict
from poppy_ctrl.sim.servo import SERVO_MODELS
from poppy_ctrl.sim.stability import stance_growth_rate
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
STAND = MotorGains(p=32, i=4, torque_limit=0.7)  # poppy-humanoid's stand_position: pid (4, 2, 0), 70 %
# the stance table's columns (label, registers, the controller's I cancellation in the linearisation), then recommended
STANCE_GAINS = (("P 32", MotorGains(p=32), False), ("P 32 / I 4", STAND, False), ("P 32 / I 4 cancelled", STAND, True))
SMOKE_WALKS = ("walk_in_place_real",)
SMOKE_BRACKET = (32, 64)
FAST_WALK = "walk_fast_real"  # the shipped fastest robust walk (the --fastest search's winner)


def generate(names) -> dict:
    """name -> (model, PlannedWalk) of each shipped walk, generated and checked (a failed check stops here)."""
    out = {}
    for name in names:
        sc = load_walk_scenario(ROOT / "tasks" / f"{name}.toml")
        cw = checked_walk(sc.spec)
        cw.report.raise_if_failed()
        out[name] = (sc.spec.model, planned_walk(cw.trajectory, cw.walk.robot))
        print(f"generated {name} ({cw.walk.t[-1]:.1f} s)", flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--smoke", action="store_true", help="one walk, m1, one push direction, narrow P bracket")
    ap.add_argument("--walk", action="append", metavar="NAME", help="a shipped walk (tasks/NAME.toml); repeatable")
    ap.add_argument("--servo", action="append", choices=SERVO_MODELS, help="servo model; repeatable (all)")
    ap.add_argument("--no-min-p", action="store_true", help="skip the minimum-P bisections")
    ap.add_argument("--imu", action="store_true", help="the estimator also reads a pelvis IMU (verdicts, heat, speed)")
    ap.add_argument("--p-register", action="append", default=[], metavar="KIND=P",
                    help="replace the recommended P register of a joint kind (ankle_y=128); repeatable")  # fmt: skip
    ap.add_argument("--step-lateral", type=float, default=None, metavar="K",
                    help="lateral step adjustment gain [m/m] (StabilizerGains.step_lateral; off)")  # fmt: skip
    ap.add_argument("--integral-cancel", choices=("on", "off"), default="on",
                    help="the closed loop cancels the I registers (StabilizerGains.cancel_integral; on)")  # fmt: skip
    ap.add_argument("--soft-dcm-scale", choices=("on", "off"), default="on",
                    help="DCM gain x 48 / P while an I register is cancelled (soft_dcm_scale; on)")  # fmt: skip
    ap.add_argument("--friction-feedforward", type=float, default=None, metavar="C",
                    help="x BAM's nominal gearbox friction in the planned direction of motion "
                         "(StabilizerGains.friction_feedforward; off)")  # fmt: skip
    ap.add_argument("--friction-release", type=float, default=None, metavar="R",
                    help="x the nominal friction that holds a resting joint, taken off its compensation "
                         "(StabilizerGains.friction_release; off)")  # fmt: skip
    ap.add_argument("--fastest", action="store_true", help=f"only the fastest-robust-walk search and {FAST_WALK}")
    args = ap.parse_args(argv)
    if args.fastest:
        extra = (args.step_lateral, args.friction_feedforward, args.friction_release)
        if (args.p_register or args.integral_cancel != "on" or args.soft_dcm_scale != "on"
                or any(v is not None for v in extra)):  # fmt: skip
            ap.error("--fastest measures target A at the recommended gains: no --p-register, --step-lateral, "
                     "--friction-feedforward, --friction-release, "
                     "--integral-cancel or --soft-dcm-scale with it")  # fmt: skip
        return fastest(Path(args.out), argv)
    overrides = {}
    for item in args.p_register:
        kind, _, p = item.partition("=")
        if not p.strip().isdigit():
            ap.error(f"--p-register {item!r} must be KIND=P with P an integer in [0, 254]")
        overrides[kind.strip()] = int(p)
    try:
        with_p_registers(recommended_gains("paper"), overrides)
    except InvalidInput as e:
        ap.error(f"--p-register: {e}")
    shipped = sorted(p.stem for p in (ROOT / "tasks").glob("walk_*.toml"))
    unknown = [w for w in args.walk or () if w not in shipped]
    if unknown:
        ap.error(f"--walk {unknown[0]} is not a shipped walk; choose from {shipped}")
    closed = StabilizerGains(cancel_integral=args.integral_cancel == "on", soft_dcm_scale=args.soft_dcm_scale == "on")
    for flag, field in (("--step-lateral", "step_lateral"), ("--friction-feedforward", "friction_feedforward"),
                        ("--friction-release", "friction_release")):  # fmt: skip
        if getattr(args, field) is not None:
            try:
                closed = dataclasses.replace(closed, **{field: getattr(args, field)})
            except InvalidInput as e:
                ap.error(f"{flag}: {e}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = args.walk or (SMOKE_WALKS if args.smoke else shipped)
    servos = args.servo or (("m1",) if args.smoke else SERVO_MODELS)
    directions = DIRECTIONS[:1] if args.smoke else DIRECTIONS
    lo, hi = SMOKE_BRACKET if args.smoke else (8, 254)
    imu = None
    if args.imu:
        from poppy_ctrl.sim.sensors import ImuSpec

        imu = ImuSpec()
    walks = generate(names)
    stance, min_p, verdicts, heats, speed = [], [], [], [], []
    for name, (model, walk) in walks.items():
        rec = with_p_registers(recommended_gains(model), overrides)
        for servo in servos:
            for label, gains, cancel in (*STANCE_GAINS, ("recommended", rec, False)):
                sm = default_model(model, servo_model=servo, gains=gains)
                st = stance_growth_rate(sm, walk, cancel_integral=cancel)
                stance.append([name, servo, label, st.growth_rate, int(st.stable)])
            if not args.no_min_p:
                for loop, cl in (("open", None), ("closed", closed)):
                    res = min_p_gain(walk, model, servo, cl, lo=lo, hi=hi)
                    min_p.append([name, servo, loop, "" if res.p is None else res.p, res.runs])
            for label, gains in (("P 32 / I 4 / 70 %", STAND), ("recommended", rec)):
                sm = default_model(model, servo_model=servo, gains=gains)
                v = verdict(sm, walk, closed_loop=closed, model=model, directions=directions, imu=imu)
                cells = [("" if d not in v.pushes else int(v.pushes[d])) for d in DIRECTIONS]
                verdicts.append([name, servo, label, int(v.up), v.fall_time or "", v.fall_cause or "", *cells,
                                 int(v.passed)])  # fmt: skip
            for loop, cl in (("open", None), ("closed", closed)):
                r, total, sm = timed_replay(walk, model, servo, rec, cl, imu=imu)
                speed.append([name, servo, loop, float(r.t[-1]), r.wall_time, total])
                if loop == "closed":
                    stall = {j: sm.servos[j].stall_torque for j in sm.joint_names}
                    h, old = heat(r, stall), heat(r, stall, quantity="tick_duty", window="run")
                    heats += [[name, servo, j, v, old[j], int(r.fall_time is None)] for j, v in h.items()]
            print(f"done {name} {servo}", flush=True)
    write_csv(out / "stance.csv", ("walk", "servo", "gains", "growth_rate_per_s", "stable"), stance)
    write_csv(out / "min_p.csv", ("walk", "servo", "loop", "min_p", "runs"), min_p)
    write_csv(out / "verdicts.csv", ("walk", "servo", "gains", "up", "fall_time_s", "fall_cause",
                                     *[f"push_{d}" for d in DIRECTIONS], "passed"), verdicts)  # fmt: skip
    write_csv(out / "heat.csv", ("walk", "servo", "joint", "rms_winding_over_stall", "rms_tick_duty_over_stall",
                                 "stayed_up"), heats)  # fmt: skip
    write_csv(out / "speed.csv", ("walk", "servo", "loop", "simulated_s", "loop_wall_s", "total_wall_s"), speed)
    text = report(names, servos, stance, min_p, verdicts, heats, speed, argv, (lo, hi), args.imu, overrides, closed)
    with atomic_write(out / "closed_loop_benchmark.md") as f:
        f.write(text)
    print(text)
    return 0


def fastest(out: Path, argv) -> int:
    """The fastest-robust-walk table (module docstring): the search's trials, then the shipped walk's."""
    from poppy_ctrl.sweep import fastest as fw

    out.mkdir(parents=True, exist_ok=True)
    rows, lines, trials = [], [], []
    t0 = time.perf_counter()

    def add(name, trial):
        trials.append((name, trial))
        rows.append(fw.csv_row(name, trial))
        lines.append(fw.table_row(name, trial))
        print(lines[-1], flush=True)

    for sensing in fw.SENSINGS:
        fw.search(ROOT / "tasks" / fw.BASE, fw.default_grid(), sensing, log=lambda t: add("search", t),
                  max_heat=fw.HEAT_MAX)  # fmt: skip
    from poppy_ctrl.walking.generator import WalkGenerator

    shipped = ROOT / "tasks" / f"{FAST_WALK}.toml"
    for sensing in fw.SENSINGS:  # a new generator: the walk `poppy-ctrl walk` writes, bit for bit
        add(FAST_WALK, fw.try_gait(shipped, fw.gait_of(shipped), sensing, stop_early=False,
                                   generator=WalkGenerator("real")))  # fmt: skip
    write_csv(out / "fastest.csv", fw.CSV_HEAD, rows)
    cmd = "experiments/closed_loop_benchmark.py " + " ".join(argv or sys.argv[1:])
    text = [
        "# The fastest robust forward walk (target A: closed loop, estimated state, P 48, m1 and m6, four 5 N pushes)",
        "",
        f"Command: `{cmd}` ({time.perf_counter() - t0:.0f} s)",
        "",
        fw.describe_search(),
        "",
    ]
    for sensing in fw.SENSINGS:
        top = fw.best([t for r, t in trials if r == "search" and t.sensing == sensing])
        text.append(fw.summary_line(sensing, top))
    odd = fw.faster_than_planned([t for _, t in trials])
    text += [f"- trials faster than planned under both servo models (the search assumes none): {len(odd)}", "",
             fw.TABLE_HEAD, fw.TABLE_RULE, *lines, ""]  # fmt: skip
    text += ["| item | value |", "|---|---|"]
    text += [f"| {k} | {v} |" for k, v in machine_environment(["mujoco", "numpy", "pin"])]
    load = os.getloadavg()
    text.append(f"| load average at the end (1/5/15 min) | {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} |")
    with atomic_write(out / "fastest.md") as f:
        f.write("\n".join(text) + "\n")
    print("\n".join(text))
    return 0


def _yes(v) -> str:
    return "" if v == "" else ("yes" if v else "no")


def heat_table(heats, servos) -> list[str]:
    """The heat table's lines: per joint, the worst walk's RMS winding current / stall current (closed loop,
    unpushed, over the walk, every physics step), also over the walks that stay up, and the figure as it was
    computed before (duty torque sampled once per tick, the hold included)."""
    lines = ["", "## Heat at the recommended gains: RMS winding current / stall current, worst walk (Robotis: "
             "sustained load <= 1/5 of stall)", "",
             "Closed loop, unpushed, over the walk (the hold after it left out), every physics step: kt I = the "
             "duty torque minus the back-EMF (`poppy_ctrl.sim.benchmark.heat`). Before: the duty torque sampled "
             "once per tick, the hold included.", ""]  # fmt: skip
    lines += ["| joint | " + " | ".join(f"{s} | {s} walks up | {s} before" for s in servos) + " |"]
    lines += ["|---|" + "---|---|---|" * len(servos)]
    for j in sorted({r[2] for r in heats}):
        cells = []
        for s in servos:
            rows = [r for r in heats if r[1] == s and r[2] == j]
            up = [r[3] for r in rows if r[5]]
            cells += [f"{max(r[3] for r in rows):.2f}", f"{max(up):.2f}" if up else "-",
                      f"{max(r[4] for r in rows):.2f}"]  # fmt: skip
        lines.append(f"| {j} | " + " | ".join(cells) + " |")
    for s in servos:
        knees = [r for r in heats if r[1] == s and "knee" in r[2]]
        if knees:
            w = max(knees, key=lambda r: r[3])
            lines.append(f"\n{s}: worst knee {w[3]:.2f} ({w[0]}, {w[2]}).")
    return lines


def report(names, servos, stance, min_p, verdicts, heats, speed, argv, bracket, imu: bool = False,
           overrides=None, closed=None) -> str:  # fmt: skip
    cmd = "experiments/closed_loop_benchmark.py " + " ".join(argv or sys.argv[1:])
    state = "estimated state, encoders and pelvis IMU" if imu else "estimated state, encoders only"
    lines = [f"# Walks on the robot's servos in MuJoCo (closed loop on the {state})", "", f"Command: `{cmd}`"]
    lines += ["", f"Closed-loop gains: {closed or StabilizerGains()}.", ""]
    if overrides:
        lines += ["Recommended gains with these P registers replaced: "
                  + ", ".join(f"{k} P {v}" for k, v in overrides.items()) + ".", ""]  # fmt: skip
    lines += ["## Stance stability: linearised growth rate of the first stance [1/s] (> 0: a mode grows)", ""]
    labels = [g for g, _, _ in STANCE_GAINS] + ["recommended"]
    lines += ["The P 32 / I 4 column is poppy-humanoid's stand settings (the 70 % torque limit is not in a "
              "linearisation; the I register's integral is). \"cancelled\": with the controller's cancellation of "
              "the I register (`poppy_ctrl.walking.servo_integral`: 20 ms ticks, encoders one tick late); the "
              "other goals held (the DCM feedback is not in it).", ""]  # fmt: skip
    lines += ["| walk | " + " | ".join(f"{s} {g}" for s in servos for g in labels) + " |"]
    lines += ["|---|" + "---|" * len(labels) * len(servos)]
    for n in names:
        cells = [
            f"{r[3]:+.2f}" for s in servos for g in labels for r in stance if r[0] == n and r[1] == s and r[2] == g
        ]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    if min_p:
        lines += ["", f"## Minimum P register that keeps the walk up (upward scan, then bisection, in [{bracket[0]}, "
                  f"{bracket[1]}]; > {bracket[1]}: no P tried stays up)", ""]  # fmt: skip
        lines += ["| walk | " + " | ".join(f"{s} open | {s} closed" for s in servos) + " |"]
        lines += ["|---|" + "---|---|" * len(servos)]
        for n in names:
            cells = [f"{r[3]}" if r[3] != "" else f"> {bracket[1]}" for s in servos for r in min_p
                     if r[0] == n and r[1] == s]  # fmt: skip
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines += ["", f"## Verdict, closed loop, {state}; pushes {TARGET_PUSH:g} N x 0.1 s at mid single support",
              ""]  # fmt: skip
    lines += ["| walk | servo | gains | up | fall | " + " | ".join(DIRECTIONS) + " | passes |"]
    lines += ["|---|---|---|---|---|" + "---|" * len(DIRECTIONS) + "---|"]
    for r in verdicts:
        fall = f"{r[4]:.2f} s, {r[5]}" if r[4] != "" else "-"
        lines.append(f"| {r[0]} | {r[1]} | {r[2]} | {_yes(r[3])} | {fall} | "
                     + " | ".join(_yes(c) for c in r[6:10]) + f" | {_yes(r[10])} |")  # fmt: skip
    for s in servos:
        for g in ("P 32 / I 4 / 70 %", "recommended"):
            rows = [r for r in verdicts if r[1] == s and r[2] == g]
            lines.append(f"\n{s}, {g}: {sum(r[3] for r in rows)} of {len(rows)} walks stay up, "
                         f"{sum(r[10] for r in rows)} of {len(rows)} also take every push.")  # fmt: skip
    lines += heat_table(heats, servos)
    lines += ["", "## Real-time factor at the recommended gains (simulated s / wall s, median over walks)", ""]
    lines += ["| servo | loop | RTF loop | RTF with set-up |", "|---|---|---|---|"]
    for s in servos:
        for loop in ("open", "closed"):
            rows = [r for r in speed if r[1] == s and r[2] == loop]
            if rows:
                lines.append(f"| {s} | {loop} | {statistics.median(r[3] / r[4] for r in rows):.1f} | "
                             f"{statistics.median(r[3] / r[5] for r in rows):.1f} |")  # fmt: skip
    lines += ["", "| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in machine_environment(["mujoco", "numpy", "pin"])]
    load = os.getloadavg()
    lines.append(f"| load average at the end (1/5/15 min) | {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
