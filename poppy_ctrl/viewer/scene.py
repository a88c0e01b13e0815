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
from poppy_ctrl.viewer.colours import COLOURS as COLOURS  # re-exported: where it was defined before
from poppy_ctrl.viewer.trajectory import Trajectory, sole_frames

DISPLAY_RATE = 25.0  # [Hz] frames kept for display
MAX_LINE_POINTS = 2000  # a drawn path is decimated to at most this many points
CONTACT_HEIGHT = 2e-3  # [m] a sole this close to the ground touches it
LIFT = 1e-3  # [m] ground overlays float this much above z = 0 (no z-fighting)
# Colours (r, g, b, a in 0..1); the overlays' COLOURS live in colours.py; one per IK method in METHOD_COLOURS order.
SIM_COM_COLOURS = ((0.3, 0.6, 0.95, 1.0), (0.2, 0.4, 0.7, 1.0))  # the simulated CoM (trace, ground projection)
FALLEN_MARKER_ABOVE = 0.08  # [m] the fallen marker floats this far above the robot's highest visual origin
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
    axis = the solid frame's z), "sphere" (radius,) or "mesh" (``mesh``: an STL file's bytes, metres);
    ``transforms`` (F, 4, 4) world placement per frame."""

    name: str
    kind: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    transforms: np.ndarray
    visible: np.ndarray | None = None  # (F,) bool: shown at each frame; None = always
    mesh: bytes | None = None  # kind "mesh": the STL (poppy_ctrl.viewer.meshes)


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
    """What a viewer draws. ``times`` (F,) [s] are the displayed frames; solids move, the rest is static.

    ``status``: (time [s], text, alarm) triples; the HTML page shows the text of the latest time <= the current
    one (in red if ``alarm``).
    """

    title: str
    times: np.ndarray
    solids: list[Solid] = field(default_factory=list)
    lines: list[Polyline] = field(default_factory=list)
    clouds: list[Cloud] = field(default_factory=list)
    patches: list[Patch] = field(default_factory=list)
    ground: bool = True
    status: list[tuple[float, str, bool]] = field(default_factory=list)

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
    keep = display_indices(traj.t, rate)
    if title is None:
        title = f"{traj.kind}: {traj.source}"
        if traj.kind == "sim":
            fall = traj.fall_time
            title += " (stayed up)" if fall is None else f" (fell at {fall:.2f} s)"
    scene = Scene(title, traj.t[keep] - traj.t[0], ground=traj.ground)
    add_trajectory(scene, traj, keep)
    return scene


def add_trajectory(
    scene: Scene,
    traj: Trajectory,
    frames: np.ndarray,
    prefix: str = "",
    opacity: float = 1.0,
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ground_overlays: bool = True,
) -> None:
    """Draw ``traj`` into ``scene``: its row ``frames[k]`` at the scene's frame k (len(frames) = len(scene.times)).

    Every path starts with ``prefix`` (the robot's solids are ``{prefix}robot/<visual>``); the robot's materials
    get ``opacity`` (< 1: translucent); everything is moved by ``shift`` [m, world]. Without
    ``ground_overlays`` the footprints, support polygons and sole paths are left out (another trajectory of
    the scene draws them). A sim trajectory also gets its measured CoP and a red marker above the robot that
    is visible from the fall on (``{prefix}fallen/marker``) plus a status text (HTML page).
    """
    robot, m = traj.robot, traj.robot.model
    d = m.createData()
    frames = np.asarray(frames, dtype=int)
    move = np.eye(4)
    move[:3, 3] = shift
    root = move @ traj.root
    solids = visual_solids(robot)
    T = {name: np.empty((len(frames), 4, 4)) for name, *_ in solids}
    sole_ids = {f: robot.frame_id(f) for f in sole_frames(robot)}
    sole_T = {f: np.empty((len(traj.q), 4, 4)) for f in sole_ids}
    for k, q in enumerate(traj.q):
        pin.forwardKinematics(m, d, q)
        for f, fid in sole_ids.items():
            sole_T[f][k] = root @ pin.updateFramePlacement(m, d, fid).homogeneous
    for k, i in enumerate(frames):
        pin.forwardKinematics(m, d, traj.q[i])
        for name, _, _, _, joint, jMg in solids:
            T[name][k] = root @ d.oMi[joint].homogeneous @ jMg
    for name, kind, size, rgba, _, _ in solids:
        colour = (*rgba[:3], rgba[3] * opacity)
        scene.solids.append(Solid(f"{prefix}robot/{name}", kind, size, colour, T[name]))

    # Overlays.
    off = np.asarray(shift, dtype=float)
    walk_like = traj.kind in ("walk", "swing", "sim")
    if ground_overlays:
        for k, (f, p) in enumerate(traj.soles.items()):
            if walk_like:
                scene.lines.append(Polyline(f"{prefix}paths/{f}", _decimate(p + off), SOLE_COLOURS[k % 2]))
    if traj.com is not None and walk_like:
        com = traj.com + off
        colours = SIM_COM_COLOURS if traj.kind == "sim" else (COLOURS["com"], COLOURS["com_ground"])
        scene.lines.append(Polyline(f"{prefix}com/trace", _decimate(com), colours[0]))
        ground = com.copy()
        ground[:, 2] = LIFT
        scene.lines.append(Polyline(f"{prefix}com/ground", _decimate(ground), colours[1]))
        scene.solids.append(Solid(f"{prefix}com/marker", "sphere", (0.012,), colours[0], _translations(com[frames])))
    if traj.zmp is not None:
        z = np.column_stack([traj.zmp + off[:2], np.full(len(traj.zmp), 2 * LIFT)])
        scene.lines.append(Polyline(f"{prefix}zmp/planned", _decimate(z), COLOURS["zmp"]))
        scene.solids.append(Solid(f"{prefix}zmp/marker", "sphere", (0.008,), COLOURS["zmp"], _translations(z[frames])))
    if traj.cop is not None:
        _cop(scene, traj, frames, prefix, off)
    if traj.fallen is not None:
        _fallen(scene, traj, frames, prefix, T)
    if traj.ground and sole_ids and ground_overlays:
        _support(scene, traj, sole_T, prefix)
    if traj.targets is not None:
        ok = traj.target_ok if traj.target_ok is not None else np.ones(len(traj.targets), bool)
        for label, mask in (("reached", ok), ("missed", ~ok)):
            if mask.any():
                colour = COLOURS["target"] if label == "reached" else COLOURS["target_missed"]
                scene.clouds.append(Cloud(f"{prefix}targets/{label}", traj.targets[mask] + off, colour, 0.012))
    for k, (label, p) in enumerate(traj.paths.items()):
        colour = METHOD_COLOURS[k % len(METHOD_COLOURS)]
        pts = _decimate(np.atleast_2d(p)) + off
        scene.lines.append(Polyline(f"{prefix}ik_paths/{_safe(label)}/line", pts, colour))
        scene.clouds.append(Cloud(f"{prefix}ik_paths/{_safe(label)}/iterates", pts, colour, 0.006))


def _cop(scene: Scene, traj: Trajectory, frames: np.ndarray, prefix: str, off: np.ndarray) -> None:
    """The measured CoP of a sim run: one line per run of ticks with contact; its marker hides without contact."""
    has = ~np.isnan(traj.cop[:, 0])
    z = np.column_stack([traj.cop + off[:2], np.full(len(traj.cop), 3 * LIFT)])
    for n, (a, b) in enumerate(_runs(has)):
        scene.lines.append(Polyline(f"{prefix}cop/measured_{n}", _decimate(z[a:b]), COLOURS["cop"]))
    if has.any():
        pos = np.where(has[:, None], z, z[int(np.argmax(has))])[frames]  # any finite point while hidden
        marker = Solid(f"{prefix}cop/marker", "sphere", (0.008,), COLOURS["cop"], _translations(pos))
        marker.visible = has[frames]
        scene.solids.append(marker)


def _fallen(scene: Scene, traj: Trajectory, frames: np.ndarray, prefix: str, T: dict[str, np.ndarray]) -> None:
    """A red sphere above the simulated robot from its fall on, and the status text of the HTML page."""
    tops = np.max([t[:, 2, 3] for t in T.values()], axis=0)  # highest visual origin per displayed frame
    pelvis = np.mean([t[:, :3, 3] for t in T.values()], axis=0)
    pos = np.column_stack([pelvis[:, :2], tops + FALLEN_MARKER_ABOVE])  # follows the robot down
    marker = Solid(f"{prefix}fallen/marker", "sphere", (0.03,), COLOURS["fallen"], _translations(pos))
    marker.visible = traj.fallen[frames]
    scene.solids.append(marker)
    who = "simulated robot" if prefix else "robot"
    fall = traj.fall_time
    t0 = scene.times[0] if len(scene.times) else 0.0
    scene.status.append((float(t0), f"{who}: up" if fall is None else f"{who}: up (falls at {fall:.2f} s)", False))
    if fall is not None:
        k = int(np.argmax(traj.fallen[frames]))  # the flag latches, and the last row is always displayed
        scene.status.append((float(scene.times[k]), f"{who}: FALLEN (since {fall:.2f} s)", True))


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _translations(p: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, 3] = p
    return T


def _support(scene: Scene, traj: Trajectory, sole_T: dict[str, np.ndarray], prefix: str = "") -> None:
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
                Polyline(
                    f"{prefix}footprints/{f}_{n}", _rectangle(sole_T[f][mid], sizes[f]), COLOURS["footprint"], True
                )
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
                scene.patches.append(Patch(f"{prefix}support/{start:05d}_{label}", pts, COLOURS["support"]))
            start = k
