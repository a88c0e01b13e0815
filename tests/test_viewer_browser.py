"""The viewer in a real browser: Debian's headless Chromium driven by Playwright, network blocked.

The exported HTML and the live server must both draw the robot where Pinocchio's FK puts it: the test
seeks the animation to a frame time, reads a link's world transform from the three.js scene and compares
it with an independent FK of the CSV row (1 mm), then paints one link a flat colour and counts its pixels
in a screenshot (and none once it is hidden). The overlay of a simulated run on its plan (``view SIM.csv
--plan WALK.csv``, inputs made by the real CLIs) is checked the same way for both robots, with the simulated
robot's materials translucent and its fallen marker and status following the sim CSV's fallen flag.
Skipped only when /usr/bin/chromium is absent (scripts/bootstrap.sh installs it).
"""

from __future__ import annotations

import csv
import io
import signal
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import sim_runs

from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.viewer import build_scene, export_html, overlay_scene, read_trajectory
from poppy_ctrl.viewer.marching import write_marching_walk

CHROMIUM = Path("/usr/bin/chromium")
# Headless Chromium: software WebGL (SwiftShader), and no background networking (the machine has no network).
FLAGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ROOT = Path(__file__).resolve().parents[1]
POSITION_TOL = 1e-3  # [m] link origin, browser vs FK
ROTATION_TOL = 1e-3  # max |R_browser - R_fk| entry
MIN_PIXELS = 50  # a link drawn in the 800x600 view covers at least this many pixels
PAGE_TIMEOUT = 30_000  # [ms]
LINK = "l_shin_0"  # the URDF visual compared with the FK
PAINTED = "l_foot_0"  # the visual painted magenta for the pixel count
OPAQUE_TOL = 1e-6  # an opaque material's opacity is 1 within this

pytestmark = [
    pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is absent (scripts/bootstrap.sh installs it)"),
    pytest.mark.timeout(180),
    pytest.mark.usefixtures("no_leaks"),  # no browser, driver or server process, no port left behind
]

_READ = """([path, t]) => {
  const v = window.__poppy_viewer();
  v.animator.pause(); v.animator.seek(t);
  const o = v.scene_tree.find(path).object;
  v.scene.updateMatrixWorld(true);
  const THREE = MeshCat.THREE;
  const rel = new THREE.Matrix4().copy(v.scene.matrixWorld).invert().multiply(o.matrixWorld);
  return Array.from(rel.elements);
}"""
_PAINT = """([path, visible]) => {
  const v = window.__poppy_viewer();
  const node = v.scene_tree.find(path);
  node.object.traverse(o => { if (o.isMesh) o.material = new MeshCat.THREE.MeshBasicMaterial({color: 0xff00ff}); });
  node.object.visible = visible;
  v.render();
  return true;
}"""


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    folder = tmp_path_factory.mktemp("browser")
    path = folder / "walk.csv"
    write_marching_walk(path, duration=2.0)
    return path


_MATERIALS = """([path]) => {
  const out = [];
  window.__poppy_viewer().scene_tree.find(path).object.traverse(o => {
    if (o.isMesh) out.push([o.material.transparent, o.material.opacity]);
  });
  return out;
}"""
_VISIBLE = """([path, t]) => {
  const v = window.__poppy_viewer();
  v.animator.pause(); v.animator.seek(t);
  return v.scene_tree.find(path).object.visible;
}"""


@pytest.fixture(scope="module")
def sim_pair(tmp_path_factory):
    """(sim CSV, walk CSV): a one-step walk in place and its replay at P 32, which falls (the real CLIs)."""
    folder = tmp_path_factory.mktemp("sim")
    walk = sim_runs.walk(folder)
    return sim_runs.simulate(walk, folder / "sim.csv"), walk


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def _fk_visual(path: Path, t: float, name: str, t0: float = 0.0) -> np.ndarray:
    """World placement of visual ``name`` at the CSV row nearest ``t0 + t`` [s] by Pinocchio (independent of
    the viewer); ``t0`` = the file's time at the scene's t = 0."""
    r = min(_rows(path), key=lambda r: abs(float(r["t"]) - t0 - t))
    robot = RobotModel.default("lumped", floating=True)
    m = robot.model
    q = pin.neutral(m)
    q[:7] = [float(r[c]) for c in ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")]
    for j in robot.joint_names[1:]:
        q[m.joints[m.getJointId(j)].idx_q] = float(r[j])
    geom = pin.buildGeomFromUrdfString(m, robot.urdf_text, pin.GeometryType.VISUAL)
    gd, d = pin.GeometryData(geom), m.createData()
    pin.forwardKinematics(m, d, q)
    pin.updateGeometryPlacements(m, d, geom, gd)
    return gd.oMg[geom.getGeometryId(name)].homogeneous


def _magenta_pixels(png: bytes) -> int:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 200) & (g < 60) & (b > 200)).sum())


