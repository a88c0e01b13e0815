"""Declarative scenario files (``tasks/*.toml``), one schema per kind: loading and validation.

Every file names its ``kind``; :data:`poppy_ctrl.scenarios.kinds.KINDS` maps each kind to its loader:
:mod:`~poppy_ctrl.scenarios.ik_targets` (IK targets, starts, stop rule and solver runs: the paper's Table 4),
:mod:`~poppy_ctrl.scenarios.swing_grid` (the swing benchmark grid) and :mod:`~poppy_ctrl.scenarios.walk`
(walks). :func:`~poppy_ctrl.scenarios.kinds.load_any` reads a file of any kind.
"""
