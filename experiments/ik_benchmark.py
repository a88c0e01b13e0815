"""IK benchmark on the paper's leg (pelvis -> l_ankle): our QP IK per backend against the paper's baselines,
Placo and the external peers Pink and ikpy, on the same seeded target sets, from the same start.

    .venv/bin/python experiments/ik_benchmark.py --out outputs/ik_benchmark            # default, ~7 min
    .venv/bin/python experiments/ik_benchmark.py --out /tmp/ik_bench --smoke           # ~15 s

Target sets (left leg, metres in the pelvis frame):
- ``reachable``: FK of ``--n`` uniformly random in-limit configurations (seed ``--seed``).
- ``unreachable``: ``--m`` points 0.45-0.65 m from the pelvis origin in uniformly random directions. The
  ankle is at most 19 + 52 + 181 + 177 mm = 0.429 m from it (triangle inequality along the chain), so
  none is reachable, whatever the joint limits.
- ``paper``: the two legible targets of the paper's Table 4 (tasks/paper_targets.toml).

Every method starts from the zero pose and stops at the same tolerance (``--tol``, default 1e-5 m) or its
iteration budget; the baselines get the paper's 10,000 iterations. Success is counted at 1e-5 m and at the
paper's 1 cm (final distance). Limit violations count iterates outside the joint limits by more than
1e-9 rad (every iterate for our solvers, Placo and Pink; the returned configuration for ikpy, which does
not expose its iterates). Slow methods run on the first ``--slow-n`` / ``--slow-m`` targets of a set
(the table says what each ran on). Wall time per solve is measured around the call (perf_counter); the
ratio column divides each median by the fastest method's median on the same set in the same run.

Also measured: one control tick of the floating-base steppers (ours: ``QPStepper``; Placo's if present)
on a small squat, median step time.

The methods take turns target by target (interleaved), so a shared machine's changing load slows them alike;
``ratios.csv`` compares ours (the compiled default ``qp`` and the general path per backend) with Placo, Pink
and ikpy by the ratio of median times over the targets both ran on.

Batch: the compiled QP IK's ``solve_batch`` on ``--batch-n`` FK targets, from the zero pose and from
``q0="nearest"`` (success checked with Pinocchio's FK, limit violations of the results), against Placo's and
our serial solves on the first ones, per wall and per CPU second, interleaved over ``--reps`` rounds
(:mod:`poppy_ctrl.ik.throughput`); and its peak memory on ``--memory-n`` targets, from both starts.

General path: the time per iteration (QP solve) of our general QP path with ``daqp_direct`` (the position task
alone, and with a posture task, which the compiled path cannot take), with ProxSuite, and Placo's, over
``--iter-n`` serial solves, interleaved over ``--reps`` rounds, wall and CPU time.

Writes ``solves.csv`` (one row per solve), then ``summary.csv`` (one row per method x set, derived from
solves.csv), ``ratios.csv``, ``batch.csv``, ``iterations.csv``, ``steps.csv`` (stepper tick times; for ours the
path that took each tick), then ``ik_benchmark.md`` (tables from the CSVs, CPU and package versions).
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from poppy_ctrl.environment import environment as machine_environment
from poppy_ctrl.exceptions import PoppyCtrlError
from poppy_ctrl.ik import SOLVERS, make_solver
from poppy_ctrl.ik.base import LIMIT_TOL
from poppy_ctrl.ik.qp import BATCH_CHUNK
from poppy_ctrl.ik.throughput import (
    batch_peak_memory,
    batch_throughput,
    interleaved,
    iteration_time,
    serial_throughput,
)
from poppy_ctrl.io import atomic_write, write_csv
from poppy_ctrl.kinematics.frames import paper_to_pelvis
from poppy_ctrl.kinematics.robot import Chain, RobotModel
from poppy_ctrl.qp import available_backends

ROOT = Path(__file__).resolve().parent.parent
URDF = ROOT / "urdf" / "poppy_legs.urdf"
PAPER_TASK = ROOT / "tasks" / "paper_targets.toml"
PAPER_TOL = 0.01  # [m] the paper's stop distance (1 cm)
BASELINE_MAX_ITER = 10_000  # the paper's budget
PEER_MAX_ITER = 200  # Pink's iterations (it has no restarts)
MAX_REACH = 0.019 + 0.052 + 0.181 + 0.177  # [m] bound on |ankle| from the pelvis origin
SOLVE_COLUMNS = (
    "method",
    "set",
    "index",
    "x",
    "y",
    "z",
    "converged",
    "error_m",
    "min_error_m",
    "iterations",
    "time_s",
    "violations",
    "iterates",
    "status",
)
RATIO_COLUMNS = ("ours", "peer", "targets", "ours_us", "peer_us", "ratio")
BATCH_COLUMNS = (
    "row", "n", "reps", "success", "violations", "per_wall_s", "per_cpu_s", "ratio_cpu", "load", "peak_mb", "result_mb"
)  # fmt: skip
ITERATION_COLUMNS = ("method", "targets", "reps", "iterations", "wall_us", "cpu_us", "load")
SUMMARY_COLUMNS = (
    "method",
    "label",
    "set",
    "ran_on",
    "set_size",
    "success_tol",
    "success_1cm",
    "reached_1cm",
    "violations",
    "iterations_median",
    "iterations_p95",
    "time_median_ms",
    "time_p95_ms",
    "ratio_to_fastest",
    "error_median_m",
    "gap_to_best_median_m",
    "notes",
)


# ----------------------------------------------------------------- environment
def environment() -> list[tuple[str, str]]:
    pkgs = ("poppy_ctrl", "numpy", "scipy", "pin", "proxsuite", "qpsolvers", "daqp", "quadprog", "osqp")
    return machine_environment((*pkgs, "placo", "pin-pink", "ikpy"))


def _version(pkg: str) -> str:
    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return "not installed"


# ----------------------------------------------------------------- target sets
def target_sets(chain: Chain, n: int, m: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    reach = np.array([chain.fk(q) for q in chain.random_q(rng, n)])
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    unreach = d * rng.uniform(0.45, 0.65, size=(m, 1))
    if not (
        np.linalg.norm(unreach, axis=1) > MAX_REACH
    ).all():  # by construction; a guard against editing the numbers above
        raise RuntimeError("an 'unreachable' target is within the leg's maximal reach")
    return {"reachable": reach, "unreachable": unreach, "paper": paper_targets()}


def paper_targets() -> np.ndarray:
    try:
        from poppy_ctrl.scenarios.ik_targets import load_task_file

        task = load_task_file(PAPER_TASK)
        return np.array([t.position_m for t in task.targets])
    except (ImportError, PoppyCtrlError):
        return paper_to_pelvis(np.array([(17.0, -14.0, -27.0), (13.0, -11.0, -25.0)]))


# ----------------------------------------------------------------- methods
@dataclass
class Outcome:
    q: np.ndarray
    iterations: float  # NaN when the method does not say
    q_path: np.ndarray  # the configurations whose limits we can check, shape (k, n)
    status: str = ""
    min_error: float = math.nan  # [m] closest approach over the iterates (NaN: only the result is known)


@dataclass
class Method:
    name: str
    label: str
    build: Callable[[Chain], Callable[[np.ndarray], Outcome]]
    slow: bool = False  # runs on the capped sets
    notes: str = ""
    error: str = ""  # why it could not be built (reported, not hidden)
    solve: Callable | None = field(default=None, repr=False)


def _registry(name: str, **options) -> Callable[[Chain], Callable[[np.ndarray], Outcome]]:
    def build(chain: Chain):
        solver = make_solver(name, chain, **options)

        def solve(target):
            r = solver.solve(target)
            closest = float(np.min(np.linalg.norm(r.tip_path - target, axis=1)))
            return Outcome(r.q, float(r.iterations), r.q_path, r.status, closest)

        return solve

    return build


def _pink(chain: Chain, tol: float):
    """Pink on the same Pinocchio model reduced to the chain (5 DOF), position-only frame task."""
    import pink
    import pinocchio as pin
    from pink.limits import ConfigurationLimit
    from pink.tasks import FrameTask

    model = chain.model
    keep = set(chain.joint_ids)
    lock = [j for j in range(1, model.njoints) if j not in keep]
    reduced = pin.buildReducedModel(model, lock, chain.q_ref)
    data = reduced.createData()
    task = FrameTask(chain.tip, position_cost=1.0, orientation_cost=0.0, lm_damping=1e-3)
    limit = ConfigurationLimit(reduced, config_limit_gain=0.5)
    base = chain.robot.frame_placement(chain.q_ref, chain.base)  # world -> base (identity for the pelvis)
    tip_id = reduced.getFrameId(chain.tip)
    order = [reduced.joints[reduced.getJointId(n)].idx_q for n in chain.joint_names]
    dt = 1.0  # [s] IK iterations are not time steps: a unit step integrates the QP's displacement

    def solve(target):
        target_world = base.act(np.asarray(target, dtype=float))
        task.set_target(pin.SE3(np.eye(3), target_world))
        q = np.zeros(reduced.nq)
        q[order] = chain.neutral()
        conf = pink.Configuration(reduced, data, q)
        path = [q[order].copy()]
        status = "max_iter"
        for _ in range(PEER_MAX_ITER):
            p = conf.data.oMf[tip_id].translation
            if np.linalg.norm(p - target_world) <= tol:
                status = "converged"
                break
            v = pink.solve_ik(conf, [task], dt, solver="daqp", damping=1e-9, limits=[limit], safety_break=False)
            conf.integrate_inplace(v, dt)
            path.append(conf.q[order].copy())
        else:
            p = conf.data.oMf[tip_id].translation
            if np.linalg.norm(p - target_world) <= tol:
                status = "converged"
        path = np.array(path)
        closest = min(float(np.linalg.norm(chain.fk(q) - target)) for q in path)
        return Outcome(conf.q[order].copy(), float(len(path) - 1), path, status, closest)

    return solve


def _ikpy(chain: Chain, tol: float):
    """ikpy's chain built from urdf/poppy_legs.urdf; its FK is checked against ours before use."""
    import ikpy.chain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ikpy warns about the fixed links it reads
        ik_chain = ikpy.chain.Chain.from_urdf_file(
            str(URDF), base_elements=[chain.base], active_links_mask=[False, *[True] * chain.n, False]
        )
    names = [link.name for link in ik_chain.links[1 : 1 + chain.n]]
    if names != chain.joint_names:
        raise RuntimeError(f"ikpy chain joints {names} != {chain.joint_names}")
    rng = np.random.default_rng(0)
    for q in chain.random_q(rng, 20):
        p = ik_chain.forward_kinematics([0.0, *q, 0.0])[:3, 3]
        if np.linalg.norm(p - chain.fk(q)) > 1e-9:
            raise RuntimeError(f"ikpy FK differs from Pinocchio's by {np.linalg.norm(p - chain.fk(q)):.3g} m")

    def solve(target):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            full = ik_chain.inverse_kinematics(np.asarray(target), initial_position=np.zeros(chain.n + 2), tol=1e-12)
        q = np.asarray(full[1 : 1 + chain.n], dtype=float)
        return Outcome(q, math.nan, q[None, :], "returned")

    return solve


