"""File input/output shared by the CLI and the experiments.

Outputs are written atomically (a temporary file in the same folder, renamed on success), so a failed
run never leaves a half-written file. Inputs are validated with messages naming the bad value.
"""

from __future__ import annotations

import contextlib
import csv
import io
import math
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from poppy_ctrl import interrupt
from poppy_ctrl.exceptions import InvalidInput, OutputError

MAX_INPUT_BYTES = 200_000_000  # largest input file read [bytes]


def _kind(st: os.stat_result) -> str:
    if stat.S_ISDIR(st.st_mode):
        return "a directory"
    if stat.S_ISFIFO(st.st_mode):
        return "a pipe (FIFO)"
    if stat.S_ISSOCK(st.st_mode):
        return "a socket"
    if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode):
        return "a device"
    return "not a regular file"


def check_input_path(path: str | Path, label: str = "input file", error: type[Exception] = InvalidInput) -> Path:
    """``path`` as a Path if it is an existing regular file, else ``error`` saying what it is instead."""
    if not isinstance(path, str | os.PathLike):
        raise error(f"{label} must be a file path (str or pathlib.Path); got {type(path).__name__} {path!r}")
    if str(path) == "":
        raise error(f'{label} "" is not a file name; give a file path')
    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise error(f'{label} "{path}" does not exist') from None
    except OSError as e:
        raise error(f'{label} "{path}" cannot be opened: {e.strerror}') from None
    if not stat.S_ISREG(st.st_mode):
        raise error(f'{label} "{path}" is {_kind(st)}; give a file')
    if st.st_size > MAX_INPUT_BYTES:
        raise error(f'{label} "{path}" has {st.st_size} bytes; at most {MAX_INPUT_BYTES} are read')
    return path


def read_text(path: str | Path, label: str = "input file", error: type[Exception] = InvalidInput) -> str:
    """The UTF-8 text of a regular file, or ``error`` naming the file and what is wrong (never a traceback)."""
    path = check_input_path(path, label, error)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise error(f'{label} "{path}" cannot be read: {e.strerror}') from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise error(
            f'{label} "{path}" is not UTF-8 text: byte 0x{data[e.start]:02x} on line {line}; save it as UTF-8'
        ) from None


def check_output_path(path: str | Path, label: str = "output path") -> Path:
    """``path`` as a Path if a file can be written there, else :class:`InvalidInput` naming it and why.

    Refused: a directory, a device, a pipe or anything but a regular file at ``path``, a missing or
    non-directory parent, a folder where no file can be created (read-only, ``/proc``), a read-only file.
    The CLI calls this before any work, so a bad ``--out`` fails at once; :func:`atomic_write` calls it too.
    """
    if str(path) in ("", "-"):
        raise InvalidInput(f'{label} "{path}" is not a file name; give a file path')
    path = Path(path)
    try:
        st = path.stat()
    except (FileNotFoundError, NotADirectoryError):  # the folder checks below say which
        st = None
    except OSError as e:
        raise InvalidInput(f'{label} "{path}" cannot be used: {e.strerror}') from None
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise InvalidInput(f'{label} "{path}" is {_kind(st)}; give a file name')
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise InvalidInput(f'{label} "{path}": folder "{parent}" does not exist')
    if not parent.is_dir():
        raise InvalidInput(f'{label} "{path}": "{parent}" is not a folder')
    if st is not None and not os.access(path, os.W_OK):
        raise InvalidInput(f'{label} "{path}" is read-only')
    try:  # the only sure test: create (and remove) a file there, as atomic_write will
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
    except OSError as e:
        raise InvalidInput(f'{label} "{path}": no file can be written in folder "{parent}" ({e.strerror})') from None
    os.close(fd)
    os.unlink(probe)
    return path


