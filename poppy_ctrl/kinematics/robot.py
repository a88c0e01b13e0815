"""Robot descriptions loaded into Pinocchio, and serial chains (base frame -> tip frame) inside them.

:class:`RobotModel` owns a Pinocchio model and answers frame queries on full configurations.
:class:`Chain` is what every IK method works on: the revolute/prismatic joints on the path from a base
frame to a tip frame, their limits, and the tip position/Jacobian expressed in the base frame. Joints
outside the chain stay at the chain's reference configuration.

Only kinematics is loaded: visual/collision meshes are never read, so a description whose mesh files
are absent still loads.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import sys
import tempfile
import xml.parsers.expat
from functools import lru_cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import FrameNotFound, InvalidInput, ModelLoadError, UnknownName

DEFAULT_BASE = "pelvis"
DEFAULT_TIP = "l_ankle"


def _build(text: str, floating: bool) -> pin.Model:
    if floating:
        return pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    return pin.buildModelFromXML(text)


@contextlib.contextmanager
def captured_stderr(sink: list[str]):
    """Send what C libraries write to file descriptor 2 (urdfdom's error lines) into ``sink``, not the terminal."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield sink
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            sink.append(tmp.read().decode("utf-8", "replace"))


MOVING_JOINTS = ("revolute", "continuous", "prismatic")
JOINT_TYPES = (*MOVING_JOINTS, "fixed", "floating", "planar")


def _numbers(text: str | None, n: int) -> list[float] | None:
    try:
        vals = [float(v) for v in (text or "").split()]
    except ValueError:
        return None
    return vals if len(vals) == n and all(math.isfinite(v) for v in vals) else None


def check_urdf_text(text: str, source: str) -> dict[str, int]:
    """:class:`ModelLoadError` naming ``source``, the line and what is wrong, for XML errors and for the joint
    attributes Pinocchio would otherwise accept silently or report without a line (zero or malformed axes,
    malformed origins and limits, unknown joint types, missing parent/child links)."""
    stack: list[tuple[str, dict, int]] = []
    links: set[str] = set()
    lines: dict[str, int] = {}  # line of each link and joint, by name
    joints: list[dict] = []
    parser = xml.parsers.expat.ParserCreate()

    def start(tag, attrs):
        line = parser.CurrentLineNumber
        parent = stack[-1][0] if stack else None
        if tag == "link" and parent == "robot":
            links.add(attrs.get("name", ""))
            lines.setdefault(attrs.get("name", ""), line)
        elif tag == "joint" and parent == "robot":
            joints.append({"name": attrs.get("name", ""), "type": attrs.get("type", ""), "line": line, "children": {}})
            lines.setdefault(attrs.get("name", ""), line)
        elif parent == "joint" and joints:
            joints[-1]["children"][tag] = (attrs, line)
        stack.append((tag, attrs, line))

    parser.StartElementHandler = start
    parser.EndElementHandler = lambda tag: stack.pop()
    try:
        parser.Parse(text, True)
    except xml.parsers.expat.ExpatError as e:
        raise ModelLoadError(
            f'"{source}" is not a valid URDF: line {e.lineno}, column {e.offset + 1}: not well-formed XML '
            f"({xml.parsers.expat.ErrorString(e.code)})"
        ) from None
    for j in joints:
        where = f'"{source}": line {j["line"]}: joint "{j["name"]}"'
        if j["type"] not in JOINT_TYPES:
            raise ModelLoadError(f'{where} has type "{j["type"]}"; a URDF joint type is one of {list(JOINT_TYPES)}')
        kids = j["children"]
        for tag in ("parent", "child"):
            attrs, line = kids.get(tag, ({}, j["line"]))
            if attrs.get("link") not in links:
                raise ModelLoadError(f'{where}: its {tag} link "{attrs.get("link")}" is not a link of the robot')
        if "origin" in kids:
            attrs, line = kids["origin"]
            for key in ("xyz", "rpy"):
                if key in attrs and _numbers(attrs[key], 3) is None:
                    raise ModelLoadError(
                        f'"{source}": line {line}: joint "{j["name"]}" origin {key}="{attrs[key]}": '
                        "expected 3 finite numbers"
                    )
        if j["type"] in MOVING_JOINTS:
            attrs, line = kids.get("axis", ({"xyz": "1 0 0"}, j["line"]))
            axis = _numbers(attrs.get("xyz", "1 0 0"), 3)
            if axis is None:
                raise ModelLoadError(
                    f'"{source}": line {line}: joint "{j["name"]}" axis xyz="{attrs.get("xyz")}": '
                    "expected 3 finite numbers"
                )
            if math.hypot(*axis) < 1e-9:
                raise ModelLoadError(
                    f'"{source}": line {line}: joint "{j["name"]}" has a zero axis xyz="{attrs.get("xyz")}"; '
                    "a joint axis must be a non-zero vector"
                )
        if "limit" in kids:
            attrs, line = kids["limit"]
            for key in ("lower", "upper", "effort", "velocity"):
                if key in attrs and _numbers(attrs[key], 1) is None:
                    raise ModelLoadError(
                        f'"{source}": line {line}: joint "{j["name"]}" limit {key}="{attrs[key]}": '
                        "expected a finite number"
                    )
    return lines


@lru_cache(maxsize=16)
def _default_model(variant: str, floating: bool, model: str) -> pin.Model:
    from poppy_ctrl.model.urdf_gen import build_urdf

    return _build(build_urdf(variant, model), floating)


class RobotModel:
    """A kinematic model (Pinocchio) with named frames; fixed base unless built with ``floating=True``.

    A floating model's configuration starts with the root's free-flyer ``[x, y, z, qx, qy, qz, qw]``.

    Attributes:
        model: the Pinocchio model (shared, do not modify).
        data: Pinocchio data owned by this object.
        source: where the description came from (path or ``"poppy_ctrl:<variant>"``).
    """

    def __init__(self, model: pin.Model, source: str, urdf_text: str | None = None, floating: bool = False):
        self.floating = floating
        self.model = model
        self.data = model.createData()
        self.source = source
        self.urdf_text = urdf_text  # the XML it was built from (Placo needs it)
        self.model_name: str | None = None  # "paper" / "real" for the project's models, None for other URDFs

    @classmethod
    def default(cls, variant: str = "legs", floating: bool = False, model: str = "paper") -> RobotModel:
        """The project's generated model, identical to ``urdf/``.

        Args:
            variant: ``"legs"`` (pelvis + legs) or ``"lumped"`` (+ the upper body on the torso joint ``abs_x``).
            floating: add a free-flyer root (the pelvis pose in the world).
            model: ``"paper"`` (the paper's geometry and Table 1 ranges) or ``"real"`` (the real robot's).
        """
        from poppy_ctrl.model.urdf_gen import MODELS, VARIANTS, build_urdf

        if variant not in VARIANTS:
            raise UnknownName("model variant", variant, VARIANTS)
        if model not in MODELS:
            raise UnknownName("model", model, MODELS)
        robot = cls(
            _default_model(variant, floating, model),
            f"poppy_ctrl:{model}:{variant}",
            build_urdf(variant, model),
            floating,
        )
        robot.model_name = model
        return robot

    @classmethod
    def from_urdf(cls, path: str | Path, floating: bool = False) -> RobotModel:
        """Load a URDF file (kinematics and inertias only; meshes are not opened)."""
        from poppy_ctrl.io import read_text

        text = read_text(path, "URDF file", error=ModelLoadError)
        return cls.from_string(text, source=str(path), floating=floating)

    @classmethod
    def from_string(cls, text: str, source: str = "<string>", floating: bool = False) -> RobotModel:
        lines = check_urdf_text(text, source)
        noise: list[str] = []
        try:
            with captured_stderr(noise):
                model = _build(text, floating)
        except Exception as e:  # Pinocchio raises ValueError/RuntimeError with multi-line texts
            said = [ln.strip() for ln in "".join(noise).splitlines() if ln.strip().startswith("Error:")]
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            why = said[0].removeprefix("Error:").strip() if said else first
            named = [n for n in re.findall(r"\[([^\]]+)\]", why) if n in lines]  # urdfdom writes names in [...]
            if named:
                why = f"line {lines[named[0]]}: {why}"
            raise ModelLoadError(f'"{source}" is not a valid URDF: {why}') from e
        if model.nq == 0:
            raise ModelLoadError(f'"{source}" has no movable joint')
        return cls(model, source, text, floating)

    @property
    def frame_names(self) -> list[str]:
        return [f.name for f in self.model.frames if f.name != "universe"] + ["universe"]

    @property
    def joint_names(self) -> list[str]:
        return list(self.model.names)[1:]

    def frame_id(self, name: str) -> int:
        if not isinstance(name, str) or not self.model.existFrame(name):
            raise FrameNotFound(name, self.frame_names)
        return self.model.getFrameId(name)

    def neutral(self) -> np.ndarray:
        """Zero angles, clipped into the limits (shape (nq,)); a floating root at the origin."""
        q = pin.neutral(self.model)
        lo, hi = self.model.lowerPositionLimit, self.model.upperPositionLimit
        finite = np.isfinite(lo) & np.isfinite(hi)
        q[finite] = np.clip(q[finite], lo[finite], hi[finite])
        return q

    def frame_placement(self, q: np.ndarray, frame: str) -> pin.SE3:
        """Placement of ``frame`` in the root frame for the full configuration ``q``."""
        fid = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).copy()

    def chain(self, base: str = DEFAULT_BASE, tip: str = DEFAULT_TIP, q_ref: np.ndarray | None = None) -> Chain:
        return Chain(self, base, tip, q_ref)


