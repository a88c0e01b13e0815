"""poppy-muffin recordings: the restricted unpickler (a pickle asking for anything but numpy arrays is refused), the
conversion into goal streams (time line, step and firmware-ramp goals) and the comparison figures, on tiny
recordings the tests write themselves in the recording's own format (Python 2 protocol 0, and today's pickle)."""

from __future__ import annotations

import importlib.util
import math
import pickle
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sim import recording as R

NAMES = ("abs_y", "l_knee_y", "r_knee_y", "head_z")
EXACT = 1e-12  # [deg or s] values computed the same way agree to round-off


def py2_pickle(obj) -> bytes:
    """``obj`` as Python 2's ``pickle.dump`` (protocol 0) writes it, numpy arrays under ``numpy.core``'s names."""

    def enc(o) -> str:
        if isinstance(o, bool):
            return "I01\n" if o else "I00\n"
        if isinstance(o, int):
            return f"I{o}\n"
        if isinstance(o, float):
            return f"F{o!r}\n"
        if isinstance(o, str):
            return f"S{o!r}\n"
        if o is None:
            return "N"
        if isinstance(o, tuple):
            return "(" + "".join(enc(x) for x in o) + "t"
        if isinstance(o, list):
            return "(" + "".join(enc(x) for x in o) + "l"
        if isinstance(o, dict):
            return "(" + "".join(enc(k) + enc(v) for k, v in o.items()) + "d"
        if isinstance(o, np.ndarray):
            a = np.ascontiguousarray(o, dtype="<f8")
            dtype = "cnumpy\ndtype\n(S'f8'\nI0\nI1\ntR(I3\nS'<'\nNNNI-1\nI-1\nI0\ntb"
            shape = "(" + "".join(f"I{n}\n" for n in a.shape) + "t"
            state = "(I1\n" + shape + dtype + "I00\n" + enc(a.tobytes().decode("latin1")) + "t"
            return "cnumpy.core.multiarray\n_reconstruct\n(cnumpy\nndarray\n(I0\ntS'b'\ntR" + state + "b"
        raise TypeError(type(o))

    return (enc(obj) + ".").encode("latin1")


def move(target, p0, p_end, duration, n=4, load=0.0):
    """One goto_position record: ``n`` samples over ``duration`` [s], positions from p0 to p_end (deg)."""
    el = np.linspace(0.0, duration, n)
    tgt = np.tile(np.asarray(target, float), (n, 1))
    pos = np.linspace(np.asarray(p0, float), np.asarray(p_end, float), n)
    bufs = {
        "position": pos,
        "target": tgt,
        "speed": np.zeros_like(pos),
        "load": np.full_like(pos, load),
        "voltage": np.full_like(pos, 12.0),
        "temperature": np.full_like(pos, 30.0),
    }
    return (True, bufs, el)


def tiny():
    """Two phases: an init move, then two moves of the knees."""
    m1 = move([0, 0, 0, 0], [0, 10, 10, 0], [0, 0, 0, 0], 1.0)
    m2 = move([0, 6.84, 0, 0], [0, 0, 0, 0], [0, 6.0, 0, 0], 0.5, load=10.0)
    m3 = move([0, 0, 0, 0], [0, 6.0, 0, 0], [0, 1.0, 0, 0], 0.015)
    return (NAMES, [[m1], [m2, m3]])


def test_python2_protocol_0_recording_reads_with_the_restricted_unpickler(tmp_path):
    path = tmp_path / "scratchbuf.pkl"
    path.write_bytes(py2_pickle(tiny()))
    rec = R.load_recording(path)
    assert rec.motor_names == list(NAMES) and rec.n_moves == 3 and len(rec.t) == 12
    assert rec.move.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    # Each move starts when the previous one's last sample was taken (walkscratch.py's time line).
    assert rec.move_start.tolist() == pytest.approx([0.0, 1.0, 1.5], abs=EXACT)
    assert rec.t[4:8].tolist() == pytest.approx((1.0 + np.linspace(0, 0.5, 4)).tolist(), abs=EXACT)
    assert rec.column("target", "l_knee_y")[4] == 6.84 and rec.column("load", "l_knee_y")[5] == 10.0


def test_todays_pickle_of_the_same_structure_reads_too(tmp_path):
    path = tmp_path / "scratchbuf3.pkl"
    path.write_bytes(pickle.dumps(tiny(), protocol=4))
    rec = R.load_recording(path)
    assert rec.n_moves == 3 and rec.column("position", "l_knee_y")[0] == 10.0


