"""Arguments and helpers shared by the sub-commands.

Light at import (argparse, math and the project's light modules only, see :mod:`poppy_ctrl.cli`): the helpers
import numpy and the kinematics when they are called, from a command's ``run``.
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model.params import MODELS

if TYPE_CHECKING:
    import numpy as np

    from poppy_ctrl.kinematics.robot import Chain, RobotModel

UNITS = ("rad", "deg")
# Restated from poppy_ctrl.kinematics.robot (which imports Pinocchio); tests/test_cli_startup.py checks them.
DEFAULT_BASE = "pelvis"
DEFAULT_TIP = "l_ankle"


def add_model_arg(parser) -> None:
    """``--model paper|real``: which of the project's generated models (default: the paper's)."""
    parser.add_argument(
        "--model",
        choices=MODELS,
        help="the project's model: paper (the paper's geometry and Table 1 ranges, the default) or real "
        "(the real robot's geometry and ranges)",
    )


def add_chain_args(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("robot description")
    add_model_arg(g)
    g.add_argument("--urdf", metavar="PATH", help="URDF file (default: the project's generated lower-body model)")
    g.add_argument("--base", metavar="FRAME", default=DEFAULT_BASE, help=f"base frame (default: {DEFAULT_BASE})")
    g.add_argument("--tip", metavar="FRAME", default=DEFAULT_TIP, help=f"tip frame (default: {DEFAULT_TIP})")


def robot_from_args(args: argparse.Namespace, variant: str = "legs", floating: bool = False) -> RobotModel:
    """The model named by ``--model`` (default paper) or the file given with ``--urdf`` (not both)."""
    from poppy_ctrl.kinematics.robot import RobotModel

    urdf = getattr(args, "urdf", None)
    if urdf is not None:
        if args.model is not None:
            raise InvalidInput(f'--model {args.model} and --urdf "{urdf}" both name a robot; give one of them')
        return RobotModel.from_urdf(urdf, floating=floating)
    return RobotModel.default(variant, floating=floating, model=args.model or "paper")


def chain_from_args(args: argparse.Namespace) -> Chain:
    return robot_from_args(args).chain(args.base, args.tip)


def parse_vector(text: str, name: str, n: int | None = None) -> np.ndarray:
    """``"1,2,3"`` -> array; :class:`InvalidInput` naming ``name`` on a bad or non-finite entry."""
    import numpy as np

    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise InvalidInput(f'{name} "{text}" must be comma-separated numbers') from None
    if not all(math.isfinite(v) for v in vals):
        raise InvalidInput(f'{name} "{text}" contains NaN or inf')
    if n is not None and len(vals) != n:
        raise InvalidInput(f'{name} "{text}" has {len(vals)} values; expected {n}')
    return np.array(vals)


def check_range(name: str, value, lo: float, hi: float, unit: str = "", lo_open: bool = False) -> float | None:
    """``value`` (``None`` passes) as a float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``), else
    :class:`InvalidInput` naming the option, the value and the allowed range."""
    if value is None:
        return None
    v = float(value)
    ok = math.isfinite(v) and (lo < v if lo_open else lo <= v) and v <= hi
    if not ok:
        left = "(" if lo_open else "["
        raise InvalidInput(
            f"{name} = {value!r} {unit}".rstrip() + f" is out of range; allowed: {left}{lo:g}, {hi:g}] {unit}".rstrip()
        )
    return v


def check_files(inputs: dict[str, str | None], outputs: dict[str, str | None]) -> None:
    """Before any work: each input (``{"walk": path}``, named "walk file" in messages) an existing regular
    file, each output (``{"--out": path}``) writable and neither an input nor another output."""
    from poppy_ctrl.io import check_input_path, check_outputs

    for name, path in inputs.items():
        if path is not None:
            check_input_path(path, f"{name} file")
    check_outputs(outputs, inputs)


def check_vector_ranges(name: str, values, ranges: list[tuple[str, float, float, str, bool]]) -> None:
    """Each entry of ``values`` (from :func:`parse_vector`) in its ``(label, lo, hi, unit, lo_open)`` range;
    the message names the option, the entry and its allowed range."""
    for v, (label, lo, hi, unit, lo_open) in zip(values, ranges):
        check_range(f"{name} {label}", float(v), lo, hi, unit, lo_open)


def to_rad(values: np.ndarray, units: str) -> np.ndarray:
    import numpy as np

    return np.radians(values) if units == "deg" else np.asarray(values, dtype=float)


def from_rad(values: np.ndarray, units: str) -> np.ndarray:
    import numpy as np

    return np.degrees(values) if units == "deg" else np.asarray(values, dtype=float)


PROGRESS_MIN_BYTES = 5_000_000  # inputs at least this large report their stages on a terminal


class StageProgress:
    """Stage lines on a terminal (stderr, one line rewritten in place) while a command works on an input of at
    least ``min_bytes``; silent otherwise (off a terminal, or for a small input)."""

    def __init__(self, prog: str, path: str, min_bytes: int | None = None):
        import os
        import sys
        import time

        try:
            size = os.path.getsize(path)
        except OSError:
            size = 0
        self.prog, self.size, self.clock = prog, size, time.perf_counter
        self.on = size >= (PROGRESS_MIN_BYTES if min_bytes is None else min_bytes) and sys.stderr.isatty()
        self.t0 = self.clock()

    def _line(self, text: str, end: str) -> None:
        import sys

        if self.on:
            print(f"\r{self.prog}: {text} [{self.clock() - self.t0:.1f} s]\033[K", end=end, file=sys.stderr, flush=True)

    def stage(self, what: str) -> None:
        extra = f" ({self.size / 1e6:.0f} MB)" if what.startswith("reading") else ""
        self._line(f"{what}{extra}...", "")

    def done(self, what: str = "ready") -> None:
        self._line(what, "\n")
