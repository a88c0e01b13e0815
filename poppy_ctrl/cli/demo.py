"""``poppy-ctrl demo``: run the project's experiments on built-in defaults into one folder (``make demo``).

Each step is an experiment script of the repository's ``experiments/`` folder, imported by path and run
in-process as ``main(["--out", DIR/<name>, *args])``. The steps run in :data:`DEMO_STEPS` order; a failing
step is recorded and the others still run; ``DIR/index.md`` lists every step with its status, duration
and output files. Exit code 0 if every step succeeded, 1 otherwise (the failing steps are named), 2 if
the demo cannot start (experiments folder or a script missing, output folder unusable).

Each step writes into a freshly emptied ``DIR/<name>``, so a folder never mixes two runs; a step that fails
has its partial output moved to ``DIR/<name>.failed``. Only folders marked as written by the demo are ever
emptied or replaced.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import os
import platform
import shutil
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import poppy_ctrl
from poppy_ctrl.exceptions import PoppyCtrlError

DEFAULT_OUT = "outputs/demo"
MARKER = ".poppy-ctrl-demo"  # file inside every folder the demo wrote; only those are ever replaced


class DemoSetupError(PoppyCtrlError):
    """The demo cannot run: experiments folder or script missing, bad script, unusable output folder."""


@dataclass(frozen=True)
class DemoStep:
    """One experiment of the demo.

    ``script`` is a file name in ``experiments/``; ``args`` follow ``--out DIR/<name>`` in the default
    demo, ``full_args`` replace them with ``--full`` (empty: the script's own default size).
    """

    name: str
    script: str
    args: tuple[str, ...] = ()
    full_args: tuple[str, ...] = ()


# Sizes chosen so the whole demo takes about 2-3 minutes on a 2-core machine; add a step with one line.
DEMO_STEPS: tuple[DemoStep, ...] = (
    DemoStep("table4", "table4.py"),  # the paper's Table 4 + Figure 2 with the gamma sweep (~25 s)
    DemoStep("workspace", "workspace.py", ("--n", "1000000")),  # Figure 3, 1e6 samples (~10 s; full: 4e6)
    DemoStep("ik_benchmark", "ik_benchmark.py", ("--smoke",)),  # every IK method, same targets (~15 s; full ~7 min)
    DemoStep("step_benchmark", "step_benchmark.py"),  # one control tick, Placo vs ours (~2 s)
    DemoStep("swing_benchmark", "swing_benchmark.py", ("--smoke",)),
    DemoStep("swing_example", "swing_example.py"),  # one swing per leg: CSV + pypot Move files (~2 s)
    DemoStep("walk_example", "walk_example.py"),  # the forward walk on both models, checked, with plots (~20 s)
    # the paper's balance question in MuJoCo: both forward walks closed loop on the estimated state, stance
    # stability, 5 N pushes in 4 directions, at poppy-humanoid's stand gains and the recommended ones (~20 s)
    DemoStep(
        "balance",
        "closed_loop_benchmark.py",
        ("--walk", "walk_forward_paper", "--walk", "walk_forward_real", "--servo", "m1", "--no-min-p"),
    ),
    DemoStep("viewer_example", "viewer_example.py"),  # HTML animations: a swing, Figure 2 in 3-D, a walk (~5 s)
)


@dataclass
class StepResult:
    step: DemoStep
    status: str  # "ok" or "failed: <reason>"
    duration_s: float
    folder: Path  # where its output ended up
    files: list[Path]

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def experiments_dir() -> Path:
    """The repository's ``experiments/`` folder, beside the ``poppy_ctrl`` package of a checkout."""
    path = Path(poppy_ctrl.__file__).resolve().parents[1] / "experiments"
    if not path.is_dir():
        raise DemoSetupError(
            f'experiments folder "{path}" not found: the demo runs the scripts of a source checkout; '
            "install the project editable from its repository (pip install -e .) and run it there"
        )
    return path


def _scripts(steps: tuple[DemoStep, ...], folder: Path) -> dict[str, Path]:
    names = [s.name for s in steps]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise DemoSetupError(f"demo step names {dup} are used twice; each step needs its own output folder")
    paths = {s.name: folder / s.script for s in steps}
    missing = [f"{s.name} ({paths[s.name]})" for s in steps if not paths[s.name].is_file()]
    if missing:
        raise DemoSetupError(f"experiment script missing for demo step(s): {', '.join(missing)}")
    return paths


@contextlib.contextmanager
def _on_sys_path(folder: Path):
    # As when run as "python experiments/x.py": the script's folder first, so it may import its siblings.
    sys.path.insert(0, str(folder))
    try:
        yield
    finally:
        with contextlib.suppress(ValueError):
            sys.path.remove(str(folder))


def _load_main(step: DemoStep, path: Path):
    spec = importlib.util.spec_from_file_location(f"poppy_ctrl_demo_{step.name}", path)
    if spec is None or spec.loader is None:
        raise DemoSetupError(f'demo step "{step.name}": cannot import "{path}"')
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and pickle look a module up there while it executes
    with _on_sys_path(path.parent):
        try:
            spec.loader.exec_module(module)
        except BaseException:
            sys.modules.pop(spec.name, None)
            raise
    main = getattr(module, "main", None)
    if not callable(main):
        raise DemoSetupError(f'demo step "{step.name}": "{path}" has no main(argv) function')
    return main


def _claim(folder: Path) -> None:
    """Refuse to replace a folder the demo did not write."""
    if folder.exists() and not (folder / MARKER).is_file():
        raise DemoSetupError(f'"{folder}" exists and was not written by poppy-ctrl demo; move it or choose --out')


def _fresh(folder: Path) -> None:
    """Empty, marked ``folder`` (an older demo output there is removed first)."""
    _claim(folder)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir()
    (folder / MARKER).write_text("written by poppy-ctrl demo; replaced by the next run\n")


def _run_step(step: DemoStep, path: Path, out: Path, full: bool) -> StepResult:
    final, failed = out / step.name, out / f"{step.name}.failed"
    _fresh(final)
    args = ["--out", str(final), *(step.full_args if full else step.args)]
    t0 = time.perf_counter()
    interrupted = False
    try:
        rc = _load_main(step, path)(args)
        status = "ok" if rc in (0, None) else f"failed: main returned {rc}"
    except SystemExit as e:  # argparse errors and sys.exit() inside the script
        status = "ok" if e.code in (0, None) else f"failed: exited with {e.code}"
    except Exception as e:  # a step's crash must not stop the others; the traceback is kept
        (final / "error.txt").write_text(traceback.format_exc())
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        status = f"failed: {type(e).__name__}: {first}"[:300]
    except KeyboardInterrupt:  # Ctrl-C: this step's output is not a result; the caller writes the index and stops
        status, interrupted = "failed: interrupted (Ctrl-C)", True
    duration = time.perf_counter() - t0
    _claim(failed)
    if failed.exists():
        shutil.rmtree(failed)  # from an older run
    folder = final
    if status != "ok":  # keep the partial output for inspection, under a name nobody mistakes for results
        os.replace(final, failed)
        folder = failed
    files = sorted(p.relative_to(out) for p in folder.rglob("*") if p.is_file() and p.name != MARKER)
    result = StepResult(step, status, duration, folder, files)
    if interrupted:
        raise StepInterrupted(result)
    return result


class StepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a step: carries the step's (failed) result so the index can still be written."""

    def __init__(self, result: StepResult):
        super().__init__(result.status)
        self.result = result


def _index(out: Path, results: list[StepResult], full: bool, total_s: float) -> str:
    lines = [
        "# poppy-ctrl demo",
        "",
        f"Command: `poppy-ctrl demo --out {out}{' --full' if full else ''}`; "
        f"{sum(r.ok for r in results)}/{len(results)} steps succeeded in {total_s:.1f} s "
        f"(Python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} logical cores). "
        "Each step is `experiments/<script>` run with `--out <step folder>` and the arguments shown.",
        "",
        "| step | script | arguments | status | duration [s] | outputs |",
        "|---|---|---|---|---|---|",
    ]
    for r in results:
        args = " ".join(r.step.full_args if full else r.step.args) or "(defaults)"
        links = "<br>".join(f"[{f.as_posix()}]({f.as_posix()})" for f in r.files) or "-"
        status = r.status.replace("|", "\\|")
        lines.append(f"| {r.step.name} | {r.step.script} | `{args}` | {status} | {r.duration_s:.1f} | {links} |")
    return "\n".join(lines) + "\n"


def run_demo(out: str | Path = DEFAULT_OUT, full: bool = False, steps: tuple[DemoStep, ...] | None = None) -> int:
    """Run ``steps`` (default :data:`DEMO_STEPS`) into ``out``; 0 if all succeeded, else 1."""
    from poppy_ctrl.io import atomic_write

    steps = DEMO_STEPS if steps is None else tuple(steps)
    if not steps:
        raise DemoSetupError("no demo steps to run")
    paths = _scripts(steps, experiments_dir())
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise DemoSetupError(f'output folder "{out}" cannot be created: {e}') from e
    for s in steps:  # fail before running anything rather than after minutes of work
        _claim(out / s.name)
        _claim(out / f"{s.name}.failed")
    t0 = time.perf_counter()
    results = []
    for i, step in enumerate(steps, start=1):
        print(f"[demo {i}/{len(steps)}] {step.name}: experiments/{step.script}", flush=True)
        try:
            r = _run_step(step, paths[step.name], out, full)
        except StepInterrupted as e:
            results.append(e.result)
            with atomic_write(out / "index.md") as f:
                f.write(_index(out, results, full, time.perf_counter() - t0))
            print(
                f"demo: interrupted in step {step.name} (moved to {e.result.folder}); wrote {out / 'index.md'}",
                file=sys.stderr,
            )
            raise
        print(f"[demo {i}/{len(steps)}] {step.name}: {r.status} in {r.duration_s:.1f} s", flush=True)
        results.append(r)
    total = time.perf_counter() - t0
    with atomic_write(out / "index.md") as f:
        f.write(_index(out, results, full, total))
    width = max(len(r.step.name) for r in results)
    print(f"demo: {sum(r.ok for r in results)}/{len(results)} steps ok in {total:.1f} s -> {out / 'index.md'}")
    for r in results:
        print(f"  {r.step.name:<{width}}  {r.status:<8}  {r.duration_s:6.1f} s  {r.folder}")
    failed = [r.step.name for r in results if not r.ok]
    if failed:
        print(f"demo: failed step(s): {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="run the project's experiments on built-in defaults (what make demo does)",
        description="Run each experiment of experiments/ listed in the demo (Table 4 + Figure 2, the "
        "workspace, ...) into one folder and write DIR/index.md. Needs a source checkout.",
    )
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR", help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--full", action="store_true", help="run each experiment at its own default (larger) size")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from poppy_ctrl.io import check_output_dir

    check_output_dir(args.out, "--out")
    return run_demo(args.out, args.full)
