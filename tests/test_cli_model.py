"""``--model paper|real`` end to end through fk, ik and swing (the real robot's geometry and ranges)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from poppy_ctrl.cli import main
from poppy_ctrl.io import read_csv_columns
from poppy_ctrl.kinematics.robot import RobotModel

LEFT = ["l_hip_x", "l_hip_z", "l_hip_y", "l_knee_y", "l_ankle_y"]
POPPY = str(Path(sys.executable).with_name("poppy-ctrl"))  # the installed console script
TOL = 1e-9  # [rad] / [m] this test's own tolerance


def test_fk_real_model_differs_from_paper(capsys):
    assert main(["fk", "--model", "real", "--q", "0,0,0,0,0"]) == 0
    real = capsys.readouterr().out
    assert "y=0.046085" in real and "z=-0.386000" in real, f"real zero-pose ankle (femur tilt, 24 mm drop): {real}"
    assert main(["fk", "--q", "0,0,0,0,0"]) == 0
    assert "y=0.071000" in capsys.readouterr().out, "the paper's ankle is 71 mm lateral"


def test_ik_real_model_solutions_stay_inside_the_real_ranges(tmp_path):
    robot = RobotModel.default(model="real")
    chain = robot.chain("pelvis", "l_ankle")
    rng = np.random.default_rng(7)
    qs = chain.random_q(rng, 20)
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n" + "\n".join(",".join(repr(float(v)) for v in chain.fk(q)) for q in qs) + "\n")
    out = tmp_path / "o.csv"
    assert main(["ik", "--model", "real", "--targets", str(targets), "--out", str(out)]) == 0
    data = read_csv_columns(out, [*LEFT, "converged", "error_m"])
    assert data[:, 5].all(), "every FK-generated target of the real leg converges"
    for row in data:
        assert np.all(row[:5] >= chain.lower - TOL) and np.all(row[:5] <= chain.upper + TOL), "left the real range"
        np.testing.assert_array_less(row[6], 1e-5)


def test_swing_real_model_writes_real_joint_angles(tmp_path):
    out = tmp_path / "s.csv"
    assert main(["swing", "--model", "real", "--out", str(out), "--rate", "50"]) == 0
    data = read_csv_columns(out, ["foot_x", "foot_y", "foot_z", *LEFT])
    chain = RobotModel.default(model="real").chain("pelvis", "l_sole")
    for row in data[::5]:
        np.testing.assert_allclose(chain.fk(row[3:]), row[:3], atol=1e-9, err_msg="foot columns = real-model FK")
    assert abs(data[0, 1] - 0.0461) < 1e-3, "the real stance sole is under the hip, 46 mm lateral"


def test_model_and_urdf_together_are_refused_as_a_subprocess(tmp_path):
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n0.02,0.05,-0.3\n")
    out = tmp_path / "o.csv"
    cmd = [POPPY, "ik", "--model", "real", "--urdf", "urdf/poppy_legs.urdf"]
    r = subprocess.run([*cmd, "--targets", str(targets), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2 and "give one of them" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()
    r = subprocess.run([POPPY, "fk", "--model", "sim", "--q", "0,0,0,0,0"],
                       capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and "invalid choice" in r.stderr
