"""Atomic output and validated CSV input."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import atomic_write, read_csv_columns, write_csv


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
