"""The 3-D viewer: trajectories the project writes drawn with Meshcat, live (a local server) or as one HTML file.

The only package of the project that imports meshcat. Typical use::

    from poppy_ctrl.viewer import read_trajectory, build_scene, export_html
    scene = build_scene(read_trajectory("walk.csv"))
    export_html(scene, "walk.html")   # self-contained; or display `scene` in Jupyter (inline, no server)

A simulated run next to its plan (the simulated robot translucent)::

    scene = overlay_scene(read_trajectory("sim.csv"), read_trajectory("walk.csv"), offset=0.0)

``poppy-ctrl view TRAJECTORY.csv`` is the command line (:mod:`poppy_ctrl.cli.view`).
"""

from __future__ import annotations

import importlib

# name -> module; imported on first use, so reading a trajectory or building a scene does not load meshcat.
_EXPORTS = {
    "DEFAULT_METHODS": "figure2",
    "figure2_results": "figure2",
    "figure2_scene": "figure2",
    "export_html": "html",
    "scene_html": "html",
    "MeshcatServer": "meshcat_backend",
    "SIM_OPACITY": "overlay",
    "check_overlay": "overlay",
    "overlay_scene": "overlay",
    "ViewerServerError": "meshcat_backend",
    "DISPLAY_RATE": "scene",
    "Scene": "scene",
    "build_scene": "scene",
    "Trajectory": "trajectory",
    "read_trajectory": "trajectory",
    "swing_trajectory": "trajectory",
    "write_ik_paths": "trajectory",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
