"""Walk and simulate CSVs for the viewer's tests, made with the real CLIs (``poppy-ctrl walk``, ``simulate``).

The walk is ``tasks/walk_in_place_<model>.toml`` cut to one step (the shipped file's text with ``steps = 1``)
so the tests stay fast: a 2.2 s walk, ~2 s to generate, ~1 s to simulate. :func:`walk` and :func:`simulate` run
the command in the test's process (they make inputs, where a subprocess adds only its ~1 s of imports: the same
files, byte for byte); :func:`cli` is the installed program as a subprocess, for the tests of the process.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {"paper": ROOT / "tasks" / "walk_in_place_paper.toml", "real": ROOT / "tasks" / "walk_in_place_real.toml"}
CLI_TIMEOUT = 120  # [s] per CLI subprocess
HOLD = 0.3  # [s] of held last goal after the walk (simulate --hold)


def cli(*args, timeout: float = CLI_TIMEOUT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def _ok(r: subprocess.CompletedProcess) -> None:
    assert r.returncode == 0, r.stderr


def in_process(*args) -> subprocess.CompletedProcess:
    """``poppy-ctrl ARGS`` in this process (``poppy_ctrl.cli.main``), stdout and stderr captured, cwd unchanged."""
    import contextlib
    import io

    from poppy_ctrl.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return subprocess.CompletedProcess(["poppy-ctrl", *argv], code, out.getvalue(), err.getvalue())


def one_step_scenario(folder: Path, model: str = "paper") -> Path:
    text = SCENARIOS[model].read_text()
    assert "steps = 4" in text, "the shipped scenario changed; update this helper"
    path = folder / f"in_place_1_step_{model}.toml"
    path.write_text(text.replace("steps = 4", "steps = 1"))
    return path


def walk(folder: Path, model: str = "paper") -> Path:
    out = folder / f"walk_{model}.csv"
    _ok(in_process("walk", one_step_scenario(folder, model), "--out", out))
    return out


def simulate(walk_csv: Path, out: Path, *extra) -> Path:
    _ok(in_process("simulate", walk_csv, "--out", out, "--hold", HOLD, *extra))
    return out
