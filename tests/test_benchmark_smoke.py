"""One smoke run of each benchmark that has no test of its own: tiny sizes, the table it prints checked.

(The others have theirs: test_walk_benchmark, test_simulate_benchmark, test_closed_loop_benchmark, and the
demo's steps in test_demo. Full sizes are for the experiments themselves, never for ``make test``.)
"""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"smoke_{name}", REPO / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _table(text: str) -> list[list[str]]:
    """The data rows of the Markdown tables in ``text`` (header and rule lines left out)."""
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in text.splitlines() if ln.startswith("|")]
    rule = [all(c and set(c) <= {"-", ":"} for c in r) for r in rows]
    return [r for i, r in enumerate(rows) if not rule[i] and not (i + 1 < len(rows) and rule[i + 1])]


def test_other_legs_ik_smoke(capsys):
    bench = _script("other_legs_ik")
    assert bench.main(["--n", "4", "--solvers", "qp"]) == 0
    rows = _table(capsys.readouterr().out)
    assert sorted(r[0] for r in rows) == sorted(bench.LEGS), rows
    for leg, solver, n, success, *_, violations in rows:
        assert (solver, n, violations) == ("qp", "4", "0"), (leg, solver, n, violations)  # limits on every iterate
        assert success.endswith(" %") and 0.0 <= float(success[:-2]) <= 100.0


def test_placo_walk_benchmark_smoke(capsys):
    bench = _script("placo_walk_benchmark")
    assert bench.main(["--steps", "2", "--repeats", "1", "--models", "paper"]) == 0
    rows = _table(capsys.readouterr().out)
    assert [(r[0], r[1]) for r in rows] == [("paper", "2")] * len(rows) and len(rows) >= 2, rows
    by_generator = {r[2]: r for r in rows}
    assert by_generator["qp"][4] == "1.00", "the ratio column is relative to qp"
    assert all(float(r[3]) > 0 for r in rows), rows


def test_walk_check_benchmark_smoke(capsys):
    bench = _script("walk_check_benchmark")
    assert bench.main(["--reps", "1", "--seconds", "2"]) == 0
    rows = _table(capsys.readouterr().out)
    assert sorted((r[0], r[1]) for r in rows) == sorted((m, w) for m in ("paper", "real") for w in ("double", "single"))
    assert all(int(r[2]) > 50 and float(r[3]) > 0 for r in rows), rows  # 2 s at 50 Hz


def test_ctrl_c_latency_smoke(tmp_path):
    bench = _script("ctrl_c_latency")
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    with (tmp_path / "ctrl_c_latency.csv").open(newline="") as f:
        runs = list(csv.DictReader(f))
    assert runs and {r["command"] for r in runs} <= set(bench.COMMANDS), runs
    assert all(float(r["to_exit_s"]) >= 0 for r in runs)
    text = (tmp_path / "ctrl_c_latency.md").read_text()
    assert "| command | runs | exit 130, one line, nothing left |" in text
    assert len(_table(text)) == len({r["command"] for r in runs}), text
