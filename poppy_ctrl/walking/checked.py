"""A walk generated and independently checked, the way the CLI and the experiments produce it."""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, UnknownName, WalkInfeasible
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
BISECTION_TOL = {"com_height": 1e-3, "step": 1e-3, "zmp_margin": 1e-4, "turn_deg": 0.1}  # [m, deg] the limits' grid
MAX_TRIALS = 12  # generations spent looking for one limit (each ~0.1-3 s)
TIMING_DEFAULT = {"single": 0.6, "double": 0.3}  # [s] the scenario schema's defaults (timing: bisected on ticks)
COMMAND_TOL = 1e-9  # [m, rad] footsteps that match a rebuilt walk command to this are that command
COM_HEIGHT_RANGE = (0.2, 0.7)  # [m] the scenario schema's range of motion.com_height
ZMP_MARGIN_MAX = 0.02  # [m] the scenario schema's largest motion.zmp_margin
SCHEMA_ZMP_MARGIN = 0.01  # [m] the scenario schema's default motion.zmp_margin


@dataclass(frozen=True)
class Trial:
    """One generation in the search: the walk if it passed every gate check, else the reason it did not."""

    walk: CheckedWalk | None
    reason: str
    error: Exception | None = None
    standing: bool = False  # a velocity-command walk that takes no step (nothing to check: it stands)

    @property
    def passed(self) -> bool:
        return self.walk is not None or self.standing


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


def _as_command(spec: WalkSpec) -> dict | None:
    """The walk command (:func:`~poppy_ctrl.walking.footsteps.walk_command`'s arguments) whose footsteps ``spec``
    walks, or ``None`` when its footsteps are not one (explicit footsteps, fewer than 2 steps). Read from the
    start stance and the first step, then confirmed by rebuilding every footstep to ``COMMAND_TOL``."""
    from poppy_ctrl.walking.footsteps import walk_command

    left, right, steps = spec.left, spec.right, spec.steps
    half = left.y
    if len(steps) < 2 or not half > 0 or any(abs(v) > COMMAND_TOL for v in (left.x, left.yaw, right.x, right.yaw,
                                                                             right.y + half)):  # fmt: skip
        return None
    first = steps[0]
    turn = first.pose.yaw
    sign = 1.0 if first.side == "left" else -1.0
    off = first.pose.y / math.cos(turn)  # place_beside: y = cos(turn) (sign half + lateral), frame at (length, 0)
    lateral = off - sign * half
    if abs(lateral) < COMMAND_TOL:
        lateral = 0.0
    elif first.side != ("right" if lateral > 0 else "left"):  # a side step starts with the trailing foot
        return None
    cmd = {"steps": len(steps), "length": first.pose.x + math.sin(turn) * off, "width": 2 * half, "turn": turn,
           "lateral": lateral, "first": first.side}  # fmt: skip
    try:
        _, _, rebuilt = walk_command(**cmd)
    except InvalidInput:
        return None

    def gap(a, b) -> float:
        return max(abs(a.pose.x - b.pose.x), abs(a.pose.y - b.pose.y), abs(a.pose.yaw - b.pose.yaw))

    same = all(a.side == b.side and gap(a, b) < COMMAND_TOL for a, b in zip(rebuilt, steps))
    return cmd if same else None


def _with_command(spec: WalkSpec, cmd: dict, **changes) -> WalkSpec:
    """``spec`` walking the walk command ``cmd`` with ``changes`` (e.g. ``turn=``) instead of its footsteps."""
    from poppy_ctrl.walking.footsteps import walk_command

    left, right, steps = walk_command(**{**cmd, **changes})
    return dataclasses.replace(spec, left=left, right=right, steps=tuple(steps))


