"""``view --style meshes --meshes DIR``: meshes read at run time from a poppy-humanoid-like folder. The test
writes its own tiny checkout (a two-link URDF and a tetrahedron STL): nothing of the official meshes is used."""

from __future__ import annotations

import struct
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.viewer import build_scene, read_trajectory
from poppy_ctrl.viewer.marching import write_marching_walk
from poppy_ctrl.viewer.meshes import R_OFFICIAL, load_meshes, with_meshes
from poppy_ctrl.viewer.scene import DISPLAY_RATE, display_indices

POSE_TOL = 1e-9  # [m] a mesh vertex drawn vs its expected world position
SHIN_ORIGIN = (0.0665, -0.005, -0.206)  # [m] the official frame's l_shin joint origin (x left, -y forward)
VISUAL_RPY = (0.3, -0.2, 0.1)  # [rad] the test mesh's visual origin
TETRA = np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.05]])


def _stl(vertices: np.ndarray) -> bytes:
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
    out = bytearray(b"test tetrahedron".ljust(80, b" ")) + struct.pack("<I", len(faces))
    for f in faces:
        out += struct.pack("<3f", 0, 0, 0) + b"".join(struct.pack("<3f", *vertices[i]) for i in f) + b"\0\0"
    return bytes(out)


def _checkout(root: Path) -> Path:
    (root / "hardware/URDF/robots").mkdir(parents=True)
    (root / "hardware/URDF/meshes").mkdir()
    (root / "hardware/URDF/meshes/l_shin_visual.STL").write_bytes(_stl(TETRA))
    inertial = (
        '<inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>'
    )
    x, y, z = SHIN_ORIGIN
    r, p, yaw = VISUAL_RPY
    (root / "hardware/URDF/robots/Poppy_Humanoid.URDF").write_text(
        f"""<robot name="Poppy_Humanoid">
  <link name="pelvis">{inertial}</link>
  <link name="l_shin">{inertial}
    <visual><origin xyz="0.01 0 0" rpy="{r} {p} {yaw}"/>
      <geometry><mesh filename="package://meshes/l_shin_visual.STL"/></geometry></visual></link>
  <joint name="l_knee_y" type="revolute"><parent link="pelvis"/><child link="l_shin"/>
    <origin xyz="{x} {y} {z}" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>"""
    )
    return root


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    root = tmp_path_factory.mktemp("meshes")
    walk = root / "walk.csv"
    write_marching_walk(walk, duration=1.0)
    return walk, _checkout(root / "poppy-humanoid")


def test_a_link_mesh_follows_its_link(files):
    walk, checkout = files
    traj = read_trajectory(walk)
    scene = with_meshes(build_scene(traj), traj.robot, load_meshes(checkout, traj.robot))
    kinds = {s.name: s.kind for s in scene.solids}
    assert kinds["robot/l_shin_mesh"] == "mesh" and not any(n.startswith("robot/l_shin_") and n != "robot/l_shin_mesh"
                                                             for n in kinds)  # fmt: skip
    assert kinds["robot/r_shin_0"] != "mesh"  # no mesh for it in the folder: its box stays
    solid = scene.solid("robot/l_shin_mesh")
    assert solid.mesh == _stl(TETRA)
    # Expected: the official zero pose (pelvis at the origin, l_shin at SHIN_ORIGIN, visual origin), turned into
    # our frame and aligned at the pelvis, then carried by our l_shin from our zero pose to the frame's pose.
    m = traj.robot.model
    d = m.createData()
    pin.framesForwardKinematics(m, d, pin.neutral(m))
    ours0 = d.oMf[m.getFrameId("l_shin")].homogeneous
    A = np.eye(4)
    A[:3, :3] = R_OFFICIAL
    A[:3, 3] = d.oMf[m.getFrameId("pelvis")].translation
    off0 = np.eye(4)
    off0[:3, 3] = SHIN_ORIGIN
    vis = np.eye(4)
    vis[:3, :3] = pin.rpy.rpyToMatrix(*VISUAL_RPY)
    vis[:3, 3] = (0.01, 0, 0)
    frames = display_indices(traj.t, DISPLAY_RATE)  # the rows build_scene draws
    assert len(frames) == len(scene.times)
    for k in (0, len(scene.times) // 2, len(scene.times) - 1):
        pin.framesForwardKinematics(m, d, traj.q[frames[k]])
        link = d.oMf[m.getFrameId("l_shin")].homogeneous
        for v in TETRA:
            expected = link @ np.linalg.inv(ours0) @ A @ off0 @ vis @ np.append(v, 1)
            drawn = solid.transforms[k] @ np.append(v, 1)
            assert np.abs(drawn - expected).max() < POSE_TOL, (k, v)


def test_refusals(files, tmp_path, capsys):
    walk, checkout = files
    html = tmp_path / "w.html"
    assert main(["view", str(walk), "--html", str(html), "--style", "meshes"]) == 2
    assert "--meshes" in capsys.readouterr().err
    assert main(["view", str(walk), "--html", str(html), "--meshes", str(checkout)]) == 2
    assert "--style meshes" in capsys.readouterr().err
    assert main(["view", str(walk), "--html", str(html), "--style", "meshes", "--meshes", str(tmp_path)]) == 2
    assert "Poppy_Humanoid.URDF" in capsys.readouterr().err and not html.exists()
    with pytest.raises(InvalidInput, match="not a folder"):
        load_meshes(walk, read_trajectory(walk).robot)


CHROMIUM = Path("/usr/bin/chromium")


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is absent")
def test_the_browser_draws_the_mesh(files, tmp_path, no_leaks):
    from playwright.sync_api import sync_playwright

    walk, checkout = files
    html = tmp_path / "w.html"
    assert main(["view", str(walk), "--html", str(html), "--style", "meshes", "--meshes", str(checkout)]) == 0
    flags = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu"]
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = p.chromium.launch_persistent_context(profile, executable_path=str(CHROMIUM), headless=True, args=flags)
        try:
            page = ctx.new_page()
            page.goto(html.as_uri())
            page.wait_for_function("window.poppyViewer !== undefined", timeout=30_000)
            count = page.evaluate(
                """() => { let n = 0; window.poppyViewer.viewer.scene_tree.find(['poppy', 'robot', 'l_shin_mesh'])
                .object.traverse(o => { if (o.isMesh) n += o.geometry.attributes.position.count; }); return n; }"""
            )
        finally:
            ctx.close()
    assert count == 12  # the STL's four triangles, parsed by three.js
