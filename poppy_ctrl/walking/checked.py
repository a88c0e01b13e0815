"""A walk generated and independently checked, the way the CLI and the experiments produce it."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.walking.checks import WalkReport, check_walk
from poppy_ctrl.walking.generator import GeneratedWalk, WalkGenerator, WalkSpec
from poppy_ctrl.walking.trajectory import WalkTrajectory

ZMP_MARGIN = 0.005  # [m] the multibody ZMP at least 5 mm inside the support polygon
TORQUE_RATIO_MAX = 0.7  # peak |torque| / stall torque per joint (issue 9)
STEPPERS = ("qp", "placo")  # whole-body tracker per tick: ours or Placo's


@dataclass(frozen=True)
class CheckedWalk:
    walk: GeneratedWalk
    trajectory: WalkTrajectory
    report: WalkReport

    def summary(self, name: str, stepper: str) -> dict:
        """The JSON report: the walk's figures and the checker's report (without per-sample series)."""
        w = self.walk
        distance = math.hypot(*(w.com_plan[-1, :2] - w.com_plan[0, :2]))
        return {
            "scenario": name,
            "model": w.spec.model,
            "stepper": stepper,
            "duration_s": float(w.t[-1]),
            "steps": len(w.spec.steps),
            "distance_m": distance,
            "speed_m_s": distance / float(w.t[-1]),
            "generation_s": w.timings["total"],
            "real_time_factor": float(w.t[-1]) / w.timings["total"],
            **self.report.to_dict(series=False),
        }


def checked_walk(spec: WalkSpec, stepper: str = "qp", generator: WalkGenerator | None = None) -> CheckedWalk:
    """Generate ``spec`` and check it; the report may have failed checks (``report.raise_if_failed()``)."""
    if not isinstance(spec, WalkSpec):
        what = "a file name: load it with poppy_ctrl.scenarios.walk.load_walk_scenario(path).spec" if isinstance(
            spec, str | Path) else type(spec).__name__  # fmt: skip
        raise InvalidInput(f"spec must be a WalkSpec; got {what}")
    if not isinstance(stepper, str) or stepper not in STEPPERS:
        raise UnknownName("stepper", stepper, STEPPERS)
    if generator is not None and not isinstance(generator, WalkGenerator):
        raise InvalidInput(f"generator must be a WalkGenerator or None; got {type(generator).__name__}")
    reuse = generator is not None and generator.model == spec.model and generator.stepper == stepper
    gen = generator if reuse else WalkGenerator(spec.model, stepper=stepper)
    return check_generated(gen.generate(spec))


def check_generated(walk: GeneratedWalk) -> CheckedWalk:
    """Check a generated walk (ours, or Placo's pattern generator's) as :func:`checked_walk` does."""
    traj = WalkTrajectory(walk.t, tuple(walk.phase), walk.q, tuple(walk.robot.model.names[2:]), walk.zmp_plan,
                          walk.spec.clearance)  # fmt: skip
    report = check_walk(traj, walk.robot, zmp_margin=ZMP_MARGIN, torque_ratio_max=TORQUE_RATIO_MAX)
    return CheckedWalk(walk, traj, report)


# --------------------------------------------------------------------------------------------- honest refusals
# A walk that cannot be made is refused with one line naming the parameter to change and the feasible limit
# nearby, found by bisection on that parameter (each trial: generate + the gate's checks), or, when no
# parameter of the request is found to help, the failed check with its time and joint/foot. Nothing is
# advised that was not tried.
BISECTION_TOL = {"com_height": 1e-3, "step": 1e-3, "zmp_margin": 1e-4}  # [m] the limits' grid (resolution)
MAX_TRIALS = 12  # generations spent looking for a limit (each ~0.5-3 s)
COM_HEIGHT_RANGE = (0.2, 0.7)  # [m] the scenario schema's range of motion.com_height
ZMP_MARGIN_MAX = 0.02  # [m] the scenario schema's largest motion.zmp_margin
SCHEMA_ZMP_MARGIN = 0.01  # [m] the scenario schema's default motion.zmp_margin


@dataclass(frozen=True)
class Trial:
    """One generation in the search: the walk if it passed every gate check, else the reason it did not."""

    walk: CheckedWalk | None
    reason: str
    error: Exception | None = None

    @property
    def passed(self) -> bool:
        return self.walk is not None


def try_walk(spec: WalkSpec, stepper: str = "qp", generator: WalkGenerator | None = None) -> Trial:
    """Generate and check ``spec``: a :class:`Trial` that passed, or why not (a failed check, an infeasible plan)."""
    from poppy_ctrl.exceptions import SolverFailed

    try:
        result = checked_walk(spec, stepper, generator)
    except SolverFailed as e:  # TrajectoryInfeasible (an infeasible CoM plan, a pelvis yaw beyond hip_z) or a QP
        return Trial(None, str(e), e)
    try:
        result.report.raise_if_failed()
    except SolverFailed as e:  # WalkInfeasible: a failed gate check
        return Trial(None, str(e), e)
    return Trial(result, "")


def _bisect(make, good: float, bad: float, grid: float, trials: list[int]) -> float:
    """The value nearest ``bad`` known to pass (``make(good)`` passes, ``make(bad)`` does not), searched on
    multiples of ``grid`` (so that the value printed is the value tried) within ``MAX_TRIALS`` generations."""
    while trials[0] < MAX_TRIALS:
        mid = round(0.5 * (good + bad) / grid) * grid
        if abs(mid - good) < 0.5 * grid or abs(mid - bad) < 0.5 * grid:
            break
        trials[0] += 1
        if make(mid).passed:
            good = mid
        else:
            bad = mid
    return good


def _scaled_steps(spec: WalkSpec, s: float) -> WalkSpec:
    """``spec`` with every footstep's displacement from its foot's start pose scaled by ``s`` (0: in place)."""
    from poppy_ctrl.walking.footsteps import Footstep, SolePose

    start = {"left": spec.left, "right": spec.right}

    def scaled(f: Footstep) -> Footstep:
        a = start[f.side]
        return Footstep(f.side, SolePose(a.x + s * (f.pose.x - a.x), a.y + s * (f.pose.y - a.y),
                                         a.yaw + s * (f.pose.yaw - a.yaw)))  # fmt: skip

    return dataclasses.replace(spec, steps=tuple(scaled(f) for f in spec.steps))


def _stride(spec: WalkSpec) -> tuple[float, float, float]:
    """The largest per-step advance forward [m], sideways [m] and turn [rad] between successive footsteps (in the
    frame of the previous footstep, the start stance first); the widths between the feet are left out."""
    poses = [(spec.left if spec.steps[0].side == "right" else spec.right), *(f.pose for f in spec.steps)]
    fwd = side = turn = 0.0
    for a, b in itertools.pairwise(poses):
        c, s_ = math.cos(a.yaw), math.sin(a.yaw)
        dx, dy = b.x - a.x, b.y - a.y
        fwd = max(fwd, abs(c * dx + s_ * dy))
        side = max(side, abs(abs(-s_ * dx + c * dy) - abs(spec.left.y - spec.right.y)))
        turn = max(turn, abs(math.remainder(b.yaw - a.yaw, 2 * math.pi)))
    return fwd, side, turn


def refusal(spec: WalkSpec, stepper: str, failed: Trial, generator: WalkGenerator | None = None) -> str:
    """The one-line refusal of ``spec`` (which ``failed``): the parameter to change and its feasible limit, found
    by bisection, or the failed check when no parameter tried helps (see the section comment above)."""
    gen = generator if generator is not None else WalkGenerator(spec.model, stepper=stepper)
    trials = [0]

    def run(s: WalkSpec) -> Trial:
        try:
            return try_walk(s, stepper, gen)
        except InvalidInput as e:  # a trial value the model cannot take at all (e.g. a CoM out of the legs' reach)
            return Trial(None, str(e), e)

    tried = []
    reason = _untried_advice_removed(failed.reason)
    # 1. the CoM height, when one was asked for: bisect between it and the nominal stance's height
    if spec.com_height is not None:
        tried.append("com_height")
        nominal = run(dataclasses.replace(spec, com_height=None))
        trials[0] += 1
        if nominal.passed:
            h0 = float(nominal.walk.walk.com_plan[0, 2])
            h = float(spec.com_height)
            grid = BISECTION_TOL["com_height"]

            def at(z: float) -> Trial:
                return run(dataclasses.replace(spec, com_height=z))

            lim = _bisect(at, h0, h, grid, trials)
            far = COM_HEIGHT_RANGE[1] if h < h0 else COM_HEIGHT_RANGE[0]  # the other end of the feasible range
            trials = [1]  # its own budget
            other = far if at(far).passed else _bisect(at, h0, far, grid, trials)
            lo, hi = sorted((lim, other))
            return (
                f"com_height {h:.3f} m: feasible {lo:.3f}-{hi:.3f} m on the {spec.model} model with these steps and "
                f"timings (nominal {h0:.3f} m; limits found by bisection to {1000 * grid:g} mm). {reason}"
            )
    # 1b. the nominal knee flexion, when not the default: bisect (1 deg grid) between it and the default
    default_knee = WalkSpec.__dataclass_fields__["knee"].default
    if abs(spec.knee - default_knee) > 1e-9:
        tried.append("knee_deg")
        nominal = run(dataclasses.replace(spec, knee=default_knee))
        trials[0] += 1
        if nominal.passed:
            lim = _bisect(lambda k: run(dataclasses.replace(spec, knee=k)), default_knee, spec.knee, math.radians(1),
                          trials)  # fmt: skip
            side = "least" if spec.knee < default_knee else "most"
            return (
                f"knee_deg {math.degrees(spec.knee):.1f}: the {side} knee flexion these steps and timings allow is "
                f"{math.degrees(lim):.0f} deg on the {spec.model} model (default {math.degrees(default_knee):.0f} "
                f"deg; found by bisection to 1 deg). {reason}"
            )
    # 2. the planner's ZMP margin, when the multibody ZMP is what failed and the margin is below the default
    requirement = getattr(failed.error, "requirement", "")
    if requirement == "zmp" and spec.zmp_margin < ZMP_MARGIN_MAX:
        tried.append("zmp_margin")
        hi = run(dataclasses.replace(spec, zmp_margin=ZMP_MARGIN_MAX if spec.zmp_margin >= SCHEMA_ZMP_MARGIN
                                     else SCHEMA_ZMP_MARGIN))  # fmt: skip
        trials[0] += 1
        if hi.passed:
            top = hi.walk.walk.spec.zmp_margin
            lim = _bisect(lambda m: run(dataclasses.replace(spec, zmp_margin=m)), top, spec.zmp_margin,
                          BISECTION_TOL["zmp_margin"], trials)  # fmt: skip
            return (
                f"zmp_margin {spec.zmp_margin:.4f} m: the smallest planned ZMP margin that passes is {lim:.4f} m "
                f"(found by bisection to {1000 * BISECTION_TOL['zmp_margin']:g} mm). {reason}"
            )
    # 3. the footsteps: scale their displacements towards stepping in place
    fwd, side, turn = _stride(spec)
    if max(abs(fwd), side) > BISECTION_TOL["step"] or turn > 1e-6:
        tried.append("the step size")
        in_place = run(_scaled_steps(spec, 0.0))
        trials[0] += 1
        if in_place.passed:
            big = max(abs(fwd), side)
            if big > BISECTION_TOL["step"]:  # bisect the largest advance itself, on a 1 mm grid
                step = _bisect(lambda d: run(_scaled_steps(spec, d / big)), 0.0, big, BISECTION_TOL["step"], trials)
                s = step / big
            else:  # a turn on the spot: bisect the fraction of the turn
                s = _bisect(lambda k: run(_scaled_steps(spec, k)), 0.0, 1.0, 0.01, trials)
            what = f"steps of up to {abs(fwd):.3f} m forward, {side:.3f} m sideways and {math.degrees(turn):.1f} deg"
            if s == 0.0:
                return (
                    f"{what}: with these timings only stepping in place passes on the {spec.model} model, no smaller "
                    f"step of this shape (tried down to {1000 * BISECTION_TOL['step']:g} mm). {reason}"
                )
            if turn <= 1e-6 and side <= BISECTION_TOL["step"]:
                return (
                    f"length {abs(fwd):.3f} m: the longest step these timings allow is {s * abs(fwd):.3f} m on the "
                    f"{spec.model} model (found by bisection to {1000 * BISECTION_TOL['step']:g} mm). {reason}"
                )
            return (
                f"{what}: these timings allow {s:.0%} of each footstep's displacement ({s * abs(fwd):.3f} m, "
                f"{s * side:.3f} m, {math.degrees(s * turn):.1f} deg) on the {spec.model} model. {reason}"
            )
    none = f" (changing {', '.join(tried)} alone does not make it pass)" if tried else ""
    return f"{reason}{none}"


UNTRIED_ADVICE = (": lengthen the phases or reduce the margin",)  # the CoM plan's advice, which often does not help


def _untried_advice_removed(reason: str) -> str:
    """``reason`` without advice nothing here tried (the CoM plan's; the refusal says what was tried)."""
    for text in UNTRIED_ADVICE:
        reason = reason.replace(text, "")
    return reason


def walk_or_refuse(spec: WalkSpec, stepper: str = "qp", generator: WalkGenerator | None = None) -> CheckedWalk:
    """:func:`checked_walk` that passed every check, else :class:`~poppy_ctrl.exceptions.WalkInfeasible` (or the
    generation's :class:`~poppy_ctrl.exceptions.TrajectoryInfeasible`) with the one-line :func:`refusal`."""
    trial = try_walk(spec, stepper, generator)
    if trial.passed:
        return trial.walk
    message = refusal(spec, stepper, trial, generator)
    e = trial.error
    e.args = (message, *e.args[1:])
    raise e
