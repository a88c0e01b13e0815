"""``poppy-ctrl fk``: single configuration and CSV batch, and the bad-input contract."""

from __future__ import annotations

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.kinematics.robot import RobotModel


def test_single_configuration_with_negative_angles_and_paper_frame(capsys):
    assert main(["fk", "--q", "-0.1,0,0,0.5,0", "--paper"]) == 0
    out = capsys.readouterr().out.splitlines()
    chain = RobotModel.default().chain()
    p = chain.fk(np.array([-0.1, 0, 0, 0.5, 0]))
    assert out[0].endswith(f"x={p[0]:.6f} y={p[1]:.6f} z={p[2]:.6f}")
    assert main(["fk", "--q", "0,0,0,0,0", "--paper"]) == 0
    assert "X=7.1000 Y=0.0000 Z=-35.8000" in capsys.readouterr().out, "zero-pose ankle in the paper's frame"
    assert main(["fk", "--q", "0,0,0,0,0", "--paper", "--tip", "r_ankle"]) == 0
    assert "X=7.1000 Y=0.0000 Z=-35.8000" in capsys.readouterr().out, "the right leg's paper frame is mirrored"


def test_batch_degrees_to_csv(tmp_path, rng):
    chain = RobotModel.default().chain("pelvis", "r_sole")
    qs = chain.random_q(rng, 5)
    inp = tmp_path / "q.csv"
    inp.write_text(",".join(chain.joint_names) + "\n" + "\n".join(",".join(map(str, np.degrees(q))) for q in qs))
    out = tmp_path / "p.csv"
    assert main(["fk", "--in", str(inp), "--out", str(out), "--units", "deg", "--tip", "r_sole"]) == 0
    data = np.genfromtxt(out, delimiter=",", names=True)
    for row, q in zip(data, qs):
        np.testing.assert_allclose([row["x"], row["y"], row["z"]], chain.fk(q), atol=1e-12)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--q", "0,0,0,nan,0"], "NaN"),
        (["--q", "0,0,0"], "has 3 values; expected 5"),
        (["--q", "0,0,0,3,0"], "outside the joint limits"),
        (["--q", "0,0,0,0,0", "--tip", "toe"], 'frame "toe" is not one of'),
        (["--q", "0,0,0,0,0", "--urdf", "missing.urdf"], "does not exist"),
        (["--in", "missing.csv", "--out", "OUT"], "does not exist"),
    ],
)
def test_bad_input_exit_2_one_line_no_output(tmp_path, capsys, args, message):
    args = [str(tmp_path / a) if a in ("OUT", "missing.csv", "missing.urdf") else a for a in args]
    assert main(["fk", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "OUT").exists()
