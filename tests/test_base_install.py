"""The base install (``pip install .``, no extras) runs the walk, and a command whose extra is missing exits 2
with one line naming the extra.

A fresh virtual environment gets a real base install of a copy of the project: ``pip install .`` resolves the base
dependencies from the configured indexes (pinned by constraints.txt, wheels from pip's cache) into an environment
that holds nothing else. The installer is this environment's pip pointed at the new interpreter (``pip --python``),
so the venv is made without pip (``venv --without-pip``: ensurepip's own install of pip is not what is tested),
and without byte-compiling the installed packages (``--no-compile``: the interpreter compiles what the commands
import). Measured on the shared 2-core machine at load 7-10: venv 0.3 s + install 36 s wall (14 s CPU), where
a venv with pip and a compiling install took 8 s + 79 s (35 s CPU). It is ``slow``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
INSTALL_TIMEOUT = 1500  # [s] pip install of the pinned base stack on a loaded machine
COMMAND_TIMEOUT = 300  # [s] one walk generation (the compiled tracker is built once per machine)
SOURCES = ("pyproject.toml", "README.md", "LICENSE", "constraints.txt", "poppy_ctrl")


@pytest.fixture(scope="module")
def base_venv(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("base_install")
    src = d / "src"
    src.mkdir()
    for name in SOURCES:  # a copy: the in-tree build would leave build/ and *.egg-info in the checkout
        p = ROOT / name
        if p.is_dir():
            shutil.copytree(p, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.so", "*.pyc"))
        else:
            shutil.copy2(p, src / name)
    venv = d / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=300)
    install = ["install", "-q", "--no-compile", "-c", str(src / "constraints.txt"), str(src)]
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(venv / "bin" / "python"), *install],
        capture_output=True,
        text=True,
        timeout=INSTALL_TIMEOUT,
    )
    assert pip.returncode == 0, pip.stderr[-3000:]
    return venv


def _run(venv: Path, *args, cwd: Path) -> subprocess.CompletedProcess:
    argv = [str(venv / "bin" / "poppy-ctrl"), *map(str, args)]
    return subprocess.run(argv, capture_output=True, text=True, cwd=cwd, timeout=COMMAND_TIMEOUT)


@pytest.mark.slow
@pytest.mark.timeout(INSTALL_TIMEOUT + 3 * COMMAND_TIMEOUT)
def test_base_install_walks_and_names_the_missing_extra(base_venv, tmp_path):
    probe = subprocess.run(
        [str(base_venv / "bin" / "python"), "-c", "import importlib.util as u; print(u.find_spec('mujoco') is None)"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert probe.stdout.strip() == "True", "the base install must not bring mujoco (the sim extra)"
    walk = tmp_path / "walk.csv"
    p = _run(base_venv, "walk", ROOT / "tasks" / "walk_in_place_paper.toml", "--out", walk, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert walk.is_file() and "wrote" in p.stdout
    sim = tmp_path / "sim.csv"
    p = _run(base_venv, "simulate", walk, "--out", sim, cwd=tmp_path)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert p.stderr.count("\n") == 1 and "Traceback" not in p.stderr, p.stderr
    assert "pip install 'poppy_ctrl[sim]'" in p.stderr, p.stderr
    assert not sim.exists()
    html = tmp_path / "walk.html"
    p = _run(base_venv, "view", walk, "--html", html, cwd=tmp_path)  # the viewer is in the base install
    assert p.returncode == 0 and html.is_file(), p.stderr


def test_a_missing_extra_is_one_line_naming_it(tmp_path):
    """The same refusal without a second install: mujoco hidden from the import system of a fresh process."""
    walk = tmp_path / "walk.csv"
    walk.write_text("t\n0\n")
    code = (
        "import sys; sys.modules['mujoco'] = None\n"  # import mujoco now raises ModuleNotFoundError
        "from poppy_ctrl.cli import main\n"
        f"sys.exit(main(['simulate', {str(walk)!r}, '--out', {str(tmp_path / 'sim.csv')!r}]))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=COMMAND_TIMEOUT)
    assert p.returncode == 2, p.stderr
    assert p.stderr == "poppy-ctrl simulate: error: this needs the 'sim' extra (mujoco is not installed): " + (
        "pip install 'poppy_ctrl[sim]'\n"
    )
    assert not (tmp_path / "sim.csv").exists()


def test_an_unknown_missing_module_is_not_blamed_on_an_extra():
    from poppy_ctrl.cli import missing_extra

    assert missing_extra(ModuleNotFoundError("no", name="mujoco.viewer")) is not None
    assert missing_extra(ModuleNotFoundError("no", name="numpy")) is None
