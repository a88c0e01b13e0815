"""A walk and its simulation in one scene: the plan opaque, the simulated robot translucent, time-aligned.

``poppy-ctrl simulate WALK.csv --out SIM.csv`` writes the simulated run with ``t = 0`` at the walk's first row
(:mod:`poppy_ctrl.sim.replay`), so the plan is drawn at ``t_plan - t_plan[0]`` and the simulation at its own
``t``. The two robots overlap (``offset = 0``) or stand side by side (``offset`` [m] moves the simulated robot
and its overlays along the world y axis, + = to the plan's left). The plan brings its overlays (sole paths,
CoM, planned ZMP, footprints, support polygons); the simulation its CoM, the measured CoP, the fallen marker
and the status text. Scene paths: ``plan/robot/<visual>``, ``sim/robot/<visual>``, ``sim/fallen/marker``.

Typical use (a notebook)::

    from poppy_ctrl.viewer import overlay_scene, read_trajectory
    scene = overlay_scene(read_trajectory("sim.csv"), read_trajectory("walk.csv"))
    scene  # inline in Jupyter; or export_html(scene, "sim_vs_plan.html")
"""

from __future__ import annotations

import math

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.viewer.scene import DISPLAY_RATE, Scene, add_trajectory, display_indices
from poppy_ctrl.viewer.trajectory import Trajectory, _joint_q_index

SIM_OPACITY = 0.35  # opacity of the simulated robot's materials next to the (opaque) plan
# [s] the sim's phase at a tick must be the plan's phase within this time of it (the replay samples the plan
# every 20 ms; a phase change can fall between two ticks).
PHASE_TIME_TOL = 0.03


def _phase_at(t_plan: np.ndarray, phase: list[str], t: np.ndarray) -> list[str]:
    """The plan's phase at times ``t`` (the row at or before each time, held at both ends)."""
    idx = np.clip(np.searchsorted(t_plan, t + 1e-9, side="right") - 1, 0, len(t_plan) - 1)
    return [phase[i] for i in idx]


def check_overlay(sim: Trajectory, plan: Trajectory) -> tuple[float, float]:
    """Refuse a pair that is not a sim run and the walk it replays; returns the common time span [s].

    Checks: ``sim`` is a sim file and ``plan`` a walk; both are for the same model and joints; their times
    (the plan shifted to start at 0, as ``poppy-ctrl simulate`` does) overlap; the sim's support phase
    agrees with the plan's at every common tick (within ``PHASE_TIME_TOL``).
    """
    if sim.kind != "sim":
        raise InvalidInput(
            f"{sim.source or 'the trajectory'} is a {sim.kind} file; the plan overlay needs a sim CSV "
            "(poppy-ctrl simulate) as the trajectory"
        )
    if plan.kind != "walk":
        raise InvalidInput(
            f"plan {plan.source or '<trajectory>'} is a {plan.kind} file; it must be the walk CSV (poppy-ctrl walk) "
            "the sim CSV was simulated from"
        )
    ms, mp = getattr(sim.robot, "model_name", None), getattr(plan.robot, "model_name", None)
    if ms != mp or sim.robot.source != plan.robot.source:
        raise InvalidInput(f"the sim is for the {ms} model ({sim.robot.source}) and the plan for the {mp} model")
    js, jp = sorted(_joint_q_index(sim.robot)), sorted(_joint_q_index(plan.robot))
    if js != jp:
        raise InvalidInput(f"the sim's joints {js} are not the plan's {jp}")
    t_plan = plan.t - plan.t[0]
    lo, hi = max(float(sim.t[0]), 0.0), min(float(sim.t[-1]), float(t_plan[-1]))
    if hi <= lo:
        raise InvalidInput(
            f"the sim's times [{sim.t[0]:.3f}, {sim.t[-1]:.3f}] s and the plan's [0, {t_plan[-1]:.3f}] s (its first "
            "row at 0, as poppy-ctrl simulate aligns them) do not overlap"
        )
    common = np.flatnonzero((sim.t >= lo) & (sim.t <= hi))
    t = sim.t[common]
    near = [_phase_at(t_plan, plan.phase, t + dt) for dt in (-PHASE_TIME_TOL, 0.0, PHASE_TIME_TOL)]
    for k, i in enumerate(common):
        if sim.phase[i] not in (near[0][k], near[1][k], near[2][k]):
            raise InvalidInput(
                f"{sim.source or 'the sim'} was not simulated from plan {plan.source or '<trajectory>'}: at "
                f"t = {t[k]:.3f} s the sim's phase is {sim.phase[i]} and the plan's {near[1][k]}"
            )
    return lo, hi


def _nearest(t: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Index of the row of ``t`` nearest to each grid time (clamped to the first and last rows)."""
    i = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    prev = np.clip(i - 1, 0, len(t) - 1)
    return np.where(np.abs(t[prev] - grid) <= np.abs(t[i] - grid), prev, i)


def overlay_scene(
    sim: Trajectory,
    plan: Trajectory,
    rate: float = DISPLAY_RATE,
    offset: float = 0.0,
    opacity: float = SIM_OPACITY,
    title: str | None = None,
) -> Scene:
    """One scene with the plan (opaque) and the simulated robot (``opacity``), frames at ``rate`` [Hz].

    ``offset`` [m] moves the simulated robot along world y (0 = overlaid). See the module doc.
    """
    for name, traj in (("sim", sim), ("plan", plan)):
        if not isinstance(traj, Trajectory):
            raise InvalidInput(f"{name} must be a Trajectory (read_trajectory); got {type(traj).__name__}")
    if not (isinstance(offset, int | float) and math.isfinite(offset)):
        raise InvalidInput(f"offset {offset!r} must be a finite number of metres (0 = overlaid)")
    if not (isinstance(opacity, int | float) and 0 < opacity <= 1):
        raise InvalidInput(f"opacity {opacity!r} must be in (0, 1] (1 = opaque)")
    check_overlay(sim, plan)
    t_plan = plan.t - plan.t[0]
    union = np.union1d(sim.t, t_plan)
    grid = union[display_indices(union, rate)]
    if title is None:
        fall = sim.fall_time
        state = "stayed up" if fall is None else f"fell at {fall:.2f} s"
        title = f"plan {plan.source} (opaque) vs simulated {sim.source} (translucent, {state})"
    scene = Scene(title, grid - grid[0], ground=True)
    add_trajectory(scene, plan, _nearest(t_plan, grid), prefix="plan/")
    add_trajectory(
        scene, sim, _nearest(sim.t, grid), prefix="sim/", opacity=opacity, shift=(0.0, offset, 0.0),
        ground_overlays=offset != 0.0,
    )  # fmt: skip
    return scene
