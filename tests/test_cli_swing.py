"""``poppy-ctrl swing``: happy path, documented CSV/pypot outputs, bad inputs (exit 2, one line, no file)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.io import read_csv_columns
from poppy_ctrl.kinematics.robot import RobotModel

LEFT = ["l_hip_x", "l_hip_z", "l_hip_y", "l_knee_y", "l_ankle_y"]


def run_cli(capsys, *argv):
    code = main(["swing", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_happy_path_writes_the_csv_and_the_pypot_move(capsys, tmp_path):
    out, move = tmp_path / "swing.csv", tmp_path / "move.json"
    code, stdout, err = run_cli(
        capsys,
        "--side", "left",
        "--from", "-0.05,0.071,-0.365",
        "--to", "0.06,0.075,-0.365",
        "--duration", "0.4",
        "--clearance", "0.025",
        "--rate", "50",
        "--units", "deg",
        "--out", str(out),
        "--pypot", str(move),
    )  # fmt: skip
    assert code == 0, f"exit {code}: {err}"
    assert "solved by" in stdout and str(out) in stdout, f"summary line missing: {stdout!r}"
    data = read_csv_columns(out, ["t", "foot_x", "foot_y", "foot_z", *LEFT])
    assert data.shape == (21, 9), f"0.4 s at 50 Hz must give 21 rows, got {data.shape}"
    assert np.allclose(data[0, 1:4], [-0.05, 0.071, -0.365], atol=1e-6), f"first foot position {data[0, 1:4]}"
    assert np.allclose(data[-1, 1:4], [0.06, 0.075, -0.365], atol=1e-6), f"last foot position {data[-1, 1:4]}"
    assert data[:, 3].max() >= -0.365 + 0.025 - 1e-6, "the CSV's foot never reaches the clearance height"
    chain = RobotModel.default().chain("pelvis", "l_sole")
    for row in data[::5]:
        p = chain.fk(np.radians(row[4:]))
        assert np.allclose(p, row[1:4], atol=1e-9), "foot columns are not the FK of the joint columns (deg)"
        assert chain.within_limits(np.radians(row[4:]), 1e-9), "a CSV row leaves the joint limits"
    m = json.loads(move.read_text())
    legs = [*LEFT, *(f"r_{j[2:]}" for j in LEFT)]
    assert m["framerate"] == 50 and sorted(m["positions"]["0.0"]) == sorted(legs), "pypot move: both legs"
    start = json.loads((tmp_path / "move.start.json").read_text())
    assert start["start_pose_deg"] == {j: v[0] for j, v in m["positions"]["0.0"].items()}, "start pose = frame 0"


def test_defaults_give_a_step_through_the_stance(capsys, tmp_path):
    out = tmp_path / "s.csv"
    code, _, err = run_cli(capsys, "--out", str(out))
    assert code == 0, err
    data = read_csv_columns(out, ["t", "foot_x", "foot_z"])
    assert data[-1, 0] == pytest.approx(0.5), "default duration is 0.5 s"
    assert data[-1, 1] - data[0, 1] == pytest.approx(0.10, abs=1e-6), "default step is 10 cm forward"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--duration", "-1"], "duration = -1.0"),
        (["--duration", "nan"], "duration = nan"),
        (["--clearance", "-0.01"], "clearance = -0.01"),
        (["--from", "0,nan,-0.36"], "--from"),
        (["--to", "0.1,0.07"], "has 2 values"),
        (["--to", "0.30,0.071,-0.30"], "out of reach"),
        (["--to", "0.0,0.121,-0.365"], "tilted"),
        (["--rate", "0"], "rate = 0.0"),
        (["--obstacle", "0.0,0.01"], "x0,x1,height"),
        (["--obstacle", "-0.03,0.01,0.01"], "overlaps"),
        (["--clearance", "0.2"], "mid-swing clearance could not be met"),
        (["--tilt-tol", "inf"], "--tilt-tol"),
    ],
)
def test_bad_inputs_exit_2_with_one_line_and_write_nothing(capsys, tmp_path, args, needle):
    out = tmp_path / "s.csv"
    code, _, err = run_cli(capsys, *args, "--out", str(out))
    assert code == 2, f"{args}: exit {code}, stderr {err!r}"
    assert len(err.strip().splitlines()) == 1, f"{args}: expected one error line, got {err!r}"
    assert needle in err, f"{args}: {needle!r} not in {err!r}"
    assert "Traceback" not in err
    assert not out.exists(), f"{args}: a file was written despite the error"
    assert list(tmp_path.iterdir()) == [], f"{args}: leftovers {list(tmp_path.iterdir())}"


def test_unknown_side_and_units_are_argparse_errors(capsys, tmp_path):
    for args in (["--side", "middle"], ["--units", "grad"]):
        with pytest.raises(SystemExit) as e:
            main(["swing", *args, "--out", str(tmp_path / "s.csv")])
        err = capsys.readouterr().err
        assert e.value.code == 2 and "invalid choice" in err and len(err.strip().splitlines()) == 1, err


def test_unwritable_outputs_fail_before_planning(capsys, tmp_path):
    code, _, err = run_cli(capsys, "--out", str(tmp_path / "nope" / "s.csv"))
    assert code == 2 and "does not exist" in err, err
    code, _, err = run_cli(capsys, "--out", str(tmp_path / "s.csv"), "--pypot", str(tmp_path))
    assert code == 2 and "is a directory" in err, err
    assert list(tmp_path.iterdir()) == [], "nothing may be written when an output path is bad"
