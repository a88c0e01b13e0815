"""experiments/walk_benchmark.py --smoke: the in-place walks by the three generators, checked, in one run."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("walk_benchmark", REPO / "experiments" / "walk_benchmark.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_walk_benchmark_smoke(tmp_path):
    assert _bench().main(["--out", str(tmp_path), "--smoke", "--repeat", "1"]) == 0
    with (tmp_path / "walk_benchmark.csv").open(newline="") as f:
        rows = {(r["scenario"], r["generator"]): r for r in csv.DictReader(f)}
    assert set(rows) == {(s, g) for s in ("in_place_paper", "in_place_real") for g in ("qp", "placo", "placo_wpg")}
    for (scenario, _generator), r in rows.items():
        cpu, duration = float(r["generation_cpu_s"]), float(r["duration_s"])
        assert cpu > 0 and abs(float(r["real_time_factor_cpu"]) - duration / cpu) < 1e-6 * duration / cpu
        ours = float(rows[(scenario, "qp")]["generation_cpu_s"])
        assert abs(float(r["cpu_vs_qp"]) - cpu / ours) < 1e-9 * cpu / ours
        assert (r["passed"] == "1") == (r["failed_checks"] == "-"), r
    for scenario in ("in_place_paper", "in_place_real"):  # the project's walks pass with either tracker
        assert rows[(scenario, "qp")]["passed"] == rows[(scenario, "placo")]["passed"] == "1"
    # Placo's pattern generator leaves the torso's angular momentum out of its plan: the paper model's ZMP
    # leaves the shrunk polygon (README, walking).
    assert "zmp" in rows[("in_place_paper", "placo_wpg")]["failed_checks"].split(";")
    text = (tmp_path / "walk_benchmark.md").read_text()
    assert "| in_place_real | real | placo_wpg |" in text and "CPU / qp's" in text


def test_a_refused_walk_is_listed_not_fatal(tmp_path):
    """Placo's pattern generator plans at constant height: the rising-CoM walk is refused and said so."""
    args = ["--out", str(tmp_path), "--scenario", "forward_rising_real", "--generator", "placo_wpg", "--repeat", "1"]
    assert _bench().main(args) == 0
    with (tmp_path / "walk_benchmark.csv").open(newline="") as f:
        assert list(csv.DictReader(f)) == []
    assert "placo_wpg refused forward_rising_real: com_single_rise" in (tmp_path / "walk_benchmark.md").read_text()


def test_every_shipped_walk_is_benchmarked(tmp_path, capsys):
    """The scenarios are read from tasks/ (no list to forget a new walk in): an unknown name lists them all."""
    with pytest.raises(SystemExit) as e:
        _bench().main(["--out", str(tmp_path), "--scenario", "no_such_walk"])
    assert e.value.code == 2
    shipped = sorted(p.stem.removeprefix("walk_") for p in (REPO / "tasks").glob("walk_*.toml"))
    assert len(shipped) >= 15 and "arc_paper" in shipped and "turn_right_real" in shipped
    assert f"shipped: {shipped}" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # refused before anything is written
