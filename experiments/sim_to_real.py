"""The simulator against a real Poppy's recording: poppy-muffin's ``scratchbuf.real.pkl`` replayed as goals in MuJoCo.

    .venv/bin/python experiments/sim_to_real.py --recording PATH/scratchbuf.real.pkl --out outputs/sim_to_real

The recording is garrettkatz/poppy-muffin's ``scripts/scratchbuf.real.pkl`` (MIT licence): a real Poppy
Humanoid walking at pypot Kp 20 (firmware P 160, I = D = 0), 61 moves of 10 samples. Bring your own copy; the
project does not ship it. It is read with a restricted unpickler (``poppy_ctrl.sim.recording``: numpy arrays
only, never ``pickle.load``). For each variant (the goal profile, ``ramp`` = the firmware's moving-speed set-point
or ``step`` = the recorded targets, and the first move simulated), this script writes GOALS_<variant>.csv (the
stream ``poppy-ctrl simulate --goals`` reads), replays it on the ``--model`` at ``--p-gain``, and compares per leg
joint and torso, on moves 1-30 and 31-61: RMS of simulated vs measured, RMS of target vs measured (the
perfect-servo prediction), their ratio, whether the simulated robot stays up, and the recorded load against the
simulated torque over stall. Writes ``measured.csv``, ``comparison.csv`` and ``loads.csv`` first, then
``sim_to_real.md`` and the plots. The computing is in ``poppy_ctrl.sim.recording`` and ``poppy_ctrl.sim.goal_stream``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.sim import recording as R
from poppy_ctrl.sim.goal_stream import goal_stream, replay_goals
from poppy_ctrl.sim.model import default_model

# (name, goal profile, first move simulated, 0-based). Move 1 lifts the robot from a 72-79 deg knee crouch to
# the walk's start pose (walkscratch.py prompts "may want to hold up by strap" there), so the main variants start
# at move 2 in the pose measured then; "ramp_from_move1" shows what the crouch start does; the "_from_move31"
# variants start the second half afresh in the pose measured at its start (the others have fallen by then).
VARIANTS = (
    ("ramp_m1", "ramp", 1, "m1"),
    ("ramp_m6", "ramp", 1, "m6"),
    ("step_m1", "step", 1, "m1"),
    ("ramp_from_move31_m1", "ramp", 30, "m1"),
    ("ramp_from_move31_m6", "ramp", 30, "m6"),
    ("step_from_move31_m1", "step", 30, "m1"),
    ("ramp_from_move1_m1", "ramp", 0, "m1"),
)
PLOT_JOINTS = ("l_knee_y", "l_ankle_y", "r_knee_y", "r_ankle_y")


def run_variant(rec, name, profile, first_move, servo, args, out: Path) -> dict:
    t, cols = R.goal_columns(rec, rec.motor_names, profile, first_move)
    R.write_goals_csv(out / f"GOALS_{name}.csv", t, cols)
    sm = default_model(args.model, timestep=args.timestep, p_gain=args.p_gain, servo_model=servo)
    stream = goal_stream(sm, t, cols, "deg", source=f"GOALS_{name}.csv")
    r = replay_goals(sm, stream)
    cmp = R.compare(rec, r.t, np.degrees(r.q), r.torque / r.stall_torque, r.fallen, r.joint_names, first_move)
    return {"name": name, "profile": profile, "first_move": first_move + 1, "servo": servo, "result": r, "cmp": cmp}


def _fmt(v, nd=2):
    return "" if v is None or (isinstance(v, float) and np.isnan(v)) else f"{v:.{nd}f}"


def markdown(rec, runs, args, skipped=()) -> str:
    lines = [
        "# Sim-to-real: poppy-muffin's scratchbuf.real.pkl replayed in MuJoCo",
        "",
        f"Recording: {R.SOURCE}; {rec.n_moves} moves, {len(rec.t)} samples over {rec.t[-1]:.1f} s. "
        f"Model `{args.model}`, firmware P {args.p_gain} (I = D = 0), timestep {args.timestep * 1e3:g} ms; servo "
        "models m1 / m6 (poppy_ctrl.sim.servo).",
        "",
        "RMS [deg] against the measured position: `perfect` = the recorded target (a perfect servo), `ramp` = the "
        "firmware's moving-speed set-point (no dynamics), `sim` = the simulation; `ratio` = sim / perfect; "
        "`up` = the simulated robot up during the whole half.",
        "",
    ]
    for run in runs:
        r = run["result"]
        fell = "stayed up" if r.fall_time is None else f"fell at t = {r.fall_time:.2f} s ({r.fall_cause})"
        lines += [
            f"## Variant `{run['name']}`: {run['profile']} goals from move {run['first_move']}, servo {run['servo']}: "
            f"{fell}",
            "",
            "| half | joint | samples | perfect | ramp | sim | ratio | up |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in sorted(run["cmp"]["joints"], key=lambda x: x["half"] != "first"):
            if not row["samples"]:
                continue
            lines.append(
                f"| {row['half']} ({row['moves']}) | {row['joint']} | {row['samples']} | "
                f"{_fmt(row['perfect_servo_rms_deg'])} | {_fmt(row['ramp_rms_deg'])} | {_fmt(row['sim_rms_deg'])} | "
                f"{_fmt(row['ratio'])} | {'yes' if row['sim_up'] else 'no'} |"
            )
        target = R.meets_target(run["cmp"]["joints"])
        shown = ", ".join(f"{j}: {'n/a' if v is None else 'met' if v else 'NOT met'}" for j, v in target.items())
        lines += ["", f"Target (second half, <= {R.TARGET_RATIO}x where the real lag > 1 deg RMS, up): {shown}", ""]
        lines += [
            "| joint | samples (up) | load RMS [%] | sim torque/stall RMS [%] | corr | corr of magnitudes |",
            "|---|---|---|---|---|---|",
        ]
        for row in run["cmp"]["loads"]:
            lines.append(
                f"| {row['joint']} | {row['samples']} | {_fmt(row['load_rms_pct'], 1)} | "
                f"{_fmt(row['sim_torque_rms_pct'], 1)} | {_fmt(row['corr_signed'])} | {_fmt(row['corr_abs'])} |"
            )
        lines.append("")
    lines += [f"Variant `{n}` not simulated: {why}" for n, why in skipped] + [""] * bool(skipped)
    env = machine_environment(["mujoco", "numpy"])
    lines += ["## Machine", "", "| item | value |", "|---|---|", *(f"| {k} | {v} |" for k, v in env), ""]
    return "\n".join(lines)


def plots(rec, runs, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run = runs[0]
    r = run["result"]
    ramp_t, ramp = R.goal_columns(rec, list(R.COMPARED_JOINTS), "ramp", 0)
    fig, axes = plt.subplots(len(PLOT_JOINTS), 1, figsize=(10, 9), sharex=True)
    for ax, j in zip(axes, PLOT_JOINTS):
        c = r.joint_names.index(j)
        ax.plot(rec.t, rec.column("target", j), "k:", lw=1, label="target (recorded)")
        ax.plot(ramp_t, ramp[j], "c-", lw=1, label="firmware ramp")
        ax.plot(rec.t, rec.column("position", j), "b.", ms=3, label="measured")
        ax.plot(r.t, np.degrees(r.q[:, c]), "r-", lw=1, label=f"simulated ({run['name']})")
        if r.fall_time is not None:
            ax.axvline(r.fall_time, color="r", ls="--", lw=0.8)
        ax.axvline(rec.move_start[R.FIRST_HALF_END], color="g", ls="--", lw=0.8)
        ax.set_ylabel(f"{j} [deg]")
    axes[0].legend(fontsize=7, ncol=4)
    axes[-1].set_xlabel("t [s] (green: start of move 31; red dashed: simulated fall)")
    fig.tight_layout()
    fig.savefig(out / "positions.png", dpi=110)
    plt.close(fig)

    sel = rec.move >= run["first_move"] - 1
    ti = R.sample_index(r.t, rec.t[sel])
    up = ~r.fallen[ti]
    joints = [j for j in R.COMPARED_JOINTS if j != "abs_x"]
    fig, axes = plt.subplots(2, 5, figsize=(14, 6))
    for ax, j, row in zip(axes.ravel(), joints, [x for x in run["cmp"]["loads"] if x["joint"] in joints]):
        c = r.joint_names.index(j)
        ax.plot(
            100 * r.torque[ti, c][up] / r.stall_torque[c], R.load_sign(j) * rec.column("load", j)[sel][up], ".", ms=3
        )
        ax.set_title(f"{j}: r = {_fmt(row['corr_signed'])}", fontsize=9)
        ax.set_xlabel("sim torque / stall [%]", fontsize=8)
        ax.set_ylabel("recorded load [%]", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "loads.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recording", required=True, metavar="PATH", help="your copy of scratchbuf.real.pkl")
    ap.add_argument("--out", default="outputs/sim_to_real", metavar="DIR")
    ap.add_argument("--model", choices=("paper", "real"), default="real")
    ap.add_argument("--p-gain", type=int, default=R.RECORDING_P_GAIN, metavar="P")
    ap.add_argument("--timestep", type=float, default=0.002, metavar="S")
    args = ap.parse_args(argv)
    try:
        rec = R.load_recording(args.recording)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
    except PoppyCtrlError as e:
        print(f"sim_to_real: error: {e}", file=sys.stderr)
        return 2
    runs, skipped = [], []
    for n, p, f, servo in VARIANTS:
        try:
            runs.append(run_variant(rec, n, p, f, servo, args, out))
        except InvalidInput as e:  # e.g. the crouch of move 1 is outside the paper model's ankle range
            skipped.append((n, str(e)))
    if not runs:
        print(f"sim_to_real: error: no variant could be simulated: {skipped[0][1]}", file=sys.stderr)
        return 2
    names = list(R.COMPARED_JOINTS)
    write_csv(
        out / "measured.csv",
        ["t", "move", *names],
        [
            [float(rec.t[k]), int(rec.move[k]) + 1, *(float(rec.column("position", j)[k]) for j in names)]
            for k in range(len(rec.t))
        ],
    )
    keys = list(runs[0]["cmp"]["joints"][0])
    write_csv(
        out / "comparison.csv",
        ["variant", *keys],
        [[r["name"], *(x[k] for k in keys)] for r in runs for x in r["cmp"]["joints"]],
    )
    lkeys = list(runs[0]["cmp"]["loads"][0])
    write_csv(
        out / "loads.csv",
        ["variant", *lkeys],
        [[r["name"], *(x[k] for k in lkeys)] for r in runs for x in r["cmp"]["loads"]],
    )
    with atomic_write(out / "sim_to_real.md") as f:
        f.write(markdown(rec, runs, args, skipped))
    plots(rec, runs, out)
    for n, why in skipped:
        print(f"{n}: not simulated: {why}")
    for run in runs:
        r = run["result"]
        print(
            f"{run['name']}: {'stayed up' if r.fall_time is None else f'fell at {r.fall_time:.2f} s'}; "
            f"target: {R.meets_target(run['cmp']['joints'])}"
        )
    print(f"wrote {out}/comparison.csv, loads.csv, measured.csv, sim_to_real.md, positions.png, loads.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
