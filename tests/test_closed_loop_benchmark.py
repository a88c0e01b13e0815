"""experiments/closed_loop_benchmark.py --smoke: stance, minimum P, verdicts, heat and speed tables."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_closed_loop_benchmark_smoke(tmp_path):
    path = Path(__file__).resolve().parents[1] / "experiments" / "closed_loop_benchmark.py"
    spec = importlib.util.spec_from_file_location("closed_loop_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    stance = _rows(tmp_path / "stance.csv")
    assert {r["gains"] for r in stance} == {"P 32", "recommended"}
    minp = {r["loop"]: r for r in _rows(tmp_path / "min_p.csv")}
    assert set(minp) == {"open", "closed"} and minp["closed"]["min_p"] != "", minp
    lo, hi = bench.SMOKE_BRACKET
    assert lo <= int(minp["closed"]["min_p"]) <= hi
    verdicts = {r["gains"]: r for r in _rows(tmp_path / "verdicts.csv")}
    assert set(verdicts) == {"P 32 / I 4 / 70 %", "recommended"}
    assert verdicts["recommended"]["up"] == "1", verdicts  # walk_in_place_real stays up at the recommended gains
    heat = _rows(tmp_path / "heat.csv")
    assert heat and all(0 < float(r["rms_tau_over_stall"]) < 1 for r in heat)
    for r in _rows(tmp_path / "speed.csv"):
        assert float(r["loop_wall_s"]) > 0 and float(r["total_wall_s"]) >= float(r["loop_wall_s"])
    text = (tmp_path / "closed_loop_benchmark.md").read_text()
    for title in ("Stance stability", "Minimum P", "Verdict", "Heat", "Real-time factor", "Command:"):
        assert title in text, title
