"""The viewer on ``poppy-ctrl simulate`` output: the sim CSV read by its columns, its fallen state, and the
overlay of a simulated run on its plan (``overlay_scene``, ``poppy-ctrl view SIM.csv --plan WALK.csv``).

Inputs are made with the real CLIs (tests/sim_runs.py): a one-step walk in place and two replays of it, one
at the firmware's default P 32 (it falls in the first single support) and one at P 128 (it stays up).
Browser checks of the overlay are in test_viewer_browser.py.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import sim_runs

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.viewer import build_scene, overlay_scene, read_trajectory
from poppy_ctrl.viewer.commands import scene_commands
from poppy_ctrl.viewer.trajectory import detect_kind

POSE_TOL = 1e-9  # [m] scene transforms vs an independent Pinocchio FK of the CSV row
LINK = "l_shin_0"

pytestmark = pytest.mark.usefixtures("no_leaks")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("sim")
    walk = sim_runs.walk(folder)
    return {
        "walk": walk,
        "sim": sim_runs.simulate(walk, folder / "sim.csv"),  # P 32: falls
        "sim_up": sim_runs.simulate(walk, folder / "sim_up.csv", "--p-gain", 128),
        "folder": folder,
    }


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _write(path: Path, rows: list[dict[str, str]], columns: list[str] | None = None) -> Path:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, columns or list(rows[0]), extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path


def _fk(row: dict[str, str], name: str, model: str = "paper") -> np.ndarray:
    """World placement of the URDF visual ``name`` at a walk/sim CSV row (radians), by Pinocchio."""
    robot = RobotModel.default("lumped", floating=True, model=model)
    m = robot.model
    q = pin.neutral(m)
    q[:7] = [float(row[c]) for c in ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")]
    for j in robot.joint_names[1:]:
        q[m.joints[m.getJointId(j)].idx_q] = float(row[j])
    geom = pin.buildGeomFromUrdfString(m, robot.urdf_text, pin.GeometryType.VISUAL)
    gd, d = pin.GeometryData(geom), m.createData()
    pin.forwardKinematics(m, d, q)
    pin.updateGeometryPlacements(m, d, geom, gd)
    return gd.oMg[geom.getGeometryId(name)].homogeneous


def _nearest_row(rows, t: float):
    return min(rows, key=lambda r: abs(float(r["t"]) - t))


# ------------------------------------------------------------------------------------------ the sim CSV
def test_kinds_are_detected_by_their_columns(runs):
    sim_header = list(_rows(runs["sim"])[0])
    walk_header = list(_rows(runs["walk"])[0])
    assert detect_kind(sim_header) == "sim"
    assert detect_kind(walk_header) == "walk"
    # Without its force or fallen columns a sim file is an ordinary walk file.
    assert detect_kind([c for c in sim_header if c != "fallen"]) == "walk"
    assert detect_kind([c for c in sim_header if c != "l_force_z"]) == "walk"
    assert detect_kind(["t", "foot_x", "foot_y", "foot_z", "l_knee_y"]) == "swing"


def test_sim_csv_is_drawn_at_the_fk_of_its_rows_with_its_fallen_state(runs):
    rows = _rows(runs["sim"])
    traj = read_trajectory(runs["sim"])
    assert traj.kind == "sim" and len(traj.t) == len(rows)
    fallen = [r["fallen"] == "1" for r in rows]
    first = fallen.index(True)  # this run falls (P 32)
    assert traj.fall_time == pytest.approx(float(rows[first]["t"]))
    assert traj.fallen.tolist() == fallen
    # The measured CoP is NaN exactly where the file leaves it empty; forces are the file's.
    assert np.isnan(traj.cop[:, 0]).tolist() == [r["zmp_x"] == "" for r in rows]
    assert traj.forces[5, 1, 2] == pytest.approx(float(rows[5]["r_force_z"]))
    assert traj.zmp is None  # zmp_* of a sim file is not a plan
    scene = build_scene(traj, rate=10.0)
    assert "fell at" in scene.title
    for t in (scene.times[1], scene.times[-1]):
        k = int(np.argmin(np.abs(scene.times - t)))
        fk = _fk(_nearest_row(rows, float(t)), LINK)
        assert np.abs(scene.solid(f"robot/{LINK}").transforms[k] - fk).max() < POSE_TOL
    # The fallen marker shows from the fall on, and the status says so from the first fallen frame.
    marker = scene.solid("fallen/marker")
    shown = [_nearest_row(rows, float(t))["fallen"] == "1" for t in scene.times]
    assert marker.visible.tolist() == shown and not shown[0] and shown[-1]
    (t_up, up, alarm_up), (t_down, down, alarm_down) = scene.status
    assert t_up == 0 and "up" in up and not alarm_up
    assert "FALLEN" in down and alarm_down and t_down == scene.times[shown.index(True)]
    names = {line.name for line in scene.lines}
    assert "com/trace" in names and any(n.startswith("cop/measured_") for n in names)


def test_a_run_that_stays_up_never_shows_the_fallen_marker(runs):
    traj = read_trajectory(runs["sim_up"])
    assert traj.fall_time is None and not traj.fallen.any()
    scene = build_scene(traj)
    assert not scene.solid("fallen/marker").visible.any()
    assert "stayed up" in scene.title and [s[2] for s in scene.status] == [False]


def test_sim_csv_in_degrees(runs, tmp_path):
    joints = RobotModel.default("lumped", floating=True).joint_names[1:]
    rows = _rows(runs["sim"])
    for r in rows:
        for j in joints:
            r[j] = repr(float(np.degrees(float(r[j]))))
    deg = _write(tmp_path / "sim_deg.csv", rows)
    with pytest.raises(InvalidInput, match="--units deg"):
        read_trajectory(deg)
    a, b = read_trajectory(deg, units="deg"), read_trajectory(runs["sim"])
    assert np.abs(a.q - b.q).max() < 1e-9


@pytest.mark.parametrize("beyond_deg, read", [(0.5, True), (3.0, False)])
def test_a_simulated_joint_may_pass_its_limit_by_what_a_stop_allows_a_planned_one_not(runs, tmp_path, beyond_deg, read):
    """A simulation's present positions may press a joint past its model limit (MuJoCo's soft limits, a knee on
    its stop in a fall: 0.16 deg seen): up to MEASURED_LIMIT_SLACK they are read; further is refused. A plan's
    joints get no such slack."""
    from poppy_ctrl.viewer.trajectory import MEASURED_LIMIT_SLACK

    m = RobotModel.default("lumped", floating=True).model  # the paper model, the runs' own
    lower = m.lowerPositionLimit[m.joints[m.getJointId("r_knee_y")].idx_q]
    value = repr(float(lower - np.radians(beyond_deg)))
    assert np.radians(0.5) < MEASURED_LIMIT_SLACK < np.radians(3.0)
    robot = RobotModel.default("lumped", floating=True)
    for source, name in ((runs["sim"], "sim.csv"), (runs["walk"], "walk.csv")):
        rows = _rows(source)
        row = rows[len(rows) // 2]
        row["r_knee_y"] = value
        q = pin.neutral(m)
        q[:7] = [float(row[c]) for c in ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")]
        for j in robot.joint_names[1:]:
            q[m.joints[m.getJointId(j)].idx_q] = float(row[j])
        for side in "lr":  # the sole columns stay the FK of the edited joints
            p = robot.frame_placement(q, f"{side}_sole").translation
            row.update({f"{side}_sole_{a}": repr(float(v)) for a, v in zip("xyz", p)})
        edited = _write(tmp_path / name, rows)
        if read and name == "sim.csv":
            assert read_trajectory(edited).kind == "sim"
        else:
            with pytest.raises(InvalidInput, match=r"r_knee_y .* is outside its limits"):
                read_trajectory(edited)


# ---------------------------------------------------------------------------------------------- overlay
def test_overlay_puts_each_robot_at_its_own_rows_time_aligned(runs):
    sim_rows, plan_rows = _rows(runs["sim"]), _rows(runs["walk"])
    plan_t0 = float(plan_rows[0]["t"])
    scene = overlay_scene(read_trajectory(runs["sim"]), read_trajectory(runs["walk"]), rate=10.0)
    # The scene spans the sim (longer than the plan by the hold) and starts at the walk's first row.
    assert scene.times[0] == 0 and scene.times[-1] == pytest.approx(float(sim_rows[-1]["t"]))
    far = 0.0
    for k in (1, len(scene.times) // 2, len(scene.times) - 1):
        t = float(scene.times[k])
        sim = scene.solid(f"sim/robot/{LINK}").transforms[k]
        plan = scene.solid(f"plan/robot/{LINK}").transforms[k]
        assert np.abs(sim - _fk(_nearest_row(sim_rows, t), LINK)).max() < POSE_TOL
        assert np.abs(plan - _fk(_nearest_row(plan_rows, t + plan_t0), LINK)).max() < POSE_TOL
        far = max(far, float(np.linalg.norm(sim[:3, 3] - plan[:3, 3])))
    assert far > 0.05  # the fallen robot is far from its plan: two different robots are drawn
    # Translucent simulated robot, opaque plan; the fallen marker belongs to the simulated robot.
    sims = [s for s in scene.solids if s.name.startswith("sim/robot/")]
    plans = [s for s in scene.solids if s.name.startswith("plan/robot/")]
    assert len(sims) == len(plans) > 5
    assert all(s.rgba[3] < 0.5 for s in sims) and all(p.rgba[3] == 1.0 for p in plans)
    assert scene.solid("sim/fallen/marker").visible[-1]
    # ... and so are the materials the viewer sends (three.js: transparent, opacity < 1).
    materials = {}
    for c in scene_commands(scene):
        if c["type"] == "set_object" and "/robot/" in c["path"]:
            materials[c["path"]] = c["object"]["materials"][0]
    sim_m = [m for p, m in materials.items() if "/sim/robot/" in p]
    plan_m = [m for p, m in materials.items() if "/plan/robot/" in p]
    assert len(sim_m) == len(sims) and all(m["transparent"] and m["opacity"] < 0.5 for m in sim_m)
    assert len(plan_m) == len(plans) and all(not m["transparent"] and m["opacity"] == 1.0 for m in plan_m)


def test_overlay_offset_moves_only_the_simulated_robot(runs):
    sim, plan = read_trajectory(runs["sim"]), read_trajectory(runs["walk"])
    a = overlay_scene(sim, plan, rate=5.0)
    b = overlay_scene(sim, plan, rate=5.0, offset=0.4)
    moved = b.solid(f"sim/robot/{LINK}").transforms[:, :3, 3] - a.solid(f"sim/robot/{LINK}").transforms[:, :3, 3]
    assert np.allclose(moved, [0.0, 0.4, 0.0], atol=1e-12)
    assert np.array_equal(a.solid(f"plan/robot/{LINK}").transforms, b.solid(f"plan/robot/{LINK}").transforms)


def test_overlay_refuses_a_pair_that_is_not_a_sim_and_its_walk(runs, tmp_path):
    sim, plan = read_trajectory(runs["sim"]), read_trajectory(runs["walk"])
    with pytest.raises(InvalidInput, match="must be the walk CSV"):
        overlay_scene(sim, sim)
    with pytest.raises(InvalidInput, match="needs a sim CSV"):
        overlay_scene(plan, plan)
    with pytest.raises(InvalidInput, match="offset"):
        overlay_scene(sim, plan, offset=float("inf"))
    with pytest.raises(InvalidInput, match="opacity"):
        overlay_scene(sim, plan, opacity=0.0)


# -------------------------------------------------------------------------------------------------- CLI
def test_cli_sim_alone_and_with_its_plan(runs, tmp_path):
    r = sim_runs.cli("view", runs["sim"], "--html", tmp_path / "sim.html")
    assert r.returncode == 0, r.stderr
    assert "sim, fell at" in r.stdout and (tmp_path / "sim.html").is_file()
    out = tmp_path / "both.html"
    r = sim_runs.cli("view", runs["sim_up"], "--plan", runs["walk"], "--offset", "0.3", "--html", out)
    assert r.returncode == 0, r.stderr
    assert "sim + plan, stayed up" in r.stdout
    assert "(translucent, stayed up)" in out.read_text()  # the page's title


def _edited(runs, tmp_path, which: str, edit) -> Path:
    rows = _rows(runs[which])
    cols = list(rows[0])
    cols = edit(rows, cols) or cols
    return _write(tmp_path / f"edited_{which}.csv", rows, cols)


def _shift_times(rows, cols):
    for r in rows:
        r["t"] = repr(float(r["t"]) + 10.0)


def _swap_sides(rows, cols):
    for r in rows:
        r["phase"] = {"left": "right", "right": "left"}.get(r["phase"], r["phase"])


SUBPROCESS_CASE = "plan_is_a_sim"  # the bad-overlay case that runs as a subprocess (the others in-process)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("plan_is_a_sim", "must be the walk CSV"),
        ("trajectory_is_a_walk", "--plan needs a sim CSV"),
        ("plan_of_the_other_model", "the plan for the real model"),
        ("sim_without_a_joint", "r_knee_y"),
        ("times_do_not_overlap", "do not overlap"),
        ("another_plan", "was not simulated from"),
        ("offset_without_plan", "--offset"),
        ("offset_nan", "--offset"),
        ("plan_missing", "does not exist"),
    ],
)
def test_cli_bad_overlay_input_exits_2_with_one_line(runs, tmp_path, case, message, cli):
    """In this process (the ``cli`` fixture), but for one case run as the installed program (a subprocess)."""
    sim, walk = runs["sim"], runs["walk"]
    cases = {
        "plan_is_a_sim": lambda: [sim, "--plan", runs["sim_up"]],
        "trajectory_is_a_walk": lambda: [walk, "--plan", walk],
        "plan_of_the_other_model": lambda: [sim, "--plan", _real_walk(runs)],
        "sim_without_a_joint": lambda: [
            _edited(runs, tmp_path, "sim", lambda rows, c: [x for x in c if x != "r_knee_y"]),
            "--plan",
            walk,
        ],
        "times_do_not_overlap": lambda: [_edited(runs, tmp_path, "sim", _shift_times), "--plan", walk],
        "another_plan": lambda: [sim, "--plan", _edited(runs, tmp_path, "walk", _swap_sides)],
        "offset_without_plan": lambda: [sim, "--offset", "0.3"],
        "offset_nan": lambda: [sim, "--plan", walk, "--offset", "nan"],
        "plan_missing": lambda: [sim, "--plan", tmp_path / "nope.csv"],
    }
    args = cases[case]()
    out = tmp_path / "x.html"
    if case == SUBPROCESS_CASE:
        r = sim_runs.cli("view", *args, "--html", out)
    else:
        r = cli(["view", *args, "--html", out], cwd=sim_runs.ROOT)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert message in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()


def _real_walk(runs) -> Path:
    return sim_runs.walk(runs["folder"], model="real")
