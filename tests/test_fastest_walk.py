"""The fastest robust walk (poppy_ctrl.sweep.fastest): the shipped tasks/walk_fast_real.toml passes the gate and
stays up in closed loop; target_a is robustness.verdict; the search's order and stop; refusals.

The full target-A proof of the shipped walk (both servo models, every push, both sensings) is the benchmark's:
``experiments/closed_loop_benchmark.py --out DIR --fastest`` (docs/physics.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sweep import fastest as fw

ROOT = Path(__file__).resolve().parents[1]
FAST = ROOT / "tasks" / "walk_fast_real.toml"
BASE = ROOT / "tasks" / fw.BASE
SPEED_MIN = 0.08  # [m/s] the aim: the shipped walk's simulated steady speed (m1) at least this
SPEED_TOL = 1e-9  # [m/s] a gait's planned speed, recomputed
HEAT_LIMIT = 0.3  # a knee heat limit handed to the search


def test_shipped_fast_walk_is_the_gait_in_its_file_and_passes_the_gate():
    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.sweep.task import cached_generator
    from poppy_ctrl.walking.checked import checked_walk

    gait = fw.gait_of(FAST)
    assert abs(gait.speed - gait.length / (gait.single + gait.double)) < SPEED_TOL
    assert gait.speed >= SPEED_MIN, "planned faster than the aim"
    shipped = checked_walk(load_walk_scenario(FAST).spec, generator=cached_generator("real", "qp"))
    assert shipped.report.passed, [c.message() for c in shipped.report.failed]
    # The search's walk of that gait (the forward walk's file with the gait in place) is the shipped walk.
    _, searched = fw.gait_walk(BASE, gait)
    assert searched.report.passed
    assert np.array_equal(searched.trajectory.q, shipped.trajectory.q)


@pytest.mark.slow
def test_shipped_fast_walk_stays_up_closed_loop_m1_and_target_a_is_verdict():
    """Unpushed on the encoders alone under m1 it stays up and walks at >= SPEED_MIN; and target_a with
    every push run agrees with poppy_ctrl.sim.robustness.verdict (two directions, one failing, to keep it short)."""
    pytest.importorskip("mujoco")
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.robustness import verdict
    from poppy_ctrl.sim.walk_csv import planned_walk
    from poppy_ctrl.sweep.task import steady_speed
    from poppy_ctrl.walking.gains import recommended_gains
    from poppy_ctrl.walking.generator import WalkGenerator
    from poppy_ctrl.walking.stabilizer import StabilizerGains

    # A new generator: the walk `poppy-ctrl walk` writes, bit for bit (the cached one's warm starts depend on
    # the walks generated before it in this process, by ~1e-10 rad).
    model, cw = fw.gait_walk(FAST, fw.gait_of(FAST), WalkGenerator("real"))
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    dirs = ("forward", "inward")  # on the encoders alone under m1 the forward push fells it, the inward not
    v, r, runs = fw.target_a(walk, model, "m1", "encoders", stop_early=False, directions=dirs)
    assert r.fall_time is None, f"fell at {r.fall_time} s: {r.fall_cause}"
    assert steady_speed(r.t, r.phase, r.com, r.plan_com) >= SPEED_MIN
    assert runs == 1 + len(dirs) and set(v.pushes) == set(dirs)
    sm = default_model(model, servo_model="m1", gains=recommended_gains(model))
    ref = verdict(sm, walk, closed_loop=StabilizerGains(), model=model, directions=dirs)
    assert (v.up, v.fall_time, v.pushes) == (ref.up, ref.fall_time, ref.pushes)
    assert v.pushes == {"forward": False, "inward": True}, "both outcomes compared"


def _passed(gait, sensing, speed=None):
    from poppy_ctrl.sim.robustness import DIRECTIONS, Verdict

    ok = Verdict(True, None, None, 5.0, dict.fromkeys(DIRECTIONS, True))
    sims = {} if speed is None else dict.fromkeys(fw.SERVOS, speed)
    return fw.Trial(gait, sensing, (), dict.fromkeys(fw.SERVOS, ok), sims, 10)


def test_search_runs_fastest_first_and_stops_once_nothing_slower_can_beat_the_best(monkeypatch):
    """Passing gaits walk at 0.8 of their plan (a fake try_gait); the search ends at the first gait planned
    no faster than the best walk found, and hands that walk's speed to later trials as their floor."""
    grid = fw.gait_grid([0.04, 0.06, 0.08], [0.4, 0.35], [0.1])
    speeds = [g.speed for g in grid]
    assert speeds == sorted(speeds, reverse=True) and len(grid) == 6
    calls = []

    def try_gait(base, gait, sensing, servos=fw.SERVOS, stop_early=True, floor=None, force=None, max_heat=None):
        assert force == fw.SEARCH_PUSH > 5.0, "the search pushes harder than target A's 5 N"
        assert max_heat == HEAT_LIMIT, "the search's heat limit reaches every trial"
        calls.append((gait, floor))
        if gait.length > 0.06:
            return fw.Trial(gait, sensing, ("zmp",))
        return _passed(gait, sensing, 0.8 * gait.speed)

    monkeypatch.setattr(fw, "try_gait", try_gait)
    trials = fw.search(BASE, list(reversed(grid)), "imu", max_heat=HEAT_LIMIT)
    assert [t.gait for t in trials] == [c[0] for c in calls] == grid[: len(calls)]
    first = next(t for t in trials if t.passed)
    assert first.gait == fw.Gait(0.06, 0.35, 0.1), "the fastest gait that passes"
    assert fw.best(trials) is first and grid[len(calls)].speed <= first.speed < trials[-1].gait.speed
    assert [c[1] for c in calls] == [None] * (trials.index(first) + 1) + [first.speed] * (
        len(calls) - 1 - trials.index(first)
    )
    assert fw.faster_than_planned(trials) == []
    assert (
        fw.summary_line("imu", first)
        == "- imu, the fastest walk taking every 6 N push: 6 cm / 0.35 + 0.1 s, 10.7 cm/s "
        "simulated (13.3 planned)"
    )
    assert fw.summary_line("imu", None).endswith(": none")
    assert fw.faster_than_planned([_passed(first.gait, "imu", 1.01 * first.gait.speed)])


