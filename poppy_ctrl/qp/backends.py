"""QP backends behind one interface: ProxSuite called directly, and every solver qpsolvers reports.

A backend solves a :class:`~poppy_ctrl.qp.problem.QPProblem` and returns a :class:`QPSolution`, or raises
:class:`~poppy_ctrl.exceptions.SolverFailed` carrying the vendor's status. Every vendor error is caught
here (the only module that imports ProxSuite or qpsolvers) and re-raised as ``SolverFailed``; a solution
is returned only after its status was checked and its constraint violation measured.

Names (see :func:`available_backends`):

- ``"proxsuite"``: ProxSuite's dense ProxQP called directly, with one persistent QP object re-used (update
  + warm start from the previous result) while the problem keeps its dimensions. This is the fast path.
- every name in ``qpsolvers.available_solvers`` (here ``daqp``, ``osqp``, ``proxqp``, ``quadprog``): the
  solver through qpsolvers, a new solver call each time.

Tolerances are tight by default (ProxSuite ``eps_abs = 1e-9``): ProxSuite's default 1e-5 lets box
constraints be exceeded by ~1e-5 rad, which the joint-limit safety property cannot accept.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import warnings
from abc import ABC, abstractmethod
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, SolverFailed, UnknownName
from poppy_ctrl.qp.problem import QPProblem

FEASIBILITY_TOL = 1e-6  # [constraint units] largest violation accepted from a backend before clipping


class QPSolution(NamedTuple):
    """A checked solution.

    Attributes:
        x: the minimiser, shape (n,). For the fast backend it is a buffer re-used by the next solve:
            copy it to keep it.
        status: the backend's status text (``"solved"`` for every backend that succeeded).
        vendor_status: the vendor's own status (e.g. ``"PROXQP_SOLVED"``).
        iterations: solver iterations (-1 when the vendor does not say).
        solve_time_s: wall time of the vendor call [s].
        primal_violation: largest constraint violation of ``x`` (relative to each row with ``scaled``).
    """

    x: np.ndarray
    status: str
    vendor_status: str
    iterations: int
    solve_time_s: float
    primal_violation: float


class QPBackend(ABC):
    """Solves QPs. Instances may keep a workspace between calls (not thread-safe)."""

    name: str = "abstract"

    def __init__(self, feasibility_tol: float = FEASIBILITY_TOL, scaled: bool = False):
        """``scaled``: on problems with ``G`` or ``A`` rows, check each row's violation relative to its own
        magnitude (:meth:`QPProblem.scaled_violation`), not in the constraints' units (box-only problems, the
        IK's, are checked in their units either way)."""
        self.feasibility_tol = feasibility_tol
        self.scaled = scaled

    @abstractmethod
    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        """Solve ``problem`` (``x0``: optional warm start, shape (n,)); raise SolverFailed on failure."""

    def solve_x(self, problem: QPProblem) -> np.ndarray:
        """The minimiser alone (shape (n,)), with the checks of :meth:`solve` (status, shape, constraint
        violation <= ``feasibility_tol``; SolverFailed otherwise): the entry point of hot loops, which need no
        :class:`QPSolution` (backends may skip its timing and bookkeeping). Like ``QPSolution.x``, possibly a
        buffer re-used by the next solve."""
        return self.solve(problem).x

    def _checked(self, problem: QPProblem, x, vendor_status: str, iterations: int, elapsed: float) -> QPSolution:
        if x is None:
            raise SolverFailed(f"QP backend {self.name} returned no solution (status {vendor_status})", vendor_status)
        x = np.asarray(x, dtype=float)
        if x.shape != (problem.n,):
            raise SolverFailed(
                f"QP backend {self.name} returned a solution of shape {x.shape}, expected ({problem.n},) "
                f"(status {vendor_status})",
                vendor_status,
            )
        if problem.G is None and problem.A is None and problem.lb is not None and problem.ub is not None:
            # Box only (every IK iteration): NaN or inf in x propagate to NaN/inf here and fail below.
            violation = float(np.maximum(problem.lb - x, x - problem.ub).max())
        elif np.isfinite(x).all():
            violation = problem.scaled_violation(x) if self.scaled else problem.primal_violation(x)
        else:
            violation = math.nan
        if not violation <= self.feasibility_tol:
            if not np.isfinite(x).all():
                raise SolverFailed(
                    f"QP backend {self.name} returned a non-finite solution (status {vendor_status})", vendor_status
                )
            raise SolverFailed(
                f"QP backend {self.name} returned a solution violating the constraints by {violation:.3g}"
                f"{' (relative to each row)' if self.scaled else ''} (> {self.feasibility_tol:.1g}; "
                f"status {vendor_status})",
                vendor_status,
            )
        return QPSolution(x, "solved", vendor_status, iterations, elapsed, max(violation, 0.0))


