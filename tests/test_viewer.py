"""poppy_ctrl.viewer without a browser: readers, scene geometry against Pinocchio, HTML export, the CLI.

Browser tests (the HTML and the live server in Chromium) are in test_viewer_browser.py.
"""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.viewer import build_scene, export_html, figure2_scene, read_trajectory, write_ik_paths
from poppy_ctrl.viewer.marching import write_marching_walk
from poppy_ctrl.viewer.trajectory import detect_kind

ROOT = Path(__file__).resolve().parents[1]
POSE_TOL = 1e-9  # [m] scene transforms vs an independent Pinocchio FK
GROUND_TOL = 1e-6  # [m]
CLI_TIMEOUT = 60  # [s] per CLI subprocess

pytestmark = pytest.mark.usefixtures("no_leaks")  # no test may leave a server process or a port behind


def _cli(*args, timeout=CLI_TIMEOUT):
    return subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", *map(str, args)], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )


def _make(*args) -> None:
    """``poppy-ctrl ARGS`` in this process, for a test's input file (a subprocess would add only its start-up)."""
    from poppy_ctrl.cli import main

    assert main([str(a) for a in args]) == 0, args


@pytest.fixture(scope="module")
def walk_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("walk") / "walk.csv"
    write_marching_walk(path, duration=3.0)
    return path


@pytest.fixture(scope="module")
def swing_csv(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("swing") / "swing.csv"
    _make("swing", "--out", out, "--units", "deg")
    return out


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _visual_world(robot: RobotModel, q: np.ndarray, name: str) -> np.ndarray:
    """World placement of the URDF visual ``name`` by an independent Pinocchio FK."""
    geom = pin.buildGeomFromUrdfString(robot.model, robot.urdf_text, pin.GeometryType.VISUAL)
    gdata = pin.GeometryData(geom)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, geom, gdata)
    return gdata.oMg[geom.getGeometryId(name)].homogeneous


