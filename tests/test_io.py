"""Atomic output and validated CSV input."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput, OutputError
from poppy_ctrl.io import atomic_write, read_csv_columns, staged_outputs, write_csv


def test_atomic_write_leaves_nothing_on_error(tmp_path):
    out = tmp_path / "a.csv"
    with pytest.raises(RuntimeError), atomic_write(out) as f:
        f.write("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == [], "no partial or temporary file"


def test_a_failed_write_leaves_the_existing_file_untouched(tmp_path):
    out = tmp_path / "a.csv"
    out.write_text("old,content\n1,2\n")
    before = out.stat()
    with pytest.raises(RuntimeError), atomic_write(out) as f:
        f.write("new")
        f.flush()
        assert out.read_text() == "old,content\n1,2\n", "the file is being written in place"
        raise RuntimeError("boom")
    assert out.read_text() == "old,content\n1,2\n", "the old content must survive a failed write"
    assert out.stat().st_ino == before.st_ino and out.stat().st_mtime_ns == before.st_mtime_ns
    assert [p.name for p in tmp_path.iterdir()] == ["a.csv"], "no temporary file left behind"
    with pytest.raises(InvalidInput):  # a bad row fails write_csv mid-way: the old file stays
        write_csv(out, ["x", "y"], _bad_rows())
    assert out.read_text() == "old,content\n1,2\n"


def _bad_rows():
    yield [1.0, 2.0]
    raise InvalidInput("row 2 is bad")


def test_atomic_write_replaces_and_uses_normal_permissions(tmp_path):
    out = tmp_path / "a.csv"
    out.write_text("old")
    write_csv(out, ["x"], [[1.5]])
    assert out.read_text().splitlines() == ["x", "1.5"]
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~mask


def test_read_csv_columns_and_errors(tmp_path):
    good = tmp_path / "t.csv"
    good.write_text("z,x,y\n3,1,2\n\n6,4,5\n")
    np.testing.assert_array_equal(read_csv_columns(good, ["x", "y", "z"]), [[1, 2, 3], [4, 5, 6]])
    cases = {
        "a,b\n1,2\n": "expected the columns x,y,z",
        "x,y,z\n1,nan,3\n": 'line 2, column y: "nan" is not finite',
        "x,y,z\n1,foo,3\n": 'line 2, column y: "foo" is not a number',
        "x,y,z\n": "no data rows",
        "": "is empty",
    }
    for text, msg in cases.items():
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(InvalidInput, match=msg):
            read_csv_columns(bad, ["x", "y", "z"])
    with pytest.raises(InvalidInput, match="does not exist"):
        read_csv_columns(tmp_path / "missing.csv", ["x"])
    with pytest.raises(InvalidInput, match="does not exist"):
        write_csv(tmp_path / "no" / "dir.csv", ["x"], [])


def test_a_failed_commit_removes_the_outputs_that_did_not_exist_and_restores_the_others(tmp_path, monkeypatch):
    a, b, c = tmp_path / "a.csv", tmp_path / "b.json", tmp_path / "c.json"
    c.write_text("old c\n")
    real = os.replace

    def replace(src, dst):
        if str(dst) == str(c):  # the last of three: a and b are already in place
            raise OSError(28, "No space left on device", str(src), None, str(dst))
        real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OutputError, match=r'output ".*c\.json" could not be written \(No space left on device\)'):
        with staged_outputs([a, None, b, c]) as (sa, none, sb, sc):
            assert none is None
            for s in (sa, sb, sc):
                with atomic_write(s) as f:
                    f.write("new\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json"] and c.read_text() == "old c\n"


def test_staged_outputs_give_normal_permissions_and_replace_all(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    b.write_text("old\n")
    with staged_outputs([a, b]) as (sa, sb):
        sa.write_text("A\n")  # written straight into the staged file, not through atomic_write
        sb.write_text("B\n")
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(a.stat().st_mode) == 0o666 & ~mask
    assert (a.read_text(), b.read_text()) == ("A\n", "B\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "b.csv"]