def test_a_trial_passes_only_with_both_servo_models_passing():
    from poppy_ctrl.sim.robustness import Verdict

    g = fw.Gait(0.06, 0.35, 0.1)
    good = _passed(g, "encoders", 0.1)
    assert good.passed and good.speed == 0.1
    pushed = Verdict(True, None, None, 5.0, {"forward": True, "backward": False})
    assert not fw.Trial(g, "encoders", (), {"m1": good.verdicts["m1"], "m6": pushed}).passed
    assert not fw.Trial(g, "encoders", (), {"m1": good.verdicts["m1"]}).passed, "m6 not run"
    assert not fw.Trial(g, "encoders", ("torque",), good.verdicts).passed
    assert fw.verdict_text(pushed) == "no: backward"
    assert fw.verdict_text(Verdict(False, 3.25, "tilt", 5.0, {})) == "falls at 3.25 s"
    assert fw.verdict_text(None) == "-"
    assert fw.table_row("x", good).endswith("| 13.3 | 10.0 / 10.0 | - / - | 5 | yes | yes | yes |")
    slow = fw.Trial(g, "encoders", (), {}, {"m1": 0.05}, 1, slower=True, heat={"m1": 0.2})
    assert not slow.passed and slow.speed is None
    assert fw.table_row("x", slow).endswith("| 5.0 / - | 0.20 / - | - | slower, not pushed | - | no |")
    assert len(fw.csv_row("x", slow)) == len(fw.CSV_HEAD)


def test_a_trial_hotter_than_its_limit_does_not_pass():
    g = fw.Gait(0.06, 0.35, 0.1)
    cool = {"m1": HEAT_LIMIT - 0.01, "m6": HEAT_LIMIT}
    good = _passed(g, "encoders", 0.1)
    ok = fw.Trial(g, "encoders", (), good.verdicts, good.sim_speed, heat=cool, max_heat=HEAT_LIMIT)
    assert ok.passed and not ok.hot, "a knee at the limit passes"
    hot = fw.Trial(g, "encoders", (), good.verdicts, good.sim_speed, heat={**cool, "m6": HEAT_LIMIT + 0.01},
                   max_heat=HEAT_LIMIT)  # fmt: skip
    assert hot.hot and not hot.passed
    assert fw.Trial(g, "encoders", (), good.verdicts, good.sim_speed, heat=hot.heat).passed, "no limit, no heat test"
    unpushed = fw.Trial(g, "encoders", (), {"m1": good.verdicts["m1"]}, good.sim_speed, heat=hot.heat,
                        max_heat=HEAT_LIMIT)  # fmt: skip
    assert fw.table_row("x", unpushed).endswith("| 0.29 / 0.31 | 5 | yes | too hot, not pushed | no |")
    assert fw.best([hot]) is None and fw.best([hot, ok]) is ok