# --------------------------------------------------------------------------------------------- readers
def test_walk_is_read_by_its_columns_and_drawn_at_the_fk_of_each_frame(walk_csv):
    traj = read_trajectory(walk_csv)
    assert traj.kind == "walk" and traj.robot.floating
    scene = build_scene(traj, rate=10.0)
    rows = _rows(walk_csv)
    robot = RobotModel.default("lumped", floating=True)
    keep = [int(np.argmin(np.abs(traj.t - t))) for t in scene.times + traj.t[0]]
    for k in (0, len(keep) // 2, len(keep) - 1):
        r = rows[keep[k]]
        q = robot.neutral()
        q[:7] = [float(r[c]) for c in ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")]
        for j in robot.joint_names[1:]:
            q[robot.model.joints[robot.model.getJointId(j)].idx_q] = float(r[j])
        for name in ("l_shin_0", "r_foot_0", "pelvis_0"):
            assert np.allclose(scene.solid(f"robot/{name}").transforms[k], _visual_world(robot, q, name), atol=POSE_TOL)
    # The file's CoM, planned ZMP and soles are drawn; the ground and a support polygon per phase.
    names = [line.name for line in scene.lines]
    assert {"com/trace", "com/ground", "zmp/planned", "paths/l_sole", "paths/r_sole"} <= set(names)
    assert any(n.startswith("footprints/") for n in names)
    phases = [p.name.split("_", 1)[1] for p in scene.patches]
    assert {"double", "l_sole", "r_sole"} <= set(phases)
    assert scene.ground and all(abs(p.points[:, 2]).max() < 2e-3 for p in scene.patches)


def test_display_rate_subsamples_frames(walk_csv):
    traj = read_trajectory(walk_csv)
    scene = build_scene(traj, rate=10.0)
    assert len(traj.t) == 151 and len(scene.times) == 31
    assert np.allclose(np.diff(scene.times), 0.1)


def test_swing_in_degrees_puts_the_start_sole_on_the_ground(swing_csv):
    traj = read_trajectory(swing_csv, units="deg")
    assert traj.kind == "swing" and not traj.robot.floating
    rows = _rows(swing_csv)
    assert abs(traj.soles["l_sole"][0, 2]) < GROUND_TOL
    assert abs(traj.soles["r_sole"][:, 2]).max() < GROUND_TOL  # the mirrored stance sole stays on the ground
    lift = traj.soles["l_sole"][:, 2] - (np.array([float(r["foot_z"]) for r in rows]) - float(rows[0]["foot_z"]))
    assert np.abs(lift).max() < 1e-6  # the file's sole heights, shifted onto the ground
    scene = build_scene(traj)
    assert any(p.name.endswith("_r_sole") for p in scene.patches)  # single support on the stance sole


def test_swing_in_degrees_read_as_radians_is_refused_suggesting_degrees(swing_csv, tmp_path):
    with pytest.raises(InvalidInput, match=r"units rad: .* made for units deg"):  # the file names its units
        read_trajectory(swing_csv, units="rad")
    lines = swing_csv.read_text().splitlines()
    old = tmp_path / "old.csv"  # a file without the metadata line: its degrees read as radians are refused
    old.write_text("\n".join([lines[0], *lines[2:]]) + "\n")
    with pytest.raises(InvalidInput, match="--units deg"):
        read_trajectory(old)


def test_ik_csv_is_one_frame_per_target(tmp_path):
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n0.02,0.07,-0.33\n-0.03,0.09,-0.3\n")
    out = tmp_path / "ik.csv"
    _make("ik", "--targets", targets, "--out", out)
    traj = read_trajectory(out)
    assert traj.kind == "ik" and len(traj.t) == 2 and traj.targets.shape == (2, 3)
    scene = build_scene(traj)
    assert len(scene.times) == 2 and not scene.ground
    assert [c.name for c in scene.clouds] == ["targets/reached"]


def test_ik_paths_round_trip_and_figure2_scene(tmp_path, left_leg):
    target = left_leg.fk(np.radians([10, 5, -30, 50, -20]))
    scene = figure2_scene(left_leg, target, workspace_points=200)
    methods = [line.name.split("/")[1] for line in scene.lines if line.name.startswith("ik_paths/")]
    assert len(methods) == 4 and "QP_IK" in methods and "Placo" in methods
    assert any(c.name == "workspace" and len(c.points) == 200 for c in scene.clouds)
    # Every drawn iterate of the robot is the FK of the method's own path: the tip ends where its path ends.
    from poppy_ctrl.viewer.figure2 import figure2_results

    results = figure2_results(left_leg, target)
    path = tmp_path / "paths.csv"
    write_ik_paths(path, results)
    traj = read_trajectory(path)
    assert traj.kind == "ik_paths" and list(traj.paths) == list(results)
    for label, r in results.items():
        assert np.allclose(traj.paths[label], r.tip_path)
    assert np.allclose(traj.targets[0], target)


def test_table4_figure2_paths_are_read_in_the_pelvis_frame(tmp_path):
    from poppy_ctrl.kinematics.frames import pelvis_to_paper

    p = np.array([0.02, 0.07, -0.35])
    cm = pelvis_to_paper(p)
    path = tmp_path / "figure2_paths.csv"
    path.write_text(f"start,run,iteration,X_cm,Y_cm,Z_cm\nzero,ccd,0,{cm[0]},{cm[1]},{cm[2]}\n")
    traj = read_trajectory(path)
    assert traj.kind == "figure2" and np.allclose(traj.paths["ccd (zero)"][0], p)


@pytest.mark.parametrize(
    ("header", "missing"),
    [
        ("t,phase,base_x,base_y,base_z,base_qx,base_qy,base_qz", "base_qw"),
        ("t,foot_x,foot_y", "foot_z"),
        ("x,y,z,converged,error_m", "iterations"),
        ("a,b,c", None),
    ],
)
def test_an_unknown_file_names_what_is_missing(header, missing):
    with pytest.raises(InvalidInput, match="lacks the column") as e:
        detect_kind(header.split(","), "f.csv")
    if missing:
        assert missing in str(e.value)


def test_walk_without_a_joint_column_is_refused_naming_it(walk_csv, tmp_path):
    rows = _rows(walk_csv)
    cols = [c for c in rows[0] if c != "r_knee_y"]
    bad = tmp_path / "bad.csv"
    with bad.open("w", newline="") as f:
        w = csv.DictWriter(f, cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    with pytest.raises(InvalidInput, match="r_knee_y"):
        read_trajectory(bad)


def test_walk_with_a_non_unit_quaternion_is_refused(walk_csv, tmp_path):
    text = walk_csv.read_text().splitlines()
    header = text[0].split(",")
    cells = text[1].split(",")
    cells[header.index("base_qw")] = "2.0"
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([text[0], ",".join(cells), *text[2:]]) + "\n")
    with pytest.raises(InvalidInput, match="quaternion"):
        read_trajectory(bad)


def test_walk_with_an_unknown_phase_is_refused(walk_csv, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text(walk_csv.read_text().replace(",double,", ",both,", 1))
    with pytest.raises(InvalidInput, match="phase"):
        read_trajectory(bad)


def test_decreasing_times_are_refused(walk_csv, tmp_path):
    lines = walk_csv.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([lines[0], lines[2], lines[1], *lines[3:]]) + "\n")
    with pytest.raises(InvalidInput, match="times must increase"):
        read_trajectory(bad)


@pytest.mark.parametrize("model", ["paper", "real"])
def test_each_model_is_drawn_at_its_own_fk(tmp_path, model):
    path = tmp_path / "walk.csv"
    write_marching_walk(path, duration=1.0, model=model)
    traj = read_trajectory(path, model=model)
    scene = build_scene(traj, rate=5.0)
    robot = RobotModel.default("lumped", floating=True, model=model)
    assert np.allclose(scene.solid("robot/l_shin_0").transforms[-1], _visual_world(robot, traj.q[-1], "l_shin_0"))
    other = RobotModel.default("lumped", floating=True, model="real" if model == "paper" else "paper")
    assert not np.allclose(scene.solid("robot/l_shin_0").transforms[-1], _visual_world(other, traj.q[-1], "l_shin_0"))


# ------------------------------------------------------------------------------------------------- HTML
def test_html_is_self_contained_and_small(walk_csv, tmp_path):
    out = tmp_path / "walk.html"
    size = export_html(build_scene(read_trajectory(walk_csv)), out)
    text = out.read_text()
    assert size == out.stat().st_size < 3_000_000
    assert "MeshCat.Viewer" in text and "poppyViewer" in text
    assert "http://" not in text.split("<script>")[0] and 'src="' not in text  # nothing loaded from elsewhere


# -------------------------------------------------------------------------------------------------- CLI
def test_cli_html(walk_csv, tmp_path, no_leaks):
    out = tmp_path / "w.html"
    r = _cli("view", walk_csv, "--html", out)
    assert r.returncode == 0, r.stderr
    assert "MB" in r.stdout and out.is_file()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--speed", "0"], "--speed"),
        (["--speed", "nan"], "--speed"),
        (["--rate", "-1"], "display rate"),
        (["--port", "70000"], "--port"),
        (["--model", "human"], "--model"),
        (["--port", "7000"], "--port"),  # --port is for the live viewer only
    ],
)
def test_cli_bad_options_exit_2_without_output(walk_csv, tmp_path, args, message, cli):
    out = tmp_path / "w.html"
    r = cli(["view", walk_csv, "--html", out, *args], cwd=ROOT)  # in-process
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()


