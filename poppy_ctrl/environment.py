"""What a benchmark ran on: CPU model, core count, platform, Python and package versions.

Every experiment records this next to its results (results are data; a number without its machine and
versions cannot be compared).
"""

from __future__ import annotations

import os
import platform
from collections.abc import Iterable
from importlib import metadata
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else what :mod:`platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def package_version(name: str) -> str:
    """Installed version of a distribution, or ``"not installed"``."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def environment(packages: Iterable[str] = ()) -> list[tuple[str, str]]:
    """Rows (item, value): CPU with its logical core count, platform, Python, then each package's version."""
    rows = [
        ("CPU", f"{cpu_model()} ({os.cpu_count()} logical cores)"),
        ("platform", platform.platform()),
        ("python", platform.python_version()),
    ]
    rows += [(name, package_version(name)) for name in packages]
    return rows