def test_a_pickle_asking_for_another_class_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pkl"
    evil.write_bytes(f"cos\nsystem\n(S'touch {marker}'\ntR.".encode())
    with pytest.raises(InvalidInput, match=r"asks for os\.system.*refused"):
        R.load_recording(evil)
    assert not marker.exists()

    class Sneaky:
        def __reduce__(self):
            return (print, ("hello",))

    with pytest.raises(InvalidInput, match=r"builtins\.print"):
        R.restricted_loads(pickle.dumps((NAMES, [Sneaky()])))


def test_missing_and_malformed_recordings_name_what_is_wrong(tmp_path):
    with pytest.raises(InvalidInput, match="garrettkatz/poppy-muffin"):
        R.load_recording(tmp_path / "absent.pkl")
    bad = tmp_path / "trunc.pkl"
    bad.write_bytes(py2_pickle(tiny())[:200])
    with pytest.raises(InvalidInput, match="not a readable pickle"):
        R.load_recording(bad)
    names, phases = tiny()
    del phases[1][0][1]["load"]
    with pytest.raises(InvalidInput, match="move 2 has no 'load' buffer"):
        R.parse_recording((names, phases))


def test_step_goals_are_the_recorded_targets_and_ramp_goals_the_firmware_set_point(tmp_path):
    rec = R.parse_recording(tiny())
    t, cols = R.goal_columns(rec, ["l_knee_y", "r_knee_y"], "step")
    assert t.tolist() == rec.t.tolist() and cols["l_knee_y"].tolist() == rec.column("target", "l_knee_y").tolist()
    t, cols = R.goal_columns(rec, ["l_knee_y", "r_knee_y"], "ramp")
    assert np.all(np.diff(t) > 0) and set(np.round(rec.t, 9)) <= set(np.round(t, 9)), "every sample time is a row"
    k = cols["l_knee_y"]
    # Move 1: from 10 deg to 0 over 1 s = 10 deg/s (quantised to the 0.684 deg/s register steps).
    v1 = round(10.0 / R.SPEED_UNIT_DPS) * R.SPEED_UNIT_DPS
    at = np.searchsorted(t, 0.5 - 1e-9)
    assert k[at] == pytest.approx(10.0 - v1 * t[at], abs=EXACT)
    # Move 2: from the position at its first sample (0) toward 6.84 at 6.84 / 0.5 s.
    v2 = round(6.84 / 0.5 / R.SPEED_UNIT_DPS) * R.SPEED_UNIT_DPS
    at = np.searchsorted(t, 1.2 - 1e-9)
    assert k[at] == pytest.approx(min(6.84, v2 * (t[at] - 1.0)), abs=EXACT)
    # Move 3: 6 deg in 0.015 s (400 deg/s) is faster than the MX-28's no-load speed: capped at it.
    v3 = math.degrees(R.P.MX28.no_load_speed)
    at = np.flatnonzero(t > 1.5)[0]
    assert k[at] == pytest.approx(6.0 - v3 * (t[at] - 1.5), abs=EXACT)
    assert t[-1] == pytest.approx(1.515, abs=EXACT), "the stream ends at the last sample"
    assert k[-1] == pytest.approx(6.0 - v3 * 0.015, abs=EXACT), "too fast for the motor: not there yet"
    assert cols["r_knee_y"][-1] == 0.0 and cols["r_knee_y"][np.searchsorted(t, 1.9e-1)] < 10.0
    t2, _ = R.goal_columns(rec, ["l_knee_y"], "ramp", first_move=1)
    assert t2[0] == pytest.approx(1.0, abs=EXACT)
    with pytest.raises(InvalidInput, match="no motor"):
        R.goal_columns(rec, ["l_tail"], "step")
    with pytest.raises(InvalidInput, match="goal profile"):
        R.goal_columns(rec, ["l_knee_y"], "spline")


