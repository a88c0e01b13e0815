"""``poppy-ctrl walk``: every shipped scenario generates and passes the independent checks read back from the
written CSV, and replays truthfully in MuJoCo (open and closed loop); the CLI contract (exit 2, one line on
stderr, nothing written) for bad files and failed checks.

Most commands run in-process (the ``cli`` fixture: ``poppy_ctrl.cli.main``, stderr captured at the file
descriptor), which saves the ~0.8 s CPU start-up of each of ~70 commands; a sample goes through the installed
program, a subprocess, for the real process's exit code, stderr and files: one shipped walk
(:data:`SUBPROCESS_WALK`: its walk and both replays) and at least one command of each refusal test.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from sim_truth import assert_report_truthful

from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.scenarios.kinds import TaskFileError
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.walking import WalkTrajectory, check_walk

ROOT = Path(__file__).resolve().parents[1]
POPPY = str(Path(sys.executable).with_name("poppy-ctrl"))
SCENARIOS = sorted((ROOT / "tasks").glob("walk_*.toml"))
ZMP_MARGIN = 0.005  # [m] this test's own requirement on the written walks
SIDE_TOL = 1e-4  # [m] the side walk's soles where its command puts them
SIDE_COM_TOL = 1e-3  # [m] its CoM at the end, at rest, over the middle of the feet
TORQUE_MAX = 0.7  # peak torque / stall torque (issue 9)
SUBPROCESS_WALK = "walk_in_place_paper"  # the shipped walk whose commands run as the installed program


def run(*argv, timeout=600):
    """The installed ``poppy-ctrl`` as a subprocess (cwd: the repository)."""
    return subprocess.run([POPPY, *argv], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture
def inproc(cli):
    """``inproc(*argv)``: the command in this process, the same result fields as :func:`run` (cwd: the repository)."""
    return lambda *argv: cli(argv, cwd=ROOT)


def test_the_required_scenarios_are_shipped():
    names = {p.stem for p in SCENARIOS}
    for kind in ("in_place", "forward", "turn", "side"):
        assert {f"walk_{kind}_paper", f"walk_{kind}_real"} <= names, f"{kind} on both models"
    assert "walk_quasi_static_real" in names


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_every_shipped_walk_passes_the_checks_read_back_from_its_csv(path, tmp_path, inproc):
    poppy = run if path.stem == SUBPROCESS_WALK else inproc
    out, report = tmp_path / "walk.csv", tmp_path / "report.json"
    r = poppy("walk", str(path), "--out", str(out), "--report", str(report))
    assert r.returncode == 0, r.stderr
    sc = load_walk_scenario(path)
    robot = RobotModel.default("lumped", floating=True, model=sc.spec.model)
    traj = WalkTrajectory.read_csv(out, robot)
    rep = check_walk(traj, robot, zmp_margin=ZMP_MARGIN, torque_ratio_max=TORQUE_MAX, clearance=sc.spec.clearance)
    assert rep.passed, [c.message() for c in rep.failed]
    assert max(rep.peak_torque_ratio.values()) <= TORQUE_MAX
    data = json.loads(report.read_text())
    assert data["passed"] and data["steps"] == len(sc.spec.steps)
    # The paper's balance question, per shipped walk: open- and closed-loop replays in MuJoCo report what their
    # simulated CSVs show; the closed loop on the simulator's exact state keeps every shipped walk up at P 128
    # (docs/physics.md; the estimated state loses some walks at that stiffness).
    model = ["--model", sc.spec.model, "--p-gain", "128"]
    for loop, state in (("open", []), ("closed", ["--state", "exact"])):
        sim, sim_rep = tmp_path / f"{loop}.csv", tmp_path / f"{loop}.json"
        r = poppy("simulate", str(out), "--out", str(sim), "--report", str(sim_rep), "--loop", loop, *state, *model)
        assert r.returncode == 0, r.stderr
        rep_sim = assert_report_truthful(sim, out, sim_rep)
        if loop == "closed":
            assert not rep_sim["fell"], f"closed loop fell at {rep_sim['fall_time_s']} s"
    if "side" in path.stem:
        _assert_moves_sideways(path, out, sc.spec.model)
    if "quasi_static" in path.stem:  # the CoM over the stance sole at every instant of single support
        import numpy as np
        import pinocchio as pin

        m, d = robot.model, robot.model.createData()
        for k, ph in enumerate(traj.phase):
            if ph == "double":
                continue
            com = pin.centerOfMass(m, d, traj.q[k])
            sole = robot.frame_placement(traj.q[k], f"{ph[0]}_sole")
            local = sole.rotation.T @ (com - sole.translation)
            assert abs(local[0]) < 0.072 and abs(local[1]) < 0.026, f"CoM off the {ph} sole at t={traj.t[k]}"
        assert np.isfinite(local).all()


def _assert_moves_sideways(scenario: Path, csv_path: Path, model: str) -> None:
    """The written side walk: feet and CoM moved sideways by the command's amount (read from the CSV), the
    narrow double support really narrower, and the pelvis yaw inside what both hip_z ranges allow."""
    import csv
    import math
    import tomllib

    import numpy as np

    from poppy_ctrl.model import params as P

    cmd = tomllib.loads(scenario.read_text())["walk"]
    assert cmd["steps"] % 2 == 0 and cmd.get("length", 0.0) == 0.0 and cmd.get("turn_deg", 0.0) == 0.0
    lateral, pairs = cmd["lateral"], cmd["steps"] // 2
    with csv_path.open(newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    col = {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "phase"}
    double = np.array([r["phase"] == "double" for r in rows])
    width0 = col["l_sole_y"][0] - col["r_sole_y"][0]
    for c in ("l_sole_y", "r_sole_y", "com_y"):
        moved = col[c][-1] - col[c][0]
        tol = SIDE_COM_TOL if c == "com_y" else SIDE_TOL
        assert abs(moved - pairs * lateral) <= tol, f"{c} moved {moved:.5f} m, commanded {pairs * lateral} m"
    for c in ("l_sole_x", "r_sole_x", "com_x"):
        assert abs(col[c][-1] - col[c][0]) <= SIDE_COM_TOL, f"{c} moved forward: a side walk"
    width = (col["l_sole_y"] - col["r_sole_y"])[double]
    assert abs(width.min() - (width0 - abs(lateral))) <= SIDE_TOL, "the trailing foot closed in by |lateral|"
    assert abs(width[-1] - width0) <= SIDE_TOL, "and the leading foot opened out again"
    qw, qx, qy, qz = (col[f"base_q{a}"] for a in "wxyz")
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    # The soles keep yaw 0, so each hip_z turns by minus the pelvis yaw: both ranges bound it.
    lo = {j: math.radians(P.model_range_deg(model, j)[0]) for j in ("l_hip_z", "r_hip_z")}
    hi = {j: math.radians(P.model_range_deg(model, j)[1]) for j in ("l_hip_z", "r_hip_z")}
    assert yaw.max() <= -max(lo.values()) and yaw.min() >= -min(hi.values()), f"pelvis yaw {np.degrees(yaw.max())}"
    for j in lo:
        assert lo[j] <= col[j].min() and col[j].max() <= hi[j], f"{j} outside its range"


BAD_SCENARIOS = [
    ("[walk]\nsteps = 2\nspeed = 1\n", '"walk.speed" is not a known key'),
    ("[walk]\nsteps = 0\n", '"walk.steps" = 0 must be an integer in [1, 40]'),
    ("[walk]\nsteps = 2\n[timing]\nsingle = 0.01\n", '"timing.single" = 0.01 is outside the allowed range'),
    ("[walk]\nsteps = 2\n[motion]\nclearance = 'high'\n", '"motion.clearance"'),
    ('model = "sim"\n[walk]\nsteps = 2\n', '"model"'),
    ("", '"walk" or [[footsteps]]'),
    (
        '[[footsteps]]\nside = "left"\nx = 0.0\ny = 0.07\n[[footsteps]]\nside = "left"\nx = 0.0\ny = 0.07\n',
        "alternate",
    ),
]


def _scenario(tmp_path, body: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text('kind = "walk"\nschema = 1\nname = "t"\n' + body)
    return p


@pytest.mark.parametrize(("body", "needle"), BAD_SCENARIOS)
def test_bad_scenarios_are_named_errors(tmp_path, body, needle, inproc):
    poppy = run if body == BAD_SCENARIOS[0][0] else inproc  # one case through the installed program
    p = _scenario(tmp_path, body)
    with pytest.raises(TaskFileError, match=None) as e:
        load_walk_scenario(p)
    assert needle in str(e.value) and str(p) in str(e.value)
    out = tmp_path / "w.csv"
    r = poppy("walk", str(p), "--out", str(out))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr
    assert not out.exists()


def test_a_walk_failing_a_check_exits_2_naming_it_and_writes_nothing(tmp_path):
    # A deep crouch (knees at 60 deg): the stance knee needs more than 0.7 of the MX-28's stall torque.
    p = _scenario(tmp_path, "[walk]\nsteps = 2\n[motion]\nknee_deg = 60.0\n")
    out, report = tmp_path / "w.csv", tmp_path / "r.json"
    report.write_text("old")
    r = run("walk", str(p), "--out", str(out), "--report", str(report))
    assert r.returncode == 2, r.stderr
    assert "torque" in r.stderr and "knee_y" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists() and report.read_text() == "old", "nothing written, an existing report untouched"


def test_a_side_step_beyond_the_hip_yaw_range_exits_2_naming_it(tmp_path, inproc):
    poppy = inproc  # exit 2 through the installed program: test_bad_scenarios_are_named_errors
    # The real robot turns its toes out by at most 25 deg: a 15 mm narrower double support needs ~27.5 deg;
    # the schema's range (11 mm per pair) says so.
    p = _scenario(tmp_path, 'model = "real"\n[walk]\nsteps = 2\nlateral = 0.015\n')
    out = tmp_path / "w.csv"
    r = poppy("walk", str(p), "--out", str(out))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "walk.lateral" in r.stderr and "[-0.011, 0.011]" in r.stderr and not out.exists()


def test_outputs_are_checked_before_any_work(tmp_path, inproc):
    poppy = inproc  # the first command runs as the installed program, the others in-process
    p = ROOT / "tasks" / "walk_in_place_paper.toml"
    r = run("walk", str(p), "--out", str(tmp_path / "missing" / "w.csv"))
    assert r.returncode == 2 and "does not exist" in r.stderr
    r = poppy("walk", str(p), "--out", str(tmp_path / "w.csv"), "--report", str(tmp_path / "w.csv"))
    assert r.returncode == 2 and "its own file" in r.stderr
    copy = tmp_path / "s.toml"
    copy.write_text(p.read_text())
    r = poppy("walk", str(copy), "--out", str(copy))
    assert r.returncode == 2 and "scenario file" in r.stderr and copy.read_text() == p.read_text()


def test_move_options_are_checked_before_any_work(tmp_path, inproc):
    poppy = inproc  # the first command runs as the installed program, the others in-process
    p = ROOT / "tasks" / "walk_in_place_paper.toml"
    out = tmp_path / "w.csv"
    r = run("walk", str(p), "--out", str(out), "--lead-in", "stand")
    assert r.returncode == 2 and "give --move" in r.stderr and not out.exists()
    r = poppy("walk", str(p), "--out", str(out), "--move", str(tmp_path / "w.csv"))
    assert r.returncode == 2 and "its own file" in r.stderr and not out.exists()


def test_placo_stepper_walks_pass_the_same_checks(tmp_path, inproc):
    poppy = inproc
    out = tmp_path / "w.csv"
    r = poppy("walk", str(ROOT / "tasks" / "walk_in_place_real.toml"), "--stepper", "placo", "--out", str(out))
    assert r.returncode == 0, r.stderr
    robot = RobotModel.default("lumped", floating=True, model="real")
    rep = check_walk(WalkTrajectory.read_csv(out, robot), robot, zmp_margin=ZMP_MARGIN, torque_ratio_max=TORQUE_MAX)
    assert rep.passed, [c.message() for c in rep.failed]
