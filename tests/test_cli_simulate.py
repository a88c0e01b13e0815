"""``poppy-ctrl simulate``: happy path, bad inputs (exit 2, one line, no file).

Walk files are written and read with the project's walk CSV (poppy_ctrl.walking.trajectory)."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys

import mujoco
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.scenarios import synthesize
from poppy_ctrl.sim.walk_csv import write_walk


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    sm = default_model()
    d = tmp_path_factory.mktemp("walks")
    stand, lean = d / "stand.csv", d / "lean.csv"
    write_walk(stand, synthesize(sm, "stand", 1.0))
    write_walk(lean, synthesize(sm, "lean", 2.5))
    write_walk(d / "stand_deg.csv", synthesize(sm, "stand", 0.5), units="deg")
    return d


STAND_P32_GROWTH_MIN = 0.5  # [1/s] the stand's linearised growth rate at P 32, m1 (measured 1.07)


def run_cli(capsys, *argv):
    code = main(["simulate", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_happy_path_writes_csv_report_and_model(capsys, tmp_path, walks):
    out, rep, xml = tmp_path / "sim.csv", tmp_path / "rep.json", tmp_path / "model.xml"
    code, stdout, err = run_cli(
        capsys, str(walks / "stand.csv"), "--out", str(out), "--report", str(rep), "--save-model", str(xml)
    )
    assert code == 0, err
    assert "stayed up" in stdout, stdout
    wrote = stdout.split("wrote ", 1)[1]
    assert all(str(p) in wrote for p in (out, rep, xml)), f"the summary must name every file written: {stdout}"
    sm = default_model()
    with out.open() as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert float(rows[-1]["t"]) == pytest.approx(2.0), "1 s walk + 1 s hold"
    assert len(rows) == 101, "one row per 20 ms tick"
    for name in sm.joint_names:
        lo, hi = sm.model.jnt_range[sm.model.joint(name).id]
        assert all(lo - 1e-9 <= float(r[name]) <= hi + 1e-9 for r in rows), f"{name} left its limits"
    assert {"l_force_z", "r_force_z", "fallen"} <= set(rows[0]), "force and fallen columns missing"
    assert all(r["fallen"] == "0" for r in rows)
    fz = float(rows[-1]["l_force_z"]) + float(rows[-1]["r_force_z"])
    assert fz == pytest.approx(sm.total_mass * 9.81, rel=0.03), "the soles carry the robot's weight"
    report = json.loads(rep.read_text())
    assert report["fell"] is False and set(report["saturation_s"]) == set(sm.joint_names)
    for key in ("sole_slip", "joint_tracking", "com_deviation", "zmp_deviation_xy", "fall_criteria"):
        assert key in report, f"report lacks {key}"
    m = mujoco.MjModel.from_xml_path(str(xml))
    assert m.nu == len(sm.joint_names)
    assert rows[0]["servo_model"] == "m1" and rows[0]["p_gain"] == "32" and rows[0]["state"] == "none"
    assert report["servo_model"] == "m1" and report["gains"] == {"p": 32, "i": 0, "d": 0, "torque_limit": 1.0}
    assert report["state"] is None and report["fall_cause"] is None
    # At P 32 under m1 the stand's ankle-knee mode grows (the Coulomb friction holds it in the run itself).
    assert report["stance"]["growth_rate"] > STAND_P32_GROWTH_MIN and not report["stance"]["stable"]
    assert "stance_integral_cancelled" not in report, "open loop, I = 0: nothing cancelled"


def test_servo_registers_state_and_fall_cause_are_recorded(capsys, tmp_path, walks):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    argv = ["--servo", "m6", "--p-gain", "40", "--i-gain", "4", "--torque-limit", "0.7", "--loop", "closed", "--imu"]
    code, stdout, err = run_cli(capsys, str(walks / "stand.csv"), "--out", str(out), "--report", str(rep), *argv)
    assert code == 0, err
    assert "servo m6, P 40 I 4 D 0, torque limit 0.7" in stdout and "estimated state with IMU" in stdout, stdout
    report = json.loads(rep.read_text())
    assert report["servo_model"] == "m6" and report["gains"] == {"p": 40, "i": 4, "d": 0, "torque_limit": 0.7}
    assert report["state"] == "estimated" and report["imu"] is True
    assert report["estimator"]["com_xy_error"]["max_m"] < 0.01, report["estimator"]
    assert report["closed_loop"]["cancel_integral"] is True
    assert report["closed_loop"]["dcm_applied_integral_cancelled"] == pytest.approx(0.2 * 48 / 40)  # P 40, I 4
    assert report["stance_integral_cancelled"]["stable"], "the I register cancelled: the stance with it is reported"
    with out.open() as f:
        row = next(csv.DictReader(line for line in f if not line.startswith("#")))  # after the metadata line
    assert (row["servo_model"], row["p_gain"], row["i_gain"], row["torque_limit"], row["state"]) == (
        "m6", "40", "4", "0.7", "estimated")  # fmt: skip
    code, stdout, _ = run_cli(capsys, str(walks / "lean.csv"), "--out", str(out), "--report", str(rep))
    report = json.loads(rep.read_text())
    assert report["fell"] and report["fall_tilt_direction"] == "forward", report["fall_cause"]
    assert "tipping forward" in report["fall_cause"] and "tipping forward" in stdout


def test_lean_is_reported_fallen(capsys, tmp_path, walks):
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    code, stdout, err = run_cli(capsys, str(walks / "lean.csv"), "--out", str(out), "--report", str(rep))
    assert code == 0, err
    assert "FELL" in stdout
    report = json.loads(rep.read_text())
    assert report["fell"] is True and report["fall_time_s"] > 0.5
    with out.open() as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert rows[-1]["fallen"] == "1" and rows[0]["fallen"] == "0"


def test_degree_file_with_units_deg_and_a_push(capsys, tmp_path, walks):
    out = tmp_path / "sim.csv"
    code, _, err = run_cli(
        capsys, str(walks / "stand_deg.csv"), "--units", "deg", "--out", str(out), "--push", "0.2,1,0,0.05"
    )
    assert code == 0, err
    with out.open() as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    sm = default_model()
    assert all(abs(float(r[j])) < 20 for r in rows for j in sm.joint_names), "joints stay near 0 (in degrees)"


def _corrupt(src, dst, fn):
    rows = [r for r in csv.reader(src.open()) if not r[0].startswith("#")]  # without the metadata line
    fn(rows)
    with dst.open("w", newline="") as f:
        csv.writer(f).writerows(rows)


def _set(col, value, row=2):
    def fn(rows):
        rows[row][rows[0].index(col)] = value

    return fn


def _drop(col):
    def fn(rows):
        i = rows[0].index(col)
        for r in rows:
            del r[i]

    return fn


BAD_FILES = {
    "nan": (_set("l_knee_y", "nan"), "not finite"),
    "text": (_set("com_x", "abc"), "not a number"),
    "phase": (_set("phase", "hopping"), "phase"),
    "time": (_set("t", "0.0", row=3), "uniform increasing"),
    "fk": (_set("com_x", "0.05"), "forward kinematics"),
    "quat": (_set("base_qw", "0.5"), "quaternion"),
    "limit": (_set("l_knee_y", "1.0e1"), "is the file in deg"),
    "no_base": (_drop("base_qx"), "base_qx"),
    "joint_missing": (_drop("r_ankle_y"), "r_ankle_y"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_walk_file_exits_2_with_one_line_and_no_output(capsys, tmp_path, walks, case):
    fn, message = BAD_FILES[case]
    bad = tmp_path / "bad.csv"
    _corrupt(walks / "stand.csv", bad, fn)
    out, rep = tmp_path / "sim.csv", tmp_path / "rep.json"
    code, _, err = run_cli(capsys, str(bad), "--out", str(out), "--report", str(rep))
    assert code == 2, f"{case}: exit {code}"
    assert err.count("\n") == 1 and message in err, f"{case}: {err!r}"
    assert not out.exists() and not rep.exists(), f"{case}: an output file was left"


BAD_ARGS = {
    "missing_file": (["nope.csv"], "does not exist"),
    "push_format": (["--push", "1,2,3"], "--push"),
    "push_duration": (["--push", "1,2,3,0"], "DURATION"),
    "timestep": (["--timestep", "0.01"], "--timestep"),
    "hold": (["--hold", "-1"], "--hold"),
    "p_gain": (["--p-gain", "255"], "--p-gain 255 is out of range; allowed: integers 0 to 254"),
    "p_gain_float": (["--p-gain", "32.5"], "--p-gain '32.5' is not an integer"),
    "p_gain_float_integral": (["--p-gain", "32.0"], "--p-gain '32.0' is not an integer"),
    "i_gain": (["--i-gain", "-1"], "--i-gain -1 is out of range"),
    "d_gain": (["--d-gain", "300"], "--d-gain 300 is out of range"),
    "torque_limit": (["--torque-limit", "1.5"], "--torque-limit = 1.5 is out of range; allowed: [0, 1]"),
    "torque_limit_nan": (["--torque-limit", "nan"], "--torque-limit = nan is out of range"),
    "servo": (["--servo", "m7"], "invalid choice"),
    "state_open_loop": (["--state", "exact"], "apply to --loop closed only"),
    "imu_open_loop": (["--imu"], "apply to --loop closed only"),
    "imu_exact_state": (["--loop", "closed", "--state", "exact", "--imu"], "--imu applies to --state estimated"),
    "seed": (["--seed", "-3"], "--seed -3 is out of range"),
    "push_after_end": (["--push", "100,1,0,0.1"], "starts after the run ends"),
    "units": (["--units", "grad"], "invalid choice"),
    "model": (["--model", "toy"], "invalid choice"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_bad_arguments_exit_2_with_one_line_and_no_output(capsys, tmp_path, walks, case):
    extra, message = BAD_ARGS[case]
    out = tmp_path / "sim.csv"
    walk = [] if case == "missing_file" else [str(walks / "stand.csv")]
    argv = [*walk, *extra, "--out", str(out)]
    try:
        code, _, err = run_cli(capsys, *argv)
    except SystemExit as e:  # argparse errors
        code, err = e.code, capsys.readouterr().err
    assert code == 2, f"{case}: exit {code}"
    assert err.count("\n") == 1 and message in err, f"{case}: {err!r}"
    assert not out.exists()


def test_output_in_a_missing_folder_is_refused_before_simulating(capsys, tmp_path, walks):
    code, _, err = run_cli(capsys, str(walks / "stand.csv"), "--out", str(tmp_path / "no" / "sim.csv"))
    assert code == 2 and "does not exist" in err and err.count("\n") == 1


def test_subprocess_exit_codes_and_stderr(tmp_path, walks):
    out = tmp_path / "sim.csv"
    ok = subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", "simulate", str(walks / "stand.csv"), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0 and out.exists(), ok.stderr
    bad = tmp_path / "bad.csv"
    _corrupt(walks / "stand.csv", bad, _set("l_knee_y", "nan"))
    out2 = tmp_path / "sim2.csv"
    r = subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", "simulate", str(bad), "--out", str(out2)], capture_output=True, text=True
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert not out2.exists()


class _Terminal(io.StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("terminal", [True, False], ids=["terminal", "pipe"])
def test_a_long_run_shows_its_stages_on_a_terminal_only(monkeypatch, tmp_path, walks, terminal):
    """Long runs (inputs of PROGRESS_MIN_BYTES or more; lowered here so a short walk counts) report their stages
    on stderr when it is a terminal, and say nothing off a terminal (a pipe, a log)."""
    import poppy_ctrl.cli.common as common

    monkeypatch.setattr(common, "PROGRESS_MIN_BYTES", 0)
    err = _Terminal() if terminal else io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    assert main(["simulate", str(walks / "stand.csv"), "--out", str(tmp_path / "sim.csv")]) == 0
    text = err.getvalue()
    if terminal:
        for stage in ("simulate: reading", "MB)", "simulate: simulating 2 s (open loop)", "simulate: writing"):
            assert stage in text, f"{stage!r} missing from the terminal's stage lines: {text!r}"
        assert "simulate: done [" in text and text.endswith("\n"), "the last stage line ends the line"
    else:
        assert text == "", f"nothing on a stderr that is not a terminal: {text!r}"
