"""``poppy-ctrl play`` where the user meets it: range checks, the sim back end's run and log (read by the viewer,
overlaid on its plan), the same trajectory as ``simulate`` (open and closed loop), Ctrl-C at any moment -> 130."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.cli import main

pytest.importorskip("mujoco")

REPO = Path(__file__).resolve().parents[1]
ENCODER_TOL = 0.5 * 2 * np.pi / 4096 + 1e-12  # [rad] the sim back end's encoders vs simulate's exact angles
BASE_TOL = 1e-12  # [m] the pelvis of play --robot sim vs simulate (the same physics, step for step)
TIMEOUT = 180  # [s] a subprocess
GAIN = "128"


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("walk")
    path = out / "walk.csv"
    assert main(["walk", str(REPO / "tasks/walk_in_place_paper.toml"), "--out", str(path)]) == 0
    return path


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--p-gain", "0"], "--p-gain 0"),
        (["--p-gain", "255"], "--p-gain 255"),
        (["--i-gain", "-1"], "--i-gain -1"),
        (["--i-gain", "255"], "--i-gain 255"),
        (["--torque-limit", "0"], "--torque-limit"),
        (["--torque-limit", "1.5"], "--torque-limit"),
        (["--torque-limit", "nan"], "--torque-limit"),
        (["--max-temp", "10"], "--max-temp"),
        (["--max-temp", "90"], "--max-temp"),
        (["--max-temp", "inf"], "--max-temp"),
        (["--config", "x.json"], "--config"),
        (["--loop", "closed", "--robot", "dummy"], "--loop closed"),
    ],
)
def test_every_option_is_range_checked(walk, tmp_path, capsys, extra, message):
    log = tmp_path / "run.csv"
    robot = [] if "--robot" in extra else ["--robot", "sim"]
    argv = ["play", str(walk), *robot, "--log", str(log), *extra]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not log.exists()


def test_a_move_is_refused_by_the_closed_loop_and_a_text_file_by_suffix(tmp_path, capsys):
    for name, extra, message in (("m.json", ["--loop", "closed"], "walk CSV"), ("m.txt", [], ".csv")):
        (tmp_path / name).write_text("{}")
        assert main(["play", str(tmp_path / name), "--robot", "sim", *extra]) == 2
        assert message in capsys.readouterr().err


def _rows(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open()))


@pytest.mark.parametrize("loop", ["open", "closed"])
def test_play_sim_is_simulate(walk, tmp_path, loop):
    log, sim = tmp_path / "run.csv", tmp_path / "sim.csv"
    assert main(["play", str(walk), "--robot", "sim", "--p-gain", GAIN, "--loop", loop, "--log", str(log)]) == 0
    assert main(["simulate", str(walk), "--out", str(sim), "--p-gain", GAIN, "--loop", loop]) == 0
    a, b = _rows(log), _rows(sim)
    n = len(b)
    assert len(a) >= n
    for col in ("base_x", "base_y", "base_z"):
        diff = max(abs(float(x[col]) - float(y[col])) for x, y in zip(a, b))
        assert diff <= BASE_TOL, col
    for col in ("l_knee_y", "r_hip_x", "abs_x"):
        diff = max(abs(float(x[col]) - float(y[col])) for x, y in zip(a, b))
        assert diff <= ENCODER_TOL, col


def test_sim_log_is_a_sim_trajectory_overlaid_on_its_plan(walk, tmp_path):
    from poppy_ctrl.viewer import read_trajectory

    log, html = tmp_path / "run.csv", tmp_path / "run.html"
    assert main(["play", str(walk), "--robot", "sim", "--p-gain", GAIN, "--log", str(log)]) == 0
    traj = read_trajectory(log)
    assert traj.kind == "sim" and traj.fall_time is None
    rows = _rows(log)
    assert {"goal_l_knee_y", "temp_l_knee_y", "p_l_knee_y", "voltage", "imu_qw", "deadline_missed", "fallen"} <= set(
        rows[0]
    )
    assert rows[0]["p_l_knee_y"] == GAIN
    assert main(["view", str(log), "--plan", str(walk), "--html", str(html)]) == 0 and html.stat().st_size > 0


def test_a_fall_in_the_simulator_is_a_safety_abort(walk, tmp_path, capsys):
    log = tmp_path / "run.csv"
    assert main(["play", str(walk), "--robot", "sim", "--p-gain", "32", "--log", str(log)]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fell" in err[0] and "gains restored" in err[0]
    rows = _rows(log)
    assert rows[-1]["stage"] == "settle" and rows[-1]["fallen"] == "1"


# The command as its entry point runs it, with a line on stdout once the CLI module is imported (the moments are
# counted from there: before it, the interpreter itself is starting, which no command can guard). The first moment
# is 50 ms after it: a SIGINT in the few bytecodes between the import and the CLI's own try block (cli/__init__.py
# main) is not the player's to catch.
LAUNCH = "import sys; from poppy_ctrl.cli import main; print('ready', flush=True); sys.exit(main())"


def _sigint_run(argv: list[str], delay: float) -> tuple[int, str, str, bool]:
    p = subprocess.Popen(
        [sys.executable, "-c", LAUNCH, *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert p.stdout.readline() == "ready\n"
    time.sleep(delay)
    running = p.poll() is None
    if running:
        os.kill(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=TIMEOUT)
    return p.returncode, out, err, running


def _check_interrupted(code, out, err, running):
    if not running or (code == 0 and "done in" in out):  # it had finished before the signal
        assert code == 0, err
        return
    assert code == 130, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "interrupted" in lines[0] and "Traceback" not in err, err


@pytest.mark.parametrize("delay", [0.05, 0.2, 0.5, 1.0, 1.6, 2.5])
def test_ctrl_c_at_any_moment_of_play_sim_exits_130(walk, tmp_path, delay):
    log = tmp_path / "run.csv"
    code, out, err, running = _sigint_run(["play", str(walk), "--robot", "sim", "--log", str(log)], delay)
    _check_interrupted(code, out, err, running)


@pytest.mark.slow
@pytest.mark.parametrize("delay", [1.0, 4.0, 6.0, 8.0, 10.0])
def test_ctrl_c_at_any_moment_of_play_dummy_exits_130_after_the_safe_sequence(walk, tmp_path, delay):
    log = tmp_path / "run.csv"
    code, out, err, running = _sigint_run(["play", str(walk), "--robot", "dummy", "--log", str(log)], delay)
    _check_interrupted(code, out, err, running)
    if code == 130 and "settled" in err:
        assert _rows(log)[-1]["stage"] == "settle"


def test_play_restates_its_owners_values():
    from poppy_ctrl.cli import play as cli_play
    from poppy_ctrl.robot_io import interface, player

    assert cli_play.REGISTER_MAX == interface.REGISTER_MAX
    assert cli_play.MAX_TEMP_RANGE == player.MAX_TEMP_RANGE
    assert cli_play.DEFAULT_MAX_TEMP == player.DEFAULT_MAX_TEMP_C