def test_cli_real_model_swing(tmp_path):
    swing = tmp_path / "swing.csv"
    _make("swing", "--model", "real", "--out", swing)
    r = _cli("view", swing, "--model", "real", "--html", tmp_path / "s.html")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s.html").is_file()


def test_cli_unknown_file_exits_2_naming_the_missing_columns(tmp_path, cli):
    bad = tmp_path / "x.csv"
    bad.write_text("t,foot_x,foot_y\n0,0,0\n")
    r = cli(["view", bad, "--html", tmp_path / "x.html"], cwd=ROOT)  # in-process
    assert r.returncode == 2 and "foot_z" in r.stderr and not (tmp_path / "x.html").exists()


@pytest.mark.timeout(90)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_cli_server_stops_on_signal_leaving_nothing(walk_csv, sig, no_leaks):
    import psutil

    proc = subprocess.Popen(
        [sys.executable, "-m", "poppy_ctrl", "view", str(walk_csv)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        line = _read_line(proc, 40.0)
        assert "http://127.0.0.1:" in line, line
        port = int(line.split("http://127.0.0.1:")[1].split("/")[0])
        no_leaks.append(port)
        children = psutil.Process(proc.pid).children(recursive=True)
        assert children, "the viewer runs its server as a child process"
        listening = {
            c.laddr.port: c.laddr.ip
            for ch in children
            for c in ch.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN
        }
        assert listening and set(listening.values()) == {"127.0.0.1"}, listening  # loopback only
        proc.send_signal(sig)
        assert proc.wait(20) == (130 if sig == signal.SIGINT else 0)  # Ctrl-C is an interruption
        assert not any(ch.is_running() and ch.status() != psutil.STATUS_ZOMBIE for ch in children)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


def test_cli_port_in_use_names_the_port(walk_csv):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = _cli("view", walk_csv, "--port", str(port))
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and f"port {port}" in lines[0] and "in use" in lines[0], r.stderr


def test_cli_non_loopback_host_warns_in_one_line(walk_csv):
    # 192.0.2.1 (TEST-NET-1) is no interface of this machine: the warning comes, then the bind fails, naming it;
    # nothing listens beyond loopback in a test.
    r = _cli("view", walk_csv, "--host", "192.0.2.1", "--port", "1")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 2, r.stderr
    assert "warning" in lines[0] and "192.0.2.1" in lines[0] and "192.0.2.1" in lines[1]


@pytest.mark.parametrize(
    "host, loopback", [("127.0.0.1", True), ("::1", True), ("localhost", True), ("0.0.0.0", False)]
)
def test_loopback_hosts_are_recognised(host, loopback):
    from poppy_ctrl.cli.view import _is_loopback

    assert _is_loopback(host) is loopback


def _read_line(proc: subprocess.Popen, timeout: float) -> str:
    """The first stdout line of ``proc`` within ``timeout`` [s] (a reader thread: never blocks the test)."""
    import threading

    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(timeout)
    if not out:
        proc.kill()
        raise AssertionError(f"no output within {timeout} s")
    return out[0]


def test_server_command_timeout_when_server_is_gone(no_leaks):
    from poppy_ctrl.viewer import MeshcatServer, ViewerServerError

    server = MeshcatServer()
    try:
        no_leaks.append(int(server.web_url.split(":")[2].split("/")[0]))
        server.proc.kill()
        server.proc.wait(10)
        t0 = time.monotonic()
        with pytest.raises(ViewerServerError):
            server.send({"type": "delete", "path": "/poppy"})
        assert time.monotonic() - t0 < 15
    finally:
        server.close()
