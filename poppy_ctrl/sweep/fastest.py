"""The fastest robust forward walk: a search of a forward walk's gait for the fastest that meets target A.

Target A (issue 15): the walk passes every check of the generator's gate (:func:`poppy_ctrl.walking.checked
.checked_walk`), and in MuJoCo, closed loop on the estimated state at the recommended gains (P 48 on every
joint, :func:`poppy_ctrl.walking.gains.recommended_gains`) under both servo models (``m1``, ``m6``), it stays
up unpushed and survives a 5 N, 0.1 s push on the pelvis at mid single support (the second) forward,
backward, outward and inward: :func:`poppy_ctrl.sim.robustness.verdict_runs`, whose ``stop_early`` lets a
search stop at the first failure; with ``stop_early=False`` :func:`target_a` gives the same verdict as
:func:`poppy_ctrl.sim.robustness.verdict` (``tests/test_fastest_walk.py``).

``sensing``: the estimator reads the joint encoders only (``"encoders"``) or also the pelvis IMU (``"imu"``,
:class:`poppy_ctrl.sim.sensors.ImuSpec`, seed 0 as in the benchmark).

The speed of a walk is the robot's, not the plan's: its simulated steady-state speed
(:func:`poppy_ctrl.sweep.task.steady_speed`, the CoM from the first to the last single support of the unpushed run),
the slower of the two servo models (under m6 the step adjustment shortens the steps of some gaits to half the
plan's). The search (:func:`search`) tries the gaits (:class:`Gait`: step length, single and double support,
optionally the stance (the CoM height or the knee flexion, which replaces the base file's own) and the swing
clearance, in place of the base walk file's) in order of their planned steady-state speed ``length / (single +
double)``, fastest first: each is generated and checked, then run under ``m1``, then ``m6`` (a servo model only when
the one before passed; a verdict stops at its first failed push), and a gait whose unpushed run is no faster than
the best walk found so far gets no pushes (``Trial.slower``). With ``max_heat`` (the benchmark's :data:`HEAT_MAX`,
the issue's heat target), a gait whose unpushed run heats a knee over it (RMS winding current / stall over the walk,
:func:`knee_heat`) gets no pushes and does not pass (``Trial.hot``). The search pushes with :data:`SEARCH_PUSH`
(6 N: target A's 5 N with a margin; a walk that takes 5 N with none can fall once its plan changes by 1e-10 rad). It
stops at the first gait planned no faster than the best walk found: it assumes that no gait walks faster than
planned under both servo models (:func:`faster_than_planned` lists the trials that did, so the assumption is checked
on every trial run). The simulations are deterministic, but the process's cached walk generator warm-starts from the
walks made before (~1e-10 rad), so a search's outcome is a function of its grid and order (:func:`try_gait`'s
``generator``). MuJoCo runs in ``poppy_ctrl.sim``; this module only orders the trials (no Dask).
"""

from __future__ import annotations

import functools
import itertools
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError

SERVOS = ("m1", "m6")  # the servo models target A names (poppy_ctrl.sim.servo.SERVO_MODELS)
# [N] the search's pushes: target A's 5 N and a 20 % margin. A walk that takes 5 N with no margin is one 1e-10 rad
# change of its plan away from falling: the first winner at 5 N (5 cm per 0.35 + 0.1 s, m6, encoders) survived
# 5.0 N backward and fell at 5.5 N in memory, and fell at 5 N once its plan went through the walk CSV
# (`poppy-ctrl walk` then `simulate`).
SEARCH_PUSH = 6.0
SENSINGS = ("encoders", "imu")  # what the estimator reads besides the encoders


