"""Long trajectories in ``poppy-ctrl view``: refused with their size beyond MAX_FRAMES display frames, decimated
with ``--every N``, and stage progress on a terminal (only there) while a large file is read."""

from __future__ import annotations

import os
import pty
import subprocess
import sys
from pathlib import Path

import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.cli.common import PROGRESS_MIN_BYTES
from poppy_ctrl.cli.view import MAX_FRAMES
from poppy_ctrl.viewer.marching import write_marching_walk

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 300  # [s] a subprocess reading the long file (~15 s on a loaded 2-core machine)
LONG_S = 420.0  # [s] at the default 25 Hz: 10501 display frames, just over MAX_FRAMES


@pytest.fixture(scope="module")
def long_csv(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("long") / "long.csv"
    write_marching_walk(path, duration=LONG_S)
    assert path.stat().st_size >= PROGRESS_MIN_BYTES
    return path


@pytest.mark.slow
def test_too_long_is_refused_with_its_size_and_shows_progress_on_a_terminal(long_csv, tmp_path):
    html = tmp_path / "long.html"
    master, slave = pty.openpty()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "poppy_ctrl", "view", str(long_csv), "--html", str(html)],
            stdout=subprocess.PIPE,
            stderr=slave,
            timeout=TIMEOUT,
            cwd=ROOT,
        )
        os.close(slave)
        slave = -1
        err = b""
        while True:
            try:
                chunk = os.read(master, 65536)
            except OSError:
                break
            if not chunk:
                break
            err += chunk
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)
    text = err.decode(errors="replace")
    assert p.returncode == 2 and not html.exists(), text
    assert "view: reading" in text and "MB)" in text  # the stage line on the terminal
    assert f"at most {MAX_FRAMES}" in text and "--every 2" in text and "420.0 s" in text


@pytest.mark.slow
def test_no_progress_off_a_terminal(long_csv, tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "poppy_ctrl", "view", str(long_csv), "--html", str(tmp_path / "x.html")],
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        cwd=ROOT,
    )
    assert p.returncode == 2 and "view: reading" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_every_n_keeps_every_nth_frame(tmp_path, capsys):
    walk = tmp_path / "walk.csv"
    write_marching_walk(walk, duration=4.0)
    frames = []
    for every in (1, 4):
        assert main(["view", str(walk), "--html", str(tmp_path / f"w{every}.html"), "--every", str(every)]) == 0
        out = capsys.readouterr().out
        frames.append(int(out.split(" frames")[0].rsplit(" ", 1)[1]))
    assert frames[0] == 101 and frames[1] == 26, frames  # 25 Hz and 6.25 Hz over 4 s (first and last kept)


@pytest.mark.parametrize("every", ["0", "-1", "100001"])
def test_every_is_range_checked(tmp_path, capsys, every):
    walk = tmp_path / "walk.csv"
    write_marching_walk(walk, duration=1.0)
    assert main(["view", str(walk), "--html", str(tmp_path / "w.html"), "--every", every]) == 2
    assert "--every" in capsys.readouterr().err and not (tmp_path / "w.html").exists()
