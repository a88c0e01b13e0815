"""The walk engine (velocity commands replanned online): a walk whose command changes every second passes every
independent check on both models, and its soles touch down where the engine said they would; the command's
limits; ``poppy-ctrl walk --command``."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.checked import check_generated
from poppy_ctrl.walking.engine import STEP_LENGTH, WalkEngine, parse_commands, run_commands

ROOT = Path(__file__).resolve().parents[1]
POPPY = str(Path(sys.executable).with_name("poppy-ctrl"))
# Forward, an arc, stop, a turn on the spot to the right, backward: a new command every second.
CHANGING = "0:0.05,0,0;1:0.05,0,10;2:0,0,0;3:0,0,-10;4:-0.04,0,0"
TOUCHDOWN_TOL = 0.2e-3  # [m] a sole lands this close to the footstep the engine planned for it
TOUCHDOWN_YAW_TOL = math.radians(0.05)  # [rad]
SAME_TOL = 1e-9  # [rad, m] the two planners' configurations
REST_TOL = 1e-4  # [m/s] the CoM plan's speed over the last tick (at rest in double support)


@pytest.mark.parametrize("model", P.MODELS)
def test_a_walk_whose_command_changes_every_second_passes_every_check(model):
    engine = WalkEngine(model=model)
    ticks = run_commands(engine, parse_commands(CHANGING), 6.0)
    walk = engine.walk(ticks)
    report = check_generated(walk).report
    assert report.passed, [c.message() for c in report.failed]
    assert engine.at_rest and ticks[-1].phase == "double"
    assert np.abs(walk.com_plan[-1, :2] - walk.com_plan[-2, :2]).max() <= REST_TOL * engine.dt, "the CoM at rest"
    # It turned both ways and walked back: the arc's left turn, then the turn on the spot to the right.
    turns = np.diff([s.pose.yaw for _, s in engine.touchdowns])
    assert turns.max() > math.radians(5) and turns.min() < -math.radians(5), np.degrees(turns)
    xs = [s.pose.x for _, s in engine.touchdowns]
    assert np.diff(xs).min() < -0.01, "a backward step"
    # Every sole touched down where the engine said it would, when it said it would.
    robot = engine.robot
    t = np.array([tk.t for tk in ticks])
    for t_down, step in engine.touchdowns:
        k = int(np.argmin(np.abs(t - t_down)))
        assert abs(t[k] - t_down) < 1e-9, "a touchdown on a tick"
        M = robot.frame_placement(ticks[k].q, f"{step.side[0]}_sole")
        assert math.hypot(M.translation[0] - step.pose.x, M.translation[1] - step.pose.y) < TOUCHDOWN_TOL
        assert abs(M.translation[2]) < TOUCHDOWN_TOL
        assert abs(math.remainder(math.atan2(M.rotation[1, 0], M.rotation[0, 0]) - step.pose.yaw, 2 * math.pi)) < (
            TOUCHDOWN_YAW_TOL
        )


def test_the_command_is_limited_per_step_and_in_acceleration():
    engine = WalkEngine(model="real")
    ticks = run_commands(engine, parse_commands("0:0.5,0,0"), 5.0)  # far beyond 8 cm per step
    assert ticks
    xs = [s.pose.x for _, s in engine.touchdowns]
    steps = np.diff([0.0, *xs])
    period = engine.timing.single + engine.timing.double
    assert steps.max() <= STEP_LENGTH + 1e-12, "8 cm per step at most"
    walked = np.abs(np.diff(steps[: len(steps) // 2]))  # the ramp up: one foot's step after the other
    assert walked.max() <= 2 * engine.max_accel[0] * period * period + 1e-9, "the acceleration limit"


def test_bad_commands_are_typed_errors():
    engine = WalkEngine(model="paper")
    for bad in (math.nan, math.inf, "1", True):
        with pytest.raises(InvalidInput, match="vx"):
            engine.set_command(bad, 0.0, 0.0)
    for text, needle in (("", "empty"), ("0:1,2", "three"), ("1:0,0,0;0:0,0,0", "increase"), ("a:0,0,0", "T:VX")):
        with pytest.raises(InvalidInput, match=needle):
            parse_commands(text)
    with pytest.raises(InvalidInput, match="model"):
        WalkEngine(model="sim")
    with pytest.raises(InvalidInput, match="horizon"):
        WalkEngine(horizon=0)


def test_walk_command_on_the_command_line(tmp_path):
    out, report = tmp_path / "w.csv", tmp_path / "r.json"
    argv = [POPPY, "walk", "--command", "0:0.05,0,0;2:0,0,10;3:0,0,0", "--duration", "3", "--out", str(out)]
    r = subprocess.run([*argv, "--report", str(report), "--model", "real"], capture_output=True, text=True,
                       timeout=600, cwd=ROOT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    data = json.loads(report.read_text())
    assert data["passed"] and data["model"] == "real" and data["turn_deg"] > 0
    assert {"median", "p99", "max"} <= set(data["engine_tick_ms"]) and "engine per tick: median" in r.stdout
    assert out.exists()
    bad = subprocess.run([POPPY, "walk", "--command", "0:0.05,0,0", "--out", str(tmp_path / "x.csv")],
                         capture_output=True, text=True, timeout=600, cwd=ROOT)  # fmt: skip
    assert bad.returncode == 2 and "--duration" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.csv").exists()


def test_the_planner_process_walks_the_same_walk_as_the_inline_planner():
    """The planner process (``planner="process"``, for a live loop) plans the same windows from the same
    states and commands as the inline planner: the same ticks to rounding."""
    walks = {}
    for planner in ("inline", "process"):
        with WalkEngine(model="real", planner=planner) as engine:
            ticks = run_commands(engine, parse_commands("0:0.05,0,0;1.5:0.03,0,10"), 3.0)
            walks[planner] = (np.array([tk.q for tk in ticks]), [s for _, s in engine.touchdowns])
    assert walks["inline"][1] == walks["process"][1]
    assert np.abs(walks["inline"][0] - walks["process"][0]).max() <= SAME_TOL
