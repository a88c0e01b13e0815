"""The per-step turn range: every walk command of a grid generated and checked by the walk gate, on both models.

Turns ``--turns`` [deg per step] x lengths -0.04 .. 0.04 m (1 cm apart) x side steps (0, +-half and +-the model's
largest per pair, ``poppy_ctrl.scenarios.walk.LATERAL``) x ``--steps`` at the default timing (both first feet
without a side step). Prints each failure (model, turn, steps, length, side step, the gate's reason) and the
count; docs/walking.md quotes it.

Usage: ``.venv/bin/python experiments/turn_range.py --turns 12,-12,13,-13 --steps 2,6,10``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.model import params as P  # noqa: E402
from poppy_ctrl.scenarios.walk import LATERAL  # noqa: E402
from poppy_ctrl.walking.checked import try_walk  # noqa: E402
from poppy_ctrl.walking.footsteps import Timing, walk_command  # noqa: E402
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec  # noqa: E402

LENGTHS = [k / 100 for k in range(-4, 5)]  # [m] per step
DEFAULT_TIMING = Timing(single=0.6, double=0.3, start=0.8, end=0.8)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--turns", default="12,-12,13,-13", help="turns per step [deg], comma-separated")
    ap.add_argument("--steps", default="2,6,10", help="numbers of steps, comma-separated")
    args = ap.parse_args(argv)
    turns = [float(x) for x in args.turns.split(",")]
    steps_list = [int(x) for x in args.steps.split(",")]
    n = failed = 0
    t0 = time.perf_counter()
    for model in P.MODELS:
        gen = WalkGenerator(model)
        side = LATERAL[model][1]
        width = 2 * P.GEOMETRIES[model].sole_lateral
        for turn in turns:
            for steps in steps_list:
                for length in LENGTHS:
                    for lateral in (0.0, side, -side, side / 2, -side / 2):
                        for first in ("left", "right") if lateral == 0.0 else ("left",):
                            left, right, fs = walk_command(steps, length, width, math.radians(turn), lateral, first)
                            spec = WalkSpec(left, right, tuple(fs), DEFAULT_TIMING, model=model, fit_turns=True)
                            trial = try_walk(spec, generator=gen)
                            n += 1
                            if not trial.passed:
                                failed += 1
                                print(f"{model} turn {turn:+.1f} deg, {steps} steps, length {length:+.2f} m, "
                                      f"side {lateral:+.4f} m ({first} first): {trial.reason}", flush=True)  # fmt: skip
    print(f"{n} walks, {failed} failed ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
