"""Trajectory CSVs carry their model, units and row count (poppy_ctrl.io's metadata line after the header).

Every file the project writes (walk, simulate, swing, ik) is read back by its real consumers: numpy's usual
calls, the walk reader, `simulate` and `view` (no --model, a conflicting one refused naming the file's), and
a file cut at a line boundary or with a row of the wrong length is refused by every reader.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import META_PREFIX, file_meta, meta_line, read_csv_columns, split_meta
from poppy_ctrl.viewer.trajectory import read_trajectory
from poppy_ctrl.walking.trajectory import WalkTrajectory

SCENARIO = "tasks/walk_in_place_real.toml"  # the real model: the default (paper) would be wrong for it


def _cli(capsys, *argv) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A real-model walk (rad and deg) and its simulation, written by the CLI."""
    d = tmp_path_factory.mktemp("csv_model")
    for units in ("rad", "deg"):
        assert main(["walk", SCENARIO, "--out", str(d / f"walk_{units}.csv"), "--units", units]) == 0
    assert main(["simulate", str(d / "walk_rad.csv"), "--out", str(d / "sim.csv"), "--hold", "0.2"]) == 0
    return d


def _lines(path) -> list[str]:
    return path.read_text().splitlines()


def _write_lines(path, lines) -> None:
    path.write_text("\r\n".join(lines) + "\r\n")


def test_every_written_trajectory_names_its_kind_model_units_and_rows(files):
    cases = (("walk_rad.csv", "walk", "rad"), ("walk_deg.csv", "walk", "deg"), ("sim.csv", "sim", "rad"))
    for name, kind, units in cases:
        lines = _lines(files / name)
        assert lines[0].startswith("t,phase,"), name  # the header stays the first line
        assert lines[1] == meta_line(kind=kind, model="real", units=units, rows=len(lines) - 2), name
        assert file_meta(files / name) == {"kind": kind, "model": "real", "units": units, "rows": str(len(lines) - 2)}


