"""The README's promise for bad input, through the real command line (a subprocess: stderr and exit codes).

"exit code 2 and one line naming the bad value and what is allowed, with no traceback and no output file":
for inputs that are not UTF-8, outputs that cannot be written, outputs that are inputs, options a command
would ignore, broken URDFs (without urdfdom's own lines on stderr), directories and pipes given as files,
and absurd numbers. Far targets are not bad input: they give rows with converged=0. Ctrl-C exits with 130.
"""

from __future__ import annotations

import csv
import ctypes
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

EXE = str(Path(sys.executable).with_name("poppy-ctrl"))
DATA = Path(__file__).parent / "data"
Q5 = "0,0,-0.3,0.6,-0.3"


def run(argv, cwd, timeout=120):
    return subprocess.run([EXE, *argv], capture_output=True, text=True, timeout=timeout, cwd=cwd)


@pytest.fixture
def files(tmp_path):
    (tmp_path / "t.csv").write_text("x,y,z\n0.05,0.07,-0.3\n")
    (tmp_path / "q.csv").write_text("l_hip_x,l_hip_z,l_hip_y,l_knee_y,l_ankle_y\n0,0,-0.3,0.6,-0.3\n")
    (tmp_path / "latin1.csv").write_bytes("x,y,z\n0.05,0.07,-0.3 # caf\u00e9\n".encode("latin-1"))
    (tmp_path / "binary.csv").write_bytes(bytes(range(256)))
    (tmp_path / "latin1.urdf").write_bytes(
        (DATA / "quad_leg3.urdf").read_text().replace("quadruped", "quadrup\u00e8de").encode("latin-1")
    )
    (tmp_path / "far.csv").write_text("x,y,z\n100,0,-100\n1e20,1e20,-1e20\n")
    (tmp_path / "huge.csv").write_text("x,y,z\n1e200,0,0\n")
    (tmp_path / "dir").mkdir()
    (tmp_path / "ro").mkdir()
    os.mkfifo(tmp_path / "fifo.csv")
    text = (DATA / "quad_leg3.urdf").read_text()
    (tmp_path / "nolink.urdf").write_text(text.replace('<child link="fl_lower"/>', '<child link="fl_shin"/>'))
    (tmp_path / "zeroaxis.urdf").write_text(text.replace('<axis xyz="1 0 0"/>', '<axis xyz="0 0 0"/>'))
    (tmp_path / "my.urdf").write_text(text)
    return tmp_path


QUAD = ["--base", "body", "--tip", "fl_foot"]


def bad_cases(d: Path):
    t, q = str(d / "t.csv"), str(d / "q.csv")
    return [
        # not UTF-8
        (["ik", "--targets", str(d / "latin1.csv"), "--out", "o.csv"], "not UTF-8"),
        (["fk", "--in", str(d / "binary.csv"), "--out", "o.csv"], "not UTF-8"),
        (["ik", "--targets", t, "--out", "o.csv", "--urdf", str(d / "latin1.urdf"), *QUAD], "not UTF-8"),
        # outputs that cannot be written
        (["ik", "--targets", t, "--out", str(d / "missing" / "o.csv")], "does not exist"),
        (["ik", "--targets", t, "--out", str(d / "dir")], "is a directory"),
        (["ik", "--targets", t, "--out", "/proc/o.csv"], "no file can be written"),
        (["fk", "--in", q, "--out", "/dev/null"], "is a device"),
        (["fk", "--in", q, "--out", str(d / "fifo.csv")], "is a pipe"),
        (["swing", "--out", "s.csv", "--pypot", str(d / "missing" / "m.json")], "--pypot"),
        (["swing", "--out", str(d / "dir"), "--pypot", "m.json"], "is a directory"),
        # an output that is an input or another output
        (["fk", "--in", q, "--out", q], "is the --in file, an input"),
        (["ik", "--targets", t, "--out", t], "is the --targets file, an input"),
        (
            ["ik", "--targets", t, "--out", str(d / "my.urdf"), "--urdf", str(d / "my.urdf"), *QUAD],
            "is the --urdf file, an input",
        ),
        (["swing", "--out", "s.csv", "--pypot", "s.csv"], "is also the --out file"),
        # options the command would ignore
        (["fk", "--q", Q5, "--out", "o.csv"], "--out"),
        (["fk", "--in", q, "--paper"], "--paper"),
        (["swing", "--out", "s.csv", "--step-edge", "0.0"], "--step-edge"),
        # broken URDFs: the file, the line, what is wrong
        (["fk", "--q", "0,0,0", "--urdf", str(d / "nolink.urdf"), *QUAD], "nolink.urdf"),
        (["fk", "--q", "0,0,0", "--urdf", str(d / "zeroaxis.urdf"), *QUAD], "zero axis"),
        # directories and pipes as inputs
        (["ik", "--targets", str(d / "dir"), "--out", "o.csv"], "is a directory"),
        (["ik", "--targets", str(d / "fifo.csv"), "--out", "o.csv"], "is a pipe"),
        (["fk", "--q", "0", "--urdf", str(d / "dir")], "is a directory"),
        # absurd numbers: a range check with the allowed range
        (["ik", "--targets", str(d / "huge.csv"), "--out", "o.csv"], "[-1e+100, 1e+100]"),
        (["ik", "--targets", t, "--out", "o.csv", "--max-iter", "1000000000"], "allowed: [1, 1e+06]"),
        (["ik", "--targets", t, "--out", "o.csv", "--tol", "1e308"], "allowed: (0, 1] m"),
        (["swing", "--out", "s.csv", "--rate", "1e12"], "(0, 100000]"),
        (["swing", "--out", "s.csv", "--tilt-tol", "1e308"], "allowed: (0, 89] deg"),
        (["swing", "--out", "s.csv", "--from", "1e308,0,0"], "allowed: [-2, 2] m"),
        (["swing", "--out", "s.csv", "--clearance", "1e200"], "allowed: [0, 1] m"),
        (["swing", "--out", "s.csv", "--from-yaw", "1e308"], "allowed: [-180, 180] deg"),
        (["fk", "--q", "1e308,0,0,0,0", "--units", "deg"], "outside the joint limits"),
    ]


