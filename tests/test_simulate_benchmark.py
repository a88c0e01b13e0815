"""experiments/simulate_benchmark.py --smoke writes its runs, then the report derived from them."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path


def test_simulate_benchmark_smoke(tmp_path, capsys):
    path = Path(__file__).resolve().parents[1] / "experiments" / "simulate_benchmark.py"
    spec = importlib.util.spec_from_file_location("simulate_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    with (tmp_path / "runs.csv").open(newline="") as f:
        runs = list(csv.DictReader(f))
    keys = {(r["model"], float(r["timestep_s"]), r["scenario"]) for r in runs}
    assert keys == {(m, ts, s) for m in ("paper", "real") for ts in (0.002, 0.001) for s in ("stand", "squat", "lean")}
    for r in runs:
        assert float(r["rtf"]) > 0 and float(r["simulated_s"]) > 0
        if r["scenario"] == "lean":
            assert r["fell"] == "1", f"the infeasible lean must fall: {r}"
    text = (tmp_path / "simulate_benchmark.md").read_text()
    assert "RTF median" in text and "Largest sideways push" in text