def methods(tol: float) -> list[Method]:
    out = [
        Method(
            "ccd",
            "CCD (paper), 10,000 iterations",
            _registry("ccd", tol=tol, max_iter=BASELINE_MAX_ITER),
            slow=True,
        ),
        Method(
            "jacobian_paper",
            "Jacobian (paper: pinv, gamma 0.005), 10,000 it.",
            _registry("jacobian", tol=tol, max_iter=BASELINE_MAX_ITER, gamma=0.005, inverse="pinv"),
            slow=True,
        ),
        Method(
            "jacobian_tuned",
            "Jacobian (tuned: pinv, gamma 1), 10,000 it.",
            _registry("jacobian", tol=tol, max_iter=BASELINE_MAX_ITER, gamma=1.0, inverse="pinv"),
            slow=True,
        ),
    ]
    out.append(Method("qp", "ours: QP IK, compiled iteration (the default)", _registry("qp", tol=tol)))
    for b in available_backends():
        out.append(Method(f"qp[{b}]", f"ours: QP IK, general path, backend {b}", _registry("qp", tol=tol, backend=b)))
    if "placo" in SOLVERS:
        out.append(Method("placo", "Placo KinematicsSolver (registry placo)", _registry("placo", tol=tol)))
    else:
        out.append(Method("placo", "Placo", None, error='no "placo" solver in the registry'))
    out.append(
        Method(
            "pink",
            f"Pink (daqp, FrameTask position, {PEER_MAX_ITER} it.)",
            lambda chain: _pink(chain, tol),
            slow=True,
            notes="config_limit_gain 0.5, lm_damping 1e-3, damping 1e-9, no restarts",
        )
    )
    out.append(
        Method(
            "ikpy",
            "ikpy (scipy least_squares)",
            lambda chain: _ikpy(chain, tol),
            slow=True,
            notes="returned configuration checked only; iterations not exposed",
        )
    )
    return out


