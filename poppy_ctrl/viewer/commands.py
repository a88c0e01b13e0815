"""A :class:`~poppy_ctrl.viewer.scene.Scene` as Meshcat commands (the viewer's wire format).

The same command list feeds the live server (``meshcat_backend``) and the static HTML (``html``): each
command is a dict Meshcat's three.js viewer understands, packed with msgpack (floats as float32: 0.1 um at
1 m). Solids are animated by one Meshcat animation (position + quaternion tracks per solid); static
overlays are set once. Scene paths live under ``/poppy``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import meshcat.geometry as g
import numpy as np
import umsgpack
from meshcat.commands import SetObject, SetProperty, SetTransform
from meshcat.path import Path as MeshcatPath

from poppy_ctrl.viewer.colours import COLOURS

if TYPE_CHECKING:  # annotations only: the scene module is above this one (Scene.to_html imports html)
    from poppy_ctrl.viewer.scene import Scene

ROOT = "/poppy"
CYLINDER_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])  # three.js y -> z
CAMERA_DIRECTION = (0.7, 0.5, 0.7)  # Meshcat's y-up camera frame: in front, to the right, above the scene's centre
CAMERA_FOV = math.radians(75.0)  # Meshcat's default perspective camera (vertical field of view)
CAMERA_MARGIN = 1.15  # the framed sphere's radius is the scene's half-diagonal times this


def _path(name: str) -> MeshcatPath:
    return MeshcatPath(tuple(p for p in f"{ROOT}/{name}".split("/") if p))


def _hex(rgba) -> int:
    r, gr, b = (round(255 * max(0.0, min(1.0, c))) for c in rgba[:3])
    return (r << 16) | (gr << 8) | b


def _material(rgba, lit: bool = True):
    kw = {"color": _hex(rgba), "opacity": float(rgba[3])}
    return g.MeshLambertMaterial(**kw) if lit else g.MeshBasicMaterial(**kw)


def _geometry(kind: str, size, mesh: bytes | None = None):
    if kind == "mesh":  # the STL's bytes, parsed by three.js's STLLoader (as meshcat's StlMeshGeometry.from_file)
        return g.MeshGeometry(umsgpack.Ext(0x12, bytes(mesh)), "stl")
    if kind == "box":
        return g.Box(list(size))
    if kind == "cylinder":
        return g.Cylinder(size[1], size[0])
    return g.Sphere(size[0])


def solid_matrices(kind: str, transforms: np.ndarray) -> np.ndarray:
    """World 4x4 of the three.js object per frame (a cylinder's axis is y in three.js, z in the URDF)."""
    return transforms @ CYLINDER_TO_Z if kind == "cylinder" else transforms


def _quaternion_xyzw(R: np.ndarray) -> list[float]:
    q = np.array([*(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]), 1.0 + np.trace(R)])
    if q[3] < 1e-6:  # near 180 deg: use Pinocchio's robust conversion
        import pinocchio as pin

        c = pin.Quaternion(R).coeffs()  # x, y, z, w
        return [float(v) for v in c]
    q /= np.linalg.norm(q)
    return [float(v) for v in q]


