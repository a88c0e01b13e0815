"""The results table of a sweep: one row per point, streamed to CSV as points arrive, snapshotted to Parquet.

``OUT.parquet`` (pyarrow) and ``OUT.csv`` beside it hold the same table. While a sweep runs, each finished
point is appended to the CSV at once (a line, flushed): the CSV is the journal, and a crash loses at most the
points in flight (a half-written last line is dropped on resume). The Parquet file, which cannot be appended
to, is rewritten atomically (a temporary file renamed) at most every ``SNAPSHOT_EVERY`` seconds, never more
than a tenth of the time, and when the sweep ends or is interrupted; both files are then sorted by point.
``OUT.meta.json`` names the sweep file and its digest, so that ``--resume`` refuses another sweep's output.

Columns (SI units in the names): ``point, seed``, the parameters by name (``walk.length`` ...), ``status``
(ok | infeasible | error), ``reason``, ``generated`` (the walk passed every check), ``failed_checks``
(``;``-separated), ``duration_s, distance_m, plan_speed_m_s, min_zmp_margin_m, peak_torque_ratio,
peak_torque_joint``, ``rms_torque_ratio_<joint>`` per joint (to stall torque, from the independent checker),
``fell, fall_time_s, fall_cause`` (the unpushed replay), ``steady_speed_m_s`` (simulated, see
:func:`poppy_ctrl.sweep.task.steady_speed`), ``push_<direction>_n`` per direction and ``min_push_n`` (the
push survived [N]), ``sims, generation_s, simulation_s`` (wall times inside the task) and ``cpu_s`` (the
worker process's CPU time for the whole point: its cost on a core of its own).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import time
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, OutputError
from poppy_ctrl.model.params import TORSO_JOINT, leg_joint_names

SNAPSHOT_EVERY = 5.0  # [s] at most this often the Parquet file is rewritten while the sweep runs
TIMING_COLUMNS = ("generation_s", "simulation_s", "cpu_s")  # differ between runs of the same sweep


def joints() -> tuple[str, ...]:
    """The joints of the per-joint columns (the torso joint and both legs, the checker's names)."""
    return (TORSO_JOINT, *leg_joint_names("left"), *leg_joint_names("right"))


def columns(parameters, directions) -> dict[str, str]:
    """Column name -> type (``int``, ``float``, ``bool``, ``str``), in table order."""
    cols = {"point": "int", "seed": "int"}
    cols.update({p: "float" for p in parameters})
    cols.update(status="str", reason="str", generated="bool", failed_checks="str")
    for c in ("duration_s", "distance_m", "plan_speed_m_s", "min_zmp_margin_m", "peak_torque_ratio"):
        cols[c] = "float"
    cols["peak_torque_joint"] = "str"
    cols.update({f"rms_torque_ratio_{j}": "float" for j in joints()})
    cols.update(fell="bool", fall_time_s="float", fall_cause="str", steady_speed_m_s="float")
    cols.update({f"push_{d}_n": "float" for d in directions})
    if directions:
        cols["min_push_n"] = "float"
    cols.update(sims="int", generation_s="float", simulation_s="float", cpu_s="float")
    return cols


def _arrow_schema(cols: dict[str, str]):
    import pyarrow as pa

    types = {"int": pa.int64(), "float": pa.float64(), "bool": pa.bool_(), "str": pa.string()}
    return pa.schema([(c, types[t]) for c, t in cols.items()])


def _cell(value, kind: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if kind == "bool":
        return "true" if value else "false"
    if kind == "float":
        return repr(float(value))
    return str(value)


def _parse(text: str, kind: str):
    if text == "":
        return "" if kind == "str" else None
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind == "bool":
        if text not in ("true", "false"):
            raise ValueError(f"not a boolean: {text!r}")
        return text == "true"
    return text


def csv_path(out: Path) -> Path:
    return out.with_suffix(".csv")


def meta_path(out: Path) -> Path:
    return out.with_suffix(".meta.json")


def read_rows(out: str | Path, cols: dict[str, str]) -> list[dict]:
    """The rows already in the output ``out`` (its CSV journal; the Parquet file without one), checked
    against ``cols``; a half-written last line (a crash) is dropped."""
    out = Path(out)
    path = csv_path(out)
    if not path.exists():
        if not out.exists():
            return []
        import pyarrow.parquet as pq

        table = pq.read_table(out)
        if table.column_names != list(cols):
            raise InvalidInput(f"{out}: its columns are not this sweep's; was it made by another sweep?")
        return table.to_pylist()
    text = path.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # the line being written when the process died
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        return []
    if header != list(cols):
        raise InvalidInput(f"{path}: its columns are not this sweep's; was it made by another sweep?")
    rows = []
    for n, line in enumerate(reader, start=2):
        if len(line) != len(header):
            raise InvalidInput(f"{path}: line {n} has {len(line)} fields, not {len(header)}")
        try:
            rows.append({c: _parse(v, cols[c]) for c, v in zip(header, line)})
        except ValueError as e:
            raise InvalidInput(f"{path}: line {n}: {e}") from None
    return rows


class ResultsWriter:
    """Appends rows to ``OUT.csv`` as they come and keeps ``OUT.parquet`` a recent, valid snapshot."""

    def __init__(self, out: str | Path, cols: dict[str, str], rows: list[dict], meta: dict):
        self.out = Path(out)
        self.cols = cols
        self.rows = list(rows)
        self._schema = _arrow_schema(cols)
        self._last_snapshot = time.monotonic()
        self._snapshot_cost = 0.0
        path = csv_path(self.out)
        try:
            self._write_sorted_csv()  # the rows kept (a torn last line dropped), header first
            with open(meta_path(self.out), "w", encoding="utf-8") as f:
                json.dump(meta, f, indent=1)
                f.write("\n")
            self._f = open(path, "a", encoding="utf-8", newline="")  # closed by close()
        except OSError as e:
            raise OutputError(f"cannot write {path}: {e}") from None
        self._csv = csv.writer(self._f, lineterminator="\n")
        # A valid Parquet file from the start, and pyarrow's writer imported now: a Ctrl-C that lands inside an
        # import ends the CLI at once (poppy_ctrl.interrupt), so no import may wait for the first snapshot.
        self.snapshot()

    def append(self, row: dict) -> None:
        """Write one point's row now (the CSV line is flushed); snapshot the Parquet file when it is due."""
        self.rows.append(row)
        self._csv.writerow([_cell(row.get(c), t) for c, t in self.cols.items()])
        self._f.flush()
        now = time.monotonic()
        if now - self._last_snapshot >= max(SNAPSHOT_EVERY, 10 * self._snapshot_cost):
            self.snapshot()

    def _sorted(self) -> list[dict]:
        return sorted(self.rows, key=lambda r: r["point"])

    def snapshot(self) -> None:
        """Rewrite the Parquet file from every row so far (atomically)."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        t0 = time.monotonic()
        rows = [{c: (None if (r.get(c) == "" and t != "str") else r.get(c)) for c, t in self.cols.items()}
                for r in self._sorted()]  # fmt: skip
        table = pa.Table.from_pylist(rows, schema=self._schema)
        tmp = self.out.with_name(f".{self.out.name}.tmp{os.getpid()}")
        try:
            pq.write_table(table, tmp)
            os.replace(tmp, self.out)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        self._last_snapshot = time.monotonic()
        self._snapshot_cost = self._last_snapshot - t0

    def _write_sorted_csv(self) -> None:
        path = csv_path(self.out)
        tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
        try:
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                w = csv.writer(f, lineterminator="\n")
                w.writerow(list(self.cols))
                for r in self._sorted():
                    w.writerow([_cell(r.get(c), t) for c, t in self.cols.items()])
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()

    def close(self) -> None:
        """Both files sorted by point and complete up to the last row received."""
        self._f.close()
        self._write_sorted_csv()
        self.snapshot()


def read_table(out: str | Path):
    """The Parquet table of a sweep's output (a ``pyarrow.Table``)."""
    import pyarrow.parquet as pq

    return pq.read_table(out)