def test_numpy_and_the_csv_module_still_load_the_files(files):
    path = files / "walk_rad.csv"
    n = len(_lines(path)) - 2
    header = _lines(path)[0].split(",")
    table = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")  # as for an old file
    assert len(table) == n and table.dtype.names[:3] == ("t", "phase", "base_x")
    t = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(0,))
    assert len(t) == n and t[0] == 0.0
    with path.open(newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert len(rows) == n and list(rows[0]) == header


def test_simulate_and_view_need_no_model_and_refuse_a_conflicting_one(capsys, files, tmp_path):
    traj = read_trajectory(files / "walk_rad.csv")
    assert traj.robot.model_name == "real"
    deg = read_trajectory(files / "walk_deg.csv")  # the file's units too
    np.testing.assert_allclose(deg.q, traj.q, atol=1e-9)
    with pytest.raises(InvalidInput, match=r"model paper: .* made for model real"):
        read_trajectory(files / "walk_rad.csv", model="paper")
    with pytest.raises(InvalidInput, match=r"units rad: .* made for units deg"):
        read_trajectory(files / "walk_deg.csv", units="rad")
    out = tmp_path / "sim.csv"
    code, _, err = _cli(capsys, "simulate", files / "walk_rad.csv", "--out", out, "--model", "paper")
    assert code == 2 and err.count("\n") == 1 and "made for model real" in err and "--model" in err, err
    assert not out.exists()
    html = tmp_path / "v.html"
    code, _, err = _cli(capsys, "view", files / "sim.csv", "--plan", files / "walk_rad.csv", "--html", html)
    assert code == 0, err
    code, _, err = _cli(capsys, "view", files / "sim.csv", "--model", "paper", "--html", tmp_path / "w.html")
    assert code == 2 and "made for model real" in err, err


def test_sim_reader_takes_the_model_from_the_file(files):
    from poppy_ctrl.sim.walk_csv import read_walk

    walk = read_walk(files / "walk_deg.csv")
    assert walk.q.shape[0] == len(_lines(files / "walk_deg.csv")) - 2
    rad = read_walk(files / "walk_rad.csv")
    np.testing.assert_allclose(walk.q, rad.q, atol=1e-9)
    with pytest.raises(InvalidInput, match="made for model real"):
        read_walk(files / "walk_rad.csv", model="paper")


def _readers(path):
    """Every reader of a walk CSV, each as a call on ``path``."""
    from poppy_ctrl.sim.walk_csv import read_walk, walk_robot

    return {
        "walk reader": lambda: WalkTrajectory.read_csv(path, walk_robot("real")),
        "sim reader": lambda: read_walk(path),
        "viewer": lambda: read_trajectory(path),
    }


@pytest.mark.parametrize("cut", ["last row", "half the rows", "all but one row"])
def test_a_file_cut_at_a_line_boundary_is_refused_by_every_reader(files, tmp_path, cut):
    lines = _lines(files / "walk_rad.csv")
    n = len(lines) - 2
    keep = {"last row": n - 1, "half the rows": n // 2, "all but one row": 3}[cut]
    path = tmp_path / "cut.csv"
    _write_lines(path, lines[: 2 + keep])
    for name, read in _readers(path).items():
        with pytest.raises(InvalidInput, match=rf"has {keep} data rows; its line 2 says {n}: the file is truncated"):
            read()
        assert name  # every reader refused it


@pytest.mark.parametrize("change", ["extra cell", "missing cell", "extra row"])
def test_a_row_of_the_wrong_length_or_an_extra_row_is_refused_by_every_reader(files, tmp_path, change):
    lines = _lines(files / "walk_rad.csv")
    k = 7  # a data row (file line 8)
    if change == "extra cell":
        lines[k] += ",0.0"
    elif change == "missing cell":
        lines[k] = lines[k].rsplit(",", 1)[0]
    else:
        lines.append(lines[-1])
    path = tmp_path / "bad.csv"
    _write_lines(path, lines)
    message = "longer than written" if change == "extra row" else rf"line {k + 1}: \d+ cells, expected"
    for read in _readers(path).values():
        with pytest.raises(InvalidInput, match=message):
            read()


def test_an_old_file_without_the_line_loads_as_before(files, tmp_path):
    lines = _lines(files / "walk_rad.csv")
    old = tmp_path / "old.csv"
    _write_lines(old, [lines[0], *lines[2:]])
    assert file_meta(old) == {}
    from poppy_ctrl.sim.walk_csv import read_walk

    assert read_walk(old, model="real").q.shape[0] == len(lines) - 2
    with pytest.raises(InvalidInput, match="another model"):  # no metadata: the default (paper) is refused by FK
        read_walk(old)
    _write_lines(old, [lines[0], *lines[2:-3]])  # truncation cannot be told without the line
    assert read_trajectory(old, model="real").t.shape[0] == len(lines) - 5


def test_swing_and_ik_files_carry_the_line_and_load_with_numpy(capsys, tmp_path):
    out = tmp_path / "swing.csv"
    code, _, err = _cli(capsys, "swing", "--out", out, "--model", "real", "--duration", "0.6")
    assert code == 0, err
    lines = _lines(out)
    assert lines[1] == meta_line(kind="swing", model="real", units="rad", rows=len(lines) - 2)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape[0] == len(lines) - 2
    assert read_trajectory(out).robot.model_name == "real"
    targets = tmp_path / "targets.csv"
    targets.write_text("x,y,z\n0.0,0.071,-0.30\n0.02,0.071,-0.32\n")
    ik = tmp_path / "ik.csv"
    code, _, err = _cli(capsys, "ik", "--targets", targets, "--out", ik)
    assert code == 0, err
    assert _lines(ik)[1] == meta_line(kind="ik", model="paper", units="rad", rows=2)
    assert read_csv_columns(ik, ["x", "y", "z"]).shape == (2, 3)
    assert read_trajectory(ik).t.shape[0] == 2


@pytest.mark.parametrize(
    "line, message",
    [
        (f"{META_PREFIX} model", "is not a metadata entry"),
        (f"{META_PREFIX} colour=red", "is not a metadata entry"),
        (f"{META_PREFIX} rows=-3", "is not a positive row count"),
        (f"{META_PREFIX} rows=2.5", "is not a positive row count"),
    ],
)
def test_a_malformed_metadata_line_is_refused_naming_it(line, message):
    with pytest.raises(InvalidInput, match=message):
        split_meta(f"t,x\n{line}\n0,1\n", "f.csv")


def test_metadata_values_are_single_words():
    with pytest.raises(InvalidInput, match="single words"):
        meta_line(model="my robot")
    with pytest.raises(InvalidInput, match="not among"):
        meta_line(colour="red")
    assert math.isfinite(len(meta_line(kind="walk", model=None)))  # None values are left out
    assert meta_line(kind="walk", model=None) == f"{META_PREFIX} kind=walk"
