"""Run a sweep on Dask: a :class:`~distributed.LocalCluster` by default, or an existing scheduler.

Each point is one task (:func:`poppy_ctrl.sweep.task.run_point`, pure, with its seed), submitted with
``retries`` and a key naming the sweep and the point. At most ``IN_FLIGHT_PER_WORKER`` tasks per worker are
submitted at a time and points are enumerated lazily, so the driver's memory does not grow with the sweep
(10^9 points are a stream, not a list). Results are written as they complete
(:class:`~poppy_ctrl.sweep.results.ResultsWriter`), each point once: a worker that dies mid-task has its task
rerun on another worker by the scheduler (up to its ``distributed.scheduler.allowed-failures``; past that
the point is a row with ``status = "error"``), and a result is written only for a point not written yet.

Ctrl-C (KeyboardInterrupt) stops submitting, cancels what is in flight, closes the output (both files valid,
sorted, resumable) and re-raises; the CLI exits 130.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError
from poppy_ctrl.scenarios.sweep import Sweep
from poppy_ctrl.sweep.results import ResultsWriter, columns, csv_path, meta_path, read_rows
from poppy_ctrl.sweep.task import PointTask, run_point

IN_FLIGHT_PER_WORKER = 2  # tasks submitted ahead per worker thread (one running, one queued)
RETRIES = 1  # a task that raises is tried once more (a point's own errors are rows, not raises)
CONNECT_TIMEOUT = 30.0  # [s] to reach an existing scheduler
CLOSE_TIMEOUT = 10.0  # [s] to close the client and a local cluster


class SchedulerUnavailable(PoppyCtrlError):
    """The Dask scheduler given with --scheduler cannot be reached."""


@dataclass
class SweepOutcome:
    """What a run did: ``total`` points, ``skipped`` (already in the output), ``done`` (this run), and
    ``infeasible``, ``errors``, ``fell`` among the rows written in this run; ``sims`` simulations; wall time
    [s] of the whole run, and from its start to the first and to the last row (``first_s``, ``last_s``: the
    cluster's start-up and the first tasks' one-time costs are before the first)."""

    total: int
    skipped: int
    done: int
    infeasible: int
    errors: int
    fell: int
    wall_s: float
    workers: int
    sims: int = 0
    first_s: float | None = None
    last_s: float | None = None


def require_cluster_extra() -> None:
    """:class:`InvalidInput` naming the `cluster` extra if Dask or pyarrow is missing."""
    try:
        import dask.distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as e:
        raise InvalidInput(f"poppy-ctrl sweep needs the `cluster` extra (pip install -e '.[cluster]'): {e}") from None


def sweep_columns(sweep: Sweep) -> dict[str, str]:
    return columns(sweep.names, sweep.pushes["directions"] if sweep.pushes else ())


def point_key(values: dict, names) -> tuple:
    """A point's identity in the output: its parameter values, in the sweep's order."""
    return tuple(float(values[n]) for n in names)


def check_output(sweep: Sweep, out: str | Path, resume: bool) -> list[dict]:
    """Before any work: the rows already in ``out`` (with ``resume``), or an error if it exists without."""
    out = Path(out)
    if out.suffix != ".parquet":
        raise InvalidInput(f'--out "{out}" must end in .parquet (the CSV is written beside it)')
    existing = [p for p in (out, csv_path(out), meta_path(out)) if p.exists()]
    if not resume:
        if existing:
            raise InvalidInput(f'"{existing[0]}" exists: give --resume to continue that sweep, or another --out')
        if not out.parent.is_dir():
            raise InvalidInput(f'--out "{out}": the folder "{out.parent}" does not exist')
        return []
    if not existing:
        return []
    import json

    mp = meta_path(out)
    if mp.exists():
        try:
            meta = json.loads(mp.read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            raise InvalidInput(f"{mp}: unreadable ({e})") from None
        if meta.get("digest") != sweep.digest:
            raise InvalidInput(
                f"{out} was made by another sweep (or the sweep file or its base walk changed since): digest "
                f"{meta.get('digest')} != {sweep.digest}; give another --out"
            )
    rows = read_rows(out, sweep_columns(sweep))
    for r in rows:
        i = r["point"]
        if not (0 <= i < sweep.size) or point_key(sweep.point(i), sweep.names) != point_key(r, sweep.names):
            raise InvalidInput(f"{out}: row of point {i} does not match point {i} of {sweep.source}")
    return rows


def _tasks(sweep: Sweep, done: set):
    for i, values in sweep.points():
        if point_key(values, sweep.names) in done:
            continue
        yield PointTask(i, sweep.point_seed(i), values, sweep.base, sweep.base_path, sweep.simulate, sweep.pushes,
                        sweep.command)  # fmt: skip


def _error_row(task: PointTask, e: BaseException) -> dict:
    return {"point": task.index, "seed": task.seed, **task.values, "status": "error",
            "reason": f"{type(e).__name__}: {e}"}  # fmt: skip


def run_sweep(
    sweep: Sweep,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
) -> SweepOutcome:
    """Run every point of ``sweep`` not yet in ``out`` (module docstring); ``scheduler`` = an existing Dask
    scheduler's address, else a LocalCluster of ``workers`` processes (default: the machine's cores)."""
    from dask.distributed import Client, LocalCluster, as_completed

    out = Path(out)
    rows = check_output(sweep, out, resume)
    cols = sweep_columns(sweep)
    done = {point_key(r, sweep.names) for r in rows}
    t_start = time.perf_counter()
    cluster = None
    if scheduler is None:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None)  # fmt: skip
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as e:
            raise SchedulerUnavailable(f"--scheduler {scheduler}: cannot connect ({e})") from None
    meta = {"sweep": sweep.source, "name": sweep.name, "digest": sweep.digest, "points": sweep.size}
    writer = ResultsWriter(out, cols, rows, meta)
    outcome = SweepOutcome(sweep.size, len(rows), 0, 0, 0, 0, 0.0, 0)
    bar = _progress(sweep.size, len(rows), progress)
    pending: dict = {}
    try:
        n_threads = max(1, sum(client.nthreads().values()))
        outcome.workers = len(client.nthreads())
        tasks = _tasks(sweep, done)
        ahead = IN_FLIGHT_PER_WORKER * n_threads

        def submit() -> bool:
            task = next(tasks, None)
            if task is None:
                return False
            key = f"poppy-sweep-{sweep.digest}-{task.index}"
            fut = client.submit(run_point, task, key=key, retries=RETRIES, pure=False)
            pending[fut.key] = (fut, task)
            ac.add(fut)
            return True

        ac = as_completed()
        for _ in range(ahead):
            if not submit():
                break
        for fut in ac:
            _, task = pending.pop(fut.key)
            try:
                row = fut.result()
            except Exception as e:  # the task could not be run (e.g. it killed too many workers)
                row = _error_row(task, e)
            key = point_key(row, sweep.names)
            if key not in done:
                done.add(key)
                writer.append(row)
                outcome.done += 1
                outcome.infeasible += row["status"] == "infeasible"
                outcome.errors += row["status"] == "error"
                outcome.fell += bool(row.get("fell"))
                outcome.sims += row.get("sims") or 0
                outcome.last_s = time.perf_counter() - t_start
                if outcome.first_s is None:
                    outcome.first_s = outcome.last_s
                _tick(bar, outcome)
            submit()
    finally:
        try:
            writer.close()
        finally:
            if bar is not None:
                bar.close()
            _shutdown(client, cluster, [f for f, _ in pending.values()])
    outcome.wall_s = time.perf_counter() - t_start
    return outcome


def _shutdown(client, cluster, futures) -> None:
    try:
        if futures:
            client.cancel(futures)
        client.close(timeout=CLOSE_TIMEOUT)
    except Exception:  # closing after an interruption must not hide it
        pass
    if cluster is not None:
        try:
            cluster.close(timeout=CLOSE_TIMEOUT)
        except Exception:
            pass


def _progress(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="pt", file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


def _tick(bar, o: SweepOutcome) -> None:
    if bar is None:
        return
    bar.set_postfix_str(f"infeasible {o.infeasible}, errors {o.errors}, fell {o.fell}", refresh=False)
    bar.update(1)