# --------------------------------------------------------------------------------------------- ProxSuite
PROXSUITE_DEFAULTS = {"eps_abs": 1e-9, "eps_rel": 0.0, "max_iter": 10_000}
# Measured on IK iteration sequences of the Poppy leg (experiments/ik_benchmark.py, 5 variables + box):
# ProxSuite's equality-constrained initial guess is faster than warm-starting from the previous IK
# iteration's result (15 vs 18 us median, and the warm start sometimes needs hundreds of iterations,
# since consecutive IK problems differ). The persistent workspace (no re-allocation) is kept either way.
PROXSUITE_INITIAL_GUESS = "EQUALITY_CONSTRAINED_INITIAL_GUESS"


class ProxSuiteBackend(QPBackend):
    """ProxSuite dense ProxQP with a persistent workspace (``update`` while the dimensions stay).

    Args:
        initial_guess: a ``proxsuite.proxqp.InitialGuess`` name; ``"WARM_START_WITH_PREVIOUS_RESULT"``
            warm-starts each solve from the previous one, ``"WARM_START"`` from the ``x0`` given to
            :meth:`solve`. Default: ``"EQUALITY_CONSTRAINED_INITIAL_GUESS"`` (measured fastest here).
        settings: ProxSuite ``qp.settings`` attributes (``eps_abs``, ``eps_rel``, ``max_iter``, ...).
    """

    name = "proxsuite"

    def __init__(
        self, feasibility_tol: float = FEASIBILITY_TOL, initial_guess: str = PROXSUITE_INITIAL_GUESS, **settings
    ):
        super().__init__(feasibility_tol)
        import proxsuite

        self._proxsuite = proxsuite
        guesses = list(proxsuite.proxqp.InitialGuess.__members__)
        if initial_guess not in guesses:
            raise UnknownName("ProxSuite initial_guess", initial_guess, guesses)
        self.initial_guess = initial_guess
        self._guess = proxsuite.proxqp.InitialGuess.__members__[initial_guess]
        self.settings = {**PROXSUITE_DEFAULTS, **settings}
        probe = proxsuite.proxqp.dense.QP(1, 0, 0)
        valid = sorted(a for a in dir(probe.settings) if not a.startswith("_"))
        for key, value in self.settings.items():
            if key not in valid:
                raise UnknownName("ProxSuite setting", key, valid)
            if not isinstance(value, int | float) or not np.isfinite(value):
                raise InvalidInput(f"ProxSuite setting {key} = {value!r} must be a finite number")
        self._solved = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        self._qp = None
        self._dims: tuple | None = None

    def _workspace(self, problem: QPProblem):
        box = problem.lb is not None or problem.ub is not None
        dims = (problem.n, problem.n_eq, problem.n_in, box)
        if dims != self._dims:
            dense = self._proxsuite.proxqp.dense
            qp = dense.QP(problem.n, problem.n_eq, problem.n_in, box)
            for key, value in self.settings.items():
                setattr(qp.settings, key, value)
            qp.settings.verbose = False
            if self.initial_guess != "WARM_START_WITH_PREVIOUS_RESULT":
                qp.settings.initial_guess = self._guess
            self._qp, self._dims, self._initialised = qp, dims, False
            n = problem.n
            self._ninf = np.full(max(problem.n_in, 1), -np.inf)[: problem.n_in]
            self._lb_free, self._ub_free = np.full(n, -np.inf), np.full(n, np.inf)
        return self._qp

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        qp = self._workspace(problem)
        box = self._dims[3]
        lb = problem.lb if problem.lb is not None else (self._lb_free if box else None)
        ub = problem.ub if problem.ub is not None else (self._ub_free if box else None)
        C, u = problem.G, problem.h
        lc = self._ninf if C is not None else None
        t0 = time.perf_counter()
        try:
            if not self._initialised:
                qp.init(problem.P, problem.q, problem.A, problem.b, C, lc, u, lb, ub)
            else:
                qp.update(problem.P, problem.q, problem.A, problem.b, C, lc, u, lb, ub)
            if self.initial_guess == "WARM_START":  # ProxSuite needs a primal guess in this mode
                qp.solve(np.zeros(problem.n) if x0 is None else np.asarray(x0, dtype=float), None, None)
            else:
                qp.solve()
        except Exception as e:  # nanobind raises TypeError/ValueError/RuntimeError with vendor texts
            self._dims = None  # the workspace may be inconsistent: rebuild it next time
            raise SolverFailed(f"ProxSuite failed: {str(e).strip().splitlines()[0] if str(e) else e!r}") from e
        elapsed = time.perf_counter() - t0
        info = qp.results.info
        if info.status != self._solved:
            status = info.status.name
            self._dims = None  # do not warm-start the next problem from a failed result
            raise SolverFailed(f"ProxSuite did not solve the QP: status {status}", status)
        if not self._initialised:
            # Warm-starting needs a previous result: switching before the first solve crashes ProxSuite.
            qp.settings.initial_guess = self._guess
            self._initialised = True
        return self._checked(problem, qp.results.x, "PROXQP_SOLVED", info.iter, elapsed)


