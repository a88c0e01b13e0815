"""Every option of ``poppy-ctrl view``, ``simulate`` and ``demo`` with bad values, case by case.

Wrong type, out of range, NaN, inf, 1e308, a missing file, a directory, a device, a pipe, a non-UTF-8 file,
an empty name, an output that is the input or another output, an output that cannot be written: each gives
exit 2 and exactly one line on stderr naming the bad value and what is allowed, no traceback, and leaves
the folder as it was (no output, no temporary file, the inputs unchanged).

The cases run the command in-process (the ``cli`` fixture: ``poppy_ctrl.cli.main``, stderr captured at the file
descriptor); a few of them also through the installed program, a subprocess, for the real process's exit
code and stderr.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

EXE = str(Path(sys.executable).with_name("poppy-ctrl"))
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A swing CSV and a walk CSV written by the project's own commands (once for the module, in-process)."""
    from poppy_ctrl.cli import main

    d = tmp_path_factory.mktemp("made")
    for argv in (
        ["swing", "--out", str(d / "swing.csv")],
        ["walk", str(ROOT / "tasks" / "walk_in_place_paper.toml"), "--out", str(d / "walk.csv")],
    ):
        assert main(argv) == 0, argv
    return {name: (d / name).read_bytes() for name in ("swing.csv", "walk.csv")}


@pytest.fixture
def folder(tmp_path, made):
    for name, data in made.items():
        (tmp_path / name).write_bytes(data)
    (tmp_path / "latin1.csv").write_bytes((made["walk.csv"].decode() + "# caf\u00e9\n").encode("latin-1"))
    (tmp_path / "d").mkdir()
    (tmp_path / "afile").write_text("not a folder\n")
    os.mkfifo(tmp_path / "fifo.csv")
    return tmp_path


def snapshot(d: Path) -> dict[str, bytes | None]:
    return {p.name: (p.read_bytes() if p.is_file() else None) for p in sorted(d.iterdir())}


NUMBER_CASES = [  # (option, value, what the message must say)
    ("abc", "invalid"),
    ("nan", "nan"),
    ("inf", "inf"),
    ("-inf", "-inf"),
    ("1e308", "1e+308"),
    ("-1e308", "-1e+308"),
]


def _numbers(option: str, allowed: str, extra: list[tuple[str, str]]):
    cases = []
    for value, named in [*NUMBER_CASES, *extra]:
        must = [option, named] if value == "abc" else [option, named, allowed]
        if value == "abc":
            must.append("'abc'")
        cases.append(([option, value], must))
    return cases


VIEW_HTML = ["--html", "o.html"]
VIEW_CASES = [
    *[
        (["swing.csv", *VIEW_HTML, *a], m)
        for a, m in _numbers("--speed", "allowed: [0.01, 100]", [("0", "0.0"), ("-1", "-1.0"), ("1e-300", "1e-300")])
    ],
    *[
        (["swing.csv", *VIEW_HTML, *a], m)
        for a, m in _numbers("--rate", "allowed: [0.1, 1000] Hz", [("0", "0.0"), ("-5", "-5.0"), ("1e-300", "1e-300")])
    ],
    (["swing.csv", "--port", "abc"], ["--port", "'abc'"]),
    (["swing.csv", "--port", "1e3"], ["--port", "'1e3'"]),
    (["swing.csv", "--port", "0"], ["--port 0", "1..65535"]),
    (["swing.csv", "--port", "70000"], ["--port 70000", "1..65535"]),
    (["swing.csv", "--port", "-1"], ["--port -1", "1..65535"]),
    (["swing.csv", "--port", "99999999999999999999"], ["--port 99999999999999999999", "1..65535"]),
    (["swing.csv", *VIEW_HTML, "--port", "7000"], ["--port", "--html"]),
    (["swing.csv", *VIEW_HTML, "--model", "human"], ["'human'", "'paper', 'real'"]),
    (["swing.csv", *VIEW_HTML, "--units", "grad"], ["'grad'", "'rad', 'deg'"]),
    # the trajectory file, with --html and for the live viewer (refused before a server starts)
    (["missing.csv", *VIEW_HTML], ['"missing.csv" does not exist']),
    (["d", *VIEW_HTML], ['"d" is a directory']),
    (["d"], ['"d" is a directory']),
    (["/dev/null", *VIEW_HTML], ['"/dev/null" is a device']),
    (["fifo.csv", *VIEW_HTML], ['"fifo.csv" is a pipe']),
    (["latin1.csv", *VIEW_HTML], ['"latin1.csv" is not UTF-8 text: byte 0xe9', "save it as UTF-8"]),
    (["", *VIEW_HTML], ['trajectory file "" is not a file name']),
    (["afile", *VIEW_HTML], ['"afile"', "header but no data rows"]),
    # the output
    (["swing.csv", "--html", "swing.csv"], ['--html "swing.csv" is the trajectory file, an input']),
    (["swing.csv", "--html", "./swing.csv"], ['--html "swing.csv" is the trajectory file, an input']),
    (["swing.csv", "--html", "d"], ['--html "d" is a directory']),
    (["swing.csv", "--html", "missing/o.html"], ['folder "missing" does not exist']),
    (["swing.csv", "--html", "afile/o.html"], ['"afile" is not a folder']),
    (["swing.csv", "--html", "/proc/o.html"], ['--html "/proc/o.html": no file can be written']),
    (["swing.csv", "--html", "/dev/null"], ['--html "/dev/null" is a device']),
    (["swing.csv", "--html", ""], ['--html "" is not a file name']),
]

