"""The CLI's start-up is light: ``--help`` and argument errors import no numerical library.

``poppy-ctrl`` builds its parser from every sub-command module (poppy_ctrl/cli/__init__.py), so each of them
imports only light modules at its top and the numerical ones inside ``run()``. The checks run in a fresh
interpreter (this one has numpy loaded already): once through the real entry point with ``-X importtime``,
once for every command's ``--help`` and a few argument errors, in-process in that interpreter.
"""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from poppy_ctrl.cli import COMMANDS

EXE = str(Path(sys.executable).with_name("poppy-ctrl"))
# The numerical and vendor libraries that --help must not import (top-level package names).
HEAVY = (
    "numpy",
    "scipy",
    "pinocchio",
    "casadi",
    "placo",
    "mujoco",
    "meshcat",
    "proxsuite",
    "qpsolvers",
    "matplotlib",
    "daqp",
    "pink",
    "ikpy",
    "pypot",
)

DRIVER = r"""
import contextlib, io, json, sys
from poppy_ctrl.cli import main

heavy = set(json.loads(sys.argv[1]))
report = []
for argv in json.loads(sys.argv[2]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    loaded = sorted({m.split(".")[0] for m in sys.modules} & heavy)
    report.append({"argv": argv, "code": code, "heavy": loaded, "stderr": err.getvalue()})
print(json.dumps(report))
"""

# Argument errors argparse finds (exit 2) for each command, and --help of each.
ARG_ERRORS = [
    ["fk"],  # --q or --in required
    ["fk", "--q", "0,0,0,0,0", "--units", "grad"],
    ["ik", "--targets", "t.csv"],  # --out missing
    ["ik", "--targets", "t.csv", "--out", "o.csv", "--solver", "nope"],
    ["swing", "--out", "s.csv", "--side", "up"],
    ["swing", "--out", "s.csv", "--duration", "abc"],
    ["walk", "w.toml", "--out", "w.csv", "--stepper", "nope"],
    ["view"],
    ["view", "t.csv", "--port", "abc"],
    ["simulate", "w.csv", "--out", "s.csv", "--loop", "half"],
    ["demo", "--steps", "3"],
    ["nosuchcommand"],
    [],
]
HELP = [["--help"], ["--version"], *[[c, "--help"] for c in COMMANDS]]


def _drive(cases: list[list[str]], cwd: Path) -> list[dict]:
    p = subprocess.run(
        [sys.executable, "-c", DRIVER, json.dumps(HEAVY), json.dumps(cases)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    return json.loads(p.stdout)


def test_help_of_the_entry_point_imports_no_numerical_library(tmp_path):
    """The real program (the console script), as a user runs it: what ``-X importtime`` lists."""
    p = subprocess.run(
        [sys.executable, "-X", "importtime", EXE, "--help"], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert p.returncode == 0 and "usage: poppy-ctrl" in p.stdout, p.stderr[-2000:]
    imported = {line.rsplit("|", 1)[-1].strip() for line in p.stderr.splitlines() if line.startswith("import time:")}
    assert "poppy_ctrl.cli" in imported, "the premise: -X importtime lists the modules"
    assert sorted({m.split(".")[0] for m in imported} & set(HEAVY)) == []


def test_help_and_argument_errors_of_every_command_import_no_numerical_library(tmp_path):
    report = _drive(HELP + ARG_ERRORS, tmp_path)
    for r in report:
        assert r["heavy"] == [], f"poppy-ctrl {' '.join(r['argv'])} imported {r['heavy']}"
    for r in report[len(HELP) :]:
        assert r["code"] == 2 and r["stderr"].count("\n") == 1, r  # each case is an argument error indeed
    assert all(r["code"] == 0 for r in report[: len(HELP)]), report[: len(HELP)]


def test_the_check_sees_a_numerical_import(tmp_path):
    """The probe: a command that runs (fk computes with Pinocchio) is reported as importing numpy."""
    (report,) = _drive([["fk", "--q", "0,0,-0.3,0.6,-0.3"]], tmp_path)
    assert report["code"] == 0 and "numpy" in report["heavy"] and "pinocchio" in report["heavy"], report


# Values the light command modules restate from the heavy module that owns them:
# (light module, name, owner module, expression on the owner giving the same value).
RESTATED = [
    ("poppy_ctrl.cli.common", "DEFAULT_BASE", "poppy_ctrl.kinematics.robot", "DEFAULT_BASE"),
    ("poppy_ctrl.cli.common", "DEFAULT_TIP", "poppy_ctrl.kinematics.robot", "DEFAULT_TIP"),
    ("poppy_ctrl.cli.common", "UNITS", "poppy_ctrl.trajopt.trajectory", "UNITS"),
    ("poppy_ctrl.cli.swing", "LEAD_IN_POSES", "poppy_ctrl.trajopt.pypot_move", "LEAD_IN_POSES"),
    ("poppy_ctrl.cli.swing", "DEFAULT_TILT_TOL", "poppy_ctrl.trajopt.request", "DEFAULT_TILT_TOL"),
    ("poppy_ctrl.cli.swing", "SOLVERS", "poppy_ctrl.trajopt.transcription", "SOLVERS"),
    ("poppy_ctrl.cli.swing", "DEFAULT_SOLVER", "poppy_ctrl.trajopt.swing", "SwingOptions.solver"),
    ("poppy_ctrl.cli.view", "DISPLAY_RATE", "poppy_ctrl.viewer.scene", "DISPLAY_RATE"),
    ("poppy_ctrl.cli.view", "MODELS", "poppy_ctrl.viewer.trajectory", "MODELS"),
    ("poppy_ctrl.cli.view", "UNITS", "poppy_ctrl.viewer.trajectory", "UNITS"),
    ("poppy_ctrl.cli.simulate", "MODELS", "poppy_ctrl.sim.model", "MODELS"),
    ("poppy_ctrl.cli.simulate", "DCM_GAIN_MAX", "poppy_ctrl.walking.stabilizer", "DCM_GAIN_MAX"),
    ("poppy_ctrl.cli.simulate", "STEP_LATERAL_MAX", "poppy_ctrl.walking.stabilizer", "STEP_LATERAL_MAX"),
]


@pytest.mark.parametrize(("light", "name", "owner", "expr"), RESTATED, ids=[f"{r[0]}.{r[1]}" for r in RESTATED])
def test_a_restated_value_equals_its_owner(light, name, owner, expr):
    ours = getattr(importlib.import_module(light), name)
    theirs = importlib.import_module(owner)
    for part in expr.split("."):
        theirs = getattr(theirs, part)
    assert ours == theirs, f"{light}.{name} = {ours!r} but {owner}.{expr} = {theirs!r}"


@pytest.mark.parametrize("user_gl", [None, "egl"])
def test_the_simulator_never_imports_glfw_unless_the_user_chose_a_gl_backend(user_gl):
    """``poppy_ctrl.sim`` sets MUJOCO_GL=disable before any of its modules imports mujoco (the replay imports it
    before the model does): no glfw, whose version-check subprocess printed a traceback on Ctrl-C. A backend
    the user set is kept."""
    pytest.importorskip("mujoco")
    import os

    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if user_gl is not None:
        env["MUJOCO_GL"] = user_gl
    code = "import os, sys, poppy_ctrl.sim.replay; print(os.environ['MUJOCO_GL'], 'glfw' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == [user_gl or "disable", "False"]