class Chain:
    """The joints from ``base`` to ``tip``; configurations ``q`` are in chain order, shape (n,).

    Positions are in metres in the base frame, angles in radians.
    """

    def __init__(self, robot: RobotModel, base: str, tip: str, q_ref: np.ndarray | None = None):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.base, self.tip = base, tip
        self.base_id = robot.frame_id(base)
        self.tip_id = robot.frame_id(tip)
        base_joint = self.model.frames[self.base_id].parentJoint
        tip_joint = self.model.frames[self.tip_id].parentJoint
        support = list(self.model.supports[tip_joint])  # root (0) ... tip_joint
        if base_joint not in support:
            raise ModelLoadError(f'frame "{base}" is not an ancestor of frame "{tip}": no serial chain joins them')
        joint_ids = support[support.index(base_joint) + 1 :]
        if not joint_ids:
            raise ModelLoadError(f'no joint moves frame "{tip}" relative to frame "{base}"')
        for j in joint_ids:
            jm = self.model.joints[j]
            if "RevoluteUnbounded" in jm.shortname() or jm.shortname().startswith("JointModelRUB"):
                raise ModelLoadError(
                    f'joint "{self.model.names[j]}" is continuous: continuous joints (1-DOF revolute joints without '
                    'limits) are not supported; give it type="revolute" with a <limit lower=... upper=...>'
                )
            if jm.nq != 1 or jm.nv != 1:
                raise ModelLoadError(
                    f'joint "{self.model.names[j]}" ({jm.shortname()}) is not a 1-DOF revolute/prismatic joint; '
                    "only those are supported in a chain"
                )
        self.joint_ids = joint_ids
        self.joint_names = [self.model.names[j] for j in joint_ids]
        self.q_idx = np.array([self.model.joints[j].idx_q for j in joint_ids])
        self.v_idx = np.array([self.model.joints[j].idx_v for j in joint_ids])
        # The chain's velocity columns as a slice when they are consecutive (a serial chain's usually are): a
        # slice and a copy select the same values into the same C-ordered array as the index, at a fifth of the cost
        v0 = int(self.v_idx[0])
        consecutive = np.array_equal(self.v_idx, np.arange(v0, v0 + len(joint_ids)))
        self._v_cols = slice(v0, v0 + len(joint_ids)) if consecutive else self.v_idx
        self.lower = self.model.lowerPositionLimit[self.q_idx].copy()
        self.upper = self.model.upperPositionLimit[self.q_idx].copy()
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            raise ModelLoadError(f"chain {base} -> {tip} has joints without finite position limits")
        if np.any(self.lower > self.upper):
            raise ModelLoadError(f"chain {base} -> {tip} has a joint whose lower limit exceeds its upper limit")
        self.velocity_limit = self.model.velocityLimit[self.v_idx].copy()  # [rad/s] (0 = not given)
        self.effort_limit = self.model.effortLimit[self.v_idx].copy()  # [N m]
        self.q_ref = robot.neutral() if q_ref is None else np.asarray(q_ref, dtype=float).copy()
        self._q_full = self.q_ref.copy()
        self._reach: tuple[np.ndarray, float] | None = None

    # ----------------------------------------------------------------- configuration helpers
    @property
    def n(self) -> int:
        return len(self.joint_ids)

    def neutral(self) -> np.ndarray:
        """Zero angles clipped into the limits."""
        return np.clip(np.zeros(self.n), self.lower, self.upper)

    def check_q(self, q) -> np.ndarray:
        """``q`` as a float array of shape (n,), or :class:`InvalidInput` naming what is wrong."""
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInput(f"configuration {q!r} is not numeric; expected {self.n} angles") from None
        if arr.shape != (self.n,):
            raise InvalidInput(
                f"configuration has shape {arr.shape}, expected ({self.n},) for joints {self.joint_names}"
            )
        if not np.all(np.isfinite(arr)):
            raise InvalidInput(f"configuration {arr.tolist()} contains NaN or inf")
        return arr

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        return bool((q >= self.lower - tol).all() and (q <= self.upper + tol).all())

    def random_q(self, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
        """Uniformly random in-limit configurations, shape (n,) or (size, n)."""
        shape = (self.n,) if size is None else (size, self.n)
        return rng.uniform(self.lower, self.upper, size=shape)

    def full_q(self, q: np.ndarray) -> np.ndarray:
        """The full model configuration with the chain joints set to ``q``.

        Returns an internal buffer: copy it to keep it.
        """
        self._q_full[self.q_idx] = q
        return self._q_full

    def reach(self) -> tuple[np.ndarray, float]:
        """A ball holding every tip position: centre [m, base frame] (3,) and radius [m].

        The centre is the first joint's origin (nothing before it moves); the radius adds the fixed
        distances between consecutive joint origins and to the tip, plus twice each prismatic joint's
        largest travel (a bound, not the exact workspace). Cached: the chain's geometry does not change.
        """
        if self._reach is None:
            q = self.neutral()
            origins, _, revolute = self.joint_axes(q)
            points = np.vstack([origins, self.fk(q)])
            radius = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
            travel = np.maximum(np.abs(self.lower), np.abs(self.upper))
            radius += float(2.0 * np.sum(travel[~revolute]))
            self._reach = (origins[0].copy(), radius)
        return self._reach

    # ----------------------------------------------------------------- kinematics
    def _forward(self, q: np.ndarray) -> tuple[pin.SE3, pin.SE3]:
        pin.forwardKinematics(self.model, self.data, self.full_q(q))
        oMb = pin.updateFramePlacement(self.model, self.data, self.base_id)
        oMt = pin.updateFramePlacement(self.model, self.data, self.tip_id)
        return oMb, oMt

    def placement(self, q: np.ndarray) -> pin.SE3:
        """Placement of the tip in the base frame (``bMt``)."""
        oMb, oMt = self._forward(q)
        return oMb.actInv(oMt)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tip position [m] in the base frame, shape (3,)."""
        oMb, oMt = self._forward(q)
        return oMb.rotation.T @ (oMt.translation - oMb.translation)

    def jacobian6(self, q: np.ndarray) -> np.ndarray:
        """Tip Jacobian, shape (6, n): rows (linear, angular) velocity of the tip, in base-frame axes.

        The linear part is the velocity of the tip frame's origin.
        """
        J, Rt = self._world_jacobian(q)
        out = np.empty((6, self.n))
        np.matmul(Rt, J[:3], out=out[:3])
        np.matmul(Rt, J[3:], out=out[3:])
        return out

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """d(tip position in base)/dq, shape (3, n): the first three rows of :meth:`jacobian6`, bit for bit,
        without computing the other three."""
        J, Rt = self._world_jacobian(q, rows=3)
        return Rt @ J

    def _world_jacobian(self, q: np.ndarray, rows: int = 6) -> tuple[np.ndarray, np.ndarray]:
        """The tip Jacobian's first ``rows`` rows in world axes, chain columns only, as a C-ordered (rows, n)
        array, and the base frame's rotation transposed (world -> base axes), after updating every frame."""
        pin.computeJointJacobians(self.model, self.data, self.full_q(q))
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.tip_id, pin.LOCAL_WORLD_ALIGNED)
        cols = self._v_cols
        J = J[:rows, cols].copy() if type(cols) is slice else J[:rows][:, cols]
        return J, self.data.oMf[self.base_id].rotation.T

    def joint_axes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per chain joint, in the base frame: origin positions (n, 3), unit axes (n, 3), is_revolute (n,)."""
        full = self.full_q(q)
        pin.computeJointJacobians(self.model, self.data, full)
        pin.updateFramePlacement(self.model, self.data, self.base_id)
        oMb = self.data.oMf[self.base_id]
        Rt = oMb.rotation.T
        origins = np.empty((self.n, 3))
        axes = np.empty((self.n, 3))
        revolute = np.empty(self.n, dtype=bool)
        for k, (j, iv) in enumerate(zip(self.joint_ids, self.v_idx)):
            origins[k] = Rt @ (self.data.oMi[j].translation - oMb.translation)
            col = self.data.J[:, iv]  # spatial motion of joint k in the world frame
            ang = col[3:]
            if np.linalg.norm(ang) > 1e-12:
                axes[k] = Rt @ (ang / np.linalg.norm(ang))
                revolute[k] = True
            else:
                axes[k] = Rt @ (col[:3] / np.linalg.norm(col[:3]))
                revolute[k] = False
        return origins, axes, revolute
