"""`poppy-ctrl sweep` on real Dask processes: a 20-point sweep on a `dask scheduler` and two `dask worker`
processes over TCP on 127.0.0.1 (ephemeral ports), one worker SIGKILLed mid-sweep; the same sweep on a
`--workers 1` LocalCluster; and a run interrupted by SIGINT half-way then `--resume`d. Every output must hold
every point exactly once and equal the `--workers 1` table.

No test waits for a duration: faults are injected when the output has a given number of rows, and the worker
killed is one the scheduler reports as processing a task at that moment.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

import pyarrow.parquet as pq
from sweep_fixtures import WALK

from poppy_ctrl.sweep.results import TIMING_COLUMNS, csv_path

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
POPPY = [str(BIN / "poppy-ctrl")]
N_POINTS = 20
KILL_AT_ROWS = 4  # SIGKILL a busy worker once the output has this many rows
INTERRUPT_AT_ROWS = 6  # SIGINT the sweep once the output has this many rows
RUN_TIMEOUT = 600.0  # [s] a whole sweep, on a loaded 2-core machine
START_TIMEOUT = 120.0  # [s] scheduler and workers up
EXIT_TIMEOUT = 60.0  # [s] from SIGINT to exit
# The same point computed in another process, after other points: the walk generation and the replay are not
# bit-for-bit independent of what the process ran before (seen: 2e-8 relative on a steady speed); every
# categorical column (status, fell, failed checks, push margins' ladder rungs) must be equal.
FLOAT_RTOL = 1e-6
FLOAT_ATOL = 1e-9


SWEEP = """
kind = "sweep"
schema = 1
name = "cluster_test"
base = "walk.toml"
[[parameter]]
name = "walk.length"
values = [0.0, 0.01, 0.02, 0.03, 0.04]
[[parameter]]
name = "timing.single"
values = [0.4, 0.5]
[[parameter]]
name = "simulate.p_gain"
values = [64, 128]
[simulate]
loop = "closed"
hold = 0.2
[pushes]
directions = ["outward"]
force = 5.0
[summary]
x = "walk.length"
y = "timing.single"
panel = "simulate.p_gain"
"""


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sweep")
    (d / "walk.toml").write_text(textwrap.dedent(WALK))
    (d / "sweep.toml").write_text(textwrap.dedent(SWEEP))
    return d


def rows_in(out: Path) -> int:
    path = csv_path(out)
    if not path.exists():
        return 0
    return max(0, path.read_text().count("\n") - 1)


def wait_rows(out: Path, n: int, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + RUN_TIMEOUT
    while rows_in(out) < n:
        assert proc.poll() is None, f"the sweep ended early: {proc.returncode} {proc.stderr.read()}"
        assert time.monotonic() < deadline, "the sweep made no progress"
        time.sleep(0.05)


def sweep_cmd(d: Path, out: Path, *extra) -> list[str]:
    return [*POPPY, "sweep", str(d / "sweep.toml"), "--out", str(out), "--no-progress", *extra]


def table(out: Path) -> list[dict]:
    return pq.read_table(out).to_pylist()


def assert_same_table(a: list[dict], b: list[dict]) -> None:
    assert [r["point"] for r in a] == [r["point"] for r in b]
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if k in TIMING_COLUMNS:
                continue
            va, vb = ra[k], rb[k]
            if isinstance(va, float) and isinstance(vb, float):
                assert math.isclose(va, vb, rel_tol=FLOAT_RTOL, abs_tol=FLOAT_ATOL), (ra["point"], k, va, vb)
            else:
                assert va == vb, (ra["point"], k, va, vb)


def assert_every_point_once(rows: list[dict]) -> None:
    assert sorted(r["point"] for r in rows) == list(range(N_POINTS))
    assert len({(r["walk.length"], r["timing.single"], r["simulate.p_gain"]) for r in rows}) == N_POINTS


@pytest.fixture(scope="module")
def reference(sweep_dir) -> list[dict]:
    """The sweep on a --workers 1 LocalCluster."""
    out = sweep_dir / "ref.parquet"
    r = subprocess.run(sweep_cmd(sweep_dir, out, "--workers", "1"), cwd=ROOT, capture_output=True, text=True,
                       timeout=RUN_TIMEOUT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    rows = table(out)
    assert_every_point_once(rows)
    assert sum(r["status"] == "ok" for r in rows) >= N_POINTS // 2  # the sweep simulates, not only refuses
    assert (sweep_dir / "ref.md").exists() and (sweep_dir / "ref_map.png").exists()
    csv_rows = rows_in(out)
    assert csv_rows == N_POINTS
    return rows


def test_worker_killed_mid_sweep_loses_and_duplicates_nothing(sweep_dir, reference, tmp_path):
    from dask.distributed import Client

    procs = []
    sched_file = tmp_path / "scheduler.json"
    try:
        procs.append(subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))  # fmt: skip
        deadline = time.monotonic() + START_TIMEOUT
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.monotonic() < deadline and procs[0].poll() is None, "no scheduler"
            time.sleep(0.05)
        time.sleep(0.1)  # the file is written whole before it is read
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [
            subprocess.Popen(
                [
                    str(BIN / "dask"),
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--no-nanny",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--name",
                    f"w{i}",
                ],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            for i in range(2)
        ]
        procs += workers
        with Client(address, timeout=START_TIMEOUT) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT)
            worker_pid = client.run(os.getpid)  # address -> pid
            assert sorted(worker_pid.values()) == sorted(w.pid for w in workers)
            out = tmp_path / "cluster.parquet"
            sweep = subprocess.Popen(sweep_cmd(sweep_dir, out, "--scheduler", address), cwd=ROOT,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
            procs.append(sweep)
            wait_rows(out, KILL_AT_ROWS, sweep)
            pids = {w.pid: w for w in workers}
            victim = None
            while victim is None:  # a worker that has a task at this moment
                busy = [a for a, keys in client.processing().items() if keys]
                victim = next((worker_pid[a] for a in busy if worker_pid.get(a) in pids), None)
                assert sweep.poll() is None, "the sweep ended before a worker could be killed"
            os.kill(victim, signal.SIGKILL)
            pids[victim].wait(timeout=EXIT_TIMEOUT)
            _, err = sweep.communicate(timeout=RUN_TIMEOUT)
            assert sweep.returncode == 0, err
        rows = table(out)
        assert_every_point_once(rows)
        assert rows_in(out) == N_POINTS
        assert_same_table(rows, reference)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=EXIT_TIMEOUT)


def test_sigint_half_way_then_resume_gives_the_same_table(sweep_dir, reference, tmp_path):
    out = tmp_path / "resumed.parquet"
    proc = subprocess.Popen(sweep_cmd(sweep_dir, out, "--workers", "1"), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)  # fmt: skip
    try:
        wait_rows(out, INTERRUPT_AT_ROWS, proc)
        os.killpg(proc.pid, signal.SIGINT)  # as Ctrl-C in a terminal: the whole process group
        _, err = proc.communicate(timeout=EXIT_TIMEOUT)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "poppy-ctrl: interrupted" in err.splitlines()  # (the local workers, interrupted too, may log after)
    partial = table(out)  # a valid Parquet file, sorted, the same rows as the CSV
    assert INTERRUPT_AT_ROWS <= len(partial) < N_POINTS
    assert [r["point"] for r in partial] == sorted(r["point"] for r in partial)
    assert rows_in(out) == len(partial)
    assert_same_table(partial, [r for r in reference if r["point"] in {p["point"] for p in partial}])
    r = subprocess.run(sweep_cmd(sweep_dir, out, "--workers", "1", "--resume"), cwd=ROOT, capture_output=True,
                       text=True, timeout=RUN_TIMEOUT)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert f"({len(partial)} already in" in r.stdout
    rows = table(out)
    assert_every_point_once(rows)
    assert_same_table(rows, reference)
