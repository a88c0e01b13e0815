"""experiments/swing_example.py: the scripted swing files a Poppy owner replays, checked from the files."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np

from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.params import real_range_deg

LEGS = [f"{s}_{j}" for s in "lr" for j in ("hip_x", "hip_z", "hip_y", "knee_y", "ankle_y")]
SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "swing_example.py"


def _main():
    spec = importlib.util.spec_from_file_location("swing_example", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_writes_csv_and_pypot_moves_inside_the_limits(tmp_path):
    assert _main()(["--out", str(tmp_path)]) == 0
    robot = RobotModel.default()
    legs = {s: robot.chain("pelvis", f"{p}sole") for s, p in (("left", "l_"), ("right", "r_"))}
    limits, speed_limits = {}, {}
    for c in legs.values():
        for j, lo, hi, v in zip(c.joint_names, c.lower, c.upper, c.velocity_limit):
            # the model's limits and the real robot's range (the configuration's, in pypot user degrees)
            limits[j] = (max(math.degrees(lo), real_range_deg(j)[0]), min(math.degrees(hi), real_range_deg(j)[1]))
            speed_limits[j] = math.degrees(v)
    for side, prefix in (("left", "l_"), ("right", "r_")):
        chain = robot.chain("pelvis", f"{prefix}sole")
        lo, hi = np.degrees(chain.lower) - 1e-7, np.degrees(chain.upper) + 1e-7
        with (tmp_path / f"swing_{side}.csv").open(newline="") as f:
            rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
        q = np.array([[float(r[n]) for n in chain.joint_names] for r in rows])
        assert np.all((q >= lo) & (q <= hi)), f"{side}: every CSV sample inside the limits (deg)"
        t = np.array([float(r["t"]) for r in rows])
        np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9, err_msg="100 Hz")
        for name in (f"swing_{side}_move", f"swing_{side}_from_stand_move"):
            move = json.loads((tmp_path / f"{name}.json").read_text())
            assert move["framerate"] == 50
            keys = sorted(move["positions"], key=float)
            assert np.allclose(np.diff([float(k) for k in keys]), 0.02), "uniform 50 Hz keys"
            for k in keys:
                frame = move["positions"][k]
                assert sorted(frame) == sorted(LEGS), "every frame commands both legs"
                for j in LEGS:
                    pos, speed = frame[j]
                    lo, hi = limits[j]
                    assert lo - 1e-6 <= pos <= hi + 1e-6 and math.isfinite(speed), f"{name} {j} at {k} s"
                    assert abs(speed) <= speed_limits[j] + 1e-6, "within the motor's speed"
            first, last = move["positions"][keys[0]], move["positions"][keys[-1]]
            start = json.loads((tmp_path / f"{name}.start.json").read_text())
            assert start["start_pose_deg"] == {j: v[0] for j, v in first.items()}, "start file = first frame"
            for n in chain.joint_names:
                assert abs(first[n][1]) < 1e-6 and abs(last[n][1]) < 1e-6, f"{n}: the move starts and ends at rest"
    assert (tmp_path / "swing_example.png").stat().st_size > 0
    assert "| left | yes |" in (tmp_path / "swing_example.md").read_text()
