"""Throughput of IK over many targets: a batch solve against a serial solver, and the batch's memory.

Used by ``experiments/ik_benchmark.py``. Rates are given both per wall second and per CPU second of this
process (``time.process_time``): each solver runs on one thread, so on a shared, loaded machine the CPU rate
is what one core delivers, while the wall rate also counts the time the process waited for a core.
"""

from __future__ import annotations

import os
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.ik.base import LIMIT_TOL, IKSolver
from poppy_ctrl.kinematics.robot import Chain


@dataclass(frozen=True)
class Throughput:
    """One solver's rate over ``n`` targets: success [fraction] at ``tol`` by Pinocchio's FK, violations."""

    name: str
    n: int
    wall_s: float
    cpu_s: float
    success: float
    violations: int
    load: float = float("nan")  # 1-minute load average right after the timed call

    @property
    def per_wall_s(self) -> float:
        return self.n / self.wall_s

    @property
    def per_cpu_s(self) -> float:
        return self.n / self.cpu_s


def _check(chain: Chain, targets: np.ndarray, qs: np.ndarray, tol: float) -> tuple[float, int]:
    tips = np.array([chain.fk(q) for q in qs]).reshape(-1, 3)  # Pinocchio, not the solver's own kinematics
    success = float(np.mean(np.linalg.norm(tips - targets, axis=1) <= tol))
    excess = np.maximum(chain.lower - qs, qs - chain.upper).max(axis=1, initial=-np.inf)
    return success, int(np.count_nonzero(excess > LIMIT_TOL))


def batch_throughput(solver: IKSolver, targets: np.ndarray, tol: float, name: str = "batch", q0=None) -> Throughput:
    """``solver.solve_batch(targets, q0)`` timed (after an untimed warm-up on a few targets: it builds what is
    built once, e.g. the ``q0="nearest"`` table), then checked."""
    solver.solve_batch(targets[:8], q0=q0)
    c0, t0 = time.process_time(), time.perf_counter()
    b = solver.solve_batch(targets, q0=q0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    load = os.getloadavg()[0]
    success, viol = _check(solver.chain, targets, b.q, tol)
    return Throughput(name, len(targets), wall, cpu, success, viol, load)


def serial_throughput(solver: IKSolver, targets: np.ndarray, tol: float, name: str = "serial") -> Throughput:
    """``solver.solve(t)`` for each target in turn, timed as a whole (after one untimed warm-up), then checked."""
    solver.solve(targets[0])
    qs = np.empty((len(targets), solver.chain.n))
    c0, t0 = time.process_time(), time.perf_counter()
    for i, t in enumerate(targets):
        qs[i] = solver.solve(t).q
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    load = os.getloadavg()[0]
    success, viol = _check(solver.chain, targets, qs, tol)
    return Throughput(name, len(targets), wall, cpu, success, viol, load)


def batch_peak_memory(solver: IKSolver, targets: np.ndarray, q0=None) -> tuple[float, float]:
    """(peak memory allocated during ``solve_batch(targets, q0)`` [bytes], of which the result's arrays [bytes]).

    Measured with :mod:`tracemalloc` (NumPy reports its buffers to it); the targets themselves are not counted,
    nor what the warm-up builds once (the ``q0="nearest"`` table: 16,384 x 5 joints + its k-d tree, ~1 MB).
    """
    solver.solve_batch(targets[:8], q0=q0)
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        b = solver.solve_batch(targets, q0=q0)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    result = b.q.nbytes + b.converged.nbytes + b.error_m.nbytes + b.iterations.nbytes + b.restarts.nbytes
    return float(peak), float(result + b.time_s.nbytes)


@dataclass(frozen=True)
class IterationTime:
    """One solver's time per iteration (a QP solve for ours: ``extra["qp_solves"]``, else ``iterations``) over
    ``targets`` serial solves: ``wall_us``/``cpu_us`` [us] are totals over the solves divided by ``iterations``
    (so a solve's own overhead counts, shared by its iterations); ``load`` = 1-minute load average after."""

    name: str
    targets: int
    iterations: int
    wall_us: float
    cpu_us: float
    load: float


def iteration_time(solver: IKSolver, targets: np.ndarray, name: str) -> IterationTime:
    """Serial ``solver.solve(t)`` over ``targets``, timed as a whole (after one untimed warm-up solve)."""
    solver.solve(targets[0])
    count = 0
    c0, t0 = time.process_time(), time.perf_counter()
    for t in targets:
        r = solver.solve(t)
        count += int(r.extra.get("qp_solves", r.iterations))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    count = max(count, 1)
    return IterationTime(name, len(targets), count, wall / count * 1e6, cpu / count * 1e6, os.getloadavg()[0])


def interleaved(measure: dict, reps: int) -> dict[str, list]:
    """``reps`` rounds of every ``measure[name]()`` in turn (a shared machine's changing load slows all alike):
    the results per name, in round order."""
    out: dict[str, list] = {name: [] for name in measure}
    for _ in range(reps):
        for name, f in measure.items():
            out[name].append(f())
    return out
