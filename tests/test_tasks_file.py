"""Scenario files (tasks/*.toml): the shipped paper file, and clear typed errors on bad files."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik import SOLVERS, make_solver
from poppy_ctrl.kinematics.frames import paper_to_pelvis
from poppy_ctrl.scenarios.ik_targets import load_task_file, parse_task
from poppy_ctrl.scenarios.kinds import TaskFileError, file_kind, load_any

TASKS = Path(__file__).resolve().parents[1] / "tasks"
PAPER = TASKS / "paper_targets.toml"


def test_every_shipped_task_file_loads_and_builds_its_solvers(robot):
    files = sorted(TASKS.glob("*.toml"))
    assert PAPER in files
    for path in files:
        if file_kind(path) != "ik_targets":
            continue
        task = load_task_file(path)
        chain = robot.chain(task.base, task.tip)
        for run in task.runs:
            make_solver(run.solver, chain, tol=task.stop.tol_m, max_iter=task.stop.max_iter, **run.options)
        for start in task.starts:
            assert chain.within_limits(start.q(chain.joint_names)), f"{path.name}: start {start.name} in limits"


def test_paper_file_content():
    task = load_task_file(PAPER)
    assert (task.base, task.tip, task.side) == ("pelvis", "l_ankle", "left")
    assert task.stop.max_iter == 10_000 and task.stop.tol_m == pytest.approx(0.01), "the paper's stop rule"
    assert [t.position for t in task.targets] == [(17.0, -14.0, -27.0), (13.0, -11.0, -25.0)], "illegible one left out"
    for t in task.targets:
        np.testing.assert_allclose(t.position_m, paper_to_pelvis(t.position), err_msg="paper cm -> pelvis m")
    t1, t2 = task.targets
    assert t1.paper["ccd"].iterations == 3 and t1.paper["jacobian"].iterations is None
    assert t2.paper["jacobian"].iterations == 560 and "no joint setting" in str(t2.paper["ccd"])
    assert np.all(task.start("zero").q(["a", "b"]) == 0.0), "joints left out of q_deg are 0"
    assert {r.solver for r in task.runs} <= set(SOLVERS)


@pytest.fixture
def doc() -> dict:
    return tomllib.loads(PAPER.read_text())


def _mutations():
    def m(fn, key):
        return fn, key

    def set_(path, value):
        def fn(d):
            cur = d
            for p in path[:-1]:
                cur = cur[p]
            cur[path[-1]] = value

        return fn

    def delete(key):
        return lambda d: d.pop(key)

    return [
        m(delete("schema"), "schema"),
        m(set_(["schema"], 2), "schema"),
        m(set_(["schema"], True), "schema"),
        m(set_(["colour"], "red"), "colour"),
        m(delete("stop"), "stop"),
        m(set_(["stop", "tol"], -1.0), "stop.tol"),
        m(set_(["stop", "tol"], "1cm"), "stop.tol"),
        m(set_(["stop", "max_iter"], 2.5), "stop.max_iter"),
        m(set_(["frame", "unit"], "mm"), "frame.unit"),
        m(set_(["frame", "positions"], "world"), "frame.positions"),
        m(set_(["chain", "base"], "l_hip"), "frame.positions"),
        m(set_(["chain", "side"], "middle"), "chain.side"),
        m(set_(["targets", 0, "position"], [1.0, 2.0]), "targets[0].position"),
        m(set_(["targets", 0, "position"], [1.0, 2.0, float("nan")]), "targets[0].position"),
        m(set_(["targets", 0, "speed"], 1.0), "targets[0]"),
        m(set_(["targets", 1, "name"], "T1"), "duplicate"),
        m(set_(["targets", 0, "paper"], {"ccd": 2.5}), "targets[0].paper.ccd"),
        m(set_(["targets"], []), "targets"),
        m(set_(["runs", 0, "solver"], "magic"), "runs[0].solver"),
        m(set_(["runs", 0, "options"], {"tol": 0.1}), "runs[0].options.tol"),
        m(set_(["sweeps", 0, "run"], "nope"), "sweeps[0].run"),
        m(set_(["sweeps", 0, "values"], []), "sweeps[0].values"),
        m(set_(["sweeps", 0, "targets"], ["T9"]), "sweeps[0].targets"),
        m(set_(["starts", 0, "q_deg"], {"l_knee_y": "bent"}), "starts[0].q_deg.l_knee_y"),
    ]


@pytest.mark.parametrize(("mutate", "key"), _mutations())
def test_bad_documents_name_the_key(doc, mutate, key):
    bad = copy.deepcopy(doc)
    mutate(bad)
    with pytest.raises(TaskFileError) as e:
        parse_task(bad, "bad.toml")
    assert isinstance(e.value, InvalidInput), "task-file errors are the project's typed input errors"
    assert "bad.toml" in str(e.value) and key in str(e.value), f"message must name file and {key!r}: {e.value}"


def test_bad_files(tmp_path):
    with pytest.raises(TaskFileError, match="does not exist"):
        load_task_file(tmp_path / "none.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("schema = 1\nname = [unclosed\n")
    with pytest.raises(TaskFileError, match="not valid TOML"):
        load_task_file(broken)


def test_start_with_unknown_joint(doc):
    bad = copy.deepcopy(doc)
    bad["starts"][0]["q_deg"] = {"l_elbow": 10.0}
    task = parse_task(bad, "x.toml")
    with pytest.raises(TaskFileError, match="l_elbow"):
        task.start("zero").q(["l_hip_x", "l_knee_y"])
    with pytest.raises(TaskFileError, match="T9"):
        task.target("T9")


def test_every_task_file_has_a_kind_and_loads_with_its_loader():
    files = sorted(TASKS.glob("*.toml"))
    assert len(files) >= 2
    for path in files:
        assert load_any(path) is not None, f"{path.name} loads with its kind's loader"


def test_a_file_of_another_kind_is_refused_by_name(tmp_path):
    with pytest.raises(TaskFileError, match="swing_grid"):
        load_task_file(TASKS / "swing_grid.toml")
    bad = tmp_path / "x.toml"
    bad.write_text('kind = "dance"\nschema = 1\n')
    with pytest.raises(TaskFileError, match="'dance' is not one of"):
        file_kind(bad)