def test_a_gait_sets_the_stance_by_one_key_and_it_replaces_the_base_files():
    """The base walk sets its knee (motion.knee_deg); a gait with a CoM height or a knee drops it, the loader
    refusing both together; a gait setting both is refused, and the grid leaves those combinations out."""
    import math

    from poppy_ctrl.scenarios.walk import load_walk_scenario

    assert "knee_deg" in BASE.read_text(), "the base file sets its knee: the case this test is about"
    base_knee = load_walk_scenario(BASE).spec.knee
    with pytest.raises(InvalidInput, match="com_height and knee_deg both set the stance"):
        fw.Gait(0.04, 0.5, 0.3, com_height=0.522, knee_deg=20.0)
    grid = fw.gait_grid([0.04], [0.5], [0.3], com_heights=(None, 0.522), knees=(None, 20.0))
    assert {(g.com_height, g.knee_deg) for g in grid} == {(None, None), (0.522, None), (None, 20.0)}
    assert fw.Gait(0.04, 0.5, 0.3, knee_deg=20.0).label() == "4 cm / 0.5 + 0.3 s, knee 20 deg"
    _, own = fw.gait_walk(BASE, fw.Gait(0.04, 0.5, 0.3))
    _, kneed = fw.gait_walk(BASE, fw.Gait(0.04, 0.5, 0.3, knee_deg=20.0))
    _, lowered = fw.gait_walk(BASE, fw.Gait(0.04, 0.5, 0.3, com_height=0.522))
    assert own.walk.spec.knee == base_knee and kneed.walk.spec.knee == pytest.approx(math.radians(20.0))
    assert lowered.walk.spec.com_height == 0.522
    z = [float(w.walk.com_plan[0, 2]) for w in (own, kneed, lowered)]
    assert z[0] > z[1] > z[2] == pytest.approx(0.522), "straighter knees stand taller"


def test_a_gait_the_walk_loader_refuses_is_a_trial_without_simulation():
    t = fw.try_gait(BASE, fw.Gait(0.09, 0.35, 0.1), "encoders")  # steps are at most 8 cm
    assert (
        not t.passed
        and t.runs == 0
        and t.failed_checks[0].startswith("refused: ")
        and "walk.length" in (t.failed_checks[0])
    )


def test_bad_input_is_refused_by_name(tmp_path):
    with pytest.raises(InvalidInput, match="must be finite and > 0"):
        fw.gait_grid([0.06], [0.0], [0.1])
    with pytest.raises(InvalidInput, match="a gait grid takes numbers"):
        fw.gait_grid([0.06], ["fast"], [0.1])
    with pytest.raises(InvalidInput, match="servo 'm9'"):
        fw.target_a(None, "real", "m9")
    with pytest.raises(InvalidInput, match="sensing 'lidar'"):
        fw.target_a(None, "real", "m1", "lidar")
    with pytest.raises(InvalidInput, match=r"no_such_walk\.toml"):
        fw.gait_of(ROOT / "tasks" / "no_such_walk.toml")
    steps = tmp_path / "steps.toml"
    steps.write_text('kind = "walk"\nschema = 1\nname = "s"\n[[footsteps]]\nside = "left"\nx = 0.02\ny = 0.071\n')
    with pytest.raises(InvalidInput, match=r"steps.toml: a gait needs a \[walk\] command, not \[\[footsteps\]\]"):
        fw.search(steps, fw.default_grid(), "encoders")
    with pytest.raises(InvalidInput, match="push force -1 N"):
        fw.target_a(None, "real", "m1", force=-1)
    with pytest.raises(InvalidInput, match="directions"):
        fw.target_a(None, "real", "m1", directions=("up",))


@pytest.mark.parametrize("stop_early, push_if, expect_pushes, expect_runs", [
    (False, None, {"forward": True, "backward": False, "outward": True, "inward": True}, 5),
    (True, None, {"forward": True, "backward": False}, 3),  # no push after the first that fells it
    (True, lambda r: False, None, 1),  # the unpushed run fails push_if: no push, no verdict
])  # fmt: skip
def test_verdict_runs_stops_at_the_first_fall_and_skips_pushes_on_push_if(
    monkeypatch, stop_early, push_if, expect_pushes, expect_runs
):
    """The mechanism target_a's search uses (robustness.verdict_runs), on a fake replay where only the backward
    push fells the robot."""
    from types import SimpleNamespace

    from poppy_ctrl.sim import robustness as rb

    calls = []

    def fake_replay(sm, walk, pushes=(), **loop):
        calls.append(pushes)
        falls = bool(pushes) and pushes[0].fx < 0  # backward: -x
        return SimpleNamespace(fall_time=1.0 if falls else None)

    monkeypatch.setattr(rb, "replay", fake_replay)
    monkeypatch.setattr(rb, "single_support_middles", lambda walk: [(None, 1.0), (None, 2.0)])
    monkeypatch.setattr(rb, "push_vector", lambda d, phase, force: ({"backward": -force}.get(d, force), 0.0))
    v, r, runs = rb.verdict_runs(None, None, stop_early=stop_early, push_if=push_if)
    assert runs == expect_runs == len(calls) and r.fall_time is None
    assert (None if v is None else v.pushes) == expect_pushes
    if v is not None:
        assert v.up and all(p[0].t == 2.0 - rb.PUSH_DURATION / 2 for p in calls[1:]), "the second single support"