@dataclass(frozen=True)
class Gait:
    """A forward walk's gait: ``length`` [m] per step, ``single`` / ``double`` support [s], and (None: the
    base file's) ``com_height`` [m], swing ``clearance`` [m] and nominal ``knee_deg`` [deg]. The CoM height and
    the knee both set the stance: a gait sets at most one, and the one it sets replaces the base file's
    (:func:`gait_walk`)."""

    length: float
    single: float
    double: float
    com_height: float | None = None
    clearance: float | None = None
    knee_deg: float | None = None

    def __post_init__(self):
        if self.com_height is not None and self.knee_deg is not None:
            raise InvalidInput(f"gait {self.label()}: com_height and knee_deg both set the stance: give one of them")

    @property
    def speed(self) -> float:
        """[m/s] the planned steady-state speed: one step per single + double support."""
        return self.length / (self.single + self.double)

    def values(self) -> dict[str, float]:
        """The walk-file keys this gait sets (``poppy_ctrl.scenarios.sweep.with_walk_values``)."""
        out = {"walk.length": self.length, "timing.single": self.single, "timing.double": self.double}
        if self.com_height is not None:
            out["motion.com_height"] = self.com_height
        if self.clearance is not None:
            out["motion.clearance"] = self.clearance
        if self.knee_deg is not None:
            out["motion.knee_deg"] = self.knee_deg
        return out

    def extras(self) -> str:
        """The CoM height, clearance and knee set, as ``", CoM 515 mm, clearance 30 mm, knee 16 deg"`` ('' for
        none)."""
        pairs = (("CoM", self.com_height), ("clearance", self.clearance))
        out = "".join(f", {k} {1000 * v:g} mm" for k, v in pairs if v is not None)
        return out + ("" if self.knee_deg is None else f", knee {self.knee_deg:g} deg")

    def label(self) -> str:
        return f"{100 * self.length:g} cm / {self.single:g} + {self.double:g} s{self.extras()}"


def gait_grid(lengths, singles, doubles, com_heights=(None,), clearances=(None,), knees=(None,)) -> list[Gait]:
    """Every combination (but those setting both a CoM height and a knee: each sets the stance), fastest
    (planned steady-state speed) first; ties: the longer single support first."""
    try:
        opt = lambda v: None if v is None else float(v)  # noqa: E731
        combos = itertools.product(lengths, singles, doubles, com_heights, clearances, knees)
        gaits = [Gait(float(a), float(s), float(d), opt(h), opt(c), opt(k)) for a, s, d, h, c, k in combos
                 if h is None or k is None]  # fmt: skip
    except (TypeError, ValueError) as e:
        raise InvalidInput(
            f"a gait grid takes numbers (m, s, deg; None for the file's CoM height, clearance or knee): {e}"
        ) from None
    for g in gaits:
        if not all(math.isfinite(v) and v > 0 for v in (g.length, g.single, g.double)):
            raise InvalidInput(f"gait {g}: length, single and double must be finite and > 0")
    return sorted(gaits, key=lambda g: (-round(g.speed, 9), -g.single))


@dataclass(frozen=True)
class Trial:
    """One gait tried with one sensing: the gate's failed checks (empty: it passed them), the target-A
    verdict (at the trial's push force) per servo model tried (:class:`poppy_ctrl.sim.robustness.Verdict`),
    the simulated steady-state speed [m/s] of the unpushed run per servo model (None if it fell), ``slower``:
    no push was run, the unpushed run being no faster than the best walk found before it; the simulations run
    and their wall time [s]; ``heat``: per servo model run, the unpushed run's worst knee RMS winding current
    / stall (:func:`knee_heat`); ``max_heat``: the limit it was held to (None: none)."""

    gait: Gait
    sensing: str
    failed_checks: tuple[str, ...]
    verdicts: dict = field(default_factory=dict)
    sim_speed: dict = field(default_factory=dict)
    runs: int = 0
    wall_s: float = 0.0
    slower: bool = False
    heat: dict = field(default_factory=dict)
    max_heat: float | None = None

    @property
    def hot(self) -> bool:
        """A servo model's unpushed run heated a knee over ``max_heat``."""
        return self.max_heat is not None and any(h > self.max_heat for h in self.heat.values())

    @property
    def passed(self) -> bool:
        return (not self.failed_checks and not self.hot
                and all(s in self.verdicts and self.verdicts[s].passed for s in SERVOS))  # fmt: skip

    @property
    def speed(self) -> float | None:
        """[m/s] the slower simulated steady-state speed of the two servo models (None unless both ran up)."""
        v = [self.sim_speed.get(s) for s in SERVOS]
        return None if None in v else min(v)


