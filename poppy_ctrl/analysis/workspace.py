"""The reachable workspace of a chain's tip (the paper's Figure 3), sampled from in-limit configurations.

:func:`sample_workspace` draws seeded random configurations inside the chain's joint limits, maps them
through the forward kinematics (vectorised, :func:`~poppy_ctrl.analysis.batch_fk.batch_fk`) and returns a
:class:`Workspace`: the points [m, base frame], a voxel occupancy model (:mod:`poppy_ctrl.analysis.voxels`),
the volume estimate with its bracket and a sample-count check, and the sample bounds.

Inside/outside (:meth:`Workspace.contains`): a target is inside when its voxel is occupied after dilating
the occupancy by ``margin_voxels`` (k) voxels. Guarantees, with h the voxel size: every target within
Chebyshev distance k h of a sample is inside (so every sample is); no target farther than (k + 1) h sqrt(3)
from every sample is inside. Reachable targets in regions the samples missed can be reported outside (the
tests measure this on fresh FK points); :meth:`Workspace.nearest` gives the exact distance to the nearest
sample. :func:`poppy_ctrl.analysis.refine.reach_witness` certifies a target with an in-limit configuration.

scipy.spatial (KD-tree, convex hull) is used here only.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from numbers import Integral

import numpy as np

from poppy_ctrl.analysis.batch_fk import batch_fk
from poppy_ctrl.analysis.voxels import (
    VolumeEstimate,
    VoxelGrid,
    build_grid,
    check_points,
    check_voxel_size,
    dilate,
    volume_of,
)
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.frames import pelvis_to_paper
from poppy_ctrl.kinematics.robot import Chain, RobotModel

DEFAULT_N = 100_000
DEFAULT_VOXEL = 0.02  # [m]; at 1e5 samples finer voxels are not all hit yet (see volume_convergence)
# Share of joint values put exactly at a limit. Uniform sampling (0.0) almost never draws configurations
# with several joints at a limit, and the reachable points they alone reach (e.g. hip_x at its lower and
# hip_z at its upper limit) end up outside the model; 0.1 covers them at 1e5 samples (tests check this).
DEFAULT_LIMIT_FRACTION = 0.1
MAX_LIMIT_FRACTION = 0.5
CONVERGED_CHANGE = 0.05  # relative change of the estimate between n/4 and n samples called "converged"


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral | float) or not float(value).is_integer():
        raise InvalidInput(f"{name} = {value!r} is not allowed; it must be a positive integer")
    if int(value) <= 0:
        raise InvalidInput(f"{name} = {value!r} is not allowed; it must be a positive integer")
    return int(value)


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, Integral) or seed < 0:
        raise InvalidInput(f"seed = {seed!r} is not allowed; give a non-negative integer or a numpy Generator")
    return np.random.default_rng(int(seed))


def _check_chain(chain) -> Chain:
    if chain is None:
        return RobotModel.default().chain("pelvis", "l_ankle")
    if not isinstance(chain, Chain):
        raise InvalidInput(
            f"chain must be a poppy_ctrl Chain (RobotModel.chain(base, tip)), not {type(chain).__name__}"
        )
    return chain


def sample_configurations(chain: Chain, n: int, seed=0, limit_fraction: float = DEFAULT_LIMIT_FRACTION) -> np.ndarray:
    """``n`` seeded in-limit configurations of ``chain``, shape (n, chain.n), radians, chain order.

    Each joint is uniform in ``[lower, upper]``; with ``limit_fraction`` f > 0 each joint value is instead
    set to its lower limit with probability f and to its upper limit with probability f (independently per
    joint; f = 0 is plain uniform sampling). The reachable set is unchanged, but its extremes, which need
    several joints at a limit at once and which uniform sampling rarely hits, get covered with far fewer
    samples. Row i depends only on
    the seed and i, so the first m rows are the m-sample draw.
    """
    n = _check_count("sample count n", n)
    try:
        f = float(limit_fraction)
    except (TypeError, ValueError):
        f = float("nan")
    if not (0.0 <= f <= MAX_LIMIT_FRACTION):
        raise InvalidInput(
            f"limit_fraction = {limit_fraction!r} is not allowed; it must be in [0, {MAX_LIMIT_FRACTION}]"
        )
    # One draw of shape (n, 2 chain.n), filled row by row: row i depends only on the seed and i.
    u = _rng(seed).random(size=(n, 2 * chain.n))
    q = chain.lower + u[:, : chain.n] * (chain.upper - chain.lower)
    if f > 0:
        pick = u[:, chain.n :]
        q = np.where(pick < f, chain.lower, q)
        q = np.where((pick >= f) & (pick < 2 * f), chain.upper, q)
    return np.clip(q, chain.lower, chain.upper)  # rounding in lower + u (upper - lower) must not leave the limits


@dataclass(frozen=True)
class PaperView:
    """A workspace in the paper's frame (X lateral, Y backward, Z up), centimetres.

    ``points_cm`` (N, 3); ``bounds_cm`` (2, 3) rows min/max; volumes [cm^3]."""

    points_cm: np.ndarray
    bounds_cm: np.ndarray
    volume_cm3: float
    half_width_cm3: float
    side: str


@dataclass(frozen=True, eq=False)
class Workspace:
    """Sampled reachable set of ``chain``'s tip.

    Attributes:
        chain: the chain that was sampled (base -> tip).
        points: tip positions [m] in the chain's base frame, shape (N, 3).
        configurations: the sampled configurations [rad], shape (N, chain.n), chain order.
        voxel_size: voxel edge [m] of the occupancy model and of ``volume``.
        margin_voxels: dilation (voxels) used by :meth:`contains`.
        volume: the occupancy volume estimate [m^3] from all N samples.
        volume_check: the same estimate from the first N // 4 samples (a sample-count check).
        bounds: axis-aligned bounds of the samples [m], shape (2, 3): rows min, max.
            Sample bounds lie inside the true ones; see :func:`poppy_ctrl.analysis.refine.optimized_bounds`.
        seed: the seed given to the sampler; limit_fraction: see :func:`sample_configurations`.
    """

    chain: Chain = field(repr=False)
    points: np.ndarray = field(repr=False)
    configurations: np.ndarray = field(repr=False)
    voxel_size: float
    margin_voxels: int
    volume: VolumeEstimate
    volume_check: VolumeEstimate
    bounds: np.ndarray
    seed: object
    limit_fraction: float
    grid: VoxelGrid = field(repr=False)
    _inside: np.ndarray = field(repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_samples(self) -> int:
        return len(self.points)

    @property
    def volume_change(self) -> float:
        """Relative change of the estimate from N // 4 to N samples (small = converged in N)."""
        return (self.volume.volume - self.volume_check.volume) / self.volume.volume

    @property
    def volume_converged(self) -> bool:
        return abs(self.volume_change) <= CONVERGED_CHANGE

    def contains(self, points, return_distance: bool = False):
        """Whether each target (m, 3) or (3,) [m, base frame] is inside; bool array of shape (m,).

        With ``return_distance``, also the distance [m] to the nearest sample, shape (m,).
        """
        pts = check_points(points, "targets")
        inside = self.grid.lookup(self._inside, pts)
        if return_distance:
            return inside, self.nearest(pts)[0]
        return inside

    def nearest(self, points, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances [m] to the ``k`` nearest samples and their indices, shape (m,) for k = 1, else (m, k)."""
        pts = check_points(points, "targets")
        k = min(_check_count("k", k), self.n_samples)
        if "tree" not in self._cache:
            from scipy.spatial import cKDTree

            self._cache["tree"] = cKDTree(self.points)
        dist, idx = self._cache["tree"].query(pts, k=k)
        return np.asarray(dist, dtype=float), np.asarray(idx, dtype=np.int64)

    def convex_hull_volume(self) -> float:
        """Volume [m^3] of the samples' convex hull: an upper bound once sampling is dense."""
        if "hull" not in self._cache:
            from scipy.spatial import ConvexHull

            self._cache["hull"] = float(ConvexHull(self.points).volume)
        return self._cache["hull"]

    def with_voxels(self, voxel_size: float, margin_voxels: int | None = None) -> Workspace:
        """The same samples with another voxel size [m] (and margin): a new occupancy model and estimate."""
        k = self.margin_voxels if margin_voxels is None else margin_voxels
        ws = _build(self.chain, self.configurations, self.points, voxel_size, k, self.seed, self.limit_fraction)
        ws._cache.update(self._cache)  # KD-tree and hull depend on the points only
        return ws

    def to_paper(self, side: str | None = None) -> PaperView:
        """The points and bounds in the paper's frame [cm] (``side`` None: "right" for an ``r_`` tip, else "left")."""
        if side is None:
            side = "right" if self.chain.tip.startswith("r_") else "left"
        pts = pelvis_to_paper(self.points, side)
        corners = pelvis_to_paper(self.bounds, side)  # the frame change permutes/flips axes: re-sort min/max
        bounds = np.vstack((corners.min(axis=0), corners.max(axis=0)))
        return PaperView(pts, bounds, self.volume.volume * 1e6, self.volume.half_width * 1e6, side)


def sample_workspace(
    chain: Chain | None = None,
    n: int = DEFAULT_N,
    seed=0,
    voxel_size: float = DEFAULT_VOXEL,
    margin_voxels: int = 1,
    limit_fraction: float = DEFAULT_LIMIT_FRACTION,
) -> Workspace:
    """Sample the tip workspace of ``chain`` (default: the left leg, pelvis -> l_ankle).

    ``n`` configurations (seeded, see :func:`sample_configurations`), voxel edge ``voxel_size`` [m], and
    ``margin_voxels`` >= 0 of dilation for :meth:`Workspace.contains`. ~1 us per sample.
    """
    chain = _check_chain(chain)
    check_voxel_size(voxel_size)
    _check_margin(margin_voxels)
    q = sample_configurations(chain, n, seed, limit_fraction)
    return _build(chain, q, batch_fk(chain, q), voxel_size, margin_voxels, seed, float(limit_fraction))


def _check_margin(margin_voxels) -> int:
    if isinstance(margin_voxels, bool) or not isinstance(margin_voxels, Integral) or margin_voxels < 0:
        raise InvalidInput(f"margin_voxels = {margin_voxels!r} is not allowed; it must be an integer >= 0")
    return int(margin_voxels)


def _build(chain, q, pts, voxel_size, margin_voxels, seed, limit_fraction) -> Workspace:
    h = check_voxel_size(voxel_size)
    k = _check_margin(margin_voxels)
    grid = build_grid(pts, h, pad=k + 1)
    quarter = max(1, len(pts) // 4)
    return Workspace(
        chain=chain,
        points=pts,
        configurations=q,
        voxel_size=h,
        margin_voxels=k,
        volume=volume_of(grid, len(pts)),
        volume_check=volume_of(build_grid(pts[:quarter], h), quarter),
        bounds=np.vstack((pts.min(axis=0), pts.max(axis=0))),
        seed=seed,
        limit_fraction=limit_fraction,
        grid=grid,
        _inside=dilate(grid.occupied, k),
    )


def volume_convergence(points, voxel_sizes: Sequence[float], sample_counts: Sequence[int]) -> list[VolumeEstimate]:
    """Volume estimates of the first ``m`` of ``points`` (N, 3) [m] for each voxel size and count ``m``.

    Rows ordered by voxel size, then sample count. Prefixes of one seeded draw are themselves draws, so
    the table shows how each estimate settles as samples are added.
    """
    pts = check_points(points, "points")
    hs = [check_voxel_size(h) for h in voxel_sizes]
    ms = [_check_count("sample count", m) for m in sample_counts]
    if not hs or not ms:
        raise InvalidInput("give at least one voxel size and one sample count")
    too_many = [m for m in ms if m > len(pts)]
    if too_many:
        raise InvalidInput(f"sample counts {too_many} exceed the {len(pts)} points given")
    return [volume_of(build_grid(pts[:m], h), m) for h in hs for m in ms]
