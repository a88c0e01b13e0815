"""Gait and robustness sweeps on Dask (``poppy-ctrl sweep``; the ``cluster`` extra).

- :mod:`poppy_ctrl.scenarios.sweep` loads and validates the sweep file (``kind = "sweep"``).
- :mod:`poppy_ctrl.sweep.task`: one point, a pure function (no Dask), with the per-process caches.
- :mod:`poppy_ctrl.sweep.runner`: the points as Dask tasks, on a LocalCluster or an existing scheduler.
- :mod:`poppy_ctrl.sweep.results`: the table, streamed to CSV and snapshotted to Parquet; ``--resume``.
- :mod:`poppy_ctrl.sweep.summary`: the Markdown summary and its plots.

Dask is imported only inside this package (and only when a sweep runs).
"""
