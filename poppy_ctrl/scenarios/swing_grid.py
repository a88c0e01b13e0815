"""The swing benchmark grid as a declarative TOML file (``tasks/swing_grid.toml``).

Schema 1 (unknown keys are errors, so a typo never passes silently)::

    kind = "swing_grid"
    schema = 1
    name = "..."; description = "..."
    [stance]  side = "left" | "right", sole = "default" | [x, y, z] (m), tilt_tol_deg = 2.0
    [grid]    length_m, lateral_m, clearance_m, duration_s: lists (the product is the grid)
    [smoke]   the same four lists, plus smoke_cases = [case names]
    [[cases]] name, doc, start_m, end_m (offsets from the stance, m), clearance_m, duration_s,
              obstacles = [[x0, x1, height], ...] (m, pelvis frame; optional)

Grid steps: ``start = stance + (-L/2, 0, 0)``, ``end = stance + (L/2, lateral, 0)``; lateral (and every
y offset) is mirrored for the right leg.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model import params as P
from poppy_ctrl.trajopt.request import Obstacle, SwingRequest, default_stance_sole

SCHEMA = 1
AXES = ("length_m", "lateral_m", "clearance_m", "duration_s")
DEFAULT_GRID = Path(__file__).resolve().parents[2] / "tasks" / "swing_grid.toml"


class GridFileError(InvalidInput):
    """A grid file is missing, is not TOML, or breaks the schema (the message names file and key)."""


@dataclass(frozen=True)
class GridStep:
    """One benchmark step: its name, grid coordinates (NaN for named cases) and the request."""

    name: str
    length: float
    lateral: float
    clearance: float
    duration: float
    request: SwingRequest


@dataclass(frozen=True)
class SwingGrid:
    name: str
    description: str
    side: str
    stance: np.ndarray
    tilt_tol: float
    axes: dict[str, tuple[float, ...]]
    smoke_axes: dict[str, tuple[float, ...]]
    smoke_cases: tuple[str, ...]
    cases: tuple[dict, ...]

    def steps(self, smoke: bool = False) -> list[GridStep]:
        """The grid's steps (product of the axes, in that nesting order), then the named cases."""
        axes = self.smoke_axes if smoke else self.axes
        s = 1.0 if self.side == "left" else -1.0
        out = []
        for L, lat, c, T in itertools.product(*(axes[a] for a in AXES)):
            start = self.stance + np.array([-L / 2, 0.0, 0.0])
            end = self.stance + np.array([L / 2, s * lat, 0.0])
            req = SwingRequest(self.side, start, end, T, c, tilt_tol=self.tilt_tol)
            out.append(GridStep(f"L{L * 100:g}_y{lat * 100:g}_c{c * 100:g}_T{T:g}", L, lat, c, T, req))
        for case in self.cases:
            if smoke and case["name"] not in self.smoke_cases:
                continue
            flip = np.array([1.0, s, 1.0])
            req = SwingRequest(
                self.side,
                self.stance + flip * case["start_m"],
                self.stance + flip * case["end_m"],
                case["duration_s"],
                case["clearance_m"],
                obstacles=tuple(Obstacle(*o) for o in case.get("obstacles", [])),
                tilt_tol=self.tilt_tol,
            )
            nan = math.nan
            out.append(GridStep(case["name"], nan, nan, case["clearance_m"], case["duration_s"], req))
        return out


def _err(path, msg: str) -> GridFileError:
    return GridFileError(f"{path}: {msg}")


def _keys(path, where: str, table: dict, allowed: set[str], required: set[str]) -> None:
    if not isinstance(table, dict):
        raise _err(path, f"[{where}] must be a table")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _err(path, f"[{where}] has unknown key(s) {unknown}; allowed: {sorted(allowed)}")
    missing = sorted(required - set(table))
    if missing:
        raise _err(path, f"[{where}] is missing {missing}")