# ----------------------------------------------------------------- running
def violations(chain: Chain, q_path: np.ndarray) -> int:
    excess = np.maximum(chain.lower - q_path, q_path - chain.upper).max(axis=1)
    return int(np.count_nonzero(excess > LIMIT_TOL))


def run_interleaved(meth: list[Method], chain: Chain, sets: dict, caps: dict, tol: float) -> list[list]:
    """Every method on every target, target by target (the methods take turns), so that a machine whose
    load changes during the run slows them all alike; slow methods only on the first ``caps`` targets."""
    for method in meth:
        method.solve(sets["reachable"][0])  # untimed warm-up: first calls pay one-off allocations
    rows = []
    for set_name, targets in sets.items():
        bar = tqdm(targets, desc=set_name, leave=False, disable=None)  # a TTY only
        for i, t in enumerate(bar):
            for method in meth:
                if not method.slow or i < caps[set_name]:
                    rows.append(_solve_row(method, chain, set_name, i, t, tol))
    return rows


def _solve_row(method: Method, chain: Chain, set_name: str, i: int, t: np.ndarray, tol: float) -> list:
    t0 = time.perf_counter()
    try:
        o = method.solve(t)
        elapsed = time.perf_counter() - t0
    except Exception as e:  # a failing solve is a result to report, not a reason to stop
        elapsed = time.perf_counter() - t0
        row = [method.name, set_name, i, *t.tolist(), 0, math.nan, math.nan, math.nan, elapsed, 0, 0]
        return [*row, f"error: {e}"]
    err = float(np.linalg.norm(chain.fk(o.q) - t))
    checked = o.q_path if np.array_equal(o.q_path[-1], o.q) else np.vstack((o.q_path, o.q))
    viol = violations(chain, checked)
    closest = err if math.isnan(o.min_error) else min(err, o.min_error)
    row = [method.name, set_name, i, *t.tolist(), int(err <= tol), err, closest, o.iterations, elapsed, viol]
    return [*row, len(checked), o.status]


