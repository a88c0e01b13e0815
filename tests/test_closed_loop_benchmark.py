"""experiments/closed_loop_benchmark.py --smoke: replays open and closed loop, a push search, the report."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path


def test_closed_loop_benchmark_smoke(tmp_path):
    path = Path(__file__).resolve().parents[1] / "experiments" / "closed_loop_benchmark.py"
    spec = importlib.util.spec_from_file_location("closed_loop_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    with (tmp_path / "runs.csv").open(newline="") as f:
        runs = list(csv.DictReader(f))
    assert {(r["p_gain"], r["loop"]) for r in runs} == {(p, lo) for p in ("32", "128") for lo in ("open", "closed")}
    for r in runs:
        assert float(r["loop_wall_s"]) > 0 and float(r["total_wall_s"]) >= float(r["loop_wall_s"])
    with (tmp_path / "pushes.csv").open(newline="") as f:
        pushes = {r["loop"]: r for r in csv.DictReader(f)}
    assert set(pushes) == {"open", "closed"}
    assert float(pushes["closed"]["survived_n"]) > float(pushes["open"]["survived_n"]), pushes
    text = (tmp_path / "closed_loop_benchmark.md").read_text()
    assert "Largest push survived" in text and "RTF loop" in text