def check_output_dir(path: str | Path, label: str = "output folder") -> Path:
    """``path`` as a Path if it is a folder files can be written into, or can be made as one (its parents
    too), else :class:`InvalidInput` naming it and why (an empty name, a file, ``/proc``, read-only)."""
    if str(path) == "":
        raise InvalidInput(f'{label} "" is not a folder name; give a folder path')
    path = Path(path)
    existing = path
    while not existing.exists():  # the nearest existing ancestor decides whether it can be made
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        what = "is" if existing == path else f'is inside "{existing}", which is'
        raise InvalidInput(f'{label} "{path}" {what} not a folder; give a folder path')
    try:
        fd, probe = tempfile.mkstemp(prefix=".probe.", dir=existing)
    except OSError as e:
        raise InvalidInput(f'{label} "{path}": no file can be written in "{existing}" ({e.strerror})') from None
    os.close(fd)
    os.unlink(probe)
    return path


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_outputs(outputs: dict[str, str | Path | None], inputs: dict[str, str | Path | None] | None = None) -> None:
    """Check every output before any work: each writable (:func:`check_output_path`), none of them one of the
    ``inputs`` or another output. Keys are the option names the messages use (``"--out"``); ``None`` values skip."""
    for k, v in outputs.items():
        if v is not None and str(v) in ("", "-"):  # before Path("") becomes "."
            check_output_path(v, k)
    outs = [(k, Path(v)) for k, v in outputs.items() if v is not None]
    ins = [(k, Path(v)) for k, v in (inputs or {}).items() if v is not None]
    for i, (label, path) in enumerate(outs):
        for other, opath in outs[:i]:
            if _same(path, opath):
                raise InvalidInput(f'{label} "{path}" is also the {other} file; give each output its own file')
        for other, ipath in ins:
            if _same(path, ipath):
                raise InvalidInput(f'{label} "{path}" is the {other} file, an input; give another output file')
        check_output_path(path, label)


def _target_of(filename: object, targets: Sequence[Path | None], staged: Sequence[Path | None]) -> Path | None:
    """The output whose staged (or temporary) file is ``filename``, if any."""
    if filename is None:
        return None
    name = Path(str(filename)).name
    for target, tmp in zip(targets, staged):
        if target is None:
            continue
        if name == target.name or name.startswith(f".{target.name}.") or (tmp is not None and tmp.name in name):
            return target
    return None


def _backup(path: Path) -> Path | None:
    """A second name (a hard link, else a copy) for the existing file ``path``, kept until the commit is done."""
    if not path.exists():
        return None
    fd, bak = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".bak", dir=path.parent)
    os.close(fd)
    os.unlink(bak)
    try:
        os.link(path, bak)
    except OSError:  # a file system without hard links
        shutil.copy2(path, bak)
    return Path(bak)


def _commit(targets: Sequence[Path | None], staged: Sequence[Path | None]) -> None:
    """Rename every staged file onto its target; if any rename fails, put every target back as it was."""
    pairs = [(p, tmp) for p, tmp in zip(targets, staged) if p is not None and tmp is not None]
    backups: list[tuple[Path, Path | None]] = []
    done: list[tuple[Path, Path | None]] = []
    try:
        for p, _ in pairs:
            backups.append((p, _backup(p)))
        for (p, tmp), (_, bak) in zip(pairs, backups):
            os.replace(tmp, p)
            done.append((p, bak))
    except BaseException:
        for p, bak in reversed(done):  # undo: the old file back, or no file where there was none
            with contextlib.suppress(OSError):
                if bak is None:
                    os.unlink(p)
                else:
                    os.replace(bak, p)
        raise
    finally:
        for _, bak in backups:
            if bak is not None:
                with contextlib.suppress(OSError):
                    os.unlink(bak)