def peer_ratios(solves: list[dict], set_name: str = "reachable") -> list[list]:
    """Ours (every ``qp`` method) against each peer: the ratio of median times over the targets both ran on."""
    times: dict[str, dict[int, float]] = {}
    for r in solves:
        if r["set"] == set_name:
            times.setdefault(r["method"], {})[int(r["index"])] = float(r["time_s"])
    rows = []
    for ours in (m for m in times if m == "qp" or m.startswith("qp[")):
        for peer in ("placo", "pink", "ikpy"):
            if peer not in times:
                continue
            common = sorted(set(times[ours]) & set(times[peer]))
            a = float(np.median([times[ours][i] for i in common]))
            b = float(np.median([times[peer][i] for i in common]))
            rows.append([ours, peer, len(common), a * 1e6, b * 1e6, a / b])
    return rows


def summarise(solves: list[dict], meth: list[Method], sets: dict, tol: float) -> list[list]:
    labels = {m.name: m for m in meth}
    rows = []
    medians: dict[tuple[str, str], float] = {}
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in solves:
        groups.setdefault((r["method"], r["set"]), []).append(r)
    for key, rs in groups.items():
        medians[key] = float(np.median([float(r["time_s"]) for r in rs]))
    # Per target, the smallest final distance any method reached: a fair reference where methods ran on
    # different subsets (and the only one for unreachable targets, whose true closest distance is unknown).
    best: dict[tuple[str, str], float] = {}
    for r in solves:
        e = float(r["error_m"])
        if math.isfinite(e):
            key = (r["set"], r["index"])
            best[key] = min(best.get(key, math.inf), e)
    for (name, set_name), rs in groups.items():
        fastest = min(v for (n, s), v in medians.items() if s == set_name)
        errors = np.array([float(r["error_m"]) for r in rs])
        its = np.array([float(r["iterations"]) for r in rs])
        times = np.array([float(r["time_s"]) for r in rs])
        ok = np.isfinite(errors)
        m = labels[name]
        rows.append(
            [
                name,
                m.label,
                set_name,
                len(rs),
                len(sets[set_name]),
                float(np.mean(ok & (errors <= tol))),
                float(np.mean(ok & (errors <= PAPER_TOL))),
                float(np.mean([float(r["min_error_m"]) <= PAPER_TOL for r in rs])),
                int(sum(int(r["violations"]) for r in rs)),
                float(np.nanmedian(its)) if np.isfinite(its).any() else math.nan,
                float(np.nanpercentile(its, 95)) if np.isfinite(its).any() else math.nan,
                float(np.median(times) * 1e3),
                float(np.percentile(times, 95) * 1e3),
                medians[(name, set_name)] / fastest,
                float(np.nanmedian(errors)) if ok.any() else math.nan,
                float(np.median([float(r["error_m"]) - best[(r["set"], r["index"])] for r in rs]))
                if ok.all()
                else math.nan,
                "; ".join(x for x in (m.notes, _errors(rs)) if x),
            ]
        )
    order = {m.name: i for i, m in enumerate(meth)}
    set_order = {s: i for i, s in enumerate(sets)}
    rows.sort(key=lambda r: (set_order[r[2]], order[r[0]]))
    return rows