def scene_commands(scene: Scene, speed: float = 1.0) -> list[dict]:
    """Every command that draws ``scene``; the animation plays at ``speed`` times real time and loops."""
    if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
        from poppy_ctrl.exceptions import InvalidInput

        raise InvalidInput(f"speed {speed!r} must be a positive finite number (1 = real time)")
    camera = MeshcatPath(("Cameras", "default", "rotated", "<object>"))
    target, position = camera_framing(scene)
    cmds: list[dict] = [
        SetProperty("visible", False, MeshcatPath(("Axes",))).lower(),
        SetProperty("visible", bool(scene.ground), MeshcatPath(("Grid",))).lower(),
        SetTransform(target, MeshcatPath(("Cameras", "default"))).lower(),  # the orbit centre
        SetProperty("position", position, camera).lower(),
    ]
    if scene.ground:
        lo, hi = _extent(scene)
        size = [float(hi[0] - lo[0]) + 0.6, float(hi[1] - lo[1]) + 0.6, 0.002]
        centre = np.eye(4)
        centre[:3, 3] = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.001]
        cmds.append(SetObject(g.Box(size), _material(COLOURS["ground"]), _path("ground")).lower())
        cmds.append(SetTransform(centre, _path("ground")).lower())
    for p in scene.patches:
        n = len(p.points)
        faces = np.array([[0, i, i + 1] for i in range(1, n - 1)], dtype=np.uint32)
        geom = g.TriangularMeshGeometry(p.points, faces)
        cmds.append(SetObject(geom, _material(p.rgba, lit=False), _path(p.name)).lower())
    for line in scene.lines:
        pts = np.asarray(line.points, dtype=np.float32)
        obj_cls = g.LineLoop if line.closed else g.Line
        colour = np.tile(np.asarray(line.rgba[:3], dtype=np.float32), (len(pts), 1))
        geom = g.PointsGeometry(pts.T, colour.T)
        obj = obj_cls(geom, g.LineBasicMaterial(color=_hex(line.rgba), linewidth=2, vertexColors=True))
        cmds.append(SetObject(obj, path=_path(line.name)).lower())
    for c in scene.clouds:
        pts = np.asarray(c.points, dtype=np.float32)
        colour = np.tile(np.asarray(c.rgba[:3], dtype=np.float32), (len(pts), 1))
        obj = g.Points(g.PointsGeometry(pts.T, colour.T), g.PointsMaterial(size=c.size))
        cmds.append(SetObject(obj, path=_path(c.name)).lower())
    animations = []
    fps = 1000.0  # keyframe times are in "frames": 1 frame = 1 ms of display time
    for s in scene.solids:
        path = _path(s.name)
        cmds.append(SetObject(_geometry(s.kind, s.size, s.mesh), _material(s.rgba), path).lower())
        M = solid_matrices(s.kind, s.transforms)
        cmds.append(SetTransform(M[0], path).lower())
        if s.visible is not None:
            cmds.append(SetProperty("visible", bool(s.visible[0]), path).lower())
        if len(M) > 1:
            times = [float(t) / speed * fps for t in scene.times]
            pos = [{"time": t, "value": [float(v) for v in m[:3, 3]]} for t, m in zip(times, M)]
            quat = [{"time": t, "value": _quaternion_xyzw(m[:3, :3])} for t, m in zip(times, M)]
            tracks = [
                {"name": ".position", "type": "vector3", "keys": pos},
                {"name": ".quaternion", "type": "quaternion", "keys": quat},
            ]
            if s.visible is not None:  # three.js BooleanKeyframeTrack: a step at each change
                shown = [{"time": t, "value": bool(v)} for t, v in zip(times, s.visible)]
                tracks.append({"name": ".visible", "type": "bool", "keys": shown})
            animations.append({"path": path.lower(), "clip": {"fps": fps, "name": "default", "tracks": tracks}})
    if animations:
        cmds.append(
            {
                "type": "set_animation",
                "path": "",
                "animations": animations,
                "options": {"play": True, "repetitions": math.inf, "clampWhenFinished": True},
            }
        )
    return cmds


def camera_framing(scene: Scene) -> tuple[np.ndarray, list[float]]:
    """The camera rig's placement (4x4, world: a translation to the centre of everything drawn over the whole
    animation) and the camera's position in it (Meshcat's y-up frame, along :data:`CAMERA_DIRECTION`) at the
    distance where a sphere around it all (the solids' sizes included) fits the field of view."""
    lo, hi = _extent(scene)
    pad = max((0.5 * float(np.linalg.norm(s.size[:3])) for s in scene.solids if s.kind == "box"), default=0.0)
    lo, hi = lo - pad, hi + pad
    lo[2] = max(lo[2], 0.0) if scene.ground else lo[2]
    centre = np.eye(4)
    centre[:3, 3] = (lo + hi) / 2
    radius = CAMERA_MARGIN * max(float(np.linalg.norm(hi - lo)) / 2, 0.05)
    d = np.asarray(CAMERA_DIRECTION) / np.linalg.norm(CAMERA_DIRECTION)
    return centre, [float(v) for v in d * radius / math.sin(CAMERA_FOV / 2)]


def _extent(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    pts = [s.transforms[:, :3, 3] for s in scene.solids] + [line.points for line in scene.lines]
    allp = np.vstack(pts) if pts else np.zeros((1, 3))
    return allp.min(axis=0), allp.max(axis=0)


def pack(command: dict) -> bytes:
    """One command as Meshcat's msgpack bytes (float32 numbers)."""
    return umsgpack.packb(command, force_float_precision="single")
