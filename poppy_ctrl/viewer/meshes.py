"""``view --style meshes --meshes DIR``: the official Poppy Humanoid meshes, read at run time from the user's
checkout of poppy-project/poppy-humanoid (CC BY-SA; nothing of it is shipped with this project).

``DIR`` is the checkout, its ``hardware/URDF`` folder, or any folder with ``robots/Poppy_Humanoid.URDF`` and
the ``meshes/`` it names. For every link of the drawn model that the official URDF has (pelvis, hips, hip
motors, thighs, shins, feet), the link's visual mesh replaces the model's boxes and cylinders; parts the
model does not have as links (the lumped model's upper body is one link: abdomen, chest, arms, head) keep
their boxes.

Placement. The official URDF's frame has +x left, -y forward (``R_OFFICIAL``: ours is x forward, y left, z up).
At the zero pose of both models (legs straight), the whole official robot is turned into our frame and moved
so that its pelvis origin lands on ours (``A``); each link's mesh then sits, in our link's frame, at
``ourL0^-1 * A * offL0 * visual_origin`` and follows our link from there. (The official joint origins put the
ankles 66.5 mm out, its meshes and the project's real model ~45 mm: the femur's 6.4 deg tilt is in the meshes,
not in the official joints. Aligning the robots once, not each link at its joint, keeps the meshes where the
real robot's parts are.) The official URDF's angles are raw motor angles; at zero they differ from user angles
only by the configuration's offsets (2 deg on l_hip_y), which the drawing ignores. Meshes are in metres.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.viewer.scene import Scene, visual_solids

URDF_NAME = "Poppy_Humanoid.URDF"
ROOT_LINK = "pelvis"  # the two models are aligned at their pelvis origins
# Official frame -> ours: our x (forward) = -official y, our y (left) = official x, z = z.
R_OFFICIAL = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
MESH_RGBA = (0.85, 0.85, 0.85, 1.0)  # the official URDF's visual colour (0.9 grey), a little darker to read edges
MAX_MESH_BYTES = 20_000_000  # one STL larger than this is refused (the official leg meshes are 0.1-0.4 MB)


@dataclass(frozen=True)
class LinkMesh:
    """One link's mesh: the STL file's bytes and its placement (4x4) in our link's frame."""

    link: str
    stl: bytes
    link_to_mesh: np.ndarray
    source: str