def refusal(spec: WalkSpec, stepper: str, failed: Trial, generator: WalkGenerator | None = None) -> str:
    """The one-line refusal of ``spec`` (which ``failed``): the parameter to change and its feasible limit, found
    by bisection (the first two parameters found to help, in the order com_height, knee_deg, turn_deg, the step
    size, timing.single, timing.double, zmp_margin), or the failed check when no parameter tried helps (see the
    section comment above)."""
    gen = generator if generator is not None else WalkGenerator(spec.model, stepper=stepper)

    def run(s: WalkSpec) -> Trial:
        try:
            return try_walk(s, stepper, gen)
        except InvalidInput as e:  # a trial value the model cannot take at all (e.g. a CoM out of the legs' reach)
            return Trial(None, str(e), e)

    tried, advice = [], []
    reason = _untried_advice_removed(failed.reason)
    requirement = getattr(failed.error, "requirement", "")
    for name, search in (("com_height", _com_height_advice), ("knee_deg", _knee_advice), ("turn_deg", _turn_advice),
                         ("the step size", _step_advice), ("timing.single", _timing_advice("single")),
                         ("timing.double", _timing_advice("double")), ("zmp_margin", _zmp_margin_advice)):  # fmt: skip
        if len(advice) == MAX_ADVICE:
            break
        if name == "the step size" and any(a.startswith("turn_deg") for a in advice):
            continue  # scaling the footsteps would shrink the same turn again
        found = search(spec, run, requirement)
        if found is None:
            continue
        tried.append(name)
        if found:
            advice.append(found)
    if advice:
        return f"{'; or '.join(advice)}. {reason}"
    none = f" (changing {', '.join(tried)} alone does not make it pass)" if tried else ""
    return f"{reason}{none}"


MAX_ADVICE = 2  # parameters named in one refusal (each a bisection of its own)


# Each search: None when the parameter does not apply to ``spec``, "" when changing it alone does not help,
# else the advice naming the parameter and its limit (every value printed was generated and passed).
def _com_height_advice(spec: WalkSpec, run, requirement: str) -> str | None:
    """The CoM height, when one was asked for: bisect between it and the nominal stance's height (both ends)."""
    if spec.com_height is None:
        return None
    nominal = run(dataclasses.replace(spec, com_height=None))
    if not nominal.passed:
        return ""
    h0 = float(nominal.walk.walk.com_plan[0, 2])
    h = float(spec.com_height)
    grid = BISECTION_TOL["com_height"]

    def at(z: float) -> Trial:
        return run(dataclasses.replace(spec, com_height=z))

    lim = _bisect(at, h0, h, grid, [1])
    far = COM_HEIGHT_RANGE[1] if h < h0 else COM_HEIGHT_RANGE[0]  # the other end of the feasible range
    other = far if at(far).passed else _bisect(at, h0, far, grid, [1])
    lo, hi = sorted((lim, other))
    return (
        f"com_height {h:.3f} m: feasible {lo:.3f}-{hi:.3f} m on the {spec.model} model with these steps and "
        f"timings (nominal {h0:.3f} m; limits found by bisection to {1000 * grid:g} mm)"
    )


def _knee_advice(spec: WalkSpec, run, requirement: str) -> str | None:
    """The nominal knee flexion, when not the default: bisect (1 deg grid) between it and the default."""
    default_knee = WalkSpec.__dataclass_fields__["knee"].default
    if abs(spec.knee - default_knee) <= 1e-9:
        return None
    if not run(dataclasses.replace(spec, knee=default_knee)).passed:
        return ""
    lim = _bisect(lambda k: run(dataclasses.replace(spec, knee=k)), default_knee, spec.knee, math.radians(1), [1])
    side = "least" if spec.knee < default_knee else "most"
    return (
        f"knee_deg {math.degrees(spec.knee):.1f}: the {side} knee flexion these steps and timings allow is "
        f"{math.degrees(lim):.0f} deg on the {spec.model} model (default {math.degrees(default_knee):.0f} "
        f"deg; found by bisection to 1 deg)"
    )


