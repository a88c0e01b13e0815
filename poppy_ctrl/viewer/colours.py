"""The viewer's overlay colours (r, g, b, a in 0..1), below every other viewer module.

The scene builder (:mod:`~poppy_ctrl.viewer.scene`, which re-exports them) and the Meshcat commands
(:mod:`~poppy_ctrl.viewer.commands`, the ground) both read them; keeping them here lets the commands and the
HTML export take a scene without importing the module that builds it.
"""

COLOURS = {
    "ground": (0.93, 0.93, 0.90, 1.0),
    "com": (0.95, 0.75, 0.1, 1.0),
    "com_ground": (0.7, 0.55, 0.1, 1.0),
    "zmp": (0.1, 0.7, 0.3, 1.0),
    "support": (0.2, 0.7, 0.9, 0.35),
    "footprint": (0.15, 0.15, 0.15, 1.0),
    "target": (0.85, 0.1, 0.1, 1.0),
    "target_missed": (0.5, 0.0, 0.5, 1.0),
    "workspace": (0.55, 0.55, 0.6, 1.0),
    "cop": (0.55, 0.1, 0.75, 1.0),
    "fallen": (0.9, 0.05, 0.05, 1.0),
}