SIM = ["walk.csv", "--out", "s.csv"]
SIM_CASES = [
    *[(SIM + a, m) for a, m in _numbers("--hold", "allowed: [0, 60] s", [("-1", "-1.0"), ("1e5", "100000.0")])],
    *[(SIM + a, m) for a, m in _numbers("--timestep", "[0.001, 0.002] s", [("0", "0.0"), ("0.01", "0.01")])],
    *[(SIM + a, m) for a, m in _numbers("--p-gain", "[1, 254]", [("0", "0.0"), ("255", "255.0")])],
    ([*SIM, "--push", "1,2,3"], ['--push "1,2,3" has 3 values; expected 4']),
    ([*SIM, "--push", "a,b,c,d"], ['--push "a,b,c,d" must be comma-separated numbers']),
    ([*SIM, "--push", "nan,0,0,1"], ['--push "nan,0,0,1" contains NaN or inf']),
    ([*SIM, "--push", "0,inf,0,1"], ['--push "0,inf,0,1" contains NaN or inf']),
    ([*SIM, "--push", "0,1e308,0,1"], ['--push "0,1e308,0,1" FX = 1e+308 N', "allowed: [-1000, 1000] N"]),
    ([*SIM, "--push", "0,0,-1e308,1"], ["FY = -1e+308 N", "allowed: [-1000, 1000] N"]),
    ([*SIM, "--push", "1e308,1,0,1"], ["T = 1e+308 s", "allowed: [0, 3600] s"]),
    ([*SIM, "--push", "-1,1,0,1"], ["T = -1.0 s", "allowed: [0, 3600] s"]),
    ([*SIM, "--push", "0,1,0,0"], ["DURATION = 0.0 s", "allowed: (0, 3600] s"]),
    ([*SIM, "--push", "0,1,0,1e308"], ["DURATION = 1e+308 s", "allowed: (0, 3600] s"]),
    ([*SIM, "--model", "human"], ["'human'", "'paper', 'real'"]),
    ([*SIM, "--units", "grad"], ["'grad'", "'rad', 'deg'"]),
    # the walk file
    (["missing.csv", "--out", "s.csv"], ['walk file "missing.csv" does not exist']),
    (["d", "--out", "s.csv"], ['walk file "d" is a directory']),
    (["/dev/null", "--out", "s.csv"], ['walk file "/dev/null" is a device']),
    (["fifo.csv", "--out", "s.csv"], ['walk file "fifo.csv" is a pipe']),
    (["latin1.csv", "--out", "s.csv"], ['walk file "latin1.csv" is not UTF-8 text: byte 0xe9']),
    (["", "--out", "s.csv"], ['walk file "" is not a file name']),
    (["swing.csv", "--out", "s.csv"], ['walk file "swing.csv", line 1: missing column(s)']),
    (["afile", "--out", "s.csv"], ['walk file "afile", line 1: missing column(s)']),
    # the outputs
    (["walk.csv", "--out", "walk.csv"], ['--out "walk.csv" is the walk file, an input']),
    (["walk.csv", "--out", "./walk.csv"], ['--out "walk.csv" is the walk file, an input']),
    ([*SIM, "--report", "walk.csv"], ['--report "walk.csv" is the walk file, an input']),
    ([*SIM, "--save-model", "walk.csv"], ['--save-model "walk.csv" is the walk file, an input']),
    ([*SIM, "--report", "s.csv"], ['--report "s.csv" is also the --out file']),
    ([*SIM, "--save-model", "s.csv"], ['--save-model "s.csv" is also the --out file']),
    (["walk.csv", "--out", "d"], ['--out "d" is a directory']),
    (["walk.csv", "--out", "missing/s.csv"], ['folder "missing" does not exist']),
    (["walk.csv", "--out", "/proc/s.csv"], ['--out "/proc/s.csv": no file can be written']),
    (["walk.csv", "--out", ""], ['--out "" is not a file name']),
    ([*SIM, "--report", "/dev/null"], ['--report "/dev/null" is a device']),
    ([*SIM, "--save-model", "fifo.csv"], ['--save-model "fifo.csv" is a pipe']),
]

