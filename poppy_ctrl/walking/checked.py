"""A walk generated and independently checked, the way the CLI and the experiments produce it."""

from __future__ import annotations

import math
from dataclasses import dataclass

from poppy_ctrl.exceptions import InvalidInput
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
    if stepper not in STEPPERS:
        raise InvalidInput(f'stepper "{stepper}" is not one of {list(STEPPERS)}')
    reuse = generator is not None and generator.model == spec.model and generator.stepper == stepper
    gen = generator if reuse else WalkGenerator(spec.model, stepper=stepper)
    return check_generated(gen.generate(spec))


def check_generated(walk: GeneratedWalk) -> CheckedWalk:
    """Check a generated walk (ours, or Placo's pattern generator's) as :func:`checked_walk` does."""
    traj = WalkTrajectory(walk.t, tuple(walk.phase), walk.q, tuple(walk.robot.model.names[2:]), walk.zmp_plan,
                          walk.spec.clearance)  # fmt: skip
    report = check_walk(traj, walk.robot, zmp_margin=ZMP_MARGIN, torque_ratio_max=TORQUE_RATIO_MAX)
    return CheckedWalk(walk, traj, report)