# --------------------------------------------------------------------------------------------- DAQP
# Every exit flag DAQP defines (its include/constants.h, DAQP_EXIT_*; 3 is its hierarchical solver's "no degrees
# of freedom left"). Only DAQP_SOLVED are solutions; any other flag, listed or not, raises SolverFailed.
DAQP_EXITFLAGS = {
    3: "no degrees of freedom left (hierarchical)",
    2: "soft optimal",
    1: "optimal",
    -1: "primal infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "nonconvex",
    -6: "initial working set overdetermined",
    -7: "time limit",
    -8: "unsupported problem",
}
DAQP_SOLVED = (1, 2)


def daqp_status(flag: int) -> str:
    """DAQP's name for exit ``flag`` (one it does not define: ``"unknown exitflag N"``)."""
    return DAQP_EXITFLAGS.get(int(flag), f"unknown exitflag {int(flag)}")


class DaqpBackend(QPBackend):
    """DAQP (a dual active-set solver, exact on box QPs) called directly, without qpsolvers' conversions.

    Settings are DAQP's keyword options (``primal_tol``, ``dual_tol``, ``iter_limit``, ...).
    """

    name = "daqp_direct"

    def __init__(self, feasibility_tol: float = FEASIBILITY_TOL, scaled: bool = False, **settings):
        super().__init__(feasibility_tol, scaled)
        import daqp

        self._daqp = daqp
        self.settings = settings
        self._dims: tuple | None = None
        self._box_n = -1  # the box-only workspace's size (see _solve_box)

    def _workspace(self, problem: QPProblem):
        dims = (problem.n, problem.n_in, problem.n_eq)
        if dims != self._dims:
            n, m_in, m_eq = dims
            self._sense = np.zeros(n + m_in + m_eq, dtype=np.intc)  # a C int (np.intc is ctypes.c_int)
            self._sense[n + m_in :] = 5  # DAQP's flag for an equality row
            self._upper = np.empty(n + m_in + m_eq)
            self._lower = np.empty(n + m_in + m_eq)
            self._A = np.zeros((m_in + m_eq, n))
            self._dims = dims

    def _call_box(self, problem: QPProblem) -> tuple:
        """DAQP on a box-only QP: the problem's own arrays (DAQP does not write its inputs), no constraint
        matrix. Returns DAQP's (x, fval, exitflag, info); a vendor exception becomes SolverFailed."""
        n = problem.P.shape[0]
        if self._box_n != n:
            self._box_sense = np.zeros(n, dtype=np.intc)
            self._box_A = np.zeros((0, n))
            self._box_n = n
        try:
            return self._daqp.solve(problem.P, problem.q, self._box_A, problem.ub, problem.lb, self._box_sense,
                                    **self.settings)  # fmt: skip
        except Exception as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise SolverFailed(f"QP backend {self.name} failed: {msg}", type(e).__name__) from e

    def _checked_box(self, problem: QPProblem, x, flag: int, info: dict, elapsed: float) -> QPSolution:
        """The checks of :meth:`QPBackend._checked` written for the box (fewer small NumPy calls: this
        adapter's overhead was half the call): the exit flag, the shape, the box within ``feasibility_tol``."""
        if flag != 1 and flag != 2:  # DAQP_SOLVED; every other flag, known or not, is a failure
            status = daqp_status(flag)
            raise SolverFailed(f"QP backend {self.name} did not solve the QP: {status} (DAQP exitflag {flag})", status)
        if type(x) is not np.ndarray or x.shape != (problem.n,):
            return self._checked(problem, x, daqp_status(flag), int(info.get("iterations", -1)), elapsed)
        # Plain floats: on a handful of variables several times cheaper than NumPy reductions; NaN fails.
        violation, tol = 0.0, self.feasibility_tol
        for lo, v, up in zip(problem.lb.tolist(), x.tolist(), problem.ub.tolist()):
            if not (lo - tol <= v <= up + tol):
                return self._checked(problem, x, daqp_status(flag), int(info.get("iterations", -1)), elapsed)
            if lo - v > violation:
                violation = lo - v
            elif v - up > violation:
                violation = v - up
        return QPSolution(x, "solved", DAQP_EXITFLAGS[flag], int(info.get("iterations", -1)), elapsed, violation)

    def _solve_box(self, problem: QPProblem) -> QPSolution:
        """A box-only QP (every IK iteration), checked by :meth:`_checked_box`."""
        t0 = time.perf_counter()
        x, _, flag, info = self._call_box(problem)
        return self._checked_box(problem, x, flag, info, time.perf_counter() - t0)

    def solve_x(self, problem: QPProblem) -> np.ndarray:
        """:meth:`QPBackend.solve_x`; a box-only QP (every IK iteration) without the timing and the
        :class:`QPSolution` of :meth:`_solve_box`: a solved flag and an in-box ``x`` are returned at once,
        anything else goes through :meth:`_checked_box` (its error, or its full check of an odd ``x``)."""
        lb, ub = problem.lb, problem.ub
        if problem.G is not None or problem.A is not None or lb is None or ub is None:
            return self.solve(problem).x
        x, _, flag, info = self._call_box(problem)
        if (flag == 1 or flag == 2) and type(x) is np.ndarray and x.shape == lb.shape:
            tol = self.feasibility_tol
            for lo, v, up in zip(lb.tolist(), x.tolist(), ub.tolist()):
                if not (lo - tol <= v <= up + tol):  # NaN fails too
                    break
            else:
                return x
        return self._checked_box(problem, x, flag, info, 0.0).x

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        if problem.G is None and problem.A is None and problem.lb is not None and problem.ub is not None:
            return self._solve_box(problem)
        self._workspace(problem)
        n, m_in, _ = self._dims
        # DAQP's layout: the first n rows of the bounds are simple bounds on x, then the rows of A.
        up, lo = self._upper, self._lower
        up[:n] = np.inf if problem.ub is None else problem.ub
        lo[:n] = -np.inf if problem.lb is None else problem.lb
        if m_in:
            self._A[:m_in] = problem.G
            up[n : n + m_in] = problem.h
            lo[n : n + m_in] = -np.inf
        if problem.A is not None:
            self._A[m_in:] = problem.A
            up[n + m_in :] = problem.b
            lo[n + m_in :] = problem.b
        t0 = time.perf_counter()
        try:
            x, _, flag, info = self._daqp.solve(problem.P, problem.q, self._A, up, lo, self._sense, **self.settings)
        except Exception as e:
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise SolverFailed(f"QP backend {self.name} failed: {msg}", type(e).__name__) from e
        elapsed = time.perf_counter() - t0
        if flag not in DAQP_SOLVED:  # every other flag, known or not, is a failure (never a KeyError)
            status = daqp_status(flag)
            raise SolverFailed(f"QP backend {self.name} did not solve the QP: {status} (DAQP exitflag {flag})", status)
        return self._checked(problem, x, daqp_status(flag), int(info.get("iterations", -1)), elapsed)


