"""One sweep point in-process: a walkable point's row, an infeasible point as a row with its reason, an error
as a row, and the per-process caches (the model and the generator built once, reused by later points)."""

from __future__ import annotations

import dataclasses
import textwrap

import pytest

pytest.importorskip("mujoco")

from sweep_fixtures import WALK

from poppy_ctrl.scenarios.sweep import load_sweep
from poppy_ctrl.sweep import task as T
from poppy_ctrl.sweep.results import columns

SWEEP = """
kind = "sweep"
schema = 1
name = "task_test"
base = "walk.toml"
[[parameter]]
name = "walk.steps"
values = [2, 1]
[simulate]
loop = "closed"
p_gain = 128
hold = 0.2
[pushes]
directions = ["outward"]
force = [5.0, 200.0]
support = 1
"""


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("task")
    (d / "walk.toml").write_text(textwrap.dedent(WALK))
    (d / "sweep.toml").write_text(textwrap.dedent(SWEEP))
    return load_sweep(d / "sweep.toml")


def task(sweep, i: int) -> T.PointTask:
    return T.PointTask(i, sweep.point_seed(i), sweep.point(i), sweep.base, sweep.base_path, sweep.simulate,
                       sweep.pushes)  # fmt: skip


def test_a_walkable_point_and_the_caches(sweep):
    T.cached_sim_model.cache_clear()
    row = T.run_point(task(sweep, 0))
    assert row["status"] == "ok", row["reason"]
    assert row["generated"] is True and row["failed_checks"] == ""
    assert row["fell"] is False and row["fall_time_s"] is None
    assert row["push_outward_n"] == 5.0 == row["min_push_n"]  # survived 5 N, fell at 200 N
    assert row["sims"] == 3 and row["simulation_s"] > 0 and row["generation_s"] > 0
    assert 0 < row["peak_torque_ratio"] <= 0.7 and row["steady_speed_m_s"] > 0
    assert set(columns(sweep.names, ("outward",))) >= set(row)  # every key is a column
    assert T.cached_sim_model.cache_info().misses == 1
    again = T.run_point(task(sweep, 0))
    assert T.cached_sim_model.cache_info().hits >= 1  # the second point reused the model
    assert {k: v for k, v in again.items() if not k.endswith("_s")} == {
        k: v for k, v in row.items() if not k.endswith("_s")
    }


def test_imu_true_gives_every_replay_the_pelvis_imu(sweep, monkeypatch):
    import poppy_ctrl.sim.replay as R
    from poppy_ctrl.sim.sensors import ImuSpec

    real, seen = R.replay, []

    def spy(*args, **kwargs):
        seen.append(kwargs.get("imu"))
        return real(*args, **kwargs)

    monkeypatch.setattr(R, "replay", spy)
    t = task(sweep, 0)
    row = T.run_point(dataclasses.replace(t, simulate={**t.simulate, "imu": True}))
    assert row["status"] == "ok", row["reason"]
    assert len(seen) == row["sims"] == 3 and all(isinstance(s, ImuSpec) for s in seen)
    seen.clear()
    T.run_point(task(sweep, 0))  # the file's default: encoders only
    assert seen and all(s is None for s in seen)


def test_an_infeasible_point_is_a_row_with_its_reason(sweep):
    row = T.run_point(task(sweep, 1))  # one step: no second single support to push in
    assert row["status"] == "infeasible"
    assert "pushes.support = 1" in row["reason"] and "1 single supports" in row["reason"]
    assert row["walk.steps"] == 1.0 and row["point"] == 1


def test_an_unexpected_error_is_a_row(sweep, monkeypatch):
    def broken(*args):
        raise RuntimeError("boom")

    monkeypatch.setattr(T, "cached_generator", broken)
    row = T.run_point(task(sweep, 0))
    assert row["status"] == "error" and row["reason"] == "RuntimeError: boom"


def test_a_velocity_command_point(tmp_path):
    (tmp_path / "sweep.toml").write_text(
        textwrap.dedent("""
        kind = "sweep"
        schema = 1
        name = "command"
        [command]
        model = "real"
        duration = 2.0
        [[parameter]]
        name = "command.vx"
        values = [0.05]
        [simulate]
        loop = "closed"
        p_gain = 128
        hold = 0.2
        """)
    )
    s = load_sweep(tmp_path / "sweep.toml")
    row = T.run_point(T.PointTask(0, s.point_seed(0), s.point(0), s.base, s.base_path, s.simulate, s.pushes,
                                  s.command))  # fmt: skip
    assert row["status"] == "ok", row["reason"]
    assert row["generated"] is True and row["sims"] == 1 and isinstance(row["fell"], bool)
    assert row["distance_m"] > 0.05 and row["plan_speed_m_s"] > 0.01  # the engine walked forward
