"""Voxel occupancy of a point set: the volume estimator and the inside/outside model of a workspace.

A grid of cubic voxels of edge ``h`` [m] is anchored on the lattice ``h * Z^3`` of the points' frame (so
grids of the same ``h`` built from different samples line up). A voxel is *occupied* when at least one
point falls in it (half-open cells ``[i h, (i + 1) h)``).

Volume: with enough samples every voxel the reachable set R touches is occupied, so the occupied volume
(``outer``) over-covers R by the boundary voxels, and the voxels whose 26 neighbours are all occupied
(``inner``, a one-voxel erosion) lie inside R when its boundary is smooth at the scale ``h``. The estimate
is the mid-point ``(outer + inner) / 2``: to first order in h the boundary layer the cover adds outside
equals the one the erosion removes inside, so the mid-point is unbiased while ``[inner, outer]`` brackets
it. Finite sampling biases it low: voxels the set only grazes are rarely hit, and too few samples leave
holes. Compare sample counts (:func:`poppy_ctrl.analysis.workspace.volume_convergence`) and check it on a
shape of known volume sampled as densely (``experiments/workspace.py`` does both).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput

MAX_CELLS = 64_000_000  # grid size cap (bytes of one boolean grid): ~64 MB


@dataclass(frozen=True)
class VolumeEstimate:
    """Occupancy volume of ``n_samples`` points at voxel edge ``voxel_size`` [m]; volumes in m^3.

    Attributes:
        voxel_size: voxel edge [m].
        n_samples: number of points used.
        occupied: number of occupied voxels.
        interior: occupied voxels whose 26 neighbours are all occupied.
        outer: ``occupied * h^3`` (over-covers the set once sampling is dense).
        inner: ``interior * h^3`` (under-covers it).
        volume: the estimate, ``(outer + inner) / 2``.
        half_width: ``(outer - inner) / 2``, the bracket's half-width.
    """

    voxel_size: float
    n_samples: int
    occupied: int
    interior: int
    outer: float
    inner: float
    volume: float
    half_width: float


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """Boolean occupancy on the lattice; voxel ``i`` spans ``[origin + i h, origin + (i + 1) h)``, metres.

    ``occupied`` has shape ``shape`` and a border of ``pad`` empty voxels on every side.
    """

    origin: np.ndarray  # (3,) [m], a multiple of voxel_size
    voxel_size: float  # [m]
    occupied: np.ndarray  # (nx, ny, nz) bool
    pad: int

    def indices(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Voxel indices (m, 3) of ``points`` (m, 3) and whether each lies in the grid (m,)."""
        idx = np.floor((points - self.origin) / self.voxel_size).astype(np.int64)
        in_grid = np.all((idx >= 0) & (idx < np.array(self.occupied.shape)), axis=1)
        return idx, in_grid

    def lookup(self, grid: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``grid`` (same shape as ``occupied``) at the voxels of ``points`` (m, 3); False off the grid."""
        idx, in_grid = self.indices(points)
        out = np.zeros(len(points), dtype=bool)
        i = idx[in_grid]
        out[in_grid] = grid[i[:, 0], i[:, 1], i[:, 2]]
        return out


def check_voxel_size(voxel_size) -> float:
    try:
        h = float(voxel_size)
    except (TypeError, ValueError):
        raise InvalidInput(f"voxel size {voxel_size!r} is not a number; give a positive length in metres") from None
    if not np.isfinite(h) or h <= 0:
        raise InvalidInput(f"voxel size {voxel_size!r} is not allowed; give a positive finite length in metres")
    return h


def build_grid(points: np.ndarray, voxel_size: float, pad: int = 1) -> VoxelGrid:
    """Occupancy grid of ``points`` (m, 3) [m] with ``pad`` >= 1 empty border voxels."""
    h = check_voxel_size(voxel_size)
    lo = np.floor(points.min(axis=0) / h) - pad
    hi = np.floor(points.max(axis=0) / h) + pad
    shape = (hi - lo + 1).astype(np.int64)
    cells = int(np.prod(shape))
    if cells > MAX_CELLS:
        extent = points.max(axis=0) - points.min(axis=0)
        h_min = float(np.cbrt(np.prod(extent + 2 * pad * h) / MAX_CELLS))
        raise InvalidInput(
            f"voxel size {h} m needs a grid of {cells} voxels (limit {MAX_CELLS}); use a voxel size >= {h_min:.4g} m"
        )
    origin = lo * h
    grid = VoxelGrid(origin, h, np.zeros(tuple(shape), dtype=bool), pad)
    idx, _ = grid.indices(points)
    grid.occupied[idx[:, 0], idx[:, 1], idx[:, 2]] = True
    return grid


def _along(a: np.ndarray, axis: int, start: int | None, stop: int | None) -> tuple[slice, ...]:
    sl = [slice(None)] * a.ndim
    sl[axis] = slice(start, stop)
    return tuple(sl)


def dilate(grid: np.ndarray, k: int) -> np.ndarray:
    """Cube dilation by ``k`` voxels (Chebyshev radius k), separable over the axes; no wrap-around."""
    out = grid.copy()
    for axis in range(grid.ndim):
        src = out.copy()
        for s in range(1, k + 1):
            out[_along(out, axis, s, None)] |= src[_along(src, axis, None, -s)]
            out[_along(out, axis, None, -s)] |= src[_along(src, axis, s, None)]
    return out


def erode(grid: np.ndarray) -> np.ndarray:
    """Cube erosion by one voxel: keep voxels whose 26 neighbours are all set (border voxels are cleared)."""
    out = grid.copy()
    for axis in range(grid.ndim):
        src = out.copy()
        out[_along(out, axis, 1, None)] &= src[_along(src, axis, None, -1)]
        out[_along(out, axis, None, -1)] &= src[_along(src, axis, 1, None)]
        out[_along(out, axis, 0, 1)] = False
        out[_along(out, axis, -1, None)] = False
    return out


def volume_of(grid: VoxelGrid, n_samples: int) -> VolumeEstimate:
    """The occupancy volume estimate of ``grid``, built from ``n_samples`` points (see the module docstring)."""
    h3 = grid.voxel_size**3
    occupied = int(grid.occupied.sum())
    interior = int(erode(grid.occupied).sum())
    outer, inner = occupied * h3, interior * h3
    return VolumeEstimate(
        grid.voxel_size, n_samples, occupied, interior, outer, inner, (outer + inner) / 2, (outer - inner) / 2
    )


def estimate_volume(points, voxel_size) -> VolumeEstimate:
    """Occupancy volume [m^3] of ``points`` (m, 3) [m] at voxel edge ``voxel_size`` [m]."""
    pts = check_points(points, "points")
    return volume_of(build_grid(pts, voxel_size), len(pts))


def check_points(points, name: str = "points") -> np.ndarray:
    """``points`` as a finite float array of shape (m, 3) (a single (3,) point becomes (1, 3))."""
    if isinstance(points, str):
        raise InvalidInput(f"{name} {points!r} must be numbers of shape (3,) or (m, 3), metres")
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} {points!r} are not numbers; give shape (3,) or (m, 3), metres") from None
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise InvalidInput(f"{name} have shape {arr.shape}; expected (3,) or (m, 3) with m >= 1, metres")
    bad = ~np.all(np.isfinite(arr), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InvalidInput(f"{name} row {i} = {arr[i].tolist()} contains NaN or inf ({int(bad.sum())} bad rows)")
    return arr