def _numbers(path, where: str, value, n: int | None = None) -> tuple[float, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, int | float) for v in value):
        raise _err(path, f"{where} must be a non-empty list of numbers, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise _err(path, f"{where} = {value!r} contains NaN or inf")
    if n is not None and len(value) != n:
        raise _err(path, f"{where} must have {n} numbers, got {len(value)}")
    return tuple(float(v) for v in value)


def load_grid(path: str | Path = DEFAULT_GRID) -> SwingGrid:
    """Read and validate a grid file; :class:`GridFileError` names the file and the bad key."""
    from poppy_ctrl import arguments as arg

    path = arg.path("path", path)
    if not path.is_file():
        raise GridFileError(f'grid file "{path}" does not exist')
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise _err(path, f"is not valid TOML: {e}") from None
    if data.get("kind") != "swing_grid":
        raise _err(path, f"kind = {data.get('kind')!r}; this loader reads kind = 'swing_grid'")
    _keys(
        path,
        "top level",
        data,
        {"kind", "schema", "name", "description", "stance", "grid", "smoke", "cases"},
        {
            "kind",
            "schema",
            "name",
            "stance",
            "grid",
        },
    )
    if data["schema"] != SCHEMA:
        raise _err(path, f"schema = {data['schema']!r}; this loader reads schema {SCHEMA}")
    st = data["stance"]
    _keys(path, "stance", st, {"side", "sole", "tilt_tol_deg"}, {"side"})
    side = st["side"]
    if side not in P.SIDES:
        raise _err(path, f'[stance] side = "{side}" is not one of {list(P.SIDES)}')
    sole = st.get("sole", "default")
    stance = default_stance_sole(side) if sole == "default" else np.array(_numbers(path, "[stance] sole", sole, 3))
    tilt = math.radians(float(st.get("tilt_tol_deg", 2.0)))
    _keys(path, "grid", data["grid"], set(AXES), set(AXES))
    axes = {a: _numbers(path, f"[grid] {a}", data["grid"][a]) for a in AXES}
    smoke = data.get("smoke", {k: [v[0]] for k, v in axes.items()})
    _keys(path, "smoke", smoke, {*AXES, "smoke_cases"}, set(AXES))
    smoke_axes = {a: _numbers(path, f"[smoke] {a}", smoke[a]) for a in AXES}
    cases = []
    for i, c in enumerate(data.get("cases", [])):
        where = f"cases[{i}]"
        _keys(
            path,
            where,
            c,
            {"name", "doc", "start_m", "end_m", "clearance_m", "duration_s", "obstacles"},
            {"name", "start_m", "end_m", "clearance_m", "duration_s"},
        )
        case = {
            "name": str(c["name"]),
            "start_m": np.array(_numbers(path, f"{where}.start_m", c["start_m"], 3)),
            "end_m": np.array(_numbers(path, f"{where}.end_m", c["end_m"], 3)),
            "clearance_m": _numbers(path, f"{where}.clearance_m", [c["clearance_m"]])[0],
            "duration_s": _numbers(path, f"{where}.duration_s", [c["duration_s"]])[0],
            "obstacles": [_numbers(path, f"{where}.obstacles", o, 3) for o in c.get("obstacles", [])],
        }
        cases.append(case)
    names = [c["name"] for c in cases]
    if len(set(names)) != len(names):
        raise _err(path, f"case names {names} are not unique")
    smoke_cases = tuple(str(n) for n in smoke.get("smoke_cases", []))
    unknown = sorted(set(smoke_cases) - set(names))
    if unknown:
        raise _err(path, f"[smoke] smoke_cases {unknown} are not case names {names}")
    grid = SwingGrid(
        str(data["name"]),
        str(data.get("description", "")),
        side,
        stance,
        tilt,
        axes,
        smoke_axes,
        smoke_cases,
        tuple(cases),
    )
    try:  # build every request once so a bad value fails at load time, naming the file
        grid.steps(False)
    except InvalidInput as e:
        raise _err(path, str(e)) from None
    return grid
