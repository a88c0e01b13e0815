"""Open-loop replay of a walk from the project's generator: the report says what the simulated data shows.

The fall is re-derived from the simulated CSV and the walk CSV (tests/sim_truth.py), not from the replay's
internals: the pelvis height against the planned one and the pelvis tilt against the planned orientation.
"""

from __future__ import annotations

import pytest
from sim_truth import assert_report_truthful

from poppy_ctrl.cli import main
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.footsteps import Timing, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec
from poppy_ctrl.walking.trajectory import WalkTrajectory


@pytest.fixture(scope="module")
def walk_csv(tmp_path_factory):
    gen = WalkGenerator("paper")
    left, right, steps = walk_command(2, 0.04, 2 * P.GEOMETRIES["paper"].sole_lateral)
    timing = Timing(single=0.6, double=0.3, start=0.6, end=0.6)
    g = gen.generate(WalkSpec(left, right, tuple(steps), timing, clearance=0.02, model="paper"))
    names = tuple(gen.robot.model.names[2:])
    walk = WalkTrajectory(t=g.t, phase=tuple(g.phase), q=g.q, joint_names=names, zmp_plan=g.zmp_plan)
    path = tmp_path_factory.mktemp("walk") / "walk.csv"
    walk.to_csv(path, gen.robot)
    return path


@pytest.mark.parametrize("p_gain", ["32", "128"])
def test_generated_walk_replay_report_is_truthful(capsys, tmp_path, walk_csv, p_gain):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    code = main(["simulate", str(walk_csv), "--out", str(out), "--report", str(rep), "--p-gain", p_gain])
    _, err = capsys.readouterr()
    assert code == 0, err
    assert_report_truthful(out, walk_csv, rep)