def _walk_data(path: Path):
    """(the walk scenario, the parsed file) of the walk file ``path``, checked by the walk loader (a TaskFileError
    names the file and the key), with a [walk] command."""
    from poppy_ctrl.scenarios.walk import load_walk_scenario

    sc = load_walk_scenario(path)
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    if "walk" not in data:
        raise InvalidInput(f"{path}: a gait needs a [walk] command, not [[footsteps]]")
    return sc, data


def gait_walk(base: str | Path, gait: Gait, generator=None):
    """(model, :class:`~poppy_ctrl.walking.checked.CheckedWalk`) of the walk file ``base`` with ``gait`` in
    place (the walk loader validates the values; a refused value raises its TaskFileError)."""
    from poppy_ctrl.scenarios.sweep import with_walk_values
    from poppy_ctrl.scenarios.walk import walk_scenario_from_dict
    from poppy_ctrl.sweep.task import cached_generator
    from poppy_ctrl.walking.checked import checked_walk

    base = Path(base)
    data = _walk_data(base)[1]
    if gait.com_height is not None or gait.knee_deg is not None:  # the gait's stance replaces the file's
        motion = data.get("motion", {})
        data = {**data, "motion": {k: v for k, v in motion.items() if k not in ("com_height", "knee_deg")}}
    sc = walk_scenario_from_dict(with_walk_values(data, gait.values()), base)
    gen = generator or cached_generator(sc.spec.model, sc.stepper)
    return sc.spec.model, checked_walk(sc.spec, sc.stepper, generator=gen)


def sim_speed(r) -> float | None:
    """[m/s] the simulated steady-state speed of a replay (None if it fell)."""
    from poppy_ctrl.sweep.task import steady_speed

    return None if r.fall_time is not None else steady_speed(r.t, r.phase, r.com, r.plan_com)


@functools.cache
def stall_torques(model: str, servo: str) -> dict[str, float]:
    """Joint -> stall torque [N m] of the servos of ``model`` under ``servo`` (the heat figure's denominator)."""
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.walking.gains import recommended_gains

    sm = default_model(model, servo_model=servo, gains=recommended_gains(model))
    return {j: sm.servos[j].stall_torque for j in sm.joint_names}


def knee_heat(r, model: str, servo: str) -> float:
    """The worst knee's RMS winding current / stall current over the walk of the replay ``r`` of ``model`` under
    ``servo`` (:func:`poppy_ctrl.sim.benchmark.heat`, before any fall; the heat target: <= :data:`HEAT_MAX`)."""
    from poppy_ctrl.sim.benchmark import heat

    return max(v for j, v in heat(r, stall_torques(model, servo)).items() if "knee" in j)


def target_a(walk, model: str, servo: str, sensing: str = "encoders", stop_early: bool = True, directions=None,
             floor: float | None = None, force: float | None = None, max_heat: float | None = None):  # fmt: skip
    """(:class:`~poppy_ctrl.sim.robustness.Verdict`, the unpushed :class:`~poppy_ctrl.sim.replay.SimResult`,
    simulations run) of target A for the planned ``walk`` of ``model`` under ``servo``; ``stop_early``: no
    push after the first that fells it (its verdict then lists only the directions tried); ``directions``:
    a subset of the four (default all); ``floor`` [m/s]: if the unpushed run stays up no faster than this,
    no push is run and the verdict is None; ``force`` [N]: the pushes' (default target A's 5 N); ``max_heat``:
    likewise if the unpushed run heats a knee over it (:func:`knee_heat`)."""
    from poppy_ctrl.sim import robustness as rb
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.walking.gains import recommended_gains
    from poppy_ctrl.walking.stabilizer import StabilizerGains

    if servo not in SERVOS:
        raise InvalidInput(f"servo {servo!r} is not one of {list(SERVOS)}")
    if sensing not in SENSINGS:
        raise InvalidInput(f"sensing {sensing!r} is not one of {list(SENSINGS)}")
    force = rb.TARGET_PUSH if force is None else force
    if not (isinstance(force, (int, float)) and math.isfinite(force) and force > 0):
        raise InvalidInput(f"push force {force!r} N must be a number > 0")
    directions = rb.DIRECTIONS if directions is None else tuple(directions)
    if not directions or any(d not in rb.DIRECTIONS for d in directions):
        raise InvalidInput(f"directions {directions!r} must be some of {list(rb.DIRECTIONS)}")
    imu = None
    if sensing == "imu":
        from poppy_ctrl.sim.sensors import ImuSpec

        imu = ImuSpec()
    sm = default_model(model, servo_model=servo, gains=recommended_gains(model))

    def push_if(r):
        fast = floor is None or sim_speed(r) > floor
        return fast and (max_heat is None or knee_heat(r, model, servo) <= max_heat)

    return rb.verdict_runs(sm, walk, closed_loop=StabilizerGains(), model=model, state="estimated", imu=imu,
                           force=force, directions=directions, stop_early=stop_early, push_if=push_if)  # fmt: skip