def _turn_advice(spec: WalkSpec, run, requirement: str) -> str | None:
    """A walk command's turn per step: bisect (0.1 deg grid) between no turn and the turn asked for, the
    command's length and side step kept."""
    cmd = _as_command(spec)
    if cmd is None or abs(cmd["turn"]) < COMMAND_TOL:
        return None
    if not run(_with_command(spec, cmd, turn=0.0)).passed:
        return ""
    grid = math.radians(BISECTION_TOL["turn_deg"])
    lim = _bisect(lambda a: run(_with_command(spec, cmd, turn=a)), 0.0, cmd["turn"], grid, [1])
    return (
        f"turn_deg {math.degrees(cmd['turn']):.1f}: the largest turn per step these steps ({cmd['length']:.3f} m) "
        f"and timings allow is {math.degrees(lim):.1f} deg on the {spec.model} model (found by bisection to "
        f"{BISECTION_TOL['turn_deg']:g} deg)"
    )


def _step_advice(spec: WalkSpec, run, requirement: str) -> str | None:
    """The footsteps: scale their displacements towards stepping in place."""
    fwd, side, turn = _stride(spec)
    if not (max(abs(fwd), side) > BISECTION_TOL["step"] or turn > 1e-6):
        return None
    if not run(_scaled_steps(spec, 0.0)).passed:
        return ""
    trials = [1]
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
            f"step of this shape (tried down to {1000 * BISECTION_TOL['step']:g} mm)"
        )
    if turn <= 1e-6 and side <= BISECTION_TOL["step"]:
        return (
            f"length {abs(fwd):.3f} m: the longest step these timings allow is {s * abs(fwd):.3f} m on the "
            f"{spec.model} model (found by bisection to {1000 * BISECTION_TOL['step']:g} mm)"
        )
    return (
        f"{what}: these timings allow {s:.0%} of each footstep's displacement ({s * abs(fwd):.3f} m, "
        f"{s * side:.3f} m, {math.degrees(s * turn):.1f} deg) on the {spec.model} model"
    )


def _timing_advice(key: str):
    """A phase duration (``key``: "single" or "double") other than the schema's default: bisect between the
    default and it on a grid of one control tick."""

    def search(spec: WalkSpec, run, requirement: str) -> str | None:
        value, default = getattr(spec.timing, key), TIMING_DEFAULT[key]
        if abs(value - default) < 1e-9:
            return None
        if not run(dataclasses.replace(spec, timing=dataclasses.replace(spec.timing, **{key: default}))).passed:
            return ""
        tick = 1.0 / spec.rate

        def at(d: float) -> Trial:
            return run(dataclasses.replace(spec, timing=dataclasses.replace(spec.timing, **{key: d})))

        lim = _bisect(at, default, value, tick, [1])
        side = "shortest" if value < default else "longest"
        return (
            f"{key} {value:.2f} s: the {side} {key} support these steps and timings allow is {lim:.2f} s on the "
            f"{spec.model} model (default {default:g} s; found by bisection to one control tick, {tick:g} s)"
        )

    return search


def _zmp_margin_advice(spec: WalkSpec, run, requirement: str) -> str | None:
    """The planner's ZMP margin, when the multibody ZMP is what failed and the margin is below the largest."""
    if requirement != "zmp" or spec.zmp_margin >= ZMP_MARGIN_MAX:
        return None
    hi = run(dataclasses.replace(spec, zmp_margin=ZMP_MARGIN_MAX if spec.zmp_margin >= SCHEMA_ZMP_MARGIN
                                 else SCHEMA_ZMP_MARGIN))  # fmt: skip
    if not hi.passed:
        return ""
    top = hi.walk.walk.spec.zmp_margin
    lim = _bisect(lambda m: run(dataclasses.replace(spec, zmp_margin=m)), top, spec.zmp_margin,
                  BISECTION_TOL["zmp_margin"], [1])  # fmt: skip
    return (
        f"zmp_margin {spec.zmp_margin:.4f} m: the smallest planned ZMP margin that passes is {lim:.4f} m "
        f"(found by bisection to {1000 * BISECTION_TOL['zmp_margin']:g} mm)"
    )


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


