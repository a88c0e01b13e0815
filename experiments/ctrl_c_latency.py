"""Ctrl-C latency: SIGINT sent to ``poppy-ctrl swing`` / ``poppy-ctrl walk`` at several moments of a run.

Per run: the delay after the start at which SIGINT was sent, the time from SIGINT to the "interrupted" line
on stderr and to the process's end, the exit code, the files left in the run's folder. The swing asks for
a 15 cm clearance, which cannot be met, so the planner builds and solves fatrop and IPOPT NLPs at N = 12
and N = 20 for about 7 s: most moments land inside CasADi (a build or a solve). The walk is
tasks/walk_forward_paper.toml with both trackers. Writes ``ctrl_c_latency.csv`` (every run) then
``ctrl_c_latency.md`` (medians and maxima per command, with the environment).

Usage: ``.venv/bin/python experiments/ctrl_c_latency.py --out outputs/ctrl_c_latency [--smoke]``
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.io import atomic_write, write_csv  # noqa: E402

EXE = str(Path(sys.executable).with_name("poppy-ctrl"))
WALK = str(REPO / "tasks" / "walk_forward_paper.toml")
COMMANDS = {
    "swing (infeasible clearance)": (
        ["swing", "--out", "s.csv", "--pypot", "s.json", "--clearance", "0.15"],
        [1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5],
    ),
    "walk (qp tracker)": (
        ["walk", WALK, "--out", "w.csv", "--move", "w.json", "--report", "r.json"],
        [0.8, 1.1, 1.4, 1.7, 2.0, 2.3],
    ),
    "walk (placo tracker)": (
        ["walk", WALK, "--out", "w.csv", "--stepper", "placo", "--report", "r.json"],
        [0.8, 1.2, 1.6, 2.0, 2.4],
    ),
}


def one_run(argv: list[str], delay: float) -> dict | None:
    """SIGINT ``delay`` s after the start; None if the command had already ended."""
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen([EXE, *argv], cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        lines: list[tuple[float, str]] = []
        reader = threading.Thread(target=lambda: lines.extend((time.monotonic(), x) for x in proc.stderr))
        reader.start()
        time.sleep(delay)
        if proc.poll() is not None:
            proc.wait()
            reader.join()
            return None
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=120)
        ended = time.monotonic()
        reader.join()
        proc.stdout.read()
        return {
            "delay_s": delay,
            "message_s": (lines[0][0] - sent) if lines else float("nan"),
            "exit_s": ended - sent,
            "exit_code": proc.returncode,
            "stderr": "".join(x for _, x in lines).strip(),
            "files_left": len(os.listdir(tmp)),
        }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    ap.add_argument("--smoke", action="store_true", help="two moments per command")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows, summary = [], []
    for name, (cmd, delays) in COMMANDS.items():
        runs = []
        for d in delays[:2] if args.smoke else delays:
            r = one_run(cmd, d)
            if r is not None:
                runs.append(r)
                rows.append([name, r["delay_s"], r["message_s"], r["exit_s"], r["exit_code"], r["files_left"]])
                print(f"{name}: SIGINT at {d:.1f} s -> {r}", flush=True)
        if runs:
            ok = sum(
                r["exit_code"] == 130 and r["stderr"] == "poppy-ctrl: interrupted" and not r["files_left"] for r in runs
            )
            summary.append(
                (
                    name,
                    len(runs),
                    ok,
                    statistics.median(r["message_s"] for r in runs),
                    max(r["message_s"] for r in runs),
                    statistics.median(r["exit_s"] for r in runs),
                    max(r["exit_s"] for r in runs),
                )
            )
    write_csv(
        args.out / "ctrl_c_latency.csv",
        ["command", "sigint_at_s", "to_message_s", "to_exit_s", "exit_code", "files_left"],
        rows,
    )
    env = ", ".join(f"{k} {v}" for k, v in environment(["casadi", "placo"]))
    lines = [
        "# Ctrl-C latency",
        "",
        f"Command: `.venv/bin/python experiments/ctrl_c_latency.py --out {args.out}"
        + (" --smoke`." if args.smoke else "`."),
        f"Environment: {env}. The machine is shared: other jobs were running.",
        "",
        "| command | runs | exit 130, one line, nothing left | to message: median / max [ms] | "
        "to exit: median / max [ms] |",
        "|---|---|---|---|---|",
    ]
    for name, n, ok, mm, mx, em, ex in summary:
        lines.append(
            f"| {name} | {n} | {ok}/{n} | {1000 * mm:.0f} / {1000 * mx:.0f} | {1000 * em:.0f} / {1000 * ex:.0f} |"
        )
    with atomic_write(args.out / "ctrl_c_latency.md") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out / 'ctrl_c_latency.csv'} and {args.out / 'ctrl_c_latency.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
