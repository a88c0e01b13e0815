"""Goal streams in MuJoCo (``poppy-ctrl simulate --goals``): a stand then a slow squat stays up and is tracked, goals
are held on pypot's 20 ms loop between rows, unknown joints are listed once, every bad file is refused."""

from __future__ import annotations

import csv
import math
import subprocess
import sys

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sim.goal_stream import goal_stream, replay_goals
from poppy_ctrl.sim.model import default_model

P_GAIN = 160  # the poppy-muffin recording's gains (pypot Kp 20)
SQUAT_KNEE_DEG = 30.0
TRACK_TOL_DEG = 3.0  # [deg] a held goal is reached this closely (P-only servos sag under gravity)
UPRIGHT_TOL_DEG = 10.0  # [deg] the pelvis stays this upright during a squat with level soles
STILL_TOL_DEG = 0.2  # [deg] a joint whose goal has not been sent yet moves less than this
PYTHON_CLI = (sys.executable, "-m", "poppy_ctrl", "simulate")
REAL_DEG = ("--units", "deg", "--model", "real", "--p-gain", str(P_GAIN))
FLOOR_TOL = 0.005  # [m] the start pose's lower sole is this close to the floor


@pytest.fixture(scope="module")
def sm():
    return default_model("real", p_gain=P_GAIN)


def squat_columns(duration_stand=1.0, duration_squat=2.0, period=0.02):
    """A stand then a slow squat (hip -a, knee 2a, ankle -a in pypot's signs: pelvis upright, soles level)."""
    t = np.arange(0.0, duration_stand + duration_squat + 1.0 + 1e-9, period)
    a = np.clip((t - duration_stand) / duration_squat, 0.0, 1.0) * SQUAT_KNEE_DEG / 2
    cols = {}
    for s in "lr":
        cols[f"{s}_hip_y"] = -a
        cols[f"{s}_knee_y"] = 2 * a
        cols[f"{s}_ankle_y"] = -a
        cols[f"{s}_hip_x"] = np.zeros_like(t)
        cols[f"{s}_hip_z"] = np.zeros_like(t)
    cols["abs_x"] = np.zeros_like(t)
    cols["head_z"] = np.zeros_like(t)  # not in the lumped model: ignored
    return t, cols


def write_goals(path, t, cols):
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *cols])
        for k in range(len(t)):
            w.writerow([repr(float(t[k])), *(repr(float(cols[c][k])) for c in cols)])


def test_stand_then_slow_squat_stays_up_and_tracks(sm):
    t, cols = squat_columns()
    s = goal_stream(sm, t, cols, "deg")
    assert s.ignored == ["head_z"] and s.held == []
    r = replay_goals(sm, s)
    assert r.fall_time is None and not r.fallen.any(), f"fell at {r.fall_time} ({r.fall_cause})"
    assert len(r.t) == len(t) and np.allclose(r.t, t)
    knee = sm.joint_names.index("l_knee_y")
    assert math.degrees(r.q[-1, knee]) == pytest.approx(SQUAT_KNEE_DEG, abs=TRACK_TOL_DEG)
    qx, qy = r.base[:, 3], r.base[:, 4]
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (qx**2 + qy**2), -1, 1)))
    assert tilt.max() < UPRIGHT_TOL_DEG
    assert r.base[-1, 2] < r.base[0, 2] - 0.005, "the pelvis lowers in the squat"
    assert np.all(np.abs(r.torque) <= r.stall_torque + 1e-9)


def test_start_pose_is_on_the_floor_at_rest(sm):
    t, cols = squat_columns()
    cols = {k: np.full_like(v, 10.0 if k.endswith("knee_y") else 0.0) for k, v in cols.items()}
    r = replay_goals(sm, goal_stream(sm, t[:2], {k: v[:2] for k, v in cols.items()}, "deg"), settle=0.0)
    knee = sm.joint_names.index("l_knee_y")
    assert math.degrees(r.q[0, knee]) == pytest.approx(10.0, abs=1e-6), "the first row's pose, before any step"
    import mujoco

    d = mujoco.MjData(sm.model)
    d.qpos[:7] = [*r.base[0, :3], r.base[0, 6], *r.base[0, 3:6]]
    d.qpos[[sm.qpos_index(j) for j in sm.joint_names]] = r.q[0]
    mujoco.mj_kinematics(sm.model, d)
    lowest = min(float(d.site_xpos[s][2]) for s in sm.sole_sites)
    assert abs(lowest) < FLOOR_TOL


def test_goals_are_held_between_rows_on_the_20_ms_loop(sm):
    """Row B at 0.05 s is sent at the loop tick of 0.06 s: at 0.059 s the goal is still row A's."""
    t = np.array([0.0, 0.05, 0.059, 0.061, 0.6])
    base = dict.fromkeys(sm.joint_names, np.zeros(5))
    knee = np.array([0.0, 20.0, 20.0, 20.0, 20.0])
    cols = {**base, "l_knee_y": knee}
    r = replay_goals(sm, goal_stream(sm, t, cols, "deg"))
    k = sm.joint_names.index("l_knee_y")
    goal = np.degrees(r.goal[:, k])
    assert goal.tolist() == pytest.approx([0.0, 0.0, 0.0, 20.0, 20.0])
    q = np.degrees(r.q[:, k])
    assert abs(q[2] - q[0]) < STILL_TOL_DEG, "the knee moved before its goal was sent"
    assert q[-1] == pytest.approx(20.0, abs=TRACK_TOL_DEG), "the last goal is held until the last row"


