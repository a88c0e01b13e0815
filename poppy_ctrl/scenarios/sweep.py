"""Sweep files (``kind = "sweep"``): a base walk, the parameters to vary, what to run per point, the summary.

Schema 1 (units in the comments; unknown keys are errors; the full description is in ``tasks/README.md``)::

    kind = "sweep"                     # required
    schema = 1                         # required
    name = "forward_real"              # required
    description = "..."
    base = "walk_forward_real.toml"    # a walk scenario file, relative to this file's folder; or [command]
    samples = 0                        # random points (of the `uniform` parameters), 0 .. 10^9; default 0
    seed = 0                           # seed of the random points and of each point's task

    [[parameter]]                      # one table per parameter, at least one; the points are the product of
    name = "walk.length"               # the grids (x the random samples). Names: PARAMETERS below.
    values = [0.02, 0.03, 0.04]        # a grid: 1 .. 10^6 values, or
    # range = [0.02, 0.05]             # a grid: `count` evenly spaced values from lo to hi (count 1 .. 10^6)
    # count = 4
    # uniform = [0.02, 0.05]           # random: `samples` values drawn uniformly (with `seed`)

    [command]                          # instead of base: the walk engine (poppy_ctrl.walking.engine, as
    model = "paper"                    # poppy-ctrl walk --command) steered by one velocity from t = 0,
    vx = 0.05                          # [m/s] forward, -0.2 .. 0.2
    vy = 0.0                           # [m/s] leftward, -0.05 .. 0.05
    yaw_rate_deg = 0.0                 # [deg/s], -30 .. 30
    duration = 4.0                     # [s] of command (then stopped, on until at rest), 0.5 .. 60
                                       # parameters: command.vx, command.vy, command.yaw_rate_deg,
                                       # command.duration, timing.* (the engine's timing)

    [simulate]                         # each point's replay (poppy-ctrl simulate's options and defaults)
    loop = "closed"                    # "open" | "closed"; default "closed"
    p_gain = 32                        # servo firmware P register, an integer 1 .. 254
    dcm_gain = 0.2                     # closed loop: CoM shift per DCM error [m/m], 0 .. 5
    servo_feedforward = true           # closed loop: compensate the servos' compliance
    state = "estimated"                # closed loop: "estimated" (the estimator on the simulated sensors, seeded
                                       # per point) | "exact" (MuJoCo's state)
    imu = false                        # estimated state: the estimator also reads a pelvis IMU (simulate --imu)
    servo = "m1"                       # servo model: "m1" | "m6" (poppy-ctrl simulate --servo)
    timestep = 0.002                   # [s] physics, 0.001 .. 0.002
    hold = 0.5                         # [s] the last goal held after the walk, 0 .. 60

    [pushes]                           # optional: a push per direction at the middle of one single support
    directions = ["forward", "backward", "outward", "inward"]
    mode = "threshold"                 # "threshold": a run per direction at each of `force`, lowest first,
                                       # until one falls; margin = the largest force survived (0: even the
                                       # first fell); "largest": poppy_ctrl.sim.robustness.largest_push
    force = 5.0                        # [N] threshold mode: a force or an increasing list, 0.5 .. 1000 each
    push_max = 32.0                    # [N] largest mode: the scan's last force, 4 .. 1000
    resolution = 1.0                   # [N] largest mode: the bisection's resolution, 0.1 .. 100
    support = 1                        # which single support (0-based), 0 .. 39

    [summary]                          # the Markdown summary's plots
    x = "walk.length"                  # the robustness map's axes and panels: parameter names
    y = "timing.single"
    panel = "simulate.p_gain"
    min_push = 5.0                     # [N] thresholds of "the fastest point": every direction's margin
    max_torque_ratio = 0.7             # peak torque / stall at most this

A point's walk is the base file with the point's walk values in place, validated by the walk loader (a value
it refuses makes that point an infeasible row with the loader's message); ``simulate.*`` parameters override
``[simulate]``. Errors are :class:`~poppy_ctrl.scenarios.kinds.TaskFileError` naming the file and the key.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from poppy_ctrl.scenarios.kinds import TaskFileError
from poppy_ctrl.scenarios.kinds import fail as _fail
from poppy_ctrl.scenarios.kinds import header as _header
from poppy_ctrl.scenarios.kinds import number as _number
from poppy_ctrl.scenarios.kinds import table as _table

KIND = "sweep"
SCHEMA = 1
TOP_KEYS = {"kind", "schema", "name", "description", "base", "command", "samples", "seed", "parameter", "simulate",
            "pushes", "summary"}  # fmt: skip
PARAM_KEYS = {"name", "values", "range", "count", "uniform"}
# Parameters a sweep can vary: the walk file's keys (section.key; checked by the walk loader per point) and the
# replay's options. Integers: walk.steps only.
WALK_PARAMETERS = (
    "walk.steps",
    "walk.length",
    "walk.lateral",
    "walk.turn_deg",
    "timing.single",
    "timing.double",
    "timing.start",
    "timing.end",
    "motion.clearance",
    "motion.com_height",
    "motion.knee_deg",
    "motion.zmp_margin",
    "motion.zmp_inward",
)
INTEGER_PARAMETERS = ("walk.steps",)
LOOPS = ("open", "closed")
STATES = ("estimated", "exact")  # restated from poppy_ctrl/cli/simulate.py (checked by a test)
SERVO_MODELS = ("m1", "m6")  # restated from poppy_ctrl/cli/simulate.py (checked by a test)
# [simulate] key: (default, lower, upper); the ranges are poppy-ctrl simulate's (poppy_ctrl/cli/simulate.py)
SIMULATE = {
    "p_gain": (32.0, 1.0, 254.0),
    "dcm_gain": (0.2, 0.0, 5.0),
    "timestep": (0.002, 0.001, 0.002),
    "hold": (0.5, 0.0, 60.0),
}
SIMULATE_PARAMETERS = tuple(f"simulate.{k}" for k in ("p_gain", "dcm_gain"))
# [command] key: (default, lower, upper), for a base walk made by the walk engine from a velocity command
COMMAND = {
    "vx": (0.05, -0.2, 0.2),
    "vy": (0.0, -0.05, 0.05),
    "yaw_rate_deg": (0.0, -30.0, 30.0),
    "duration": (4.0, 0.5, 60.0),
}
COMMAND_PARAMETERS = tuple(f"command.{k}" for k in COMMAND)
ENGINE_TIMING = {"single": (0.6, 0.2, 5.0), "double": (0.3, 0.05, 5.0), "start": (0.8, 0.2, 10.0),
                 "end": (0.8, 0.2, 10.0)}  # fmt: skip  # poppy_ctrl.walking.engine.DEFAULT_TIMING; walk file ranges
PARAMETERS = WALK_PARAMETERS + SIMULATE_PARAMETERS + COMMAND_PARAMETERS
DIRECTIONS = ("forward", "backward", "outward", "inward")  # poppy_ctrl.sim.robustness.DIRECTIONS
PUSH_MODES = ("threshold", "largest")
PUSHES = {
    "push_max": (32.0, 4.0, 1000.0),
    "resolution": (1.0, 0.1, 100.0),
}
SUPPORT_MAX = 39
FORCE = (5.0, 0.5, 1000.0)  # [N] threshold mode's force: default, lower, upper
FORCES_MAX = 8  # forces in a threshold ladder
SUMMARY = {"min_push": (5.0, 0.0, 1000.0), "max_torque_ratio": (0.7, 0.0, 10.0)}
MAX_VALUES = 10**6  # values of one grid parameter
MAX_SAMPLES = 10**9
LARGE = 10**6  # a sweep of more points than this needs --yes


@dataclass(frozen=True)
class Parameter:
    """A varied parameter: ``values`` (a grid) or ``uniform`` = (lo, hi) drawn per random sample."""

    name: str
    values: tuple[float, ...] | None = None
    uniform: tuple[float, float] | None = None

    @property
    def short(self) -> str:
        """The name without its section (``walk.length`` -> ``length``), for labels."""
        return self.name.split(".", 1)[1]


@dataclass(frozen=True)
class Sweep:
    """A loaded sweep file. ``base`` is the base walk's parsed TOML (a dict), ``base_path`` its file."""

    source: str
    name: str
    description: str
    base_path: str
    base: dict
    parameters: tuple[Parameter, ...]
    samples: int
    seed: int
    simulate: dict
    pushes: dict | None
    summary: dict
    digest: str = field(default="")
    command: dict | None = None  # the [command] base (model, vx, vy, yaw_rate_deg, duration), or None

    @property
    def grid(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.values is not None)

    @property
    def random(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.uniform is not None)

    @property
    def size(self) -> int:
        """The number of points: the product of the grids' sizes (x the random samples, if any)."""
        n = math.prod(len(p.values) for p in self.grid)
        return n * self.samples if self.random else n

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def point(self, index: int) -> dict[str, float]:
        """The parameter values of point ``index`` (0 <= index < size): the grids in file order, the last
        fastest (then the random sample number); random values from ``(seed, sample)`` alone."""
        if not 0 <= index < self.size:
            raise IndexError(index)
        out: dict[str, float] = {}
        rest = index
        sample = 0
        if self.random:
            rest, sample = divmod(index, self.samples)
        sizes = [len(p.values) for p in self.grid]
        digits = []
        for n in reversed(sizes):
            rest, d = divmod(rest, n)
            digits.append(d)
        for p, d in zip(self.grid, reversed(digits)):
            out[p.name] = p.values[d]
        if self.random:
            import numpy as np

            u = np.random.default_rng([self.seed, sample]).random(len(self.random))
            for p, x in zip(self.random, u):
                lo, hi = p.uniform
                v = lo + float(x) * (hi - lo)
                out[p.name] = float(round(v)) if p.name in INTEGER_PARAMETERS else v
        return {name: out[name] for name in self.names}

    def points(self, start: int = 0):
        """(index, values) of every point from ``start``, lazily."""
        for i in range(start, self.size):
            yield i, self.point(i)

    def point_seed(self, index: int) -> int:
        """The seed of point ``index``'s task (from the sweep's seed and the index; 0 .. 2^31 - 1)."""
        h = hashlib.sha256(f"{self.seed}:{index}".encode()).digest()
        return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def _integer(path, key: str, value, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        _fail(path, key, f"= {value!r} must be an integer in [{lo}, {hi}]")
    return value


def _pair(path, key: str, value) -> tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        _fail(path, key, f"= {value!r} must be [lo, hi]")
    lo, hi = (_number(path, key, v, -math.inf, math.inf) for v in value)
    if not lo <= hi:
        _fail(path, key, f"= {value!r}: lo must be <= hi")
    return lo, hi


def _parameter(path, i: int, raw) -> Parameter:
    key = f"parameter[{i}]"
    raw = _table(path, key, raw, PARAM_KEYS)
    name = raw.get("name")
    if name not in PARAMETERS:
        _fail(path, f"{key}.name", f"= {name!r} is not a parameter a sweep can vary; allowed: {list(PARAMETERS)}")
    forms = [k for k in ("values", "range", "uniform") if k in raw]
    if len(forms) != 1:
        _fail(path, key, f"({name}) needs exactly one of values, range (with count) or uniform; got {forms or 'none'}")
    if "count" in raw and forms != ["range"]:
        _fail(path, f"{key}.count", "goes with range only")
    integer = name in INTEGER_PARAMETERS
    if "values" in raw:
        vals = raw["values"]
        if not isinstance(vals, list) or not vals:
            _fail(path, f"{key}.values", f"({name}) = {vals!r} must be a non-empty list of numbers")
        if len(vals) > MAX_VALUES:
            _fail(path, f"{key}.values", f"({name}) has {len(vals)} values; at most {MAX_VALUES}")
        out = []
        for j, v in enumerate(vals):
            if integer:
                out.append(float(_integer(path, f"{key}.values[{j}]", v, -(2**31), 2**31)))
            else:
                out.append(_number(path, f"{key}.values[{j}]", v, -math.inf, math.inf))
        if len(set(out)) != len(out):
            _fail(path, f"{key}.values", f"({name}) = {vals!r} repeats a value")
        return Parameter(name, values=tuple(out))
    if "range" in raw:
        lo, hi = _pair(path, f"{key}.range", raw["range"])
        if "count" not in raw:
            _fail(path, f"{key}.count", f"is required with range: an integer in [1, {MAX_VALUES}]")
        n = _integer(path, f"{key}.count", raw["count"], 1, MAX_VALUES)
        if n > 1 and lo == hi:
            _fail(path, f"{key}.range", f"= {raw['range']!r} is one value; give count = 1 or a wider range")
        vals = [lo] if n == 1 else [lo + (hi - lo) * j / (n - 1) for j in range(n)]
        if integer:
            vals = sorted({float(round(v)) for v in vals})
            if len(vals) != n:
                _fail(path, f"{key}.count", f"({name}) = {n} integers do not fit in {raw['range']!r}")
        return Parameter(name, values=tuple(vals))
    return Parameter(name, uniform=_pair(path, f"{key}.uniform", raw["uniform"]))


def _check_against_base(path, sweep_base: dict, base_path: Path, p: Parameter) -> None:
    """The smallest and the largest value alone in the base walk must pass the walk loader (its ranges are
    intervals); a combination it refuses makes an infeasible point, not a bad file."""
    if p.name not in WALK_PARAMETERS:
        return
    from poppy_ctrl.scenarios.walk import walk_scenario_from_dict

    values = p.values if p.values is not None else p.uniform
    for v in sorted({min(values), max(values)}):
        try:
            walk_scenario_from_dict(with_walk_values(sweep_base, {p.name: v}), base_path)
        except TaskFileError as e:
            _fail(path, f"parameter {p.name}", f"= {v:g} is refused by the base walk: {e}")


def with_walk_values(base: dict, values: dict[str, float]) -> dict:
    """A copy of the walk file's data ``base`` with the walk parameters of ``values`` in place."""
    data = json.loads(json.dumps(base))  # a deep copy of plain TOML data
    for name, v in values.items():
        if name not in WALK_PARAMETERS:
            continue
        section, key = name.split(".")
        if section == "walk" and "walk" not in data:
            raise TaskFileError(f"{name}: the base walk has [[footsteps]], not a [walk] command")
        data.setdefault(section, {})[key] = int(v) if name in INTEGER_PARAMETERS else v
    return data


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (schema in the module docstring and ``tasks/README.md``)."""
    path = Path(path)
    if not path.is_file():
        raise TaskFileError(f'sweep file "{path}" does not exist' if not path.exists() else f'"{path}" is not a file')
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as e:
        raise TaskFileError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise TaskFileError(f"{path}: not valid TOML: {e}") from None
    _table(path, "", data, TOP_KEYS)
    name, description = _header(path, data, KIND, SCHEMA, "a sweep")
    if ("base" in data) == ("command" in data):
        _fail(path, "base", "or [command]: give exactly one of them (a walk file, or a velocity command)")
    command = None
    base: dict = {}
    base_path = Path()
    if "command" in data:
        c = _table(path, "command", data["command"], set(COMMAND) | {"model"})
        command = {k: _number(path, f"command.{k}", c.get(k, d), lo, hi) for k, (d, lo, hi) in COMMAND.items()}
        from poppy_ctrl.model.params import MODELS

        command["model"] = c.get("model", "paper")
        if command["model"] not in MODELS:
            _fail(path, "command.model", f"= {command['model']!r} must be one of {list(MODELS)}")
    else:
        base_name = data.get("base")
        if not isinstance(base_name, str) or not base_name:
            _fail(path, "base", "must name the base walk scenario file, relative to the sweep file's folder")
        base_path = (path.parent / base_name).resolve()
        from poppy_ctrl.scenarios.walk import load_walk_scenario

        try:
            load_walk_scenario(base_path)
            base = tomllib.loads(base_path.read_text(encoding="utf-8"))
        except TaskFileError as e:
            _fail(path, "base", f"= {base_name!r}: {e}")
    samples = _integer(path, "samples", data.get("samples", 0), 0, MAX_SAMPLES)
    seed = _integer(path, "seed", data.get("seed", 0), 0, 2**63 - 1)
    raw = data.get("parameter")
    if not isinstance(raw, list) or not raw:
        _fail(path, "parameter", "is required: at least one [[parameter]] table")
    params = tuple(_parameter(path, i, r) for i, r in enumerate(raw))
    names = [p.name for p in params]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup:
        _fail(path, "parameter", f"{dup!r} is given twice")
    if any(p.uniform is not None for p in params) and samples < 1:
        _fail(path, "samples", "must be >= 1 with a uniform parameter (the number of random points)")
    if samples and not any(p.uniform is not None for p in params):
        _fail(path, "samples", f"= {samples} needs a uniform parameter to draw")

    s = _table(path, "simulate", data.get("simulate", {}), set(SIMULATE) | {"loop", "servo_feedforward", "state",
                                                                             "servo", "imu"})  # fmt: skip
    simulate = {k: _number(path, f"simulate.{k}", s.get(k, d), lo, hi) for k, (d, lo, hi) in SIMULATE.items()}
    simulate["loop"] = s.get("loop", "closed")
    if simulate["loop"] not in LOOPS:
        _fail(path, "simulate.loop", f"= {simulate['loop']!r} must be one of {list(LOOPS)}")
    ff = s.get("servo_feedforward", True)
    if not isinstance(ff, bool):
        _fail(path, "simulate.servo_feedforward", f"= {ff!r} must be true or false")
    simulate["servo_feedforward"] = ff
    imu = s.get("imu", False)
    if not isinstance(imu, bool):
        _fail(path, "simulate.imu", f"= {imu!r} must be true or false")
    simulate["imu"] = imu
    for key, choices in (("state", STATES), ("servo", SERVO_MODELS)):
        simulate[key] = s.get(key, choices[0])
        if simulate[key] not in choices:
            _fail(path, f"simulate.{key}", f"= {simulate[key]!r} must be one of {list(choices)}")
    if simulate["loop"] == "open" and ("dcm_gain" in s or "servo_feedforward" in s or "state" in s
                                       or "simulate.dcm_gain" in names):  # fmt: skip
        _fail(path, "simulate.loop", '= "open": dcm_gain, servo_feedforward and state apply to the closed loop only')
    if imu and (simulate["loop"] != "closed" or simulate["state"] != "estimated"):
        no_sensor = "the open loop and the exact state read no sensor"
        _fail(path, "simulate.imu", f'= true applies to loop = "closed" with state = "estimated" only ({no_sensor})')
    if simulate["p_gain"] != round(simulate["p_gain"]):
        _fail(path, "simulate.p_gain", f"= {simulate['p_gain']!r} must be an integer (the firmware's register)")
    for p in params:
        if p.name in SIMULATE_PARAMETERS:
            _, lo, hi = SIMULATE[p.name.split(".")[1]]
            for v in p.values if p.values is not None else p.uniform:
                _number(path, f"parameter {p.name}", v, lo, hi)
                if p.name == "simulate.p_gain" and (p.values is None or v != round(v)):
                    _fail(path, f"parameter {p.name}", f"= {v:g}: the firmware's register takes integers (a grid)")

    pushes = None
    if "pushes" in data:
        pu = _table(path, "pushes", data["pushes"], set(PUSHES) | {"directions", "mode", "support", "force"})
        dirs = pu.get("directions", list(DIRECTIONS))
        if (
            not isinstance(dirs, list)
            or not dirs
            or any(d not in DIRECTIONS for d in dirs)
            or len(set(dirs)) < len(dirs)
        ):
            _fail(path, "pushes.directions", f"= {dirs!r} must be a non-empty list of distinct {list(DIRECTIONS)}")
        mode = pu.get("mode", "threshold")
        if mode not in PUSH_MODES:
            _fail(path, "pushes.mode", f"= {mode!r} must be one of {list(PUSH_MODES)}")
        pushes = {k: _number(path, f"pushes.{k}", pu.get(k, d), lo, hi) for k, (d, lo, hi) in PUSHES.items()}
        support = _integer(path, "pushes.support", pu.get("support", 1), 0, SUPPORT_MAX)
        forces = pu.get("force", FORCE[0])
        forces = forces if isinstance(forces, list) else [forces]
        if not forces or len(forces) > FORCES_MAX:
            _fail(path, "pushes.force", f"= {forces!r} must be a force or a list of 1 to {FORCES_MAX} forces [N]")
        forces = [_number(path, "pushes.force", f, *FORCE[1:]) for f in forces]
        if any(b <= a for a, b in itertools.pairwise(forces)):
            _fail(path, "pushes.force", f"= {forces!r} must increase")
        pushes.update(directions=tuple(dirs), mode=mode, support=support, forces=tuple(forces))

    su = _table(path, "summary", data.get("summary", {}), set(SUMMARY) | {"x", "y", "panel"})
    summary = {k: _number(path, f"summary.{k}", su.get(k, d), lo, hi) for k, (d, lo, hi) in SUMMARY.items()}
    for i, k in enumerate(("x", "y", "panel")):
        default = names[i] if i < len(names) else None
        v = su.get(k, default)
        if v is not None and v not in names:
            _fail(path, f"summary.{k}", f"= {v!r} must be one of the sweep's parameters {names}")
        summary[k] = v
    for p in params:
        values = p.values if p.values is not None else p.uniform
        if command is not None:
            section, key = p.name.split(".")
            if p.name in COMMAND_PARAMETERS or (section == "timing" and key in ENGINE_TIMING):
                ranges = COMMAND if section == "command" else ENGINE_TIMING
                for v in values:
                    _number(path, f"parameter {p.name}", v, *ranges[key][1:])
            elif p.name not in SIMULATE_PARAMETERS:
                _fail(path, f"parameter {p.name}", "varies a walk file's key: with [command], vary command.* or "
                      "timing.*")  # fmt: skip
        elif p.name in COMMAND_PARAMETERS:
            _fail(path, f"parameter {p.name}", "needs a [command] base, not a walk file")
        else:
            _check_against_base(path, base, base_path, p)
    digest = hashlib.sha256(text.encode() + (base_path.read_bytes() if command is None else b"")).hexdigest()[:16]
    return Sweep(str(path), name.strip(), description, "" if command else str(base_path), base, params, samples,
                 seed, simulate, pushes, summary, digest, command)  # fmt: skip
