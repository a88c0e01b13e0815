"""Which loader reads a scenario file (``tasks/*.toml``): every file names its ``kind``, one schema per kind.

:data:`KINDS` maps each kind to its loader (``"module:function"``, imported only when a file of that kind is
loaded); :func:`load_any` reads a file of any kind. Errors are :class:`TaskFileError` (an
:class:`~poppy_ctrl.exceptions.InvalidInput`) naming the file, the key and what is allowed.
"""

from __future__ import annotations

import importlib
import math
import tomllib
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput

# Every kind of file in tasks/ and the function that loads it ("module:function").
KINDS = {
    "ik_targets": "poppy_ctrl.scenarios.ik_targets:load_task_file",
    "swing_grid": "poppy_ctrl.scenarios.swing_grid:load_grid",
    "walk": "poppy_ctrl.scenarios.walk:load_walk_scenario",
    "sweep": "poppy_ctrl.scenarios.sweep:load_sweep",
}


class TaskFileError(InvalidInput):
    """A scenario file is missing, is not TOML, or breaks the schema (the message names file and key)."""


def fail(path, key: str, msg: str):
    """Raise the :class:`TaskFileError` of ``key`` in the file ``path``."""
    raise TaskFileError(f'{path}: "{key}" {msg}')


def table(path, key: str, value, allowed: set[str]) -> dict:
    """``value`` as a TOML table of only the ``allowed`` keys (``key``: its dotted name, "" at the top)."""
    if not isinstance(value, dict):
        fail(path, key, f"must be a table, got {type(value).__name__}")
    unknown = sorted(set(value) - allowed)
    if unknown:
        fail(path, f"{key}.{unknown[0]}" if key else unknown[0], f"is not a known key; allowed: {sorted(allowed)}")
    return value


def header(path, data: dict, kind: str, schema: int, what: str) -> tuple[str, str]:
    """Check a scenario file's ``kind``, ``schema``, ``name`` and ``description``; return (name, description).
    ``what`` names the kind in the message ("a walk scenario", "a sweep")."""
    if data.get("kind") != kind:
        fail(path, "kind", f'= {data.get("kind")!r} must be "{kind}" for {what}')
    if data.get("schema") != schema or isinstance(data.get("schema"), bool):
        fail(path, "schema", f"= {data.get('schema')!r} must be {schema}")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        fail(path, "name", "is required: a non-empty string")
    description = data.get("description", "")
    if not isinstance(description, str):
        fail(path, "description", "must be a string")
    return name, description


def number(path, key: str, value, lo: float, hi: float) -> float:
    """``value`` as a finite number in [lo, hi] (a bool is not a number)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        fail(path, key, f"= {value!r} must be a number in [{lo}, {hi}]")
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        fail(path, key, f"= {value!r} is outside the allowed range [{lo}, {hi}]")
    return v


def file_kind(path: str | Path) -> str:
    """The ``kind`` of a task file (one of :data:`KINDS`), or :class:`TaskFileError`."""
    from poppy_ctrl import arguments as arg

    path = arg.path("path", path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise TaskFileError(f'task file "{path}" cannot be read as TOML: {e}') from None
    kind = data.get("kind")
    if kind not in KINDS:
        raise TaskFileError(f'task file "{path}": kind {kind!r} is not one of {sorted(KINDS)}')
    return kind


def load_any(path: str | Path):
    """Load a task file of any kind with its kind's loader."""
    module, func = KINDS[file_kind(path)].split(":")
    return getattr(importlib.import_module(module), func)(path)
