"""Declarative scenario files (``tasks/*.toml``), one schema per kind: loading and validation.

Every file names its ``kind``; :data:`poppy_ctrl.tasks_file.KINDS` maps each kind to its loader. This
package holds the walk scenarios (:mod:`poppy_ctrl.scenarios.walk`); the IK target and swing grid schemas
are read by :mod:`poppy_ctrl.tasks_file` and :mod:`poppy_ctrl.trajopt.grid`.
"""