def test_missing_model_joints_are_held_at_zero(sm):
    t = np.array([0.0, 0.2])
    s = goal_stream(sm, t, {"l_knee_y": np.array([5.0, 5.0])}, "deg")
    assert "r_knee_y" in s.held and "l_knee_y" not in s.held
    assert np.all(s.q[:, sm.joint_names.index("r_knee_y")] == 0.0)


def run_cli(capsys, *argv):
    code = main(["simulate", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_writes_sim_csv_and_lists_unknown_joints_once(tmp_path, sm):
    t, cols = squat_columns(0.2, 0.3)
    cols["my_tail"] = np.zeros_like(t)
    goals, out = tmp_path / "goals.csv", tmp_path / "sim.csv"
    write_goals(goals, t, cols)
    r = subprocess.run(
        [*PYTHON_CLI, "--goals", str(goals), "--out", str(out), *REAL_DEG],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert r.stderr.count("head_z") == 1 and r.stderr.count("my_tail") == 1, r.stderr
    assert "stayed up" in r.stdout
    with out.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(t)
    assert [float(x["t"]) for x in rows] == pytest.approx(t.tolist())
    assert set(sm.joint_names) | {"t", "base_x", "base_z", "base_qw", "fallen"} <= set(rows[0])
    assert "head_z" not in rows[0] and all(x["fallen"] == "0" for x in rows)
    assert float(rows[-1]["l_knee_y"]) == pytest.approx(float(cols["l_knee_y"][-1]), abs=TRACK_TOL_DEG)


def test_cli_takes_the_walks_servo_options(capsys, tmp_path):
    t, cols = squat_columns(0.1, 0.1)
    goals, out = tmp_path / "goals.csv", tmp_path / "sim.csv"
    write_goals(goals, t, cols)
    code, stdout, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), *REAL_DEG, "--servo", "m6")
    assert code == 0, err
    assert "servo m6, P 160 I 0 D 0" in stdout
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), "--p-gain", "1.5")
    assert code == 2 and "--p-gain '1.5' is not an integer" in err, err
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), "--imu")
    assert code == 2 and "--imu apply to a walk" in err, err
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), "--no-step")
    assert code == 2 and "--no-step apply to a walk" in err, err
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), "--no-integral-cancel")
    assert code == 2 and "--no-integral-cancel apply to a walk" in err, err


def _good(tmp_path):
    t, cols = squat_columns(0.1, 0.1)
    return t, dict(cols)


BAD = {
    "no_t": (lambda t, c: (None, c), 'no column "t"'),
    "t_not_increasing": (lambda t, c: (np.r_[t[:3], t[2], t[4:]], c), "is not after the previous row"),
    "too_long": (lambda t, c: (np.r_[t[:-1], 4000.0], c), "at most 3600 s"),
    "nan": (lambda t, c: (t, {**c, "l_knee_y": np.r_[np.nan, c["l_knee_y"][1:]]}), "l_knee_y"),
    "no_known_joint": (lambda t, c: (t, {"head_z": c["head_z"]}), "no column names a joint"),
    "above_limit": (lambda t, c: (t, {**c, "l_knee_y": np.full_like(t, 140.0)}), "l_knee_y = 140 deg is outside"),
    "below_limit": (lambda t, c: (t, {**c, "r_ankle_y": np.full_like(t, -50.0)}), "r_ankle_y = -50 deg is outside"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_goal_file_exits_2_with_one_line_and_nothing_written(capsys, tmp_path, case):
    fn, needle = BAD[case]
    t, cols = fn(*_good(tmp_path))
    goals, out = tmp_path / "goals.csv", tmp_path / "sim.csv"
    with goals.open("w", newline="") as f:
        w = csv.writer(f)
        names = list(cols)
        if t is None:
            w.writerow(["time", *names])
            t = np.arange(len(cols[names[0]])) * 0.02
        else:
            w.writerow(["t", *names])
        for k in range(len(t)):
            w.writerow([repr(float(t[k])), *(repr(float(cols[n][k])) for n in names)])
    code, _, err = run_cli(capsys, "--goals", str(goals), "--out", str(out), "--units", "deg", "--model", "real")
    assert code == 2, f"{case}: exit {code}, {err}"
    assert err.count("\n") == 1 and needle in err, err
    assert not out.exists()


def test_text_cell_duplicate_column_and_walk_with_goals_are_refused(capsys, tmp_path):
    out = tmp_path / "sim.csv"
    text = tmp_path / "text.csv"
    text.write_text("t,l_knee_y\n0,1\n0.1,abc\n")
    dup = tmp_path / "dup.csv"
    dup.write_text("t,l_knee_y,l_knee_y\n0,1,1\n0.1,1,1\n")
    for path, needle in ((text, '"abc" is not a number'), (dup, "'l_knee_y' appears more than once")):
        code, _, err = run_cli(capsys, "--goals", str(path), "--out", str(out), "--units", "deg")
        assert code == 2 and err.count("\n") == 1 and needle in err, err
    code, _, err = run_cli(capsys, str(text), "--goals", str(text), "--out", str(out))
    assert code == 2 and "not both" in err
    code, _, err = run_cli(capsys, "--goals", str(text), "--out", str(out), "--loop", "closed")
    assert code == 2 and "--loop closed" in err
    assert not out.exists()


def test_api_refuses_a_stream_for_another_model(sm):
    t = np.array([0.0, 0.1])
    s = goal_stream(sm, t, {"l_knee_y": np.zeros(2)})
    s.joint_names = s.joint_names[:-1]
    with pytest.raises(InvalidInput, match="not the model's"):
        replay_goals(sm, s)
    with pytest.raises(InvalidInput, match="units"):
        goal_stream(sm, t, {"l_knee_y": np.zeros(2)}, units="grad")