def try_gait(base: str | Path, gait: Gait, sensing: str, servos=SERVOS, stop_early: bool = True,
             floor: float | None = None, generator=None, force: float | None = None,
             max_heat: float | None = None) -> Trial:  # fmt: skip
    """Generate and check ``gait`` on the walk file ``base``, then target A under each of ``servos`` in
    turn (the next only if the one before passed, with ``stop_early``; none after one no faster than
    ``floor`` [m/s], :func:`target_a`). ``generator``: the walk generator (default: the process's cached
    one, whose warm starts make a walk differ by ~1e-10 rad with the walks generated before it; a new
    ``WalkGenerator`` gives the walk ``poppy-ctrl walk`` writes); ``force`` [N]: the pushes' (target A's 5 N);
    ``max_heat``: none after one whose unpushed run heats a knee over it (the trial does not pass)."""
    from poppy_ctrl.sim.walk_csv import planned_walk

    t0 = time.perf_counter()
    try:
        model, cw = gait_walk(base, gait, generator)
    except PoppyCtrlError as e:
        return Trial(gait, sensing, (f"refused: {e}",), wall_s=time.perf_counter() - t0, max_heat=max_heat)
    failed = tuple(c.name for c in cw.report.failed)
    if failed:
        return Trial(gait, sensing, failed, wall_s=time.perf_counter() - t0, max_heat=max_heat)
    walk = planned_walk(cw.trajectory, cw.walk.robot)
    verdicts, speeds, heats, runs, slower = {}, {}, {}, 0, False
    for servo in servos:
        v, r, n = target_a(walk, model, servo, sensing, stop_early, floor=floor, force=force, max_heat=max_heat)
        speeds[servo], heats[servo], runs = sim_speed(r), knee_heat(r, model, servo), runs + n
        if v is None:
            slower = floor is not None and speeds[servo] <= floor
            break
        verdicts[servo] = v
        if stop_early and not v.passed:
            break
    return Trial(gait, sensing, (), verdicts, speeds, runs, time.perf_counter() - t0, slower, heats, max_heat)


def search(base: str | Path, gaits, sensing: str, stop_early: bool = True, log=None, force: float = SEARCH_PUSH,
           max_heat: float | None = None) -> list[Trial]:  # fmt: skip
    """The trials of ``gaits`` with ``sensing``, planned-fastest first, until the best walk found is at least
    as fast (simulated) as the next gait's plan (module docstring), pushed with ``force`` [N] (default
    :data:`SEARCH_PUSH`), a knee heat over ``max_heat`` failing a trial (None: no limit); ``log(trial)`` is
    called after each. The winner: :func:`best`."""
    _walk_data(Path(base))  # a bad base file is an error of the search, not a refused gait
    trials: list[Trial] = []
    top = None
    for gait in sorted(gaits, key=lambda g: -round(g.speed, 9)):  # stable: the grid's tie order kept
        if top is not None and gait.speed <= top.speed:
            break
        floor = None if top is None else top.speed
        trial = try_gait(base, gait, sensing, stop_early=stop_early, floor=floor, force=force, max_heat=max_heat)
        trials.append(trial)
        if log is not None:
            log(trial)
        if trial.passed and (top is None or trial.speed > top.speed):
            top = trial
    return trials


