"""Declarative IK scenario files (``tasks/*.toml``): targets, start configurations, stop rule, solver runs.

Every file in ``tasks/`` names its ``kind`` (which loader reads it: :data:`poppy_ctrl.scenarios.kinds.KINDS`).
This module reads the ``"ik_targets"`` kind. A scenario file is TOML with ``schema = 1``;
:func:`load_task_file` reads and validates it into a :class:`TaskFile`, raising :class:`TaskFileError` (an
:class:`~poppy_ctrl.exceptions.InvalidInput`) that names the file, the key and what is allowed. Unknown keys
are errors, so a typo never passes silently. Schema 1::

    kind = "ik_targets"
    schema = 1
    name = "..."                    # required
    description = "..."             # optional
    [chain]    base, tip (frames), side = "left" | "right" (whose paper frame positions use)
    [frame]    positions = "paper" | "base", unit = "cm" | "m"
    [stop]     max_iter (int > 0), tol (> 0, in [frame].unit)
    [[starts]] name, q_deg = {joint = degrees, ...} (joints left out are 0), doc
    [[targets]] name, position = [x, y, z] (in [frame]), paper = {column = iterations | "note"}
    [[runs]]   name, solver (registry name), label, options = {...}, paper_column (optional)
    [[sweeps]] name, run (a run name), option, values = [...], targets / starts (names; default all)

``"paper"`` positions are in the paper's frame (X lateral, Y backward, Z up) and need the chain's base
to be the pelvis; ``"base"`` positions are in the chain's base frame (x forward, y left, z up).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from poppy_ctrl.kinematics.frames import M_PER_CM, paper_to_pelvis
from poppy_ctrl.scenarios.kinds import KINDS, TaskFileError

SCHEMA = 1
KIND = "ik_targets"
FRAMES = ("paper", "base")
UNITS = {"cm": M_PER_CM, "m": 1.0}
SIDES = ("left", "right")


@dataclass(frozen=True)
class StopRule:
    max_iter: int
    tol_m: float  # [m]


@dataclass(frozen=True)
class Start:
    name: str
    q_deg: dict[str, float]  # joint name -> degrees; joints not named are 0
    doc: str = ""

    def q(self, joint_names: list[str] | tuple[str, ...]) -> np.ndarray:
        """The configuration [rad] in the order of ``joint_names``; :class:`TaskFileError` on an unknown joint."""
        unknown = sorted(set(self.q_deg) - set(joint_names))
        if unknown:
            raise TaskFileError(f'start "{self.name}": joint(s) {unknown} are not chain joints {list(joint_names)}')
        return np.radians([self.q_deg.get(j, 0.0) for j in joint_names])


@dataclass(frozen=True)
class PaperResult:
    """What the paper reports for one target and method: an iteration count, or only a note."""

    iterations: int | None
    note: str = ""

    def __str__(self) -> str:
        return str(self.iterations) if self.iterations is not None else self.note


@dataclass(frozen=True)
class Target:
    name: str
    position: tuple[float, float, float]  # as written, in the file's frame and unit
    position_m: np.ndarray  # [m] chain base frame, shape (3,)
    paper: dict[str, PaperResult] = field(default_factory=dict)


@dataclass(frozen=True)
class Run:
    name: str
    solver: str
    label: str
    options: dict[str, object]
    paper_column: str | None = None


@dataclass(frozen=True)
class Sweep:
    name: str
    run: str
    option: str
    values: tuple[float, ...]
    targets: tuple[str, ...]
    starts: tuple[str, ...]


@dataclass(frozen=True)
class TaskFile:
    source: str
    name: str
    description: str
    base: str
    tip: str
    side: str
    frame: str
    unit: str
    stop: StopRule
    starts: tuple[Start, ...]
    targets: tuple[Target, ...]
    runs: tuple[Run, ...]
    sweeps: tuple[Sweep, ...]

    def run(self, name: str) -> Run:
        return _by_name(self.runs, name, "run", self.source)

    def start(self, name: str) -> Start:
        return _by_name(self.starts, name, "start", self.source)

    def target(self, name: str) -> Target:
        return _by_name(self.targets, name, "target", self.source)


def _by_name(items, name, kind, source):
    for it in items:
        if it.name == name:
            return it
    raise TaskFileError(f'{source}: {kind} "{name}" is not one of {[it.name for it in items]}')


# --------------------------------------------------------------------------------------------- parsing
class _Ctx:
    """Error helper: every message starts with the file and the key path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, where: str, msg: str):
        raise TaskFileError(f"{self.source}: {where}: {msg}")

    def keys(self, table: dict, where: str, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
        if not isinstance(table, dict):
            self.fail(where, f"must be a table, got {type(table).__name__}")
        missing = [k for k in required if k not in table]
        if missing:
            self.fail(where, f"missing key(s) {missing}")
        unknown = sorted(set(table) - set(required) - set(optional))
        if unknown:
            self.fail(where, f"unknown key(s) {unknown}; allowed: {sorted(required + optional)}")

    def string(self, value, where: str, choices: tuple[str, ...] | None = None) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(where, f"{value!r} must be a non-empty string")
        if choices is not None and value not in choices:
            self.fail(where, f'"{value}" is not one of {list(choices)}')
        return value

    def number(self, value, where: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            self.fail(where, f"{value!r} must be a finite number")
        if positive and value <= 0:
            self.fail(where, f"{value!r} must be > 0")
        return float(value)

    def integer(self, value, where: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
            self.fail(where, f"{value!r} must be a positive integer")
        return value

    def array_of_tables(self, data: dict, key: str, required: bool = True) -> list[dict]:
        items = data.get(key, [])
        if not isinstance(items, list) or not all(isinstance(t, dict) for t in items):
            self.fail(key, f"must be an array of tables ([[{key}]])")
        if required and not items:
            self.fail(key, f"at least one [[{key}]] entry is required")
        names = [t.get("name") for t in items]
        dup = sorted({str(n) for n in names if names.count(n) > 1})
        if dup:
            self.fail(key, f"duplicate name(s) {dup}")
        return items

    def names(self, value, where: str, allowed: list[str]) -> tuple[str, ...]:
        if not isinstance(value, list) or not value:
            self.fail(where, f"{value!r} must be a non-empty list of names from {allowed}")
        for v in value:
            if v not in allowed:
                self.fail(where, f'"{v}" is not one of {allowed}')
        return tuple(value)


def parse_task(data: dict, source: str = "<task>") -> TaskFile:
    """Validate a parsed TOML document (a dict) against schema 1."""
    cx = _Ctx(source)
    if data.get("kind") != KIND:
        cx.fail("kind", f"{data.get('kind')!r} is not {KIND!r}; files of kind {sorted(KINDS)} have their own loaders")
    if "schema" not in data:
        cx.fail("schema", f"missing; add schema = {SCHEMA} at the top")
    if data["schema"] != SCHEMA or isinstance(data["schema"], bool):
        cx.fail("schema", f"{data['schema']!r} is not supported; this version reads schema = {SCHEMA}")
    cx.keys(
        data,
        "top level",
        ("kind", "schema", "name", "chain", "frame", "stop", "starts", "targets", "runs"),
        ("description", "sweeps"),
    )
    name = cx.string(data["name"], "name")
    description = data.get("description", "")
    if not isinstance(description, str):
        cx.fail("description", "must be a string")

    chain = data["chain"]
    cx.keys(chain, "chain", ("base", "tip"), ("side",))
    base, tip = cx.string(chain["base"], "chain.base"), cx.string(chain["tip"], "chain.tip")
    side = cx.string(chain.get("side", "left"), "chain.side", SIDES)

    frame_t = data["frame"]
    cx.keys(frame_t, "frame", ("positions", "unit"))
    frame = cx.string(frame_t["positions"], "frame.positions", FRAMES)
    unit = cx.string(frame_t["unit"], "frame.unit", tuple(UNITS))
    if frame == "paper" and base != "pelvis":
        cx.fail("frame.positions", f'"paper" positions need chain.base = "pelvis", not "{base}"; use "base"')

    stop_t = data["stop"]
    cx.keys(stop_t, "stop", ("max_iter", "tol"))
    stop = StopRule(
        cx.integer(stop_t["max_iter"], "stop.max_iter"), cx.number(stop_t["tol"], "stop.tol", True) * UNITS[unit]
    )

    starts = []
    for i, s in enumerate(cx.array_of_tables(data, "starts")):
        w = f"starts[{i}]"
        cx.keys(s, w, ("name", "q_deg"), ("doc",))
        q = s["q_deg"]
        if not isinstance(q, dict):
            cx.fail(f"{w}.q_deg", "must be a table {joint = degrees, ...}")
        q_deg = {str(k): cx.number(v, f"{w}.q_deg.{k}") for k, v in q.items()}
        starts.append(Start(cx.string(s["name"], f"{w}.name"), q_deg, str(s.get("doc", ""))))

    targets = []
    for i, t in enumerate(cx.array_of_tables(data, "targets")):
        w = f"targets[{i}]"
        cx.keys(t, w, ("name", "position"), ("paper",))
        pos = t["position"]
        if not isinstance(pos, list) or len(pos) != 3:
            cx.fail(f"{w}.position", f"{pos!r} must be [x, y, z] in {unit}")
        pos = tuple(cx.number(v, f"{w}.position") for v in pos)
        m = np.asarray(pos) * UNITS[unit]
        position_m = paper_to_pelvis(np.asarray(pos) / M_PER_CM * UNITS[unit], side) if frame == "paper" else m
        paper = {}
        paper_t = t.get("paper", {})
        if not isinstance(paper_t, dict):
            cx.fail(f"{w}.paper", "must be a table {column = iterations | note}")
        for col, v in paper_t.items():
            if isinstance(v, str):
                paper[col] = PaperResult(None, v)
            elif isinstance(v, int) and not isinstance(v, bool) and v >= 0:
                paper[col] = PaperResult(v)
            else:
                cx.fail(f"{w}.paper.{col}", f"{v!r} must be an iteration count (integer >= 0) or a note (string)")
        targets.append(Target(cx.string(t["name"], f"{w}.name"), pos, position_m, paper))

    from poppy_ctrl.ik import SOLVERS  # the registry, read at load time so new solvers are accepted

    runs = []
    for i, r in enumerate(cx.array_of_tables(data, "runs")):
        w = f"runs[{i}]"
        cx.keys(r, w, ("name", "solver"), ("label", "options", "paper_column"))
        solver = cx.string(r["solver"], f"{w}.solver", tuple(sorted(SOLVERS)))
        opts = r.get("options", {})
        if not isinstance(opts, dict):
            cx.fail(f"{w}.options", "must be a table of solver options")
        for bad in ("tol", "max_iter"):
            if bad in opts:
                cx.fail(f"{w}.options.{bad}", "comes from [stop]; remove it here")
        col = r.get("paper_column")
        if col is not None:
            col = cx.string(col, f"{w}.paper_column")
        rname = cx.string(r["name"], f"{w}.name")
        runs.append(Run(rname, solver, str(r.get("label", rname)), dict(opts), col))

    sweeps = []
    run_names = [r.name for r in runs]
    for i, s in enumerate(cx.array_of_tables(data, "sweeps", required=False)):
        w = f"sweeps[{i}]"
        cx.keys(s, w, ("name", "run", "option", "values"), ("targets", "starts"))
        run = cx.names([s["run"]], f"{w}.run", run_names)[0]
        values = s["values"]
        if not isinstance(values, list) or not values:
            cx.fail(f"{w}.values", f"{values!r} must be a non-empty list of numbers")
        vals = tuple(cx.number(v, f"{w}.values") for v in values)
        tnames = [t.name for t in targets]
        snames = [st.name for st in starts]
        sweeps.append(
            Sweep(
                cx.string(s["name"], f"{w}.name"),
                run,
                cx.string(s["option"], f"{w}.option"),
                vals,
                cx.names(s["targets"], f"{w}.targets", tnames) if "targets" in s else tuple(tnames),
                cx.names(s["starts"], f"{w}.starts", snames) if "starts" in s else tuple(snames),
            )
        )
    return TaskFile(
        source,
        name,
        description,
        base,
        tip,
        side,
        frame,
        unit,
        stop,
        tuple(starts),
        tuple(targets),
        tuple(runs),
        tuple(sweeps),
    )


def load_task_file(path: str | Path) -> TaskFile:
    """Read and validate a scenario file; :class:`TaskFileError` names the problem."""
    from poppy_ctrl import arguments as arg

    path = arg.path("path", path)
    if not path.is_file():
        raise TaskFileError(f'task file "{path}" does not exist')
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise TaskFileError(f'task file "{path}" is not valid TOML: {e}') from None
    return parse_task(data, str(path))
