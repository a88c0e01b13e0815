"""What a swing is asked to do: :class:`SwingRequest`, its :class:`Obstacle` s, and their validation.

Frames and units: positions are in the **pelvis frame** (x forward, y left, z up) in metres, the swing
point is the sole frame (``l_sole``/``r_sole``, the sole centre), angles in radians, times in seconds.
The pelvis is fixed during the swing.

Terrain: the ground is the plane ``z = start z`` (the start sole height). When the end height differs
(a step up or down), the ground is piecewise flat with one edge across the path at ``x = step_edge``:
``z = start z`` before the edge and ``z = end z`` after it. Internally the terrain is the lower plane
plus axis-aligned bars (:class:`Obstacle`) spanning all ``y``; a step is a bar reaching to +/- infinity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.model import params as P

DEFAULT_TILT_TOL = math.radians(2.0)  # [rad] sole normal within this cone of the pelvis z axis
STEP_TOL = 1e-3  # [m] start/end heights closer than this are the same ground
MAX_DURATION = 10.0  # [s] longest swing accepted (longer ones are a stand, not a step)
SOLE_HALF_LENGTH = P.FOOT_LENGTH / 2  # [m] along the sole's x axis
SOLE_HALF_WIDTH = P.FOOT_WIDTH / 2  # [m] along the sole's y axis
OBSTACLE_MARGIN = 0.003  # [m] horizontal safety margin added on each side of an obstacle
OBSTACLE_RAMP = 0.007  # [m] width over which the (smoothed) obstacle profile rises to full height

# Default stance: knees bent (about 46 deg) so that 15 cm steps and 6 cm clearances are reachable.
DEFAULT_STANCE_HEIGHT = 0.365  # [m] pelvis centre above the sole (zero pose: 0.393 m), paper model
STANCE_CROUCH = P.PAPER_GEOMETRY.sole_depth - DEFAULT_STANCE_HEIGHT  # [m] below the zero-pose sole height


def default_stance_sole(side: str, model: str = "paper") -> np.ndarray:
    """Sole position [m, pelvis frame] of the documented default stance: under the hip, knees bent.

    The same crouch (28 mm below the zero-pose sole) on both models: 0.365 m (paper), 0.393 m (real).
    """
    check_side(side)
    if model not in P.MODELS:
        raise UnknownName("model", model, P.MODELS)
    g = P.GEOMETRIES[model]
    s = 1.0 if side == "left" else -1.0
    return np.array([g.hip_yaw_forward, s * g.sole_lateral, -(g.sole_depth - STANCE_CROUCH)])


def check_side(side) -> str:
    if side not in P.SIDES:
        raise UnknownName("side", side, P.SIDES)
    return side


def _finite(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInput(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InvalidInput(f"{name} = {value!r} is not finite; give a finite number")
    return v


def _point(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else None
    if arr is None or arr.shape != (3,):
        raise InvalidInput(f"{name} {value!r} must be a 3-vector (x, y, z) in metres, pelvis frame")
    if not np.all(np.isfinite(arr)):
        raise InvalidInput(f"{name} {arr.tolist()} contains NaN or inf; give finite metres")
    return arr


@dataclass(frozen=True)
class Obstacle:
    """A bar across the swing path: ``x0 <= x <= x1`` (pelvis frame, m), every ``y``, top ``height`` [m]
    above the start ground. ``x1 = inf`` (or ``x0 = -inf``) makes a step edge."""

    x0: float
    x1: float
    height: float

    def __post_init__(self) -> None:
        for name in ("x0", "x1", "height"):
            v = getattr(self, name)
            if not isinstance(v, int | float) or math.isnan(v):
                raise InvalidInput(f"obstacle {name} = {v!r} is not a number")
        if not (self.x0 < self.x1):
            raise InvalidInput(f"obstacle x0 = {self.x0} must be less than x1 = {self.x1}")
        if math.isinf(self.x0) and math.isinf(self.x1):
            raise InvalidInput("obstacle spans all x; give a finite x0 or x1")
        if not (math.isfinite(self.height) and self.height > 0):
            raise InvalidInput(f"obstacle height = {self.height!r} must be a positive finite number of metres")

    @classmethod
    def parse(cls, text: str) -> Obstacle:
        """``"x0,x1,height"`` in metres (``x1`` may be ``inf``), e.g. ``"0.02,0.05,0.03"``."""
        parts = [p.strip() for p in str(text).split(",")]
        if len(parts) != 3:
            raise InvalidInput(f'obstacle "{text}" must be "x0,x1,height" in metres')
        try:
            x0, x1, h = (float(p) for p in parts)
        except ValueError:
            raise InvalidInput(f'obstacle "{text}" must be "x0,x1,height" in metres (numbers)') from None
        return cls(x0, x1, h)


@dataclass(frozen=True)
class SwingRequest:
    """One swing of one leg, validated on creation (:class:`InvalidInput` names a bad value).

    Attributes:
        side: ``"left"`` or ``"right"``.
        start, end: sole positions [m, pelvis frame], shape (3,).
        duration: swing time [s], > 0.
        clearance: minimum sole-centre height [m] above the ground at mid-swing, >= 0 (measured from
            the higher of the start and end heights).
        start_yaw, end_yaw: sole yaw [rad] about the pelvis z axis at the ends, or ``None`` (free: the
            flattest pose reaching the position decides it).
        obstacles: extra bars to clear (on top of a step's own edge).
        step_edge: x [m] of the edge when start and end heights differ (``None``: midway between the
            start toe and the end heel).
        tilt_tol: flatness tolerance [rad]: the sole normal stays within this cone of the pelvis z axis.
        q_start: optional start configuration (rad, chain order); it overrides the flat IK of ``start``
            (which must then be its sole position within 1 mm).
    """

    side: str
    start: np.ndarray
    end: np.ndarray
    duration: float
    clearance: float
    start_yaw: float | None = None
    end_yaw: float | None = None
    obstacles: tuple[Obstacle, ...] = ()
    step_edge: float | None = None
    tilt_tol: float = DEFAULT_TILT_TOL
    q_start: np.ndarray | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        check_side(self.side)
        object.__setattr__(self, "start", _point("start sole position", self.start))
        object.__setattr__(self, "end", _point("end sole position", self.end))
        d = _finite("duration", self.duration)
        if not (0 < d <= MAX_DURATION):
            raise InvalidInput(f"duration = {self.duration!r} s is not allowed; it must be in (0, {MAX_DURATION}] s")
        object.__setattr__(self, "duration", d)
        c = _finite("clearance", self.clearance)
        if c < 0:
            raise InvalidInput(f"clearance = {self.clearance!r} m is negative; it must be >= 0")
        object.__setattr__(self, "clearance", c)
        for name in ("start_yaw", "end_yaw", "step_edge"):
            v = getattr(self, name)
            if v is not None:
                object.__setattr__(self, name, _finite(name, v))
        for name in ("start_yaw", "end_yaw"):
            v = getattr(self, name)
            if v is not None and abs(v) > math.pi:
                raise InvalidInput(f"{name} = {v!r} rad is outside [-pi, pi]")
        t = _finite("tilt_tol", self.tilt_tol)
        if not (0 < t < math.pi / 2):
            raise InvalidInput(f"tilt_tol = {self.tilt_tol!r} rad must be in (0, pi/2)")
        object.__setattr__(self, "tilt_tol", t)
        obs = tuple(self.obstacles)
        for o in obs:
            if not isinstance(o, Obstacle):
                raise InvalidInput(f"obstacle {o!r} is not an Obstacle(x0, x1, height)")
        object.__setattr__(self, "obstacles", obs)
        reach = OBSTACLE_MARGIN + OBSTACLE_RAMP
        for o in obs:
            for which, p in (("start", self.start), ("end", self.end)):
                lo, hi = float(p[0]) - SOLE_HALF_LENGTH, float(p[0]) + SOLE_HALF_LENGTH
                if lo < o.x1 + reach and hi > o.x0 - reach:
                    raise InvalidInput(
                        f"obstacle x in [{o.x0}, {o.x1}] m overlaps the {which} sole (x in [{lo:.4f}, {hi:.4f}] m, "
                        f"with a {reach * 1000:.0f} mm margin): an obstacle must lie between the start toe and "
                        "the end heel (the sole is 145 mm long)"
                    )
        if self.q_start is not None:
            q = np.asarray(self.q_start, dtype=float)
            if q.ndim != 1 or not np.all(np.isfinite(q)):
                raise InvalidInput(f"q_start {self.q_start!r} must be finite joint angles in radians (chain order)")
            object.__setattr__(self, "q_start", q)

    # ------------------------------------------------------------------ terrain
    @property
    def rise(self) -> float:
        """end z - start z [m] (0 on level ground)."""
        dz = float(self.end[2] - self.start[2])
        return 0.0 if abs(dz) < STEP_TOL else dz

    @property
    def ground_z(self) -> float:
        """Height [m] of the lower ground plane (the start plane on level ground)."""
        return float(min(self.start[2], self.start[2] + self.rise))

    @property
    def clearance_z(self) -> float:
        """Height [m] the sole centre must reach at mid-swing."""
        return float(max(self.start[2], self.start[2] + self.rise)) + self.clearance

    def terrain(self) -> tuple[Obstacle, ...]:
        """Every bar above the lower ground plane: the step (if any) and the user's obstacles.

        Heights are above :attr:`ground_z`; user obstacles' heights are given above the start ground.
        """
        out = []
        dz = self.rise
        lift = float(self.start[2]) - self.ground_z  # start plane above the lower plane (step down)
        if dz != 0.0:
            edge = self.edge_x()
            out.append(Obstacle(edge, math.inf, dz) if dz > 0 else Obstacle(-math.inf, edge, -dz))
        for o in self.obstacles:
            out.append(Obstacle(o.x0, o.x1, o.height + lift))
        return tuple(out)

    def edge_x(self) -> float:
        """The step edge x [m] (start and end heights must differ): given, or midway in the gap the
        soles and the obstacle margins leave; :class:`InvalidInput` if the soles leave no room for it."""
        reach = SOLE_HALF_LENGTH + OBSTACLE_MARGIN + OBSTACLE_RAMP
        lo = float(self.start[0]) + reach  # the start toe (+ margins) must stay before the edge
        hi = float(self.end[0]) - SOLE_HALF_LENGTH  # the end heel must be on the top
        if self.rise < 0:  # stepping down: the start heel on the top, the end toe clear of the edge
            lo = float(self.start[0]) + SOLE_HALF_LENGTH
            hi = float(self.end[0]) - reach
        if self.step_edge is not None:
            if not (lo - 1e-12 <= self.step_edge <= hi + 1e-12):
                raise InvalidInput(
                    f"step_edge = {self.step_edge} m must lie in [{lo:.4f}, {hi:.4f}] m so that the start and "
                    "end soles are each on one side of it"
                )
            return self.step_edge
        if lo > hi:
            raise InvalidInput(
                f"a step {'up' if self.rise > 0 else 'down'} of {abs(self.rise):.3f} m needs the end sole fully "
                f"past the edge: step length {float(self.end[0] - self.start[0]):.3f} m is below "
                f"{reach + SOLE_HALF_LENGTH:.3f} m"
            )
        return 0.5 * (lo + hi)