# --------------------------------------------------------------------------------------------- qpsolvers
# Tight tolerances, so every backend meets the joint-limit property (first-order solvers need polishing).
QPSOLVERS_DEFAULTS: dict[str, dict] = {
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "polishing": True, "max_iter": 100_000},
    "daqp": {},
    "quadprog": {},
}


@contextlib.contextmanager
def _quiet_c_stdout():
    """Silence a vendor's C-level printf (OSQP 1.x prints polishing notes even with verbose off)."""
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no usable fd 1: nothing to silence
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class QpsolversBackend(QPBackend):
    """One solver through ``qpsolvers.solve_problem``; ``settings`` are forwarded to the vendor."""

    def __init__(self, solver: str, feasibility_tol: float = FEASIBILITY_TOL, **settings):
        super().__init__(feasibility_tol)
        import qpsolvers

        if solver not in qpsolvers.available_solvers:
            raise UnknownName("QP backend", solver, available_backends())
        self._qpsolvers = qpsolvers
        self.name = solver
        self.settings = {**QPSOLVERS_DEFAULTS.get(solver, {}), **settings}

    def solve(self, problem: QPProblem, x0: np.ndarray | None = None) -> QPSolution:
        qs = self._qpsolvers
        t0 = time.perf_counter()
        try:
            quiet = _quiet_c_stdout() if self.name == "osqp" else contextlib.nullcontext()
            with warnings.catch_warnings(), quiet:
                warnings.simplefilter("ignore")  # vendors warn on failure; the status below says it
                prob = qs.Problem(
                    problem.P, problem.q, problem.G, problem.h, problem.A, problem.b, problem.lb, problem.ub
                )
                sol = qs.solve_problem(prob, solver=self.name, initvals=x0, **self.settings)
        except Exception as e:  # qpsolvers.QPError, vendor ValueError/TypeError, ...
            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise SolverFailed(f"QP backend {self.name} failed: {msg}", type(e).__name__) from e
        elapsed = time.perf_counter() - t0
        status = _vendor_status(sol)
        if not sol.found:
            raise SolverFailed(f"QP backend {self.name} found no solution (status {status})", status)
        return self._checked(problem, sol.x, status, _vendor_iterations(sol), elapsed)


