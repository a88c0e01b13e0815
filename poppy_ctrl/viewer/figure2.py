"""The paper's Figure 2 in 3-D: the end effector after each iteration of several IK methods, same target.

:func:`figure2_results` runs each method from the project's solver registry on one chain, target and start;
:func:`figure2_scene` draws their tip paths (one colour per method), the target, the robot stepping through
each method's iterates in turn, and optionally a cloud of reachable tip positions (the workspace).
"""

from __future__ import annotations

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.ik import make_solver
from poppy_ctrl.ik.base import check_target
from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.viewer.scene import COLOURS, Cloud, Scene, build_scene
from poppy_ctrl.viewer.trajectory import paths_trajectory

# label -> (registry name, options): the paper's two baselines with its settings, and the QP solvers.
DEFAULT_METHODS: dict[str, tuple[str, dict]] = {
    "CCD": ("ccd", {}),
    "Jacobian (paper, pinv, gamma 0.005)": ("jacobian", {"gamma": 0.005, "inverse": "pinv"}),
    "QP IK": ("qp", {}),
    "Placo": ("placo", {}),
}


def figure2_results(chain: Chain, target, q0=None, methods: dict[str, tuple[str, dict]] | None = None) -> dict:
    """label -> :class:`~poppy_ctrl.ik.IKResult` of each method on ``target`` [m, chain base frame] from ``q0``."""
    target = check_target(target)
    methods = DEFAULT_METHODS if methods is None else methods
    if not methods:
        raise InvalidInput("no IK method given; give at least one (label -> (solver, options))")
    out = {}
    for label, (name, options) in methods.items():
        out[label] = make_solver(name, chain, **options).solve(target, q0)
    return out


def figure2_scene(
    chain: Chain,
    target,
    q0=None,
    methods: dict[str, tuple[str, dict]] | None = None,
    workspace_points: int = 0,
    seed: int = 0,
    results: dict | None = None,
) -> Scene:
    """The 3-D Figure 2 scene (chain base frame = world; no ground). ``results`` reuses earlier solves."""
    results = figure2_results(chain, target, q0, methods) if results is None else results
    paths = {label: r.tip_path for label, r in results.items()}
    q_paths = {label: np.array([chain.full_q(q).copy() for q in r.q_path]) for label, r in results.items()}
    traj = paths_trajectory(chain.robot, paths, np.asarray(target, dtype=float)[None, :], q_paths)
    traj.source = f"target {np.round(np.asarray(target, dtype=float), 4).tolist()} m"
    scene = build_scene(traj, rate=1.0 / 0.05, title=f"IK iterates per method, {traj.source}")
    if workspace_points:
        if int(workspace_points) != workspace_points or workspace_points < 0:
            raise InvalidInput(f"workspace_points = {workspace_points!r} must be a non-negative integer")
        qs = chain.random_q(np.random.default_rng(seed), int(workspace_points))
        cloud = np.array([chain.fk(q) for q in qs])
        scene.clouds.append(Cloud("workspace", cloud, COLOURS["workspace"], 0.003))
    return scene
