"""Walk scenario files (``kind = "walk"``): footsteps or a walk command, timing, motion, model, stepper.

Schema 1 (every key optional unless marked; units in the key names' comments; unknown keys are errors)::

    kind = "walk"                      # required
    schema = 1                         # required
    name = "forward"                   # required
    description = "..."
    model = "paper" | "real"           # default "paper"
    stepper = "qp" | "placo"           # whole-body tracker, default "qp"

    [walk]                             # a walk command (or [[footsteps]], not both)
    steps = 6                          # number of footsteps, 1 .. 40 (the last one closes the stance)
    length = 0.04                      # [m] per step, -0.08 .. 0.08; -0.04 .. 0.04 with a turn or a side step
    lateral = 0.0                      # [m] leftward per pair of steps: paper -0.02 .. 0.02, real -0.011 .. 0.011
    turn_deg = 0.0                     # [deg] per step, -12 .. 12
    width = 0.142                      # [m] between the soles' centres; default: the model's zero-pose width
    first = "left" | "right"           # the first swing foot, default "left"

    [[footsteps]]                      # explicit footsteps instead of [walk]; feet start side by side
    side = "left"                      # at the model's zero-pose width
    x = 0.04                           # [m] world
    y = 0.071                          # [m] world
    yaw_deg = 0.0                      # [deg]

    [timing]                           # [s]
    single = 0.6                       # single support (one swing), 0.2 .. 5; the shortest that walks is
                                       # ~0.26 s in place, more for longer steps (refused below, naming it)
    double = 0.3                       # double support between steps, 0.05 .. 5
    start = 0.8                        # first stand (weight shift), 0.2 .. 10
    end = 0.8                          # last stand, 0.2 .. 10

    [motion]
    clearance = 0.02                   # [m] swing sole height at mid-swing, 0.005 .. 0.05
    com_height = 0.52                  # [m] CoM above the ground: paper 0.52 .. 0.528, real 0.515 .. 0.528;
                                       # sets the stance's knee flexion (not with knee_deg); default: 20 deg knees
    knee_deg = 20.0                    # [deg] nominal knee flexion, 5 .. 60
    zmp_margin = 0.01                  # [m] ZMP inside the support polygons, 0 .. 0.02
    zmp_inward = 0.01                  # [m] single-support ZMP reference towards the other foot, 0 .. 0.02
    rate = 50.0                        # [Hz] control rate, 10 .. 500

    [motion.com_profile]               # optional: without it the CoM height is constant (com_height)
    single_rise = 0.003                # required: [m] CoM higher in single support than in double support
                                       # (com_height), -0.01 .. 0.01; straightens the stance knee
    rise_time = 0.15                   # [s] each rise (ending at lift-off) and fall (starting at touchdown),
                                       # quintic, at rest at both ends: 0.05 .. min(1, timing.start,
                                       # timing.end, timing.double / 2)

Errors are :class:`~poppy_ctrl.scenarios.kinds.TaskFileError` naming the file, the key path and what is allowed.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from poppy_ctrl.model import params as P
from poppy_ctrl.scenarios.kinds import TaskFileError
from poppy_ctrl.scenarios.kinds import fail as _fail
from poppy_ctrl.scenarios.kinds import header as _header
from poppy_ctrl.scenarios.kinds import number as _number
from poppy_ctrl.scenarios.kinds import table as _table
from poppy_ctrl.walking.footsteps import Footstep, SolePose, Timing, walk_command
from poppy_ctrl.walking.generator import WalkSpec

KIND = "walk"
SCHEMA = 1
STEPPERS = ("qp", "placo")
TOP_KEYS = {"kind", "schema", "name", "description", "model", "stepper", "walk", "footsteps", "timing", "motion"}
WALK_KEYS = {"steps", "length", "lateral", "turn_deg", "width", "first"}
STEP_KEYS = {"side", "x", "y", "yaw_deg"}
# key: (default, lower, upper) in the file's units
TIMING = {"single": (0.6, 0.2, 5.0), "double": (0.3, 0.05, 5.0), "start": (0.8, 0.2, 10.0), "end": (0.8, 0.2, 10.0)}
MOTION = {
    "clearance": (0.02, 0.005, 0.05),
    "com_height": (None, 0.2, 0.7),
    "knee_deg": (20.0, 5.0, 60.0),
    "zmp_margin": (0.01, 0.0, 0.02),
    "zmp_inward": (0.01, 0.0, 0.02),
    "rate": (50.0, 10.0, 500.0),
}
# The walk command's ranges: each walks on its model, in combination with the others, at the default timing
# (tests/test_walk_arcs.py; docs/walking.md has the table of what was measured).
LENGTH = (-0.08, 0.08)  # [m] per step, straight ahead or back
TURN_DEG = (-12.0, 12.0)  # [deg] per step (13 walks too on the measured grid; 14 fails backward on the real model)
COMBINED_LENGTH = 0.04  # [m] |length| at most with a turn or a side step
LATERAL = {"paper": (-0.02, 0.02), "real": (-0.011, 0.011)}  # [m] per pair of steps (the hip_z ranges)
# [m] the CoM heights that walk (the 6 x 4 cm forward walk at the default timing): lower bends the knees past
# 0.7 of the stall torque, higher straightens them until the stance soles slip (the real legs end at 0.529 m).
COM_HEIGHT = {"paper": (0.52, 0.528), "real": (0.515, 0.528)}
PROFILE = "com_profile"  # the [motion.com_profile] table
PROFILE_KEYS = {"single_rise", "rise_time"}
SINGLE_RISE = (-0.01, 0.01)  # [m]
RISE_TIME = (0.15, 0.05, 1.0)  # [s] default, lower, upper (also at most start, end, double / 2)


@dataclass(frozen=True)
class WalkScenario:
    """A loaded walk file: its name, description, stepper and the generator's :class:`WalkSpec`."""

    source: str
    name: str
    description: str
    stepper: str
    spec: WalkSpec


