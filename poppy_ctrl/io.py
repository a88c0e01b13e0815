"""File input/output shared by the CLI and the experiments.

Outputs are written atomically (a temporary file in the same folder, renamed on success), so a failed
run never leaves a half-written file. Inputs are validated with messages naming the bad value.
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput


def check_output_path(path: str | Path, label: str = "output path") -> Path:
    """``path`` as a Path if a file can be written there, else :class:`InvalidInput` naming it.

    The CLI calls this before any work, so a bad ``--out`` fails at once; :func:`atomic_write` calls it too.
    """
    path = Path(path)
    if path.is_dir():
        raise InvalidInput(f'{label} "{path}" is a directory; give a file name')
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidInput(f'{label} "{path}": folder "{parent}" does not exist')
    return path


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", newline: str | None = "") -> Iterator:
    """Open a temporary file next to ``path``; on success rename it to ``path``, on error delete it."""
    path = check_output_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the permissions open() would
    try:
        kwargs = {"newline": newline} if "b" not in mode else {}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_csv(path: str | Path, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """Write a CSV atomically. Floats are written with full precision (``repr``)."""
    with atomic_write(path) as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in rows:
            w.writerow([repr(float(v)) if isinstance(v, float | np.floating) else v for v in row])


def read_csv_columns(path: str | Path, columns: Sequence[str]) -> np.ndarray:
    """Read the named numeric ``columns`` of a CSV with a header, shape (rows, len(columns)).

    Raises :class:`InvalidInput` for a missing file, a header without the columns, a non-numeric,
    NaN or infinite cell (naming the row and column), or a file with no data rows.
    """
    path = Path(path)
    if not path.is_file():
        raise InvalidInput(f'input file "{path}" does not exist')
    with path.open(newline="") as f:
        reader = csv.reader(f)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise InvalidInput(f'input file "{path}" is empty; expected a header {",".join(columns)}') from None
        missing = [c for c in columns if c not in header]
        if missing:
            raise InvalidInput(
                f'input file "{path}" has header {",".join(header)!r}; expected the columns {",".join(columns)}'
            )
        idx = [header.index(c) for c in columns]
        out = []
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            vals = []
            for c, i in zip(columns, idx):
                cell = row[i].strip() if i < len(row) else ""
                try:
                    v = float(cell)
                except ValueError:
                    raise InvalidInput(f'{path}: line {lineno}, column {c}: "{cell}" is not a number') from None
                if not math.isfinite(v):
                    raise InvalidInput(f'{path}: line {lineno}, column {c}: "{cell}" is not finite (NaN/inf)')
                vals.append(v)
            out.append(vals)
    if not out:
        raise InvalidInput(f'input file "{path}" has a header but no data rows')
    return np.array(out, dtype=float)
