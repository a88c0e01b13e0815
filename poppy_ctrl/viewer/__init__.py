"""The 3-D viewer: trajectories the project writes drawn with Meshcat, live (a local server) or as one HTML file.

The only package of the project that imports meshcat. Typical use::

    from poppy_ctrl.viewer import read_trajectory, build_scene, export_html
    scene = build_scene(read_trajectory("walk.csv"))
    export_html(scene, "walk.html")   # self-contained; or display `scene` in Jupyter (inline, no server)

``poppy-ctrl view TRAJECTORY.csv`` is the command line (:mod:`poppy_ctrl.cli.view`).
"""

from poppy_ctrl.viewer.figure2 import DEFAULT_METHODS, figure2_results, figure2_scene
from poppy_ctrl.viewer.html import export_html, scene_html
from poppy_ctrl.viewer.meshcat_backend import MeshcatServer, ViewerServerError
from poppy_ctrl.viewer.scene import DISPLAY_RATE, Scene, build_scene
from poppy_ctrl.viewer.trajectory import Trajectory, read_trajectory, swing_trajectory, write_ik_paths

__all__ = [
    "DEFAULT_METHODS",
    "DISPLAY_RATE",
    "MeshcatServer",
    "Scene",
    "Trajectory",
    "ViewerServerError",
    "build_scene",
    "export_html",
    "figure2_results",
    "figure2_scene",
    "read_trajectory",
    "scene_html",
    "swing_trajectory",
    "write_ik_paths",
]
