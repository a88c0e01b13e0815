"""experiments/viewer_example.py (a demo step): its HTML files and the CSVs they were drawn from."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from poppy_ctrl.viewer import read_trajectory

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "viewer_example.py"
MAX_HTML_BYTES = 5_000_000  # "a few MB"


def _main():
    spec = importlib.util.spec_from_file_location("viewer_example", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_viewer_example_writes_each_animation_and_its_data(tmp_path, no_leaks):
    assert _main()(["--out", str(tmp_path)]) == 0
    for name in ("swing_left", "figure2", "walk_forward", "walk_forward_sim"):
        html = tmp_path / f"{name}.html"
        assert 0 < html.stat().st_size < MAX_HTML_BYTES, name
        assert "MeshCat.Viewer" in html.read_text()
    paths = read_trajectory(tmp_path / "figure2_paths.csv")
    assert paths.kind == "ik_paths" and len(paths.paths) == 4  # CCD, Jacobian, QP IK, Placo
    assert read_trajectory(tmp_path / "swing_left.csv").kind == "swing"
    walk = read_trajectory(tmp_path / "walk_forward.csv")
    assert walk.kind == "walk" and walk.duration == 5.94, "the shipped forward walk: 6 steps of 0.35 + 0.45 s, 5.94 s"
    sim = read_trajectory(tmp_path / "walk_forward_sim.csv")
    assert sim.kind == "sim" and sim.fall_time is None, "the closed loop keeps the forward walk up at P 128"
    report = (tmp_path / "viewer_example.md").read_text()
    assert all(f"[{n}.html]" in report for n in ("swing_left", "figure2", "walk_forward", "walk_forward_sim"))