def _check_link(page, path: list[str], csv_path: Path, t: float, t0: float = 0.0) -> np.ndarray:
    """The link at ``path`` is drawn at the FK of the CSV row at scene time ``t`` (1 mm); its position."""
    m = np.array(page.evaluate(_READ, [path, t])).reshape(4, 4).T
    fk = _fk_visual(csv_path, t, path[-1], t0)
    assert np.abs(m[:3, 3] - fk[:3, 3]).max() < POSITION_TOL, (path, t, m[:3, 3], fk[:3, 3])
    assert np.abs(m[:3, :3] - fk[:3, :3]).max() < ROTATION_TOL, (path, t)
    return m[:3, 3]


def _check_overlay_page(page, sim: Path, walk: Path, scene_times: np.ndarray) -> None:
    """Both robots at their own rows' FK before and after the fall; the simulated one translucent; its
    fallen marker shown exactly when the sim CSV says it has fallen."""
    sim_rows = _rows(sim)
    plan_t0 = float(_rows(walk)[0]["t"])
    fall = next(float(r["t"]) for r in sim_rows if r["fallen"] == "1")
    before = float(scene_times[scene_times < fall][len(scene_times[scene_times < fall]) // 2])
    after = float(scene_times[-2])
    for t in (before, after):
        p_sim = _check_link(page, ["poppy", "sim", "robot", LINK], sim, t)
        p_plan = _check_link(page, ["poppy", "plan", "robot", LINK], walk, t, plan_t0)
        fallen = min(sim_rows, key=lambda r: abs(float(r["t"]) - t))["fallen"] == "1"
        assert page.evaluate(_VISIBLE, [["poppy", "sim", "fallen", "marker"], t]) is fallen
    assert np.linalg.norm(p_sim - p_plan) > 0.05  # after the fall the two robots are apart
    sim_m = page.evaluate(_MATERIALS, [["poppy", "sim", "robot"]])
    plan_m = page.evaluate(_MATERIALS, [["poppy", "plan", "robot"]])
    assert len(sim_m) == len(plan_m) > 5
    assert all(transparent and opacity < 1 - OPAQUE_TOL for transparent, opacity in sim_m), sim_m
    assert all(not transparent and abs(opacity - 1) < OPAQUE_TOL for transparent, opacity in plan_m), plan_m


def _check_page(page, walk: Path, scene_times: np.ndarray) -> None:
    # Two frames of the animation: the link is where the FK puts it, and it moves between them.
    seen = []
    for t in (float(scene_times[len(scene_times) // 3]), float(scene_times[2 * len(scene_times) // 3])):
        m = np.array(page.evaluate(_READ, [["poppy", "robot", LINK], t])).reshape(4, 4).T
        fk = _fk_visual(walk, t, LINK)
        assert np.abs(m[:3, 3] - fk[:3, 3]).max() < POSITION_TOL, (t, m[:3, 3], fk[:3, 3])
        assert np.abs(m[:3, :3] - fk[:3, :3]).max() < ROTATION_TOL
        seen.append(m[:3, 3])
    assert np.linalg.norm(seen[0] - seen[1]) > 5 * POSITION_TOL  # the animation moves the robot
    # The robot is rendered: the painted foot covers pixels, and none once hidden.
    blank = page.screenshot()
    assert len(set(blank[::97])) > 10  # not a uniformly white (failed WebGL) page
    page.evaluate(_PAINT, [["poppy", "robot", PAINTED], True])
    shown = _magenta_pixels(page.screenshot())
    page.evaluate(_PAINT, [["poppy", "robot", PAINTED], False])
    hidden = _magenta_pixels(page.screenshot())
    assert shown >= MIN_PIXELS and hidden == 0, (shown, hidden)


def _browser(p, profile: str):
    return p.chromium.launch_persistent_context(
        profile, executable_path=str(CHROMIUM), headless=True, args=FLAGS, viewport={"width": 800, "height": 600}
    )


def test_exported_html_draws_the_robot_at_its_fk_offline(walk, tmp_path, no_leaks):
    from playwright.sync_api import sync_playwright

    scene = build_scene(read_trajectory(walk))
    html = tmp_path / "walk.html"
    export_html(scene, html)
    requests: list[str] = []
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = _browser(p, profile)
        try:
            page = ctx.new_page()

            def route(r):
                requests.append(r.request.url)
                r.continue_() if r.request.url.startswith("file://") else r.abort()

            page.route("**/*", route)
            page.goto(html.as_uri())
            page.wait_for_function("window.poppyViewer !== undefined", timeout=PAGE_TIMEOUT)
            page.evaluate("() => { window.__poppy_viewer = () => window.poppyViewer.viewer; }")
            assert page.evaluate("() => window.poppyViewer.duration") == pytest.approx(scene.times[-1], abs=1e-6)
            _check_page(page, walk, scene.times)
            # The page's own controls: the slider seeks the animation.
            t = float(scene.times[len(scene.times) // 2])
            page.evaluate(f"() => {{ const s = document.getElementById('poppy-slider'); s.value = {t};"
                          " s.dispatchEvent(new Event('input')); }")  # fmt: skip
            assert page.evaluate("() => window.poppyViewer.time()") == pytest.approx(t, abs=1e-3)
        finally:
            ctx.close()
    assert [u for u in requests if not u.startswith("file://")] == []  # it asked for nothing from outside


def test_exported_overlay_draws_plan_and_translucent_sim_at_their_fk(sim_pair, tmp_path, no_leaks):
    from playwright.sync_api import sync_playwright

    sim, walk = sim_pair
    scene = overlay_scene(read_trajectory(sim), read_trajectory(walk))
    html = tmp_path / "overlay.html"
    export_html(scene, html)
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = _browser(p, profile)
        try:
            page = ctx.new_page()
            page.route("**/*", lambda r: r.continue_() if r.request.url.startswith("file://") else r.abort())
            page.goto(html.as_uri())
            page.wait_for_function("window.poppyViewer !== undefined", timeout=PAGE_TIMEOUT)
            page.evaluate("() => { window.__poppy_viewer = () => window.poppyViewer.viewer; }")
            _check_overlay_page(page, sim, walk, scene.times)
            # The page's status line follows the fall.
            page.evaluate("() => window.poppyViewer.seek(0)")
            assert "up" in page.evaluate("() => window.poppyViewer.status()")
            page.evaluate(f"() => window.poppyViewer.seek({float(scene.times[-1])})")
            assert "FALLEN" in page.evaluate("() => window.poppyViewer.status()")
            assert "FALLEN" in page.inner_text("#poppy-status")
        finally:
            ctx.close()


def _start_view(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "poppy_ctrl", "view", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def test_live_server_draws_the_overlay(sim_pair, no_leaks):
    from playwright.sync_api import sync_playwright

    sim, walk = sim_pair
    scene = overlay_scene(read_trajectory(sim), read_trajectory(walk))
    proc = _start_view([sim, "--plan", walk])
    try:
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(40)
        assert line and "http://127.0.0.1:" in line[0] and "sim + plan" in line[0], line
        url = "http://" + line[0].split("http://")[1].split()[0]
        port = int(url.split(":")[2].split("/")[0])
        no_leaks.append(port)
        allowed = (f"http://127.0.0.1:{port}/", f"ws://127.0.0.1:{port}/")
        with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
            ctx = _browser(p, profile)
            try:
                page = ctx.new_page()
                page.route("**/*", lambda r: r.continue_() if r.request.url.startswith(allowed) else r.abort())
                page.goto(url)
                page.wait_for_function(
                    "() => typeof viewer !== 'undefined' && viewer.animator.actions.length > 0", timeout=PAGE_TIMEOUT
                )
                page.evaluate("() => { window.__poppy_viewer = () => viewer; }")
                _check_overlay_page(page, sim, walk, scene.times)
            finally:
                ctx.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


def test_live_server_draws_the_robot_and_stops(walk, no_leaks):
    from playwright.sync_api import sync_playwright

    scene = build_scene(read_trajectory(walk))
    proc = subprocess.Popen(
        [sys.executable, "-m", "poppy_ctrl", "view", str(walk)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        line: list[str] = []
        reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(40)
        assert line and "http://127.0.0.1:" in line[0], line
        url = "http://" + line[0].split("http://")[1].split()[0]
        port = int(url.split(":")[2].split("/")[0])
        no_leaks.append(port)
        allowed = (f"http://127.0.0.1:{port}/", f"ws://127.0.0.1:{port}/")
        outside: list[str] = []
        with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
            ctx = _browser(p, profile)
            try:
                page = ctx.new_page()

                def route(r):
                    ok = r.request.url.startswith(allowed)
                    if not ok:
                        outside.append(r.request.url)
                    r.continue_() if ok else r.abort()

                page.route("**/*", route)
                page.goto(url)
                page.wait_for_function(
                    "() => typeof viewer !== 'undefined' && viewer.animator.actions.length > 0", timeout=PAGE_TIMEOUT
                )
                page.evaluate("() => { window.__poppy_viewer = () => viewer; }")
                _check_page(page, walk, scene.times)
            finally:
                ctx.close()
        assert outside == []
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()
        proc.stderr.close()


FRAME_NDC = 1.0  # a point inside the picture has |x|, |y| <= this in normalised device coordinates
_FRAMING = """([t]) => {
  const v = window.poppyViewer.viewer; v.animator.pause(); v.animator.seek(t);
  v.scene.updateMatrixWorld(true); v.camera.updateMatrixWorld(true);
  const THREE = MeshCat.THREE; const out = {};
  const ground = v.scene_tree.find(['poppy', 'ground']).object;
  v.scene_tree.find(['poppy']).object.traverse(o => {
    if (!(o.isMesh || o.isLine || o.isPoints) || !o.visible || o === ground || ground.children.includes(o)) return;
    const b = new THREE.Box3().setFromObject(o); if (b.isEmpty()) return;
    let worst = 0;
    for (const x of [b.min.x, b.max.x]) for (const y of [b.min.y, b.max.y]) for (const z of [b.min.z, b.max.z]) {
      const p = new THREE.Vector3(x, y, z).project(v.camera); worst = Math.max(worst, Math.abs(p.x), Math.abs(p.y)); }
    const name = o.parent ? o.parent.name || o.name : o.name; out[name] = Math.max(out[name] || 0, worst);
  });
  return out;
}"""


def test_default_camera_frames_the_whole_robot_and_its_footprints(tmp_path, no_leaks):
    """The forward walk (the longest footprint path): every visible robot part and footprint, at the start, the
    middle and the end of the animation, lies inside the 800x600 picture (before, the torso left its top)."""
    from playwright.sync_api import sync_playwright

    from poppy_ctrl.cli import main

    walk = tmp_path / "walk.csv"
    assert main(["walk", str(ROOT / "tasks/walk_forward_paper.toml"), "--out", str(walk)]) == 0
    scene = build_scene(read_trajectory(walk))
    html = tmp_path / "walk.html"
    export_html(scene, html)
    with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        ctx = _browser(p, profile)
        try:
            page = ctx.new_page()
            page.goto(html.as_uri())
            page.wait_for_function("window.poppyViewer !== undefined", timeout=PAGE_TIMEOUT)
            for t in (0.0, float(scene.times[len(scene.times) // 2]), float(scene.times[-1])):
                worst = page.evaluate(_FRAMING, [t])
                assert len(worst) > 10, worst
                outside = {k: v for k, v in worst.items() if v > FRAME_NDC}
                assert not outside, (t, outside)
        finally:
            ctx.close()