# --------------------------------------------------------------------------------------------- velocity commands
COMMAND_GRID = {"vx": 1e-3, "vy": 1e-3, "yaw_rate": 0.1}  # [m/s, m/s, deg/s] the command limits' grid
COMMAND_UNITS = {"vx": "m/s", "vy": "m/s", "yaw_rate": "deg/s"}


def command_walk(model: str, commands, duration: float) -> Trial:
    """Walk the timed velocity ``commands`` (:func:`~poppy_ctrl.walking.engine.parse_commands`: ``(t, vx, vy,
    yaw_rate [rad/s])``) for ``duration`` [s] with the walk engine (inline planner) and check it as the gate does."""
    from poppy_ctrl.exceptions import SolverFailed
    from poppy_ctrl.walking.engine import WalkEngine, run_commands

    try:
        with WalkEngine(model=model) as engine:
            ticks = run_commands(engine, commands, duration)
        if not engine.steps:
            return Trial(None, "", standing=True)
        result = check_generated(engine.walk(ticks))
        result.report.raise_if_failed()
    except SolverFailed as e:
        return Trial(None, str(e), e)
    return Trial(result, "")


def command_refusal(model: str, commands, duration: float, failed: Trial) -> str:
    """The one-line refusal of a velocity-command walk that ``failed``: the command parameter (vx, vy or yaw_rate
    of one segment) to change and the largest value of it that passes, found by bisection between 0 and the value
    asked (the others kept), trying the segment in effect when the failed check happened first, then the earlier
    ones; else the failed check, saying what was tried."""
    reason = failed.reason
    t_fail = getattr(failed.error, "time", None)
    starts = [c[0] for c in commands]
    now = max((i for i, t0 in enumerate(starts) if t_fail is None or t0 <= t_fail + 1e-9), default=0)
    tried = []
    for i in range(now, -1, -1):  # the command acts from the next step on: the earlier segments may be the cause
        for j, name in enumerate(("vx", "vy", "yaw_rate")):
            value = commands[i][1 + j]
            if value == 0.0:
                continue
            tried.append(f"segment {i + 1}'s {name}")

            def at(v: float, i=i, j=j) -> Trial:
                changed = list(commands[i])
                changed[1 + j] = v
                return command_walk(model, [*commands[:i], tuple(changed), *commands[i + 1 :]], duration)

            if not at(0.0).passed:
                continue
            scale = math.radians(1.0) if name == "yaw_rate" else 1.0  # the grid in the CLI's units
            grid = COMMAND_GRID[name] * scale
            lim = _bisect(at, 0.0, value, grid, [1])
            unit = COMMAND_UNITS[name]
            return (
                f"--command segment {i + 1} (from {starts[i]:g} s) {name} {value / scale:.{_digits(name)}f} {unit}: "
                f"the fastest {name} of it that passes is {lim / scale:.{_digits(name)}f} {unit} on the {model} model "
                f"(found by bisection to {COMMAND_GRID[name]:g} {unit}). {reason}"
            )
    none = f" (changing {', '.join(tried)} alone does not make it pass)" if tried else ""
    return f"{reason}{none}"


def _digits(name: str) -> int:
    return 1 if name == "yaw_rate" else 3


def raise_command_refusal(model: str, commands, duration: float, result: CheckedWalk) -> None:
    """Raise the :class:`~poppy_ctrl.exceptions.WalkInfeasible` of a command walk whose checks failed (``result``)
    with the one-line :func:`command_refusal`; return if it passed."""
    try:
        result.report.raise_if_failed()
    except WalkInfeasible as e:
        e.args = (command_refusal(model, commands, duration, Trial(None, str(e), e)), *e.args[1:])
        raise