def _errors(rs: list[dict]) -> str:
    failed = [r["status"] for r in rs if str(r["status"]).startswith("error")]
    return f"{len(failed)} solves raised ({failed[0][:80]})" if failed else ""


# ----------------------------------------------------------------- batch
def batch_rows(chain: Chain, n: int, memory_n: int, seed: int, tol: float, smoke: bool, reps: int) -> list[list]:
    """The compiled QP IK's solve_batch on n FK targets (from the zero pose and from q0="nearest") against
    Placo's and our serial solves (on the first ones), interleaved over ``reps`` rounds: medians per row."""
    from poppy_ctrl.analysis import batch_fk

    rng = np.random.default_rng(seed + 1)
    targets = batch_fk(chain, chain.random_q(rng, n))
    ours = make_solver("qp", chain, tol=tol)
    serial_n = min(n, 200 if smoke else 3000)
    measure = {}
    if "placo" in SOLVERS:
        placo = make_solver("placo", chain, tol=tol)
        measure["placo serial"] = lambda: serial_throughput(placo, targets[:serial_n], tol, "placo serial")
    measure["qp serial (compiled)"] = lambda: serial_throughput(ours, targets[:serial_n], tol, "qp serial (compiled)")
    measure["qp solve_batch (compiled)"] = lambda: batch_throughput(ours, targets, tol, "qp solve_batch (compiled)")
    nearest = 'qp solve_batch q0="nearest" (compiled)'
    measure[nearest] = lambda: batch_throughput(ours, targets, tol, nearest, q0="nearest")
    runs = interleaved(measure, reps)
    rows = []
    for name, ts in runs.items():
        ratio = math.nan
        if "placo serial" in runs:  # per round, ours / Placo's in the same round; the median of those
            ratio = float(np.median([t.per_cpu_s / p.per_cpu_s for t, p in zip(ts, runs["placo serial"])]))
        rows.append(
            [
                name,
                ts[0].n,
                len(ts),
                min(t.success for t in ts),
                sum(t.violations for t in ts),
                float(np.median([t.per_wall_s for t in ts])),
                float(np.median([t.per_cpu_s for t in ts])),
                ratio,
                float(np.median([t.load for t in ts])),
                "",
                "",
            ]
        )
    big = batch_fk(chain, chain.random_q(rng, memory_n))
    for label, q0 in (("memory", None), ('memory q0="nearest"', "nearest")):
        peak, result = batch_peak_memory(ours, big, q0=q0)
        rows.append([label, memory_n, 1, "", "", "", "", "", os.getloadavg()[0], peak / 1e6, result / 1e6])
    return rows


def iteration_rows(chain: Chain, n: int, seed: int, tol: float, reps: int) -> list[list]:
    """Time per iteration of the general QP path (daqp_direct; the position task alone, and with a posture task
    the compiled path cannot take) and of Placo, serial solves on n FK targets, interleaved over ``reps``."""
    from poppy_ctrl.ik.tasks import PostureTask

    targets = np.array([chain.fk(q) for q in chain.random_q(np.random.default_rng(seed + 2), n)])
    solvers = {
        "qp[daqp_direct] (general path)": make_solver("qp", chain, tol=tol, backend="daqp_direct"),
        "qp[daqp_direct] + posture task (general path)": make_solver(
            "qp", chain, tol=tol, backend="daqp_direct", tasks=[PostureTask(np.zeros(chain.n), 1e-2)]
        ),
        "qp[proxsuite] (general path)": make_solver("qp", chain, tol=tol, backend="proxsuite"),
    }
    if "placo" in SOLVERS:
        solvers["placo"] = make_solver("placo", chain, tol=tol)
    measure = {name: (lambda s=s, name=name: iteration_time(s, targets, name)) for name, s in solvers.items()}
    rows = []
    for name, ts in interleaved(measure, reps).items():
        rows.append(
            [
                name,
                n,
                len(ts),
                ts[0].iterations,
                float(np.median([t.wall_us for t in ts])),
                float(np.median([t.cpu_us for t in ts])),
                float(np.median([t.load for t in ts])),
            ]
        )
    return rows