def best(trials) -> Trial | None:
    """The trial that meets target A with the fastest simulated steady-state speed (None if none does)."""
    return max((t for t in trials if t.passed), key=lambda t: t.speed, default=None)


def summary_line(sensing: str, top: Trial | None) -> str:
    """A Markdown bullet naming the search's winner ``top`` (:func:`best`) with ``sensing``."""
    what = "none" if top is None else (f"{top.gait.label()}, {100 * top.speed:.1f} cm/s simulated "
                                       f"({100 * top.gait.speed:.1f} planned)")  # fmt: skip
    limit = "" if top is None or top.max_heat is None else f" with its knees <= {top.max_heat:g} of stall"
    return f"- {sensing}, the fastest walk taking every {SEARCH_PUSH:g} N push{limit}: {what}"


def faster_than_planned(trials) -> list[Trial]:
    """The trials that walked faster than planned under both servo models (the search assumes none does)."""
    return [t for t in trials if t.speed is not None and t.speed > t.gait.speed]


# The benchmark's search (experiments/closed_loop_benchmark.py --fastest): the real model's forward walk (6
# steps) from the generator's fastest accepted gait (8 cm per 0.35 + 0.1 s, 17.8 cm/s) down, its knees held to
# the heat target.
BASE = "walk_forward_real.toml"  # in tasks/
LENGTHS = (0.08, 0.07, 0.06, 0.05, 0.04)  # [m]
SINGLES = (0.35, 0.4, 0.45, 0.5)  # [s]
DOUBLES = (0.1, 0.15, 0.2, 0.3)  # [s]
# The stance: the base file's (16 deg knees: CoM 0.5255 m on the real model), 17 deg knees (0.5251 m), the
# generator's default 20 deg (0.5237 m), or the CoM at 0.522 m (23.2 deg knees; the first search's winner, on the
# 20 deg base). A straighter knee cools the knees (the heat limit) and the m6 fast walks need some of it.
COM_HEIGHTS = (None, 0.522)  # [m] None: the base file's stance
KNEES = (None, 17.0, 20.0)  # [deg] None: the base file's stance
CLEARANCES = (None, 0.015)  # [m] None: the base file's 0.02
HEAT_MAX = 0.30  # the heat target: worst knee RMS winding current / stall current (Robotis: sustained <= 1/5)


def default_grid() -> list[Gait]:
    return gait_grid(LENGTHS, SINGLES, DOUBLES, COM_HEIGHTS, CLEARANCES, KNEES)


def describe_search() -> str:
    """The benchmark's search in one paragraph (the grid, the order, the stop, the speeds)."""
    cm = ", ".join(f"{100 * v:g}" for v in LENGTHS)
    opt = lambda vals, unit, k=1000: ", ".join("the file's" if v is None else f"{k * v:g} {unit}" for v in vals)  # noqa: E731
    return (
        f"Search: `tasks/{BASE}` (6 steps, real model) with step length {cm} cm x single support "
        f"{', '.join(f'{v:g}' for v in SINGLES)} s x double support {', '.join(f'{v:g}' for v in DOUBLES)} s x "
        f"stance (CoM height {opt(COM_HEIGHTS, 'mm')}; knee {opt(KNEES[1:], 'deg', 1)}) x clearance "
        f"{opt(CLEARANCES, 'mm')}, in order of planned speed "
        "(step / (single + double)), fastest first, until the next gait is planned no faster than the best walk "
        "found; m6 runs only after m1 passed, a verdict stops at its first failed push, and a gait whose unpushed "
        "run is no faster than the best walk found, or heats a knee over "
        f"{HEAT_MAX:g} of stall (RMS winding current over the walk), is not pushed and does not pass. "
        "Speed of a walk: the simulated steady-state "
        "speed (unpushed, CoM from the first to the last single support), the slower servo model's. Then the "
        "shipped walk with every push, generated by a new generator (the walk `poppy-ctrl walk` writes)."
    )


