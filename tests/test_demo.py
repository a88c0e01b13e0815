"""``poppy-ctrl demo``: runs the listed experiment scripts, writes index.md, names failures."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

import poppy_ctrl
from poppy_ctrl.cli import demo
from poppy_ctrl.cli import main as cli_main
from poppy_ctrl.cli.demo import DEMO_STEPS, MARKER, DemoSetupError, DemoStep, experiments_dir


def _index_rows(index: Path) -> dict[str, list[str]]:
    rows = {}
    for line in index.read_text().splitlines():
        if line.startswith("| ") and not line.startswith("| step ") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells
    return rows


def test_the_real_demo_steps_have_their_scripts():
    folder = experiments_dir()
    for step in DEMO_STEPS:
        assert (folder / step.script).is_file(), f"demo step {step.name}: experiments/{step.script} is missing"
    assert {"table4", "workspace"} <= {s.name for s in DEMO_STEPS}


class _Parsed(Exception):
    """Raised once a script's arguments have parsed: the test stops it before it computes anything."""


@pytest.mark.parametrize("step", DEMO_STEPS, ids=[s.name for s in DEMO_STEPS])
def test_every_demo_step_s_arguments_are_accepted_by_its_script(step, tmp_path, monkeypatch):
    """``make demo`` passes each step's arguments to its script: a script that drops or renames an option must
    fail here (argparse exits 2), not in a user's demo."""
    import argparse

    original = argparse.ArgumentParser.parse_args

    def parse_then_stop(self, args=None, namespace=None):
        original(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_then_stop)
    main = demo._load_main(step, experiments_dir() / step.script)
    with pytest.raises(_Parsed):
        main(["--out", str(tmp_path / step.name), *step.args])


def test_demo_runs_end_to_end_on_tiny_sizes(tmp_path, monkeypatch, capsys):
    tiny = (
        DemoStep("table4", "table4.py", ("--smoke",)),
        DemoStep("workspace", "workspace.py", ("--smoke", "--n", "16000", "--plot-points", "500")),
    )
    monkeypatch.setattr(demo, "DEMO_STEPS", tiny)
    out = tmp_path / "demo"
    assert cli_main(["demo", "--out", str(out)]) == 0, capsys.readouterr().err
    rows = _index_rows(out / "index.md")
    assert set(rows) == {"table4", "workspace"}, f"index.md should list every step, got {list(rows)}"
    for name, cells in rows.items():
        assert cells[3] == "ok", f"step {name} status {cells[3]}"
        assert float(cells[4]) > 0, "a duration must be recorded"
        links = [part.split("](")[1].rstrip(")") for part in cells[5].split("<br>")]
        assert links, f"step {name} lists no outputs"
        for link in links:
            assert (out / link).is_file(), f"index.md links {link}, which does not exist"
    for f in ("workspace.md", "workspace_points.csv", "workspace_projections.png", "workspace_3d.png"):
        assert (out / "workspace" / f).is_file(), f"workspace step did not write {f}"
    assert (out / "table4" / "table4.md").is_file()
    report = (out / "workspace" / "workspace.md").read_text()
    for target in ("17, -14, -27 | yes", "13, -11, -25 | yes", "100, 100, 100 | no"):
        assert target in report, f"workspace.md should classify the paper's targets and far points ({target})"
    printed = capsys.readouterr().out
    assert "2/2 steps ok" in printed and "index.md" in printed


@pytest.fixture
def fake_experiments(tmp_path, monkeypatch):
    folder = tmp_path / "experiments"
    folder.mkdir()
    scripts = {
        "good.py": """
            from __future__ import annotations
            import argparse, pathlib
            from dataclasses import dataclass

            @dataclass
            class Row:  # string annotations: dataclasses needs the module in sys.modules
                name: str

            def main(argv=None):
                p = argparse.ArgumentParser(); p.add_argument("--out"); p.add_argument("--tag", default="x")
                a = p.parse_args(argv)
                pathlib.Path(a.out, f"result_{a.tag}.csv").write_text("a,b\\n1,2\\n")
                return 0
        """,
        "returns_one.py": "def main(argv=None):\n    return 1\n",
        "crashes.py": "def main(argv=None):\n    raise RuntimeError('solver exploded at step 3')\n",
        "bad_args.py": """
            import argparse
            def main(argv=None):
                argparse.ArgumentParser().parse_args(argv)  # rejects --out: exits with 2
        """,
        "no_main.py": "x = 1\n",
    }
    for name, text in scripts.items():
        (folder / name).write_text(textwrap.dedent(text))
    monkeypatch.setattr(demo, "experiments_dir", lambda: folder)
    return folder