def _choice(path, key: str, value, choices) -> str:
    if value not in choices:
        _fail(path, key, f"= {value!r} must be one of {list(choices)}")
    return value


def load_walk_scenario(path: str | Path, model: str | None = None) -> WalkScenario:
    """Read and validate a walk scenario file (schema in the module docstring).

    ``model``: walk it on this model instead of the file's; every model-dependent quantity is derived for
    it (a walk command's stance width, the start stance, the CoM height when the file does not set it).
    Explicit ``[[footsteps]]`` are world positions for the file's model: overriding their model is an error.
    """
    if model is not None and model not in P.MODELS:
        raise TaskFileError(f'model "{model}" is not one of {list(P.MODELS)}')
    from poppy_ctrl import arguments as arg

    path = arg.path("path", path)
    if not path.is_file():
        raise TaskFileError(
            f'walk scenario "{path}" does not exist' if not path.exists() else f'"{path}" is not a file'
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:
        raise TaskFileError(f"{path}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except tomllib.TOMLDecodeError as e:
        raise TaskFileError(f"{path}: not valid TOML: {e}") from None
    return walk_scenario_from_dict(data, path, model)


def walk_scenario_from_dict(data: dict, path: str | Path, model: str | None = None) -> WalkScenario:
    """Validate the parsed TOML ``data`` of a walk scenario (``path`` names it in errors; ``model`` as in
    :func:`load_walk_scenario`; schema above)."""
    _table(path, "", data, TOP_KEYS)
    name, description = _header(path, data, KIND, SCHEMA, "a walk scenario")
    file_model = _choice(path, "model", data.get("model", "paper"), P.MODELS)
    model = file_model if model is None else model
    if model != file_model and "footsteps" in data:
        _fail(path, "footsteps", f'are world positions for the file\'s model "{file_model}" (stance width '
              f'{1000 * 2 * P.GEOMETRIES[file_model].sole_lateral:.1f} mm); walking them on "{model}" '
              f'({1000 * 2 * P.GEOMETRIES[model].sole_lateral:.1f} mm) needs footsteps written for it')  # fmt: skip
    stepper = _choice(path, "stepper", data.get("stepper", "qp"), STEPPERS)
    natural = 2 * P.GEOMETRIES[model].sole_lateral
    if ("walk" in data) == ("footsteps" in data):
        _fail(path, "walk", "or [[footsteps]]: give exactly one of them")
    if "walk" in data:
        w = _table(path, "walk", data["walk"], WALK_KEYS)
        steps = w.get("steps", 4)
        if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 40:
            _fail(path, "walk.steps", f"= {steps!r} must be an integer in [1, 40]")
        length = _number(path, "walk.length", w.get("length", 0.0), *LENGTH)
        turn = _number(path, "walk.turn_deg", w.get("turn_deg", 0.0), *TURN_DEG)
        lat_lo, lat_hi = LATERAL[model]
        lateral = _number(path, "walk.lateral", w.get("lateral", 0.0), lat_lo, lat_hi)
        if (turn != 0.0 or lateral != 0.0) and abs(length) > COMBINED_LENGTH:
            other = f"turn_deg = {turn!r}" if turn != 0.0 else f"lateral = {lateral!r}"
            lim = COMBINED_LENGTH
            _fail(path, "walk.length", f"= {length!r} with {other}: a walk that turns or steps sideways steps "
                  f"at most {lim} m forward or backward ([-{lim}, {lim}])")  # fmt: skip
        left, right, footsteps = walk_command(
            steps,
            length,
            _number(path, "walk.width", w.get("width", natural), 0.05, 0.2),
            math.radians(turn),
            lateral,
            _choice(path, "walk.first", w.get("first", "left"), ("left", "right")),
        )
    else:
        raw = data["footsteps"]
        if not isinstance(raw, list) or not raw or len(raw) > 40:
            _fail(path, "footsteps", "must be a list of 1 to 40 [[footsteps]] tables")
        half = natural / 2
        left, right = SolePose(0.0, half, 0.0), SolePose(0.0, -half, 0.0)
        footsteps, last = [], None
        for i, st in enumerate(raw):
            key = f"footsteps[{i}]"
            st = _table(path, key, st, STEP_KEYS)
            side = _choice(path, f"{key}.side", st.get("side"), ("left", "right"))
            if side == last:
                _fail(path, f"{key}.side", f'= "{side}" repeats the previous step\'s foot; steps must alternate')
            last = side
            pose = SolePose(
                _number(path, f"{key}.x", st.get("x"), -10.0, 10.0),
                _number(path, f"{key}.y", st.get("y"), -10.0, 10.0),
                math.radians(_number(path, f"{key}.yaw_deg", st.get("yaw_deg", 0.0), -180.0, 180.0)),
            )
            footsteps.append(Footstep(side, pose))
    t = _table(path, "timing", data.get("timing", {}), set(TIMING))
    timing = Timing(**{k: _number(path, f"timing.{k}", t.get(k, d), lo, hi) for k, (d, lo, hi) in TIMING.items()})
    m = _table(path, "motion", data.get("motion", {}), set(MOTION) | {PROFILE})
    motion = {}
    for k, (d, lo, hi) in MOTION.items():
        v = m.get(k, d)
        if k == "com_height":
            lo, hi = COM_HEIGHT[model]
        motion[k] = None if v is None else _number(path, f"motion.{k}", v, lo, hi)
    if "com_height" in m and "knee_deg" in m:
        _fail(path, "motion.knee_deg", "and motion.com_height both set the stance: give one of them")
    rise, rise_time = 0.0, RISE_TIME[0]
    if PROFILE in m:
        key = f"motion.{PROFILE}"
        prof = _table(path, key, m[PROFILE], PROFILE_KEYS)
        if "single_rise" not in prof:
            _fail(path, f"{key}.single_rise", f"is required: a number in [{SINGLE_RISE[0]}, {SINGLE_RISE[1]}] [m]")
        rise = _number(path, f"{key}.single_rise", prof["single_rise"], *SINGLE_RISE)
        upper = min(RISE_TIME[2], timing.start, timing.end, timing.double / 2)
        if upper < RISE_TIME[1]:
            _fail(path, key, f"needs timing.start, timing.end and timing.double / 2 of at least {RISE_TIME[1]} s")
        rise_time = _number(path, f"{key}.rise_time", prof.get("rise_time", min(RISE_TIME[0], upper)),
                            RISE_TIME[1], upper)  # fmt: skip
    spec = WalkSpec(
        left,
        right,
        tuple(footsteps),
        timing,
        clearance=motion["clearance"],
        com_height=motion["com_height"],
        com_single_rise=rise,
        com_rise_time=rise_time,
        knee=math.radians(motion["knee_deg"]),
        zmp_margin=motion["zmp_margin"],
        zmp_inward=motion["zmp_inward"],
        rate=motion["rate"],
        model=model,
        fit_turns="walk" in data,
    )
    return WalkScenario(str(path), name.strip(), description, stepper, spec)
