"""All or nothing for commands with several outputs: a failure injected while one output is written, or
while the staged outputs are renamed into place, leaves every output path as it was before the run.

The commands run as subprocesses (``python -c``: the injection, then the real ``poppy-ctrl`` entry point).
Two injections, each aimed at one named output:

- ``write``: the file object the command writes that output through takes half of the first chunk and then
  fails with ENOSPC (a full disk): a half-written temporary file exists at that moment;
- ``commit``: renaming the staged file onto that output fails with EIO, after the outputs before it in the
  commit order were already renamed into place.

Every output path holds an old file before the run; after it, every old file must be byte for byte as it
was, no new file and no temporary file is left, exit code 2 with one line naming the output on stderr.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
WALK = ROOT / "tasks" / "walk_in_place_paper.toml"

INJECT = r"""
import errno, io, os, sys
from pathlib import Path

mode, target = sys.argv[1], sys.argv[2]
argv = sys.argv[3:]
real_fdopen, real_replace = os.fdopen, os.replace
fired = []


def refers_to_target(name):  # the output itself, or one of its staged or temporary files
    name = Path(name).name
    return name == target or name.startswith("." + target + ".") or name.startswith(".." + target + ".")


class FullDisk(io.TextIOWrapper):
    def write(self, s):
        super().write(s[: max(1, len(s) // 2)])
        self.flush()  # the half-written temporary file is on disk when the failure comes
        fired.append(1)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def fdopen(fd, mode_="r", *args, **kwargs):
    name = os.readlink(f"/proc/self/fd/{fd}")
    if mode == "write" and "w" in mode_ and "b" not in mode_ and refers_to_target(name) and not fired:
        kwargs.pop("buffering", None)
        return FullDisk(real_fdopen(fd, "wb"), encoding="utf-8", newline=kwargs.get("newline"))
    return real_fdopen(fd, mode_, *args, **kwargs)


def replace(src, dst, *args, **kwargs):
    if mode == "commit" and Path(dst).name == target and not fired:
        fired.append(1)
        raise OSError(errno.EIO, os.strerror(errno.EIO), str(src), None, str(dst))
    return real_replace(src, dst, *args, **kwargs)


os.fdopen, os.replace = fdopen, replace
from poppy_ctrl.cli import main

code = main(argv)
if not fired:
    print(f"injection never fired for {target}", file=sys.stderr)
    code = 99
sys.exit(code)
"""

SWING = ["swing", "--out", "s.csv", "--pypot", "s.json"]
WALK_ARGS = ["walk", str(WALK), "--out", "w.csv", "--move", "w.json", "--report", "r.json"]

CASES = [
    # swing writes s.csv, then s.json (the Move), then s.start.json; it renames them in that order
    (SWING, ("s.csv", "s.json", "s.start.json"), "write", "s.json"),
    (SWING, ("s.csv", "s.json", "s.start.json"), "commit", "s.json"),
    (SWING, ("s.csv", "s.json", "s.start.json"), "commit", "s.start.json"),
    # walk writes w.csv, w.json, w.start.json, r.json; it renames w.csv, r.json, w.json, w.start.json
    (WALK_ARGS, ("w.csv", "w.json", "w.start.json", "r.json"), "write", "w.json"),
    (WALK_ARGS, ("w.csv", "w.json", "w.start.json", "r.json"), "write", "r.json"),
    (WALK_ARGS, ("w.csv", "w.json", "w.start.json", "r.json"), "commit", "r.json"),
    (WALK_ARGS, ("w.csv", "w.json", "w.start.json", "r.json"), "commit", "w.start.json"),
]


@pytest.mark.parametrize(("argv", "outputs", "mode", "target"), CASES, ids=[f"{c[0][0]}-{c[2]}-{c[3]}" for c in CASES])
def test_a_failure_on_one_output_leaves_every_output_as_it_was(tmp_path, argv, outputs, mode, target):
    old = {name: f"old {name} from an earlier run\n".encode() for name in outputs}
    for name, data in old.items():
        (tmp_path / name).write_bytes(data)
    p = subprocess.run(
        [sys.executable, "-c", INJECT, mode, target, *argv], capture_output=True, text=True, cwd=tmp_path, timeout=600
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2, f"exit {p.returncode}: {p.stderr[-2000:]}"
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert f'"{target}"' in lines[0] and "could not be written" in lines[0], lines[0]
    assert sorted(f.name for f in tmp_path.iterdir()) == sorted(outputs), "no new or temporary file is left"
    for name, data in old.items():
        assert (tmp_path / name).read_bytes() == data, f"{name} was changed"


def test_without_a_failure_every_output_is_replaced(tmp_path):
    """The same run without an injection replaces every old file (so the test above can tell)."""
    for name in ("s.csv", "s.json", "s.start.json"):
        (tmp_path / name).write_text("old\n")
    p = subprocess.run([sys.executable, "-m", "poppy_ctrl", *SWING], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    assert all((tmp_path / n).read_text() != "old\n" for n in ("s.csv", "s.json", "s.start.json"))
    assert sorted(f.name for f in tmp_path.iterdir()) == ["s.csv", "s.json", "s.start.json"]
