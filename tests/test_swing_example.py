"""experiments/swing_example.py: the scripted swing files a Poppy owner replays, checked from the files."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
from pathlib import Path

import numpy as np

from poppy_ctrl.kinematics.robot import RobotModel

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "swing_example.py"


def _main():
    spec = importlib.util.spec_from_file_location("swing_example", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_writes_csv_and_pypot_moves_inside_the_limits(tmp_path):
    assert _main()(["--out", str(tmp_path)]) == 0
    robot = RobotModel.default()
    for side, prefix in (("left", "l_"), ("right", "r_")):
        chain = robot.chain("pelvis", f"{prefix}sole")
        lo, hi = np.degrees(chain.lower) - 1e-7, np.degrees(chain.upper) + 1e-7
        with (tmp_path / f"swing_{side}.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        q = np.array([[float(r[n]) for n in chain.joint_names] for r in rows])
        assert np.all((q >= lo) & (q <= hi)), f"{side}: every CSV sample inside the limits (deg)"
        t = np.array([float(r["t"]) for r in rows])
        np.testing.assert_allclose(np.diff(t), 0.01, atol=1e-9, err_msg="100 Hz")
        move = json.loads((tmp_path / f"swing_{side}_move.json").read_text())
        assert move["framerate"] == 50
        keys = sorted(move["positions"], key=float)
        assert np.allclose(np.diff([float(k) for k in keys]), 0.02), "uniform 50 Hz keys"
        for k in keys:
            frame = move["positions"][k]
            assert sorted(frame) == sorted(chain.joint_names)
            for i, name in enumerate(chain.joint_names):
                pos, speed = frame[name]
                assert lo[i] <= pos <= hi[i] and math.isfinite(speed)
                assert abs(speed) <= math.degrees(chain.velocity_limit[i]) + 1e-6, "within the motor's speed"
        first, last = move["positions"][keys[0]], move["positions"][keys[-1]]
        for n in chain.joint_names:
            assert abs(first[n][1]) < 1e-6 and abs(last[n][1]) < 1e-6, f"{n}: the swing starts and ends at rest"
    assert (tmp_path / "swing_example.png").stat().st_size > 0
    assert "| left | yes |" in (tmp_path / "swing_example.md").read_text()
