"""Open-loop replay of a walk from the project's generator: the report says what the simulated data shows.

The fall is re-derived here from the simulated CSV and the walk CSV (not from the replay's internals):
the pelvis height against the planned one and the pelvis tilt against the planned orientation.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.footsteps import Timing, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec
from poppy_ctrl.walking.trajectory import WalkTrajectory

DROP = 0.10  # [m] the documented fall criteria (poppy_ctrl/sim/README.md), restated by this test
TILT = math.radians(30.0)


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


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _z_axis(r) -> np.ndarray:
    x, y, z, w = (float(r[f"base_q{c}"]) for c in "xyzw")
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


@pytest.mark.parametrize("p_gain", ["32", "128"])
def test_generated_walk_replay_report_is_truthful(capsys, tmp_path, walk_csv, p_gain):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    code = main(["simulate", str(walk_csv), "--out", str(out), "--report", str(rep), "--p-gain", p_gain])
    _, err = capsys.readouterr()
    assert code == 0, err
    report, sim, plan = json.loads(rep.read_text()), _rows(out), _rows(walk_csv)
    t_plan = np.array([float(r["t"]) for r in plan])
    breach = None
    for r in sim:
        t = float(r["t"])
        k = min(int(np.searchsorted(t_plan, t + 1e-9, side="right")) - 1, len(plan) - 1)
        low = float(r["base_z"]) < float(plan[k]["base_z"]) - DROP - 1e-3  # 1 mm: plan interpolation
        tilted = math.acos(np.clip(_z_axis(r) @ _z_axis(plan[k]), -1, 1)) > TILT + math.radians(0.5)
        if low or tilted:
            breach = t
            break
    fallen = [float(r["t"]) for r in sim if r["fallen"] == "1"]
    if report["fell"]:
        assert fallen and fallen[0] == pytest.approx(report["fall_time_s"]), "CSV fallen flag vs report"
        assert all(r["fallen"] == "1" for r in sim if float(r["t"]) >= report["fall_time_s"]), "flag must latch"
        if report["fall_cause"] != "body contact":
            assert breach is not None and breach >= report["fall_time_s"] - 1e-9, "fall reported before any breach"
        assert float(sim[-1]["base_z"]) < float(plan[-1]["base_z"]) - DROP, "reported fallen, but still up at the end"
    else:
        assert not fallen and breach is None, f"report says up, but the pelvis breached at {breach} s"
        assert report["max_sole_slip_m"] < 0.01
    assert set(report["saturation_s"]) == set(plan[0]) & set(report["joint_tracking"])