def test_comparison_figures(tmp_path):
    names, phases = tiny()
    rec = R.parse_recording((list(names) + [j for j in R.COMPARED_JOINTS if j not in names], phases_pad(phases)))
    joints = list(R.COMPARED_JOINTS)
    q = np.stack([rec.column("position", j) for j in joints], axis=1)
    tau = np.stack([R.load_sign(j) * rec.column("load", j) / 100.0 for j in joints], axis=1)
    fallen = np.zeros(len(rec.t), dtype=bool)
    out = R.compare(rec, rec.t, q, tau, fallen, joints)
    row = next(r for r in out["joints"] if r["joint"] == "l_knee_y" and r["half"] == "first")
    err = rec.column("target", "l_knee_y") - rec.column("position", "l_knee_y")
    assert row["perfect_servo_rms_deg"] == pytest.approx(float(np.sqrt(np.mean(err**2))), abs=EXACT)
    assert row["sim_rms_deg"] == 0.0 and row["ratio"] == 0.0 and row["sim_up"]
    assert R.meets_target(out["joints"])["l_knee_y"] is None, "no second half in a 3-move recording"
    with pytest.raises(InvalidInput, match="no row at some sample times"):
        R.compare(rec, rec.t + 0.001, q, tau, fallen, joints)


def phases_pad(phases):
    """The tiny recording with every compared joint (zeros) appended to each buffer."""
    extra = len([j for j in R.COMPARED_JOINTS if j not in NAMES])
    out = []
    for ph in phases:
        moves = []
        for ok, bufs, el in ph:
            moves.append((ok, {k: np.hstack([v, np.zeros((len(v), extra))]) for k, v in bufs.items()}, el))
        out.append(moves)
    return out


def test_meets_target_rule():
    def row(j, perfect, ratio, up=True):
        return {"half": "second", "joint": j, "perfect_servo_rms_deg": perfect, "ratio": ratio, "sim_up": up}

    rows = [
        row("l_knee_y", 2.0, 0.5),
        row("r_knee_y", 0.5, 3.0),
        row("l_ankle_y", 2.0, 0.7),
        row("r_ankle_y", 2, 0.1, False),
    ]
    assert R.meets_target(rows) == {"l_knee_y": True, "r_knee_y": None, "l_ankle_y": False, "r_ankle_y": False}


def test_experiment_without_the_recording_exits_2_naming_where_to_get_it(tmp_path, capsys):
    path = Path(__file__).parent.parent / "experiments" / "sim_to_real.py"
    spec = importlib.util.spec_from_file_location("sim_to_real", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    code = mod.main(["--recording", str(tmp_path / "nope.pkl"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "garrettkatz/poppy-muffin" in err and "MIT" in err
    assert not (tmp_path / "out").exists()


# The real recording cannot be committed (nothing fetched is): give your copy's path in this variable to run
# the figures' pin; without it the test is skipped with that reason.
RECORDING_ENV = "POPPY_MUFFIN_RECORDING"
# Second half simulated from move 31 with the ramp goals, --model real, P 160, servo m1 (docs/sim_to_real.md).
# One-sided: a change that makes the simulator less real (larger error, earlier fall) fails.
PINNED_SECOND_HALF_SIM_RMS_DEG = {"l_knee_y": 1.02, "l_ankle_y": 0.58, "r_knee_y": 0.40, "r_ankle_y": 0.40}
PINNED_FALL_TIME_S = 22.27  # None once the simulated robot stays up
RMS_TOL_DEG = 0.15  # [deg] servo-model changes move these by ~0.05 deg (m1/m6 of the physics issue)
FALL_TOL_S = 0.3  # [s]


def test_real_recording_second_half_figures_do_not_get_worse():
    import os

    path = os.environ.get(RECORDING_ENV)
    if not path:
        pytest.skip(f"set {RECORDING_ENV} to your copy of {R.SOURCE}")
    from poppy_ctrl.sim.goal_stream import goal_stream, replay_goals
    from poppy_ctrl.sim.model import default_model

    rec = R.load_recording(path)
    sm = default_model("real", p_gain=R.RECORDING_P_GAIN)
    t, cols = R.goal_columns(rec, rec.motor_names, "ramp", first_move=R.FIRST_HALF_END)
    r = replay_goals(sm, goal_stream(sm, t, cols, "deg"))
    out = R.compare(rec, r.t, np.degrees(r.q), r.torque / r.stall_torque, r.fallen, r.joint_names, R.FIRST_HALF_END)
    second = {x["joint"]: x for x in out["joints"] if x["half"] == "second"}
    for j, pinned in PINNED_SECOND_HALF_SIM_RMS_DEG.items():
        assert second[j]["sim_rms_deg"] <= pinned + RMS_TOL_DEG, f"{j}: {second[j]['sim_rms_deg']:.2f} deg"
    if r.fall_time is not None:
        assert r.fall_time >= PINNED_FALL_TIME_S - FALL_TOL_S, f"falls earlier: {r.fall_time:.2f} s"