@contextlib.contextmanager
def staged_outputs(paths: Sequence[str | Path | None]) -> Iterator[list[Path | None]]:
    """Temporary paths next to each of ``paths`` (``None`` stays ``None``); all are renamed onto ``paths``
    when the block succeeds and all deleted when it fails, so a command never leaves one output of several.

    All or nothing: a failure (or Ctrl-C) while an output is written, or while the staged files are renamed
    onto their paths, leaves every path as it was before (an existing file keeps its old content). An
    :class:`OSError` on the way becomes :class:`~poppy_ctrl.exceptions.OutputError` naming the output.
    """
    targets = [None if p is None else check_output_path(p) for p in paths]
    staged: list[Path | None] = []
    try:
        try:
            for p in targets:
                if p is None:
                    staged.append(None)
                    continue
                fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".stage", dir=p.parent)
                os.close(fd)
                interrupt.track(tmp)  # removed by a prompt exit on Ctrl-C too
                os.chmod(tmp, 0o666 & ~_umask())  # the permissions open() would give
                staged.append(Path(tmp))
            yield staged
            _commit(targets, staged)
        except (OSError, OutputError) as e:
            names = (e.path,) if isinstance(e, OutputError) else (e.filename, e.filename2)
            target = next((t for t in (_target_of(n, targets, staged) for n in names) if t is not None), None)
            reason = e.reason if isinstance(e, OutputError) else (e.strerror or str(e))
            what = f'output "{target}"' if target is not None else "the outputs"
            raise OutputError(
                f"{what} could not be written ({reason}); no output was written or changed", target
            ) from None
    finally:
        for tmp in staged:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                interrupt.untrack(tmp)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "w", newline: str | None = "") -> Iterator:
    """Open a temporary file next to ``path``; on success rename it to ``path``, on error delete it."""
    path = check_output_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    interrupt.track(tmp)  # removed by a prompt exit on Ctrl-C too
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the permissions open() would
    try:
        kwargs = {"newline": newline} if "b" not in mode else {}
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        reason = e.strerror or str(e)
        raise OutputError(
            f'output "{path}" could not be written ({reason}); it was left as it was', path, reason
        ) from None
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    finally:
        interrupt.untrack(tmp)


# --------------------------------------------------------------------------------------- trajectory metadata
# In a trajectory CSV the project writes (walk, simulate, swing, ik) the header is followed by one comment line
# naming what the file is, the model it was made for, its joint units and its number of data rows, e.g.
#     t,phase,base_x,...
#     # poppy_ctrl: kind=walk model=real units=rad rows=251
#     0.0,double,...
# After the header (not before it), numpy reads the file with the same calls as a file without it:
# np.loadtxt(f, delimiter=",", skiprows=1) and np.genfromtxt(f, delimiter=",", names=True) skip comment lines
# (comments="#" is their default), pandas.read_csv(f, comment="#") too; csv.DictReader needs the line filtered
# out (``csv.DictReader(r for r in f if not r.startswith("#"))``). The project's readers use it (no --model
# needed, a conflicting one refused) and refuse a file with fewer or more data rows than it says (a file cut at
# a line boundary). Files without the line (older ones) read as before.
META_PREFIX = "# poppy_ctrl:"
META_KEYS = ("kind", "model", "units", "rows")


def meta_line(**meta: object) -> str:
    """The metadata comment line (without newline) for ``meta`` (keys of ``META_KEYS``; ``None`` values left out)."""
    bad = [k for k in meta if k not in META_KEYS]
    if bad:
        raise InvalidInput(f"metadata key(s) {bad} are not among {list(META_KEYS)}")
    parts = []
    for k, v in meta.items():
        if v is None:
            continue
        text = str(v)
        if not text or any(c.isspace() or c in "=#" for c in text):
            raise InvalidInput(f"metadata {k}={text!r}: values are single words")
        parts.append(f"{k}={text}")
    return f"{META_PREFIX} {' '.join(parts)}"