def test_failing_steps_are_named_and_the_rest_still_run(tmp_path, fake_experiments, monkeypatch, capsys):
    steps = (
        DemoStep("first", "good.py"),
        DemoStep("rc", "returns_one.py"),
        DemoStep("crash", "crashes.py"),
        DemoStep("args", "bad_args.py"),
        DemoStep("nomain", "no_main.py"),
        DemoStep("last", "good.py", ("--tag", "small"), full_args=("--tag", "big")),
    )
    monkeypatch.setattr(demo, "DEMO_STEPS", steps)
    out = tmp_path / "out"
    assert cli_main(["demo", "--out", str(out)]) == 1, "a failed step must make the demo exit non-zero"
    err = capsys.readouterr().err
    for name in ("rc", "crash", "args", "nomain"):
        assert name in err, f"failing step {name} not named in: {err}"
    rows = _index_rows(out / "index.md")
    assert rows["first"][3] == "ok" and rows["last"][3] == "ok", "steps after a failure must still run"
    assert "main returned 1" in rows["rc"][3]
    assert "RuntimeError" in rows["crash"][3] and "solver exploded" in rows["crash"][3]
    assert "exited with 2" in rows["args"][3]
    assert "no main" in rows["nomain"][3]
    assert (out / "last" / "result_small.csv").is_file(), "the step's demo arguments were not passed"
    assert (out / "crash.failed" / "error.txt").read_text().count("solver exploded") >= 1
    assert not (out / "crash").exists(), "a failed step's partial output must not look like results"

    # --full swaps in full_args; a rerun replaces the old output and clears stale failures.
    (out / "last" / "stale.txt").write_text("from an older run")
    monkeypatch.setattr(demo, "DEMO_STEPS", (DemoStep("last", "good.py", ("--tag", "small"), ("--tag", "big")),))
    assert cli_main(["demo", "--out", str(out), "--full"]) == 0
    assert (out / "last" / "result_big.csv").is_file() and not (out / "last" / "stale.txt").exists()


def test_missing_script_is_a_typed_error_naming_it(tmp_path, fake_experiments, monkeypatch, capsys):
    monkeypatch.setattr(demo, "DEMO_STEPS", (DemoStep("first", "good.py"), DemoStep("bench", "not_written.py")))
    out = tmp_path / "out"
    assert cli_main(["demo", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "not_written.py" in err and "bench" in err, f"the missing script must be named: {err}"
    assert not (out / "first").exists(), "nothing may run when a script is missing"
    with pytest.raises(DemoSetupError, match=r"not_written\.py"):
        demo.run_demo(out, steps=(DemoStep("bench", "not_written.py"),))


def test_refuses_to_replace_a_folder_it_did_not_write(tmp_path, fake_experiments, monkeypatch, capsys):
    monkeypatch.setattr(demo, "DEMO_STEPS", (DemoStep("first", "good.py"),))
    out = tmp_path / "out"
    (out / "first").mkdir(parents=True)
    (out / "first" / "precious.txt").write_text("user data")
    assert cli_main(["demo", "--out", str(out)]) == 2
    assert "not written by poppy-ctrl demo" in capsys.readouterr().err
    assert (out / "first" / "precious.txt").read_text() == "user data"
    assert not (out / "first" / MARKER).exists()


def test_missing_experiments_folder_is_a_typed_error(tmp_path, monkeypatch):
    fake_pkg = tmp_path / "site-packages" / "poppy_ctrl" / "__init__.py"
    monkeypatch.setattr(poppy_ctrl, "__file__", str(fake_pkg))
    with pytest.raises(DemoSetupError, match="experiments folder"):
        experiments_dir()


def test_duplicate_step_names_are_refused(tmp_path, fake_experiments):
    with pytest.raises(DemoSetupError, match="twice"):
        demo.run_demo(tmp_path, steps=(DemoStep("a", "good.py"), DemoStep("a", "good.py")))
