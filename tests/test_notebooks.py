"""Every notebook in notebooks/ runs top to bottom, and is stored without outputs.

The notebooks are executed with nbclient on an ipykernel started from *this* interpreter (the venv's),
through a kernel-spec manager that needs no installed Jupyter kernel spec. The working directory is the
repository root and ``POPPY_NOTEBOOK_OUT`` points the notebooks' outputs at a temporary folder.

``make test`` runs them with ``POPPY_NOTEBOOK_QUICK=1``: a notebook that reads it runs the same cells on less work
(01: the baselines' budget 2,000 iterations instead of the paper's 10,000 and 250,000 workspace samples instead of
1,000,000, 6.5 s of CPU instead of 11.4 s run as a script; 02: 8 targets and a 2,000-iteration budget for the
baselines, ~15 s instead of ~60 s on the shared 2-core machine); their full-size runs are marked ``minutes``
(``make test-all``).
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpec, KernelSpecManager
from jupyter_client.manager import AsyncKernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError, CellTimeoutError

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK_DIR = ROOT / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT = 300  # [s] per cell, generous for a loaded shared machine; a notebook runs in well under 30 s alone
KERNEL = "python3"
QUICK = "POPPY_NOTEBOOK_QUICK"  # set: the notebook's smaller run (the same cells on less work)
QUICK_NOTEBOOKS = [p for p in NOTEBOOKS if QUICK in p.read_text()]


class ThisInterpreterKernelSpecs(KernelSpecManager):
    """Resolves the notebooks' kernel name to an ipykernel on ``sys.executable``, installed spec or not."""

    def get_kernel_spec(self, kernel_name: str) -> KernelSpec:
        if kernel_name != KERNEL:
            return super().get_kernel_spec(kernel_name)
        return KernelSpec(
            argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            display_name=f"Python 3 ({sys.executable})",
            language="python",
            resource_dir=str(ROOT),
        )


def test_notebooks_exist():
    names = [p.name for p in NOTEBOOKS]
    for expected in ("01_model_and_paper.ipynb", "02_qp_ik.ipynb", "03_swing.ipynb", "04_walk.ipynb"):
        assert expected in names, f"notebooks/{expected} is missing (found {names})"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    assert nb.metadata.get("kernelspec", {}).get("name") == KERNEL, f"{path.name} must name the {KERNEL} kernel"
    dirty = [i for i, c in enumerate(nb.cells) if c.cell_type == "code" and (c.outputs or c.execution_count)]
    assert not dirty, f"{path.name}: cells {dirty} have outputs; clear them before committing (small diffs)"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    _run(path, tmp_path, monkeypatch, quick=True)


@pytest.mark.minutes
@pytest.mark.parametrize("path", QUICK_NOTEBOOKS, ids=[p.stem for p in QUICK_NOTEBOOKS])
def test_notebook_runs_full_size(path, tmp_path, monkeypatch):
    _run(path, tmp_path, monkeypatch, quick=False)


def test_the_quick_run_is_read_by_the_notebook_it_shortens():
    assert {NOTEBOOK_DIR / "01_model_and_paper.ipynb", NOTEBOOK_DIR / "02_qp_ik.ipynb"} <= set(QUICK_NOTEBOOKS)


def _run(path: Path, tmp_path: Path, monkeypatch, *, quick: bool) -> None:
    """Executes the notebook top to bottom (``POPPY_NOTEBOOK_QUICK`` set when ``quick``) and checks its outputs."""
    out = tmp_path / "out"
    monkeypatch.setenv("POPPY_NOTEBOOK_OUT", str(out))  # inherited by the kernel process
    if quick:
        monkeypatch.setenv(QUICK, "1")
    else:
        monkeypatch.delenv(QUICK, raising=False)
    before = sorted(p.name for p in NOTEBOOK_DIR.iterdir())
    nb = nbformat.read(path, as_version=4)
    km = AsyncKernelManager(kernel_name=KERNEL, kernel_spec_manager=ThisInterpreterKernelSpecs())
    client = NotebookClient(nb, km=km, timeout=CELL_TIMEOUT, resources={"metadata": {"path": str(ROOT)}})
    try:
        client.execute()  # the kernel's working directory is resources["metadata"]["path"]
    except (CellExecutionError, CellTimeoutError) as e:
        pytest.fail(f"{path.name} failed:\n{_short(str(e))}", pytrace=False)
    errors = [c for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors, f"{path.name}: a cell produced an error output"
    assert sorted(p.name for p in NOTEBOOK_DIR.iterdir()) == before, f"{path.name} wrote into notebooks/"
    assert out.is_dir() and any(out.iterdir()), f"{path.name} wrote nothing into POPPY_NOTEBOOK_OUT={out}"


def _short(text: str, limit: int = 4000) -> str:
    """The failing cell's source and error, with ANSI colours removed and the middle cut if long."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text)
    return text if len(text) <= limit else text[: limit // 2] + "\n[...]\n" + text[-limit // 2 :]