def _check_bad(p, argv, named, files, before) -> None:
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"{argv}: exit {p.returncode}: {p.stderr[-500:]}"
    assert len(lines) == 1 and "Traceback" not in p.stderr, f"{argv}: stderr is not one line: {p.stderr!r}"
    assert named in lines[0], f"{argv}: the message must name {named!r}: {lines[0]}"
    assert sorted(p.name for p in files.iterdir()) == before, f"{argv}: a file was written"


# bad_cases() run through the installed program as well, as (command, named): a sample of each command and kind
SUBPROCESS_CASES = {
    ("ik", "does not exist"),
    ("fk", "is a pipe"),
    ("fk", "--out"),
    ("swing", "--step-edge"),
    ("fk", "zero axis"),
    ("swing", "allowed: (0, 89] deg"),
    ("fk", "outside the joint limits"),
}


def test_bad_input_is_one_line_exit_2_no_traceback_no_output(files, cli):
    """Every case in-process (poppy_ctrl.cli.main, stderr captured at the file descriptor: a native library's
    own lines would show), a sample of them as subprocesses of the real program."""
    cases = bad_cases(files)
    assert SUBPROCESS_CASES <= {(argv[0], named) for argv, named in cases}, "each sample is one of the cases"
    for argv, named in cases:
        before = sorted(p.name for p in files.iterdir())
        _check_bad(cli(argv, cwd=files), argv, named, files, before)
        if (argv[0], named) in SUBPROCESS_CASES:
            _check_bad(run(argv, files), argv, named, files, before)


def test_a_bad_urdf_names_the_line_and_no_urdfdom_noise(files):
    p = run(["fk", "--q", "0,0,0", "--urdf", str(files / "nolink.urdf"), *QUAD], files)
    text = (files / "nolink.urdf").read_text()
    line = text[: text.index('<joint name="fl_knee"')].count("\n") + 1
    assert p.stderr.count("\n") == 1 and f"line {line}" in p.stderr and '"fl_shin"' in p.stderr, p.stderr
    assert "urdfdom" not in p.stderr and "Error:" not in p.stderr
    # An error only urdfdom finds (a revolute joint without <limit>): its own lines are kept off stderr, the
    # message still names the file and the joint's line.
    text = (DATA / "quad_leg3.urdf").read_text()
    i = text.index('<limit lower="-2.7"')
    (files / "nolimit.urdf").write_text(text[:i] + text[text.index("/>", i) + 2 :])
    p = run(["fk", "--q", "0,0,-1", "--urdf", str(files / "nolimit.urdf"), *QUAD], files)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "nolimit.urdf" in p.stderr and "does not specify limits" in p.stderr and "Error:" not in p.stderr
    knee = text[: text.index('<joint name="fl_knee"')].count("\n") + 1
    assert f"line {knee}:" in p.stderr, p.stderr


CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_FOWNER = 1, 2, 3  # linux/capability.h
PR_CAPBSET_DROP = 24  # linux/prctl.h


def _drop_root_overrides() -> None:
    """In the child, before exec: take out of the capability bounding set what lets root ignore file
    permissions, so the command run next (still uid 0) meets a read-only folder as any user does."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH, CAP_FOWNER):
        if libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), f"prctl(PR_CAPBSET_DROP, {cap})")


def run_as_a_user(argv, cwd):
    """``run``, but as root without the permission overrides (CI runs as root; the interpreter lives under
    /root, which an unprivileged user such as nobody cannot enter, so the uid is kept and the rights dropped)."""
    preexec = _drop_root_overrides if os.geteuid() == 0 else None
    return subprocess.run([EXE, *argv], capture_output=True, text=True, timeout=120, cwd=cwd, preexec_fn=preexec)


def test_read_only_folder_is_refused_before_solving(files):
    ro = files / "ro"
    ro.chmod(0o555)
    try:
        try:  # the test's own premise first: this user cannot create a file there
            probe = run_as_a_user(["--version"], files)  # any harmless run, to know the child starts at all
        except subprocess.SubprocessError as e:
            pytest.skip(f"cannot drop root's permission overrides here (no CAP_SETPCAP?): {e}")
        assert probe.returncode == 0, probe.stderr
        check = subprocess.run(
            [sys.executable, "-c", f"open({str(ro / 'x')!r}, 'w')"],
            capture_output=True,
            text=True,
            preexec_fn=_drop_root_overrides if os.geteuid() == 0 else None,
        )
        assert check.returncode != 0 and "PermissionError" in check.stderr, "the folder must be read-only to the run"
        p = run_as_a_user(["ik", "--targets", str(files / "t.csv"), "--out", str(ro / "o.csv")], files)
        q = run_as_a_user(["swing", "--out", str(files / "s.csv"), "--pypot", str(ro / "m.json")], files)
    finally:
        ro.chmod(0o755)
    for r in (p, q):
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and "no file can be written" in lines[0], r.stderr
    assert '--pypot "' in q.stderr, q.stderr
    assert not any(ro.iterdir()) and not (files / "s.csv").exists()


def test_far_targets_give_unconverged_rows(files):
    for solver in ("qp", "placo"):
        p = run(["ik", "--targets", str(files / "far.csv"), "--out", "o.csv", "--solver", solver], files)
        assert p.returncode == 0, p.stderr
        rows = list(csv.DictReader((files / "o.csv").open()))
        assert [r["converged"] for r in rows] == ["0", "0"]
        errors = [float(r["error_m"]) for r in rows]
        assert 100 < errors[0] < 150 and 1.7e20 < errors[1] < 1.74e20, errors
        assert p.stderr == "", f"nothing on stderr: {p.stderr!r}"


def test_two_outputs_are_written_together(files):
    p = run(["swing", "--out", "s.csv", "--pypot", "m.json"], files, timeout=300)
    assert p.returncode == 0, p.stderr
    assert (files / "s.csv").is_file() and (files / "m.json").is_file()
    assert not [f for f in files.iterdir() if f.name.startswith(".")], "no staged file left behind"


def test_ctrl_c_exits_130_with_no_output(files):
    (files / "many.csv").write_text("x,y,z\n" + "0.5,0.5,0.5\n" * 3000)  # unreachable: slow with the baseline
    proc = subprocess.Popen(
        [EXE, "ik", "--targets", "many.csv", "--out", "o.csv", "--solver", "ccd"],
        cwd=files,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # Past the interpreter's start-up (which no program can handle a SIGINT in; over a second on a loaded
        # machine): the command has loaded the kinematics (in its run()), then solves for a while.
        deadline = time.monotonic() + 120.0
        while "pinocchio" not in Path(f"/proc/{proc.pid}/maps").read_text() and proc.poll() is None:
            assert time.monotonic() < deadline, "the command never loaded Pinocchio"
            time.sleep(0.02)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:  # never leave the command running
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert err.strip() == "poppy-ctrl: interrupted"
    assert not (files / "o.csv").exists() and not [f for f in files.iterdir() if f.name.startswith(".")]
