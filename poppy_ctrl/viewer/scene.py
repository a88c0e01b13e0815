"""A drawable scene (plain numpy, no viewer library): the robot's visual solids per frame plus overlays.

:func:`build_scene` turns a :class:`~poppy_ctrl.viewer.trajectory.Trajectory` into a :class:`Scene`: the
URDF's visual geometry (boxes, cylinders; read with Pinocchio's ``GeometryModel``) placed by forward
kinematics at every displayed frame, the sole paths, the CoM trace and its ground projection, the planned
ZMP, footprints, the support polygon of each support phase, the ground, IK targets and IK tip paths.
All positions are metres in the world frame (x forward, y left, z up; ground z = 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.viewer.trajectory import Trajectory, sole_frames

DISPLAY_RATE = 25.0  # [Hz] frames kept for display
MAX_LINE_POINTS = 2000  # a drawn path is decimated to at most this many points
CONTACT_HEIGHT = 2e-3  # [m] a sole this close to the ground touches it
LIFT = 1e-3  # [m] ground overlays float this much above z = 0 (no z-fighting)
# Colours (r, g, b, a in 0..1) of the overlays; one per IK method in METHOD_COLOURS order.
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
}
SOLE_COLOURS = ((0.2, 0.4, 0.9, 1.0), (0.9, 0.3, 0.2, 1.0))
METHOD_COLOURS = (
    (0.12, 0.47, 0.71, 1.0),
    (1.0, 0.5, 0.05, 1.0),
    (0.17, 0.63, 0.17, 1.0),
    (0.84, 0.15, 0.16, 1.0),
    (0.58, 0.4, 0.74, 1.0),
    (0.55, 0.34, 0.29, 1.0),
)


@dataclass
class Solid:
    """One visual solid. ``kind`` "box" (``size`` = x, y, z lengths [m]), "cylinder" (radius, length [m];
    axis = the solid frame's z) or "sphere" (radius,); ``transforms`` (F, 4, 4) world placement per frame."""

    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    transforms: np.ndarray


@dataclass
class Polyline:
    name: str
    points: np.ndarray  # (N, 3) [m, world]
    rgba: tuple[float, float, float, float]
    closed: bool = False


@dataclass
class Cloud:
    name: str
    points: np.ndarray  # (N, 3) [m, world]
    rgba: tuple[float, float, float, float]
    size: float = 0.004  # [m] point size


@dataclass
class Patch:
    """A filled convex polygon, vertices (N, 3) [m, world] in order."""

    name: str
    points: np.ndarray
    rgba: tuple[float, float, float, float]


@dataclass
class Scene:
    """What a viewer draws. ``times`` (F,) [s] are the displayed frames; solids move, the rest is static."""

    title: str
    times: np.ndarray
    solids: list[Solid] = field(default_factory=list)
    lines: list[Polyline] = field(default_factory=list)
    clouds: list[Cloud] = field(default_factory=list)
    patches: list[Patch] = field(default_factory=list)
    ground: bool = True

    def solid(self, name: str) -> Solid:
        for s in self.solids:
            if s.name == name:
                return s
        raise KeyError(name)

    def to_html(self, speed: float = 1.0) -> str:
        """A self-contained HTML page animating the scene (see :mod:`poppy_ctrl.viewer.html`)."""
        from poppy_ctrl.viewer.html import scene_html

        return scene_html(self, speed=speed)

    def _repr_html_(self) -> str:  # Jupyter: inline, no server
        from poppy_ctrl.viewer.html import iframe

        return iframe(self.to_html())


def display_indices(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the frames nearest to a ``rate`` [Hz] grid over ``t`` (first and last always kept)."""
    if rate <= 0 or not np.isfinite(rate):
        raise InvalidInput(f"display rate {rate!r} must be a positive number of frames per second")
    if len(t) <= 1:
        return np.arange(len(t))
    grid = np.arange(t[0], t[-1], 1.0 / rate)
    idx = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    prev = np.clip(idx - 1, 0, len(t) - 1)
    idx = np.where(np.abs(t[prev] - grid) <= np.abs(t[idx] - grid), prev, idx)
    return np.unique(np.append(idx, len(t) - 1))


def visual_solids(robot) -> list[tuple[str, str, tuple[float, ...], tuple, int, np.ndarray]]:
    """The URDF's visual boxes and cylinders: (name, kind, size, rgba, parent joint, joint-to-solid 4x4)."""
    if not robot.urdf_text:
        raise InvalidInput(f'model "{robot.source}" has no URDF text; its visual geometry cannot be read')
    geom = pin.buildGeomFromUrdfString(robot.model, robot.urdf_text, pin.GeometryType.VISUAL)
    out = []
    for g in geom.geometryObjects:
        shape = g.geometry
        if type(shape).__name__ == "Box":  # coal (hpp-fcl) shapes, matched by name across its versions
            kind, size = "box", tuple(float(v) for v in 2 * shape.halfSide)
        elif type(shape).__name__ == "Cylinder":
            kind, size = "cylinder", (float(shape.radius), float(2 * shape.halfLength))
        elif type(shape).__name__ == "Sphere":
            kind, size = "sphere", (float(shape.radius),)
        else:
            continue  # meshes are not drawn (the project's URDFs have none)
        rgba = tuple(float(c) for c in g.meshColor)
        out.append((g.name, kind, size, rgba, int(g.parentJoint), g.placement.homogeneous.copy()))
    return out


def _decimate(points: np.ndarray, n: int = MAX_LINE_POINTS) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.unique(np.linspace(0, len(points) - 1, n).round().astype(int))]


def _hull(xy: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points, counter-clockwise (monotone chain)."""
    pts = sorted(set(map(tuple, np.round(xy, 9))))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def sole_size(robot, frame: str) -> tuple[float, float]:
    """(length along x, width along y) [m] of the largest visual box on the sole frame's link."""
    joint = robot.model.frames[robot.frame_id(frame)].parentJoint
    boxes = [s for (_, kind, s, _, j, _) in visual_solids(robot) if kind == "box" and j == joint]
    if not boxes:
        raise InvalidInput(f'no visual box on the link of frame "{frame}": the sole outline is unknown')
    best = max(boxes, key=lambda s: s[0] * s[1])
    return best[0], best[1]


def _rectangle(placement: np.ndarray, size: tuple[float, float]) -> np.ndarray:
    """Corners (4, 3) of a sole of ``size`` centred on ``placement`` (4x4, world), projected on the ground."""
    L, W = size
    local = np.array([[L / 2, W / 2, 0], [-L / 2, W / 2, 0], [-L / 2, -W / 2, 0], [L / 2, -W / 2, 0]])
    corners = local @ placement[:3, :3].T + placement[:3, 3]
    corners[:, 2] = LIFT
    return corners


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``mask`` is True."""
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def build_scene(traj: Trajectory, rate: float = DISPLAY_RATE, title: str | None = None) -> Scene:
    """The :class:`Scene` of ``traj`` with frames subsampled to ``rate`` [Hz]."""
    robot, m = traj.robot, traj.robot.model
    d = m.createData()
    keep = display_indices(traj.t, rate)
    scene = Scene(title or f"{traj.kind}: {traj.source}", traj.t[keep] - traj.t[0], ground=traj.ground)
    solids = visual_solids(robot)
    T = {name: np.empty((len(keep), 4, 4)) for name, *_ in solids}
    sole_ids = {f: robot.frame_id(f) for f in sole_frames(robot)}
    sole_T = {f: np.empty((len(traj.q), 4, 4)) for f in sole_ids}
    for k, q in enumerate(traj.q):
        pin.forwardKinematics(m, d, q)
        for f, fid in sole_ids.items():
            sole_T[f][k] = traj.root @ pin.updateFramePlacement(m, d, fid).homogeneous
    for k, i in enumerate(keep):
        pin.forwardKinematics(m, d, traj.q[i])
        for name, _, _, _, joint, jMg in solids:
            T[name][k] = traj.root @ d.oMi[joint].homogeneous @ jMg
    for name, kind, size, rgba, _, _ in solids:
        scene.solids.append(Solid(f"robot/{name}", kind, size, rgba, T[name]))

    # Overlays.
    for k, (f, p) in enumerate(traj.soles.items()):
        if traj.kind in ("walk", "swing"):
            scene.lines.append(Polyline(f"paths/{f}", _decimate(p), SOLE_COLOURS[k % 2]))
    if traj.com is not None and traj.kind in ("walk", "swing"):
        scene.lines.append(Polyline("com/trace", _decimate(traj.com), COLOURS["com"]))
        ground = traj.com.copy()
        ground[:, 2] = LIFT
        scene.lines.append(Polyline("com/ground", _decimate(ground), COLOURS["com_ground"]))
        scene.solids.append(Solid("com/marker", "sphere", (0.012,), COLOURS["com"], _translations(traj.com[keep])))
    if traj.zmp is not None:
        z = np.column_stack([traj.zmp, np.full(len(traj.zmp), 2 * LIFT)])
        scene.lines.append(Polyline("zmp/planned", _decimate(z), COLOURS["zmp"]))
        scene.solids.append(Solid("zmp/marker", "sphere", (0.008,), COLOURS["zmp"], _translations(z[keep])))
    if traj.ground and sole_ids:
        _support(scene, traj, sole_T)
    if traj.targets is not None:
        ok = traj.target_ok if traj.target_ok is not None else np.ones(len(traj.targets), bool)
        for label, mask in (("reached", ok), ("missed", ~ok)):
            if mask.any():
                colour = COLOURS["target"] if label == "reached" else COLOURS["target_missed"]
                scene.clouds.append(Cloud(f"targets/{label}", traj.targets[mask], colour, 0.012))
    for k, (label, p) in enumerate(traj.paths.items()):
        colour = METHOD_COLOURS[k % len(METHOD_COLOURS)]
        scene.lines.append(Polyline(f"ik_paths/{_safe(label)}/line", _decimate(np.atleast_2d(p)), colour))
        scene.clouds.append(Cloud(f"ik_paths/{_safe(label)}/iterates", _decimate(np.atleast_2d(p)), colour, 0.006))
    return scene


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _translations(p: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, 3] = p
    return T


def _support(scene: Scene, traj: Trajectory, sole_T: dict[str, np.ndarray]) -> None:
    """Footprints (a sole's ground contacts) and the support polygon of each support phase."""
    frames = list(sole_T)
    sizes = {f: sole_size(traj.robot, f) for f in frames}
    contact = {f: sole_T[f][:, 2, 3] < CONTACT_HEIGHT for f in frames}
    if traj.phase is not None:  # the walk file says which soles support the robot
        side = {"l_sole": "left", "r_sole": "right"}
        support = [tuple(f for f in frames if p == "double" or side.get(f) == p) for p in traj.phase]
    else:
        support = [tuple(f for f in frames if contact[f][k]) for k in range(len(traj.q))]
    n = 0
    for f in frames:
        for a, b in _runs(contact[f]):
            mid = (a + b - 1) // 2
            scene.lines.append(
                Polyline(f"footprints/{f}_{n}", _rectangle(sole_T[f][mid], sizes[f]), COLOURS["footprint"], True)
            )
            n += 1
    start = 0
    for k in range(1, len(support) + 1):
        if k == len(support) or support[k] != support[start]:
            soles, mid = support[start], (start + k - 1) // 2
            if soles:
                corners = np.vstack([_rectangle(sole_T[f][mid], sizes[f]) for f in soles])
                hull = _hull(corners[:, :2])
                pts = np.column_stack([hull, np.full(len(hull), LIFT / 2)])
                label = "double" if len(soles) > 1 else soles[0]
                scene.patches.append(Patch(f"support/{start:05d}_{label}", pts, COLOURS["support"]))
            start = k