def split_meta(text: str, path: object = "<file>") -> tuple[dict[str, str], str]:
    """The metadata of a CSV's ``# poppy_ctrl:`` line (the second line, after the header; {} without one) and
    the text without that line."""
    first_end = text.find("\n")
    if first_end < 0 or not text.startswith(META_PREFIX, first_end + 1):
        return {}, text
    second = text[first_end + 1 :]
    end = second.find("\n")
    line, rest = (second, "") if end < 0 else (second[:end], second[end + 1 :])
    meta: dict[str, str] = {}
    for part in line[len(META_PREFIX) :].split():
        key, sep, value = part.partition("=")
        if not sep or key not in META_KEYS or not value:
            raise InvalidInput(
                f'{path}: line 2: "{part}" is not a metadata entry key=value with a key of {list(META_KEYS)}'
            )
        meta[key] = value
    if "rows" in meta and not (meta["rows"].isdigit() and int(meta["rows"]) > 0):
        raise InvalidInput(f"{path}: line 2: rows={meta['rows']} is not a positive row count")
    return meta, text[: first_end + 1] + rest


def file_meta(path: str | Path, label: str = "input file") -> dict[str, str]:
    """The metadata of a trajectory CSV's ``# poppy_ctrl:`` line ({} for a file without one)."""
    return split_meta(read_text(path, label), path)[0]


def check_row_count(meta: dict[str, str], n: int, path: object, what: str = "file") -> None:
    """:class:`InvalidInput` unless ``n`` data rows is what the metadata line says (a truncated or padded file)."""
    if "rows" in meta and int(meta["rows"]) != n:
        cut = "truncated" if n < int(meta["rows"]) else "longer than written"
        raise InvalidInput(f'{what} "{path}" has {n} data rows; its line 2 says {meta["rows"]}: the file is {cut}')


def resolve_meta(meta: dict[str, str], key: str, given: str | None, default: str, path: object, option: str) -> str:
    """The value of ``key`` for a file: the file's own (a conflicting ``given`` is refused naming it), else
    ``given``, else ``default``. ``option`` names the CLI option / argument in the message (``"--model"``)."""
    own = meta.get(key)
    if own is not None and given is not None and given != own:
        raise InvalidInput(
            f'{option} {given}: "{path}" was made for {key} {own} (another {key}, named in the file); '
            f"leave {option} out or give {own}"
        )
    return own if own is not None else (given if given is not None else default)


def write_csv(
    path: str | Path, header: Sequence[str], rows: Sequence[Sequence[object]], meta: dict[str, object] | None = None
) -> None:
    """Write a CSV atomically. Floats are written with full precision (``repr``). With ``meta`` (kind, model,
    units) the header is followed by the metadata comment line (see ``META_PREFIX``), its row count included."""
    second = None if meta is None else meta_line(**meta, rows=len(rows))
    with atomic_write(path) as f:
        w = csv.writer(f)
        w.writerow(header)
        if second is not None:
            f.write(second + "\r\n")  # csv.writer's line terminator
        for row in rows:
            w.writerow([repr(float(v)) if isinstance(v, float | np.floating) else v for v in row])


def read_csv_columns(path: str | Path, columns: Sequence[str]) -> np.ndarray:
    """Read the named numeric ``columns`` of a CSV with a header, shape (rows, len(columns)).

    Raises :class:`InvalidInput` for a missing file, a header without the columns, a non-numeric,
    NaN or infinite cell (naming the row and column), or a file with no data rows.
    """
    path = Path(path)
    text = read_text(path)
    if "\x00" in text:
        raise InvalidInput(f'input file "{path}" contains NUL bytes: it is not a CSV text file')
    meta, body = split_meta(text, path)
    skip = int(len(body) < len(text))  # lines are numbered in the file, its metadata line included
    with io.StringIO(body, newline="") as f:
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
        for lineno, row in enumerate(reader, start=2 + skip):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise InvalidInput(f"{path}: line {lineno}: {len(row)} cells, expected {len(header)} (the header's)")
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
    check_row_count(meta, len(out), path, "input file")
    return np.array(out, dtype=float)