def _vendor_status(sol) -> str:
    extras = sol.extras or {}
    info = extras.get("info")
    if info is not None and hasattr(info, "status"):
        return str(getattr(info.status, "name", info.status))
    return "found" if sol.found else "not found"


def _vendor_iterations(sol) -> int:
    extras = sol.extras or {}
    if "iterations" in extras:
        it = extras["iterations"]
        return int(np.sum(it)) if np.ndim(it) else int(it)
    info = extras.get("info")
    for attr in ("iter", "iterations"):
        if info is not None and hasattr(info, attr):
            return int(getattr(info, attr))
    return -1


# --------------------------------------------------------------------------------------------- registry
@lru_cache(maxsize=1)
def _qpsolvers_names() -> tuple[str, ...]:
    try:
        import qpsolvers
    except ImportError:
        return ()
    return tuple(sorted(qpsolvers.available_solvers))


@lru_cache(maxsize=1)
def _proxsuite_ok() -> bool:
    try:
        import proxsuite  # noqa: F401
    except ImportError:
        return False
    return True


@lru_cache(maxsize=1)
def _daqp_ok() -> bool:
    try:
        import daqp  # noqa: F401
    except ImportError:
        return False
    return True


def available_backends() -> list[str]:
    """Names accepted by :func:`make_backend` on this machine: the direct adapters (``"proxsuite"``,
    ``"daqp_direct"``) first, then every solver qpsolvers reports."""
    direct = (["proxsuite"] if _proxsuite_ok() else []) + (["daqp_direct"] if _daqp_ok() else [])
    return direct + list(_qpsolvers_names())


# The backends whose package comes with the `qp` extra (pyproject.toml), by the module each imports.
QP_EXTRA_MODULES = {"quadprog": "quadprog", "osqp": "osqp"}


def _extra_missing(name) -> str | None:
    """The one-line reason backend ``name`` cannot run when its package (the `qp` extra) does not import."""
    module = QP_EXTRA_MODULES.get(name) if isinstance(name, str) else None
    if module is None:
        return None
    try:
        __import__(module)
    except ImportError:
        return f"QP backend \"{name}\" needs the 'qp' extra ({module} is not installed): pip install 'poppy_ctrl[qp]'"
    return None


def make_backend(name: str, **settings) -> QPBackend:
    """The backend registered as ``name``; :class:`UnknownName` lists the available ones, :class:`InvalidInput`
    names the `qp` extra for a backend of it whose package is missing."""
    missing = _extra_missing(name)
    if missing is not None:
        raise InvalidInput(missing)
    direct_ok = (name == "proxsuite" and _proxsuite_ok()) or (name == "daqp_direct" and _daqp_ok())
    if not direct_ok and (not isinstance(name, str) or name not in available_backends()):  # qpsolvers: ~0.2 s
        raise UnknownName("QP backend", name, available_backends())
    if name == "proxsuite":
        return ProxSuiteBackend(**settings)
    if name == "daqp_direct":
        return DaqpBackend(**settings)
    return QpsolversBackend(name, **settings)


def solve_qp(problem: QPProblem, backend: str = "proxsuite", x0: np.ndarray | None = None, **settings) -> QPSolution:
    """One-shot convenience: build the backend ``backend`` and solve ``problem`` with it."""
    return make_backend(backend, **settings).solve(problem, x0)