# ----------------------------------------------------------------- steppers
def stepper_ticks(smoke: bool) -> tuple[list[list], list[str]]:
    """Median step time of our QPStepper (and Placo's, if importable) on a squat: rows (stepper, tick, us)."""
    import pinocchio as pin

    from poppy_ctrl.control.api import StepTargets
    from poppy_ctrl.control.qp_stepper import QPStepper

    robot = RobotModel.default("legs", floating=True)
    m = robot.model

    def stance(hip, knee, ankle, dz=0.0):
        q = robot.neutral()
        q[2] = dz
        for side in "lr":
            for name, v in (("hip_y", hip), ("knee_y", knee), ("ankle_y", ankle)):
                q[m.joints[m.getJointId(f"{side}_{name}")].idx_q] = v
        return q

    q0, goal = stance(-0.3, 0.6, -0.3), stance(-0.5, 0.9, -0.4, dz=-0.03)
    d = m.createData()
    pin.framesForwardKinematics(m, d, goal)
    tg = StepTargets(
        left_sole=d.oMf[m.getFrameId("l_sole")].homogeneous.copy(),
        right_sole=d.oMf[m.getFrameId("r_sole")].homogeneous.copy(),
        com=pin.centerOfMass(m, d, goal),
        pelvis_rotation=np.eye(3),
    )
    steppers, notes = [("qp", QPStepper(0.02, robot))], []
    try:
        from poppy_ctrl.control.placo_stepper import PlacoStepper

        steppers.append(("placo", PlacoStepper(0.02, robot)))
    except Exception as e:  # report it: our row is still worth having
        notes.append(f"Placo stepper unavailable: {type(e).__name__}: {e}")
    rows = []
    ticks, reps = (20, 2) if smoke else (50, 20)
    for name, s in steppers:
        s.step(q0, tg)  # warm-up
        paths = getattr(s, "ticks_by_path", None)  # ours: which path took each tick
        for rep in range(reps):
            q = q0.copy()
            for k in range(ticks):
                before = dict(paths) if paths is not None else None
                t0 = time.perf_counter()
                q = s.step(q, tg).q
                us = (time.perf_counter() - t0) * 1e6
                path = "" if paths is None else next((p for p in paths if paths[p] != before[p]), "")
                rows.append([name, rep, k, us, path])
    return rows, notes


