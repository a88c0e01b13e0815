"""The README's and docs/' Python examples run as written (a docstring that drifts from the code is a bug)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [
    (page.relative_to(ROOT).as_posix(), i, block)
    for page in PAGES
    for i, block in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S))
]
LINK = re.compile(r"\]\(([^)#]+)(?:#[^)]*)?\)")


def test_readme_has_python_examples():
    assert any(page == "README.md" for page, _, _ in BLOCKS), "the landing page shows the API once"
    assert len(BLOCKS) >= 4


@pytest.mark.parametrize(("page", "index", "block"), BLOCKS, ids=[f"{p}:{i}" for p, i, _ in BLOCKS])
def test_readme_example_runs(page, index, block):
    namespace: dict = {}
    exec(compile(block, f"{page} python block {index}", "exec"), namespace)
    if "res" in namespace:
        assert namespace["res"].converged, f"the IK example of {page} converges"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_relative_links_resolve(page):
    """Every relative link of the landing page and the reference pages points to a file of the repository."""
    broken = [
        target
        for target in LINK.findall(page.read_text())
        if "://" not in target and not (page.parent / target).exists()
    ]
    assert not broken, f"{page.name} links to missing files: {broken}"
