"""Swing-foot trajectory optimisation: :class:`SwingPlanner` turns a :class:`SwingRequest` into a
validated :class:`SwingPlan` (or raises a typed error).

Pipeline of :meth:`SwingPlanner.plan`:

1. endpoint poses: the flattest in-limit configurations putting the sole at the start and end
   positions (:mod:`flat_ik`); unreachable or not reachable flat-footed -> :class:`InvalidInput`;
2. initial guess: *cold* = the baseline swing (:mod:`baseline`) tracked at the knots; *warm* = the
   previous plan's NLP solution and multipliers (``warm_from``), on the same prebuilt NLP;
3. the NLP (:mod:`transcription`), solved by ``solver`` (fatrop by default), falling back to a cold
   solve and then to the ``fallback`` solver (IPOPT) when a solve fails;
4. independent validation with Pinocchio at 1 kHz (:mod:`validate`); a solve that fails every attempt
   or a result that fails validation raises :class:`TrajectoryInfeasible` naming the requirement.

NLPs are built once per (side, number of terrain bars, solver) and cached in the planner, so a planner
re-used for many steps pays the CasADi build (~0.2 s) once.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, TrajectoryInfeasible, UnknownName
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.trajopt.baseline import TRACKERS, SwingCurve, Tracker, track, yaw_of
from poppy_ctrl.trajopt.flat_ik import FlatFootIK
from poppy_ctrl.trajopt.request import SwingRequest
from poppy_ctrl.trajopt.trajectory import PiecewiseJerkTrajectory
from poppy_ctrl.trajopt.transcription import SOLVERS, NLPSolution, SwingNLP
from poppy_ctrl.trajopt.validate import DEFAULT_RATE, ValidationReport, endpoint_allowance, validate

REACH_TOL = 1e-6  # [m] the flat IK must put the sole this close to a requested endpoint
START_MATCH_TOL = 1e-3  # [m] a given q_start must put the sole this close to the requested start
NLP_TILT_MARGIN = np.radians(0.05)  # [rad] the NLP's tilt cone is this much tighter than requested
MAX_REPAIRS = 2  # re-solves with enlarged margins after a validation failure between checkpoints
# Validation failures a larger NLP margin can fix (they happen between the NLP's checkpoints).
REPAIRABLE = ("flatness", "ground", "sole corners", "obstacles")
# Which requirement a violated NLP row block stands for (messages name these).
REQUIREMENTS = {
    "dynamics": "a converged swing (the solver stopped before closing the shooting gaps)",
    "start": "the start pose at rest",
    "end": "the end pose at rest",
    "joint limits": "the joint limits",
    "speed limits": "the motor speed limits (try a longer duration)",
    "tilt": "flatness (the sole normal within the tilt tolerance)",
    "ground": "staying above the ground",
    "sole corners": "keeping the sole corners above the ground",
    "clearance": "the mid-swing clearance",
    "convergence": "convergence (no constraint is violated but the solver did not finish)",
}
# Typical size of a meaningful violation per NLP row block (m, rad, cos, tau-speed) to compare blocks.
VIOLATION_SCALE = {
    "clearance": 1e-3,
    "ground": 1e-3,
    "sole": 1e-3,
    "obstacle": 1e-3,
    "tilt": 1e-4,
    "joint": 1e-3,
    "speed": 1e-2,
}


@dataclass(frozen=True)
class SwingOptions:
    """Numerical settings of the planner.

    Attributes:
        intervals: shooting intervals N (even; mid-swing is a knot).
        checkpoints: extra pose checks inside each interval (between knots).
        solver: NLP solver tried first (``"fatrop"`` or ``"ipopt"``).
        fallback: solver tried when the first fails (``None``: none).
        tracker: baseline IK (``"qp"``: the project's QP IK; ``"flat"``: the flat-foot IK).
        validate_rate: validation sampling rate [Hz].
        refine_intervals: intervals of a second, finer transcription tried when every solve at
            ``intervals`` fails (``None``: no second try).
        tilt_weight: weight of the flatness regulariser added to the jerk cost (normalised units, see
            :mod:`transcription`): keeps the sole as flat as the endpoints allow instead of riding the
            edge of the tilt cone.
    """

    intervals: int = 12
    checkpoints: int = 1
    solver: str = "fatrop"
    fallback: str | None = "ipopt"
    tracker: str = "qp"
    validate_rate: float = DEFAULT_RATE
    tilt_weight: float = 5e4
    refine_intervals: int | None = 20

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise UnknownName("NLP solver", self.solver, SOLVERS)
        if self.fallback is not None and self.fallback not in SOLVERS:
            raise UnknownName("fallback NLP solver", self.fallback, SOLVERS)
        if self.tracker not in TRACKERS:
            raise UnknownName("baseline tracker", self.tracker, TRACKERS)
        for name in ("intervals", "refine_intervals"):
            v = getattr(self, name)
            if v is None and name == "refine_intervals":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or v < 4 or v % 2:
                raise InvalidInput(f"{name} = {v!r} must be an even integer >= 4")
        if not isinstance(self.checkpoints, int) or self.checkpoints < 0:
            raise InvalidInput(f"checkpoints = {self.checkpoints!r} must be an integer >= 0")


@dataclass(frozen=True)
class Margins:
    """Safety margins of the NLP inside the requirements: tilt [rad], heights [m]."""

    tilt: float = NLP_TILT_MARGIN
    height: float = 0.0

    @staticmethod
    def repairable(failed) -> bool:
        return all(c.name in REPAIRABLE for c in failed)

    def enlarged(self, failed) -> Margins:
        names = {c.name for c in failed}
        tilt = 4.0 * self.tilt if "flatness" in names else self.tilt
        worst = max((abs(c.value) for c in failed if c.name in ("ground", "sole corners", "obstacles")), default=0.0)
        height = self.height + 2.0 * worst + 5e-4 if worst > 0 else self.height
        return Margins(tilt, height)


@dataclass(frozen=True)
class Attempt:
    """One NLP solve: which solver, from which guess, and how it went."""

    solver: str
    start: str  # "warm", "cold" or "repair" (re-solve with larger margins after a validation failure)
    success: bool
    status: str
    iterations: int
    time_s: float
    intervals: int = 0


@dataclass(frozen=True)
class SwingPlan:
    """A validated swing.

    Attributes:
        request: what was asked.
        trajectory: the joint trajectory (evaluate q, qd, qdd and the sole pose at any t).
        q_start, q_end: endpoint configurations [rad].
        report: the independent validation (every check passed).
        attempts: the NLP solves made, the last one successful.
        timings: wall times [s]: ``endpoints``, ``baseline`` (0 when warm), ``nlp`` (all attempts),
            ``total`` (all of :meth:`SwingPlanner.plan` except validation) and ``validation``.
    """

    request: SwingRequest
    trajectory: PiecewiseJerkTrajectory
    q_start: np.ndarray
    q_end: np.ndarray
    report: ValidationReport
    attempts: tuple[Attempt, ...]
    timings: dict[str, float]
    solution: NLPSolution = field(repr=False)
    nlp_key: tuple = field(repr=False)

    @property
    def solver(self) -> str:
        return self.attempts[-1].solver

    @property
    def warm(self) -> bool:
        return self.attempts[-1].start == "warm"


class SwingPlanner:
    """Plans swings for both legs of one robot model (pelvis -> ``l_sole``/``r_sole`` chains)."""

    def __init__(self, robot: RobotModel | None = None, options: SwingOptions | None = None):
        self.robot = RobotModel.default() if robot is None else robot
        self.options = SwingOptions() if options is None else options
        self._chains: dict[str, object] = {}
        self._ik: dict[str, FlatFootIK] = {}
        self._trackers: dict[str, Tracker] = {}
        self._nlps: dict[tuple, SwingNLP] = {}

    # ------------------------------------------------------------------ cached pieces
    def chain(self, side: str):
        if side not in self._chains:
            self._chains[side] = self.robot.chain("pelvis", P.SIDE_PREFIX[side] + "sole")
        return self._chains[side]

    def flat_ik(self, side: str) -> FlatFootIK:
        if side not in self._ik:
            self._ik[side] = FlatFootIK(self.chain(side))
        return self._ik[side]

    def tracker(self, side: str) -> Tracker:
        if side not in self._trackers:
            self._trackers[side] = Tracker(self.chain(side), self.options.tracker)
        return self._trackers[side]

    def nlp(self, side: str, n_bars: int, solver: str, intervals: int | None = None) -> SwingNLP:
        """The prebuilt NLP for this structure (built on first use, ~0.1-0.2 s)."""
        o = self.options
        intervals = o.intervals if intervals is None else intervals
        key = (side, n_bars, solver, intervals)
        if key not in self._nlps:
            self._nlps[key] = SwingNLP(
                self.chain(side), intervals=intervals, n_bars=n_bars, checkpoints=o.checkpoints, solver=solver
            )
        return self._nlps[key]

    # ------------------------------------------------------------------ steps of the pipeline
    def endpoint(self, request: SwingRequest, which: str, q_guess: np.ndarray | None = None) -> np.ndarray:
        """Flattest configuration for the request's ``"start"`` or ``"end"`` sole position."""
        ik = self.flat_ik(request.side)
        target = request.start if which == "start" else request.end
        yaw = request.start_yaw if which == "start" else request.end_yaw
        best = None
        for g in [q_guess, None] if q_guess is not None else [None]:
            res = ik.solve(target, yaw, q0=g)
            if best is None or (res.position_error, res.tilt) < (best.position_error, best.tilt):
                best = res
            if res.position_error <= REACH_TOL and res.tilt <= request.tilt_tol:
                break
        what = f"{which} sole position {np.round(target, 4).tolist()} m"
        if best.position_error > REACH_TOL:
            raise InvalidInput(
                f"{what} is out of reach of the {request.side} leg within its joint limits "
                f"(the closest flat-foot pose misses it by {best.position_error * 1000:.1f} mm)"
            )
        if best.yaw_error > 1e-6:
            raise InvalidInput(f"{what} cannot be reached with the requested {which} yaw {yaw} rad")
        if best.tilt > request.tilt_tol:
            raise InvalidInput(
                f"{what} needs the sole tilted {np.degrees(best.tilt):.2f} deg > the tolerance "
                f"{np.degrees(request.tilt_tol):.2f} deg: with no ankle roll, a lateral offset from under the hip "
                "comes only from rolling the whole leg (or, ahead/behind the hip, from a yaw)"
            )
        return best.q

    def endpoints(self, request: SwingRequest, warm_from: SwingPlan | None = None):
        """(request, q_start, q_end); ``request.q_start`` overrides the start IK."""
        chain = self.chain(request.side)
        if request.q_start is not None:
            q0 = request.q_start
            if q0.shape != (chain.n,):
                raise InvalidInput(
                    f"q_start has {q0.size} angles; the {request.side} leg has joints {chain.joint_names}"
                )
            if not chain.within_limits(q0, 1e-9):
                raise InvalidInput(
                    f"q_start {np.round(q0, 6).tolist()} rad is outside the joint limits of {chain.joint_names}"
                )
            q0 = chain.clamp(q0)
            M = chain.placement(q0)
            err = float(np.linalg.norm(M.translation - request.start))
            if err > START_MATCH_TOL:
                raise InvalidInput(
                    f"q_start puts the sole at {np.round(M.translation, 4).tolist()} m, {err * 1000:.1f} mm from "
                    f"the requested start {np.round(request.start, 4).tolist()} m (allowed: 1 mm)"
                )
            tilt = float(np.arccos(np.clip(M.rotation[2, 2], -1, 1)))
            if tilt > request.tilt_tol:
                raise InvalidInput(
                    f"q_start tilts the sole {np.degrees(tilt):.2f} deg > tilt_tol {np.degrees(request.tilt_tol):.2f}"
                )
            request = dataclasses.replace(request, start=M.translation.copy())
        else:
            g = warm_from.q_start if warm_from is not None and warm_from.request.side == request.side else None
            q0 = self.endpoint(request, "start", g)
        g = warm_from.q_end if warm_from is not None and warm_from.request.side == request.side else None
        q1 = self.endpoint(request, "end", g)
        return request, q0, q1

    def initial_guess(self, request: SwingRequest, nlp: SwingNLP, q_start: np.ndarray, q_end: np.ndarray):
        """The baseline swing tracked at the knots, as an NLP primal vector (normalised time)."""
        chain = self.chain(request.side)
        curve = SwingCurve.for_request(
            request, yaw_of(chain.placement(q_start).rotation), yaw_of(chain.placement(q_end).rotation)
        )
        N = nlp.N
        times = np.linspace(0.0, request.duration, N + 1)
        qs = track(curve, times, self.tracker(request.side), q_start)
        qs[-1] = q_end
        h = 1.0 / N
        v = np.gradient(qs, h, axis=0)
        a = np.gradient(v, h, axis=0)
        v[[0, -1]] = 0.0
        a[[0, -1]] = 0.0
        x = np.hstack([qs, v, a])
        j = np.diff(a, axis=0) / h
        return nlp.pack(x, j)

    def _parameters(self, nlp: SwingNLP, request: SwingRequest, q_start, q_end, margins: Margins) -> np.ndarray:
        chain = self.chain(request.side)
        bars = [(b.x0, b.x1, b.height) for b in request.terrain()]
        tilt = max(request.tilt_tol - margins.tilt, 0.5 * request.tilt_tol)
        allowance = endpoint_allowance(chain, q_start, q_end)
        return nlp.parameters(
            q_start,
            q_end,
            request.ground_z,
            allowance,
            tilt,
            request.clearance_z,
            bars,
            self.options.tilt_weight,
            margins.height,
            (chain.placement(q_start).rotation[:2, 2], chain.placement(q_end).rotation[:2, 2]),
        )

    def _solve(
        self,
        request,
        q_start,
        q_end,
        margins: Margins,
        warm_from: SwingPlan | None,
        attempts: list,
        intervals: int | None = None,
    ):
        """Try (warm, then cold) x (solver, then fallback) until one succeeds.

        Returns (nlp, solution, baseline time [s]); raises :class:`TrajectoryInfeasible` if all fail.
        """
        n_bars = len(request.terrain())
        order = [self.options.solver]
        if self.options.fallback not in (None, self.options.solver):
            order.append(self.options.fallback)
        t_baseline = 0.0
        w_cold = None
        res = None
        for solver in order:
            nlp = self.nlp(request.side, n_bars, solver, intervals)
            p = self._parameters(nlp, request, q_start, q_end, margins)
            warm_ok = warm_from is not None and warm_from.nlp_key == (request.side, n_bars, nlp.N)
            for start in ("warm", "cold") if warm_ok else ("cold",):
                if start == "warm":
                    ws = warm_from.solution
                    res = nlp.solve(p, request.duration, ws.w, ws.lam_g, ws.lam_x)
                else:
                    if w_cold is None:
                        tb = time.perf_counter()
                        w_cold = self.initial_guess(request, nlp, q_start, q_end)
                        t_baseline += time.perf_counter() - tb
                    res = nlp.solve(p, request.duration, w_cold)
                attempts.append(Attempt(solver, start, res.success, res.status, res.iterations, res.time_s, nlp.N))
                if res.success:
                    return nlp, res, t_baseline
        raise self._infeasible(request, attempts, res)

    # ------------------------------------------------------------------ the whole plan
    def plan(self, request: SwingRequest, warm_from: SwingPlan | None = None) -> SwingPlan:
        """A validated swing for ``request``; ``warm_from`` (a neighbouring plan) warm-starts the NLP.

        If the validation finds a requirement violated between the NLP's checkpoints, the NLP is
        re-solved from its own solution with that requirement's margin enlarged (at most
        ``MAX_REPAIRS`` times) before giving up.
        """
        if not isinstance(request, SwingRequest):
            raise InvalidInput(f"request {request!r} is not a SwingRequest")
        t0 = time.perf_counter()
        request, q_start, q_end = self.endpoints(request, warm_from)
        t_end = time.perf_counter()
        attempts: list[Attempt] = []
        margins = Margins()
        try:
            nlp, res, t_baseline = self._solve(request, q_start, q_end, margins, warm_from, attempts)
        except TrajectoryInfeasible:
            refine = self.options.refine_intervals
            if refine is None or refine == self.options.intervals:
                raise
            # A request at the edge of feasibility may need a finer transcription: one more try.
            nlp, res, t_baseline = self._solve(request, q_start, q_end, margins, None, attempts, refine)
        chain = self.chain(request.side)
        t_val = 0.0
        for repair in range(MAX_REPAIRS + 1):
            traj = PiecewiseJerkTrajectory.from_normalised(chain, request.duration, res.x, res.j)
            tv = time.perf_counter()
            report = validate(traj, request, q_start, q_end, rate=self.options.validate_rate)
            t_val += time.perf_counter() - tv
            if report.ok:
                break
            failed = report.failed
            if repair == MAX_REPAIRS or not margins.repairable(failed):
                raise TrajectoryInfeasible(
                    f"the {attempts[-1].solver} solution fails validation: " + "; ".join(str(c) for c in failed),
                    status=attempts[-1].status,
                    requirement=failed[0].name,
                    violations={c.name: c.value for c in failed},
                )
            margins = margins.enlarged(failed)
            p = self._parameters(nlp, request, q_start, q_end, margins)
            res = nlp.solve(p, request.duration, res.w, res.lam_g, res.lam_x)
            attempts.append(
                Attempt(nlp.solver_name, "repair", res.success, res.status, res.iterations, res.time_s, nlp.N)
            )
            if not res.success:
                raise self._infeasible(request, attempts, res)
        timings = {
            "endpoints": t_end - t0,
            "baseline": t_baseline,
            "nlp": sum(a.time_s for a in attempts),
            "total": time.perf_counter() - t0 - t_val,
            "validation": t_val,
        }
        key = (request.side, len(request.terrain()), nlp.N)
        return SwingPlan(request, traj, q_start, q_end, report, tuple(attempts), timings, res, key)

    def _infeasible(self, request: SwingRequest, attempts: list[Attempt], res: NLPSolution) -> TrajectoryInfeasible:
        """The error for a failed solve, naming the requirement the last iterate violates most."""
        viol = {k: v for k, v in res.violations.items() if v > 1e-6}
        # Requirements before numerical blocks; among them the largest violation relative to its scale.
        physical = {k: v / VIOLATION_SCALE.get(k.split(" ")[0], 1e-3) for k, v in viol.items()}
        physical = {k: v for k, v in physical.items() if k not in ("dynamics", "start", "end")}
        if physical:
            name = max(physical, key=physical.get)
        else:
            name = max(viol, key=viol.get) if viol else "convergence"
        req = f"clearing {name} of the terrain" if name.startswith("obstacle") else REQUIREMENTS.get(name, name)
        tried = ", ".join(f"{a.solver} N={a.intervals} ({a.start}): {a.status}" for a in attempts)
        return TrajectoryInfeasible(
            f"no {request.side} swing from {np.round(request.start, 4).tolist()} "
            f"to {np.round(request.end, 4).tolist()} m in {request.duration} s with {request.clearance} m "
            f"clearance: {req} could not be met [{tried}]",
            status=attempts[-1].status,
            requirement=name,
            violations=viol,
        )


_DEFAULT_PLANNER: SwingPlanner | None = None


def plan_swing(request: SwingRequest, warm_from: SwingPlan | None = None) -> SwingPlan:
    """Plan with a module-level :class:`SwingPlanner` on the default model (built on first use)."""
    global _DEFAULT_PLANNER
    if _DEFAULT_PLANNER is None:
        _DEFAULT_PLANNER = SwingPlanner()
    return _DEFAULT_PLANNER.plan(request, warm_from)