DEMO_CASES = [
    (["--out", ""], ['--out "" is not a folder name']),
    (["--out", "afile"], ['--out "afile" is not a folder']),
    (["--out", "afile/demo"], ['--out "afile/demo" is inside "afile", which is not a folder']),
    (["--out", "/proc/demo"], ['--out "/proc/demo": no file can be written in "/proc"']),
    (["--out", "/dev/null"], ['--out "/dev/null" is not a folder']),
    (["--full=yes"], ["--full", "ignored explicit argument 'yes'"]),
    (["--out"], ["--out", "expected one argument"]),
    (["--steps", "3"], ["unrecognized arguments: --steps 3"]),
]

CASES = (
    [("view", a, m) for a, m in VIEW_CASES]
    + [("simulate", a, m) for a, m in SIM_CASES]
    + [("demo", a, m) for a, m in DEMO_CASES]
)


IDS = [f"{c}:{' '.join(a)}" for c, a, _ in CASES]
# Through the installed program as well: an argparse error and a range check of each command, a pipe, a device.
SUBPROCESS_IDS = [
    "view:swing.csv --port abc",
    "view:swing.csv --html o.html --speed nan",
    "simulate:fifo.csv --out s.csv",
    "simulate:walk.csv --out s.csv --push 0,1e308,0,1",
    "demo:--out /dev/null",
    "demo:--steps 3",
]


def _check(p, folder, before, named):
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"exit {p.returncode}: {p.stderr[-1500:]}"
    assert len(lines) == 1 and "Traceback" not in p.stderr, f"stderr is not one line: {p.stderr[-1500:]!r}"
    for text in named:
        assert text in lines[0], f"the message must contain {text!r}: {lines[0]}"
    assert snapshot(folder) == before, "nothing written, nothing changed"


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("command", "argv", "named"), CASES, ids=IDS)
def test_a_bad_option_is_one_line_exit_2_and_nothing_written(folder, cli, command, argv, named):
    before = snapshot(folder)
    _check(cli([command, *argv], cwd=folder), folder, before, named)


@pytest.mark.parametrize(
    ("command", "argv", "named"), [CASES[IDS.index(i)] for i in SUBPROCESS_IDS], ids=SUBPROCESS_IDS
)
def test_a_bad_option_through_the_installed_program(folder, command, argv, named):
    before = snapshot(folder)
    p = subprocess.run([EXE, command, *argv], capture_output=True, text=True, cwd=folder, timeout=120)
    _check(p, folder, before, named)