def gait_of(path: str | Path) -> Gait:
    """The gait of the walk file ``path`` (its [walk] length, [timing] and [motion] keys, loader defaults)."""
    sc, data = _walk_data(Path(path))
    spec = sc.spec
    motion = data.get("motion", {})
    return Gait(float(data["walk"].get("length", 0.0)), float(spec.timing.single), float(spec.timing.double),
                motion.get("com_height"), motion.get("clearance"), motion.get("knee_deg"))  # fmt: skip


def verdict_text(v) -> str:
    """A target-A verdict in words: yes, 'falls at T s', 'no: <the pushes that fell it>', '-' (not run)."""
    if v is None:
        return "-"
    if not v.up:
        return f"falls at {v.fall_time:.2f} s"
    failed = [d for d, ok in v.pushes.items() if not ok]
    return "yes" if not failed else "no: " + ", ".join(failed)


TABLE_HEAD = ("| walk | sensing | step [cm] | single + double [s] | plan [cm/s] | simulated m1 / m6 [cm/s] | "
              "knee heat m1 / m6 | push [N] | m1 | m6 | passes |")  # fmt: skip
TABLE_RULE = "|---|---|---|---|---|---|---|---|---|---|---|"


def push_force(trial: Trial) -> float | None:
    """[N] the pushes of a trial's verdicts (None if it has none)."""
    return next((v.force for v in trial.verdicts.values()), None)


def table_row(name: str, trial: Trial) -> str:
    """A Markdown row of :data:`TABLE_HEAD` (speeds: planned ``length / (single + double)``, and simulated
    unpushed, :func:`poppy_ctrl.sweep.task.steady_speed`; knee heat: :func:`knee_heat`, unpushed; a verdict
    '-' was not run)."""
    g = trial.gait
    sims = " / ".join("-" if trial.sim_speed.get(s) is None else f"{100 * trial.sim_speed[s]:.1f}" for s in SERVOS)
    heats = " / ".join("-" if s not in trial.heat else f"{trial.heat[s]:.2f}" for s in SERVOS)

    def unpushed(s):  # a servo model run unpushed only: too hot, or slower than the best walk already found
        hot = trial.max_heat is not None and trial.heat.get(s, 0.0) > trial.max_heat
        return "too hot, not pushed" if hot else "slower, not pushed"

    if trial.failed_checks:
        cells = [f"checks fail: {', '.join(trial.failed_checks)}", "-"]
    else:
        cells = [verdict_text(trial.verdicts[s]) if s in trial.verdicts else unpushed(s)
                 if s in trial.sim_speed else "-" for s in SERVOS]  # fmt: skip
    meets = "yes" if trial.passed else "no"
    force = "-" if push_force(trial) is None else f"{push_force(trial):g}"
    return (f"| {name} | {trial.sensing} | {100 * g.length:g}{g.extras()} | {g.single:g} + {g.double:g} | "
            f"{100 * g.speed:.1f} | {sims} | {heats} | {force} | {cells[0]} | {cells[1]} | {meets} |")  # fmt: skip


CSV_HEAD = ("walk", "sensing", "length_m", "single_s", "double_s", "com_height_m", "clearance_m", "knee_deg",
            "plan_speed_m_s", *(f"sim_speed_{s}_m_s" for s in SERVOS), *(f"knee_heat_{s}" for s in SERVOS),
            "max_heat", "failed_checks", "push_n", *(f"verdict_{s}" for s in SERVOS), "passed", "slower", "runs",
            "wall_s")  # fmt: skip


def csv_row(name: str, trial: Trial) -> list:
    """A row of :data:`CSV_HEAD` ('' for a value not set or not measured)."""
    g = trial.gait
    blank = lambda v: "" if v is None else v  # noqa: E731
    return [name, trial.sensing, g.length, g.single, g.double, blank(g.com_height), blank(g.clearance),
            blank(g.knee_deg), g.speed, *(blank(trial.sim_speed.get(s)) for s in SERVOS),
            *(blank(trial.heat.get(s)) for s in SERVOS), blank(trial.max_heat), ";".join(trial.failed_checks),
            blank(push_force(trial)),
            *(verdict_text(trial.verdicts.get(s)) for s in SERVOS), int(trial.passed), int(trial.slower),
            trial.runs, trial.wall_s]  # fmt: skip