# ----------------------------------------------------------------- reports
def _read_csv(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _fmt(v: str, digits: int = 3) -> str:
    try:
        x = float(v)
    except ValueError:
        return v
    if math.isnan(x):
        return "n/a"
    if x != 0 and (abs(x) < 1e-3 or abs(x) >= 1e5):
        return f"{x:.2e}"
    return f"{x:.{digits}g}"


def write_markdown(out: Path, tables: dict[str, list[dict]], env, notes: list[str], args) -> None:
    summary, steps = tables["summary"], tables["steps"]
    lines = [
        "# IK benchmark: left leg pelvis -> l_ankle",
        "",
        f"Command: `.venv/bin/python experiments/ik_benchmark.py {' '.join(args.argv)}`",
        "",
        f"Same seeded targets (seed {args.seed}), same start (zero pose), same tolerance {args.tol:g} m for every "
        "method. Success = final tip distance <= tolerance / <= the paper's 1 cm; reached 1 cm = some iterate came "
        "within 1 cm (where the paper's stop rule would have stopped; ikpy: final only). Violations = iterates outside "
        "the joint limits by > 1e-9 rad (ikpy: the returned configuration only). Time = wall time per solve "
        "around the call; ratio = median / fastest median on the same set in this run. "
        "`ran on` = targets solved out of the set (slow methods run on the first ones). Gap to best = final "
        "distance minus the smallest final distance any method reached on the same target (unreachable "
        "targets: how far from the best-known closest point a method stops).",
        "",
        "| method | set | ran on | success 1e-5 m | success 1 cm | reached 1 cm | limit violations "
        "| iterations median / p95 | time median / p95 [ms] | ratio to fastest | median error [m] "
        "| median gap to best [m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        lines.append(
            f"| {r['method']} | {r['set']} | {r['ran_on']} of {r['set_size']} | {float(r['success_tol']):.1%} "
            f"| {float(r['success_1cm']):.1%} | {float(r['reached_1cm']):.1%} | {r['violations']} "
            f"| {_fmt(r['iterations_median'])} / "
            f"{_fmt(r['iterations_p95'])} | {_fmt(r['time_median_ms'])} / {_fmt(r['time_p95_ms'])} "
            f"| {_fmt(r['ratio_to_fastest'])} | {_fmt(r['error_median_m'])} | {_fmt(r['gap_to_best_median_m'])} |"
        )
    lines += ["", "Methods:", ""]
    seen = set()
    for r in summary:
        if r["method"] not in seen:
            seen.add(r["method"])
            extra = f" ({r['notes']})" if r["notes"] else ""
            lines.append(f"- `{r['method']}`: {r['label']}{extra}")
    lines += ["", "## Ours against the peers (reachable set, medians over the targets both ran on)", ""]
    lines += [
        "| ours | peer | targets | ours median [us] | peer median [us] | ours / peer |",
        "|---|---|---|---|---|---|",
    ]
    for r in tables["ratios"]:
        lines.append(
            f"| {r['ours']} | {r['peer']} | {r['targets']} | {float(r['ours_us']):.1f} | {float(r['peer_us']):.1f} "
            f"| {_fmt(r['ratio'])} |"
        )
    lines += ["", "## Batch IK: throughput on FK targets (success by Pinocchio's FK), one process, one thread", ""]
    lines += [
        "Rows interleaved round by round; rates are medians over the rounds, the ratio the median of the rounds' "
        "ours / Placo serial (per CPU second); success the worst round, violations summed; load = 1-minute load "
        "average.",
        "",
        "| solver | targets | rounds | success 1e-5 m | limit violations | targets/s (wall) | targets/s (CPU) "
        "| / placo serial (CPU) | load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in tables["batch"]:
        if r["row"].startswith("memory"):
            continue
        lines.append(
            f"| {r['row']} | {r['n']} | {r['reps']} | {float(r['success']):.3%} | {r['violations']} "
            f"| {float(r['per_wall_s']):.0f} | {float(r['per_cpu_s']):.0f} | {_fmt(r['ratio_cpu'])} "
            f"| {float(r['load']):.1f} |"
        )
    for r in tables["batch"]:
        if r["row"].startswith("memory"):
            start = ' from q0="nearest"' if "nearest" in r["row"] else ""
            lines.append(
                f"\nMemory: `solve_batch`{start} on {int(r['n']):,} targets allocated at most "
                f"{float(r['peak_mb']):.1f} MB (tracemalloc), of which {float(r['result_mb']):.1f} MB are the result's "
                f"arrays (chunks of {BATCH_CHUNK:,} targets; load {float(r['load']):.1f})."
            )
    lines += ["", "## General QP path: time per iteration (serial solves, FK targets)", ""]
    lines += [
        "Per iteration = total time of the solves / their QP solves (ours) or iterations (Placo), medians over the "
        "interleaved rounds.",
        "",
        "| method | targets | rounds | iterations | us / iteration (wall) | us / iteration (CPU) | load |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in tables["iterations"]:
        lines.append(
            f"| {r['method']} | {r['targets']} | {r['reps']} | {r['iterations']} | {float(r['wall_us']):.1f} "
            f"| {float(r['cpu_us']):.1f} | {float(r['load']):.1f} |"
        )
    lines += ["", "## Floating-base stepping: one control tick (dt = 0.02 s, squat)", ""]
    lines += ["| stepper | ticks | median step [us] | p95 step [us] |", "|---|---|---|---|"]
    for name in dict.fromkeys(s["stepper"] for s in steps):
        us = np.array([float(s["step_us"]) for s in steps if s["stepper"] == name])
        lines.append(f"| {name} | {len(us)} | {np.median(us):.1f} | {np.percentile(us, 95):.1f} |")
        for path in sorted({s["path"] for s in steps if s["stepper"] == name} - {""}):  # ours, by path
            us = np.array([float(s["step_us"]) for s in steps if s["stepper"] == name and s["path"] == path])
            lines.append(f"| {name}: {path} ticks | {len(us)} | {np.median(us):.1f} | {np.percentile(us, 95):.1f} |")
    if notes:
        lines += ["", *[f"- {n}" for n in notes]]
    lines += ["", "## Environment", "", "| item | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in env]
    lines.append(f"| load average (1 min) at start / end | {args.load_start:.1f} / {os.getloadavg()[0]:.1f} |")
    with atomic_write(out / "ik_benchmark.md") as f:
        f.write("\n".join(lines) + "\n")


# ----------------------------------------------------------------- entry point
def get_argument_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--smoke", action="store_true", help="tiny sizes (for tests and make demo)")
    p.add_argument("--n", type=int, default=None, metavar="N", help="reachable targets (default 2000; smoke 50)")
    p.add_argument("--m", type=int, default=None, metavar="M", help="unreachable targets (default 200; smoke 10)")
    p.add_argument("--slow-n", type=int, default=None, help="reachable targets for slow methods (default 1000)")
    p.add_argument("--slow-m", type=int, default=None, help="unreachable targets for slow methods (default 50)")
    p.add_argument("--seed", type=int, default=20261213)
    p.add_argument("--tol", type=float, default=1e-5, metavar="M", help="tolerance of every method [m]")
    p.add_argument("--methods", default=None, help="comma-separated subset of method names (default: all)")
    p.add_argument("--batch-n", type=int, default=None, help="FK targets of the batch row (default 100000; smoke 2000)")
    p.add_argument(
        "--memory-n", type=int, default=None, help="targets of the batch memory measurement (default 1e6; smoke 2e4)"
    )
    p.add_argument("--reps", type=int, default=None, help="interleaved rounds of the batch and iteration rows "
                   "(default 3; smoke 1): medians")  # fmt: skip
    p.add_argument("--iter-n", type=int, default=None, help="targets of the per-iteration rows (default 300; smoke 10)")
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = get_argument_parser().parse_args(argv)
    args.argv = argv
    args.load_start = os.getloadavg()[0]  # the machine may be shared: the report says how loaded it was
    n = args.n if args.n is not None else (50 if args.smoke else 2000)
    m = args.m if args.m is not None else (10 if args.smoke else 200)
    caps = {
        "reachable": args.slow_n if args.slow_n is not None else (10 if args.smoke else 1000),
        "unreachable": args.slow_m if args.slow_m is not None else (3 if args.smoke else 50),
        "paper": 2,
    }
    for name, v in (("--n", n), ("--m", m), ("--slow-n", caps["reachable"]), ("--slow-m", caps["unreachable"])):
        if v < 1:
            print(f"ik_benchmark: error: {name} = {v} must be >= 1", file=sys.stderr)
            return 2
    if not (math.isfinite(args.tol) and args.tol > 0):
        print(f"ik_benchmark: error: --tol = {args.tol} must be a positive length in metres", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    chain = RobotModel.default("legs").chain("pelvis", "l_ankle")
    sets = target_sets(chain, n, m, args.seed)
    meth = methods(args.tol)
    if args.methods:
        wanted = [w.strip() for w in args.methods.split(",")]
        unknown = sorted(set(wanted) - {x.name for x in meth})
        if unknown:
            print(
                f"ik_benchmark: error: unknown method(s) {unknown}; choose from {[x.name for x in meth]}",
                file=sys.stderr,
            )
            return 2
        meth = [x for x in meth if x.name in wanted]
    notes = []
    for method in meth:
        if method.build is not None:
            try:
                method.solve = method.build(chain)
            except Exception as e:  # report an unavailable peer, run the others
                method.error = f"{type(e).__name__}: {e}"
        if method.solve is None:
            notes.append(f"`{method.name}` not run: {method.error}")
            print(f"ik_benchmark: {method.name} not run: {method.error}", file=sys.stderr)
    meth = [x for x in meth if x.solve is not None]
    t0 = time.perf_counter()
    rows = run_interleaved(meth, chain, sets, caps, args.tol)
    print(f"ik_benchmark: {len(meth)} methods interleaved in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    write_csv(out / "solves.csv", SOLVE_COLUMNS, rows)
    solves = _read_csv(out / "solves.csv")  # the summary and the report derive from the written data
    write_csv(out / "summary.csv", SUMMARY_COLUMNS, summarise(solves, meth, sets, args.tol))
    write_csv(out / "ratios.csv", RATIO_COLUMNS, peer_ratios(solves))
    batch_n = args.batch_n if args.batch_n is not None else (2000 if args.smoke else 100_000)
    memory_n = args.memory_n if args.memory_n is not None else (20_000 if args.smoke else 1_000_000)
    reps = args.reps if args.reps is not None else (1 if args.smoke else 3)
    brows = batch_rows(chain, batch_n, memory_n, args.seed, args.tol, args.smoke, reps)
    write_csv(out / "batch.csv", BATCH_COLUMNS, brows)
    iter_n = args.iter_n if args.iter_n is not None else (10 if args.smoke else 300)
    write_csv(out / "iterations.csv", ITERATION_COLUMNS, iteration_rows(chain, iter_n, args.seed, args.tol, reps))
    step_rows, step_notes = stepper_ticks(args.smoke)
    write_csv(out / "steps.csv", ("stepper", "rep", "tick", "step_us", "path"), step_rows)
    tables = {name: _read_csv(out / f"{name}.csv") for name in ("summary", "steps", "ratios", "batch", "iterations")}
    write_markdown(out, tables, environment(), notes + step_notes, args)
    print(f"ik_benchmark: {len(rows)} solves in {time.perf_counter() - t_start:.0f} s -> {out}/ik_benchmark.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
