"""The MuJoCo simulation (the only importer of mujoco).

MuJoCo's renderer is never used here: unless the user chose a backend, ``MUJOCO_GL=disable`` is set before any
module of this package imports mujoco (this ``__init__`` runs first). Without it, ``import mujoco`` imports glfw,
which runs a Python subprocess to read its library version (0.5 s), whose BrokenPipe traceback reached the
terminal when a Ctrl-C ended ``play`` or ``simulate`` meanwhile.
"""

import os

os.environ.setdefault("MUJOCO_GL", "disable")