def find_urdf(folder: str | Path) -> Path:
    """The official URDF under ``folder`` (see the module docstring), else :class:`InvalidInput` naming it."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InvalidInput(f'--meshes "{folder}" is not a folder (give your poppy-humanoid checkout)')
    for cand in (folder / "robots", folder / "hardware" / "URDF" / "robots", folder / "URDF" / "robots"):
        if (cand / URDF_NAME).is_file():
            return cand / URDF_NAME
    raise InvalidInput(
        f'--meshes "{folder}" has no robots/{URDF_NAME} (nor hardware/URDF/robots/{URDF_NAME}): give your '
        "checkout of poppy-project/poppy-humanoid"
    )


def _origin(el) -> np.ndarray:
    M = np.eye(4)
    if el is None:
        return M
    xyz = [float(v) for v in (el.get("xyz") or "0 0 0").split()]
    rpy = [float(v) for v in (el.get("rpy") or "0 0 0").split()]
    M[:3, :3] = pin.rpy.rpyToMatrix(*rpy)
    M[:3, 3] = xyz
    return M


def _mesh_file(urdf: Path, filename: str) -> Path:
    """A URDF mesh reference (``package://meshes/x.STL``, relative or absolute) as a file under the URDF's folder."""
    name = filename.split("://", 1)[-1]
    for base in (urdf.parent.parent, urdf.parent):
        for part in (name, *(name.split("/", k)[-1] for k in range(1, name.count("/") + 1))):
            p = base / part
            if p.is_file():
                return p
    raise InvalidInput(f'{urdf}: its mesh "{filename}" is not under {urdf.parent.parent}')


def load_meshes(folder: str | Path, robot: RobotModel) -> dict[str, LinkMesh]:
    """The official mesh of every link of ``robot`` that the official URDF under ``folder`` draws with one."""
    urdf = find_urdf(folder)
    try:
        root = ET.parse(urdf).getroot()
        official = pin.buildModelFromUrdf(str(urdf))
    except (ET.ParseError, ValueError, RuntimeError) as e:
        raise InvalidInput(f"{urdf} cannot be read: {str(e).strip().splitlines()[0]}") from None
    od = official.createData()
    pin.framesForwardKinematics(official, od, pin.neutral(official))
    ours = robot.model
    d = ours.createData()
    q0 = pin.neutral(ours)
    pin.framesForwardKinematics(ours, d, q0)
    if not (ours.existFrame(ROOT_LINK) and official.existFrame(ROOT_LINK)):
        raise InvalidInput(f'{urdf} and the drawn model must both have the link "{ROOT_LINK}"')
    align = np.eye(4)
    align[:3, :3] = R_OFFICIAL
    align[:3, 3] = (
        d.oMf[ours.getFrameId(ROOT_LINK)].translation - R_OFFICIAL @ od.oMf[official.getFrameId(ROOT_LINK)].translation
    )
    out: dict[str, LinkMesh] = {}
    for link in root.iter("link"):
        name = link.get("name")
        visual = link.find("visual")
        mesh = None if visual is None else visual.find("geometry/mesh")
        if mesh is None or not ours.existFrame(name) or not official.existFrame(name):
            continue
        path = _mesh_file(urdf, mesh.get("filename", ""))
        if path.stat().st_size > MAX_MESH_BYTES:
            raise InvalidInput(f"{path} is {path.stat().st_size / 1e6:.0f} MB; a link mesh may have at most 20 MB")
        off0 = od.oMf[official.getFrameId(name)].homogeneous
        our0 = d.oMf[ours.getFrameId(name)].homogeneous
        M = np.linalg.inv(our0) @ align @ off0 @ _origin(visual.find("origin"))
        out[name] = LinkMesh(name, path.read_bytes(), M, str(path))
    if not out:
        raise InvalidInput(f"{urdf}: none of its links with a mesh is a link of the drawn model")
    return out


def with_meshes(scene: Scene, robot: RobotModel, meshes: dict[str, LinkMesh]) -> Scene:
    """``scene`` with each drawn link that has a mesh shown as that mesh instead of its boxes and cylinders
    (every robot drawn in it: ``robot/`` and an overlay's ``plan/robot/``, ``sim/robot/``)."""
    m = robot.model
    visuals = {name: (joint, jMg) for name, _, _, _, joint, jMg in visual_solids(robot)}
    solids = []
    done: set[tuple[str, str]] = set()
    for s in scene.solids:
        prefix, _, visual = s.name.rpartition("robot/")
        link = visual.rsplit("_", 1)[0] if visual in visuals else None
        if link is None or link not in meshes:
            solids.append(s)
            continue
        if (prefix, link) in done:
            continue  # the link's other boxes: the mesh stands for them all
        done.add((prefix, link))
        joint, jMg = visuals[visual]
        fid = m.getFrameId(link)
        jMf = m.frames[fid].placement.homogeneous if m.frames[fid].parentJoint == joint else None
        if jMf is None:
            solids.append(s)
            continue
        link_T = s.transforms @ np.linalg.inv(jMg) @ jMf  # (F, 4, 4) the link frame per frame
        rgba = (*MESH_RGBA[:3], s.rgba[3])  # keeps an overlay's translucency
        solids.append(
            replace(s, name=f"{prefix}robot/{link}_mesh", kind="mesh", size=(), rgba=rgba,
                    transforms=link_T @ meshes[link].link_to_mesh, mesh=meshes[link].stl)
        )  # fmt: skip
    return replace(scene, solids=solids)
