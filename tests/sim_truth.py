"""Does a simulation report say what its simulated CSV shows? Re-derived here from the CSVs alone (not from the
replay's internals): the pelvis height against the planned one and the pelvis tilt against the planned
orientation, with the documented fall criteria restated (poppy_ctrl/sim/README.md)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

DROP = 0.10  # [m] the documented fall criteria, restated
TILT = math.radians(30.0)
LATE = 0.1  # [s] the breach (with this test's slack) may come this much after the reported fall, not more
SLIP_TOL = 1e-6  # [m] the report's slip against the one recomputed from the CSV (written with full precision)
STANCE = {"double": "lr", "left": "l", "right": "r"}


def rows(path: str | Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _z_axis(r) -> np.ndarray:
    x, y, z, w = (float(r[f"base_q{c}"]) for c in "xyzw")
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def assert_report_truthful(sim_csv: str | Path, walk_csv: str | Path, report_json: str | Path) -> dict:
    """Assert that the report's fell / fall time agree with the simulated CSV; returns the report."""
    report, sim, plan = json.loads(Path(report_json).read_text()), rows(sim_csv), rows(walk_csv)
    t_plan = np.array([float(r["t"]) for r in plan])
    t_plan = t_plan - t_plan[0]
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
            assert breach <= report["fall_time_s"] + LATE, f"breach at {breach} s, fall reported later"
        assert float(sim[-1]["base_z"]) < float(plan[-1]["base_z"]) - DROP, "reported fallen, but still up at the end"
    else:
        assert not fallen and breach is None, f"report says up, but the pelvis breached at {breach} s"
    # stance-sole slip per support phase (horizontal travel from the phase's first tick), before any fall
    upto = [r for r in sim if r["fallen"] == "0"] or sim[:1]
    slip, start = 0.0, 0
    for k in range(1, len(upto) + 1):
        if k == len(upto) or upto[k]["phase"] != upto[start]["phase"]:
            for side in STANCE[upto[start]["phase"]]:
                xy = np.array([[float(r[f"{side}_sole_x"]), float(r[f"{side}_sole_y"])] for r in upto[start:k]])
                slip = max(slip, float(np.linalg.norm(xy - xy[0], axis=1).max()))
            start = k
    assert report["max_sole_slip_m"] == pytest.approx(slip, abs=SLIP_TOL), "the report's slip vs the CSV's"
    assert set(report["saturation_s"]) == set(plan[0]) & set(report["joint_tracking"])
    return report
