"""The one writer of pypot Move files (what a Poppy owner replays with ``MovePlayer``), safety-checked.

Format (pypot's ``Move.load``)::

    {"framerate": 50, "positions": {"0.0": {"l_hip_y": [deg, deg_per_s], ...}, "0.02": {...}, ...}}

Keys are elapsed seconds as strings, uniformly spaced by ``1 / framerate``; values are ``[position in degrees,
speed in deg/s]`` per motor (pypot sends only the position). Angles are pypot's user angles: the model's signs
are pypot's (``urdf/README.md``); pypot applies each motor's offset itself.

How pypot plays a file, and what this writer does about it:

- pypot does not clamp goals and the motors report nothing, so every frame must lie inside the **allowed
  range** of its joint: the model's limits intersected with the real robot's range (the configuration's raw
  ``angle_limit`` read with its orientation and offset, :func:`poppy_ctrl.model.params.real_range_deg`); and
  no joint may be asked to move faster than its motor's no-load speed between frames. Otherwise
  :class:`~poppy_ctrl.exceptions.UnsafeMove` names the joint, the time, the value and the allowed range, and
  nothing is written.
- ``MovePlayer`` looks the file up at its own clock and stops after ``len / framerate`` s, so the last frame is
  held :data:`END_HOLD_FRAMES` more frames (otherwise the last goal sent may fall short of it).
- Joints missing from a file are not commanded at all, so every Move commands all ten leg joints at every frame
  (plus any other joint the motion drives, e.g. ``abs_x``).
- ``MovePlayer`` sends any motor more than 5 deg from the first frame there at 50 deg/s and leaves that speed
  limit set for the whole move. So the start pose (the first frame) is written next to the Move
  (:func:`companion_path`, ``<move>.start.json``) with how to reach it, and a Move can begin with a lead-in
  from a named pose (:data:`STAND_POSE_DEG`, pypot's ``stand_position``; or the project's stance): a quintic
  from that pose to the motion's first frame, at most :data:`LEAD_IN_SPEED_FRACTION` of every motor's
  no-load speed, checked like the rest of the file.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName, UnsafeMove
from poppy_ctrl.io import atomic_write, check_output_path
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.interface import WALK_GAINS, WALK_GAINS_SOURCE, MotorGains

PYPOT_FRAMERATE = 50  # [Hz] pypot's motor sync loop
MAX_GAP_S = 0.2  # [s] pypot's player fails on gaps over 0.2 s between keys
START_TOLERANCE_DEG = 5.0  # MovePlayer sends a motor further than this from the first frame at start_max_speed
START_MAX_SPEED_DPS = 50.0  # [deg/s] MovePlayer's default start_max_speed
LEAD_IN_SPEED_FRACTION = 0.5  # a lead-in's peak speed is at most this fraction of every motor's no-load speed
LEAD_IN_MIN_S = 1.0  # [s] shortest lead-in (a whole-body posture change under load)
GOTO_SPEED_DPS = 30.0  # [deg/s] the pace of the suggested goto_position to the start pose
ANGLE_TOL_DEG = 1e-6  # [deg] a frame this close outside a bound is set onto the bound (solver round-off)
END_HOLD_FRAMES = 10  # the last frame is repeated this many times, at zero speed: 0.2 s at 50 Hz, so an update
# of MovePlayer's thread delayed up to that long (a loaded computer) still sends the last frame (2 frames missed
# it by up to 19 deg on a loaded 2-core machine)
LIMIT_DIGITS = 7  # decimals of a degree kept from a model's limits
TIME_TOL_S = 1e-9  # [s] times must lie on the frame grid within this

LEG_JOINTS = P.leg_joint_names("left") + P.leg_joint_names("right")
ROBOT_JOINTS = tuple(P.REAL_MOTOR_CONFIG)  # the joints whose range on the real robot is known

# pypot's "stand_position" (poppy-humanoid 3.0.0, ``primitives/posture.py`` ``StandPosition``): every motor to 0,
# then these leg angles [deg] (pypot user angles); every other leg joint, and abs_x, stays at 0.
STAND_POSE_DEG: dict[str, float] = {
    **dict.fromkeys(LEG_JOINTS, 0.0),
    "l_hip_x": 2.0,
    "r_hip_x": -2.0,
    "l_hip_z": 2.0,
    "r_hip_z": -2.0,
    "l_ankle_y": -3.0,
    "r_ankle_y": -2.0,
    P.TORSO_JOINT: 0.0,
}


def motor_speed_limit(joint: str) -> float:
    """No-load speed [rad/s] of the motor driving ``joint`` on the real robot (Robotis datasheets, 12 V)."""
    if joint == P.TORSO_JOINT:
        return P.TORSO_MOTOR.no_load_speed
    return P.JOINT_MOTORS[joint[2:]].no_load_speed


def allowed_range_deg(robot: RobotModel, joint: str) -> tuple[float, float]:
    """[deg] the model's limits of ``joint`` intersected with the real robot's range (pypot user degrees)."""
    if joint not in ROBOT_JOINTS:
        raise UnknownName("robot joint", joint, ROBOT_JOINTS)
    if not robot.model.existJointName(joint):
        raise InvalidInput(f'joint "{joint}" is not in the model "{robot.source}"; its limits cannot be checked')
    iq = robot.model.joints[robot.model.getJointId(joint)].idx_q
    # The URDF stores radians: round its limits to LIMIT_DIGITS decimals of a degree (within ANGLE_TOL_DEG).
    lo = max(round(math.degrees(robot.model.lowerPositionLimit[iq]), LIMIT_DIGITS), P.real_range_deg(joint)[0])
    hi = min(round(math.degrees(robot.model.upperPositionLimit[iq]), LIMIT_DIGITS), P.real_range_deg(joint)[1])
    if not lo <= hi:
        raise UnsafeMove(f"{joint}: the model's limits and the real robot's range do not overlap", joint)
    return (lo, hi)


def _key(t: float) -> str:
    """Elapsed seconds as pypot writes them: the shortest decimal of the rounded float."""
    return repr(round(float(t), 9))


def check_framerate(framerate) -> int:
    if isinstance(framerate, bool) or not isinstance(framerate, int | np.integer) or framerate <= 0:
        raise InvalidInput(f"framerate = {framerate!r} must be a positive integer (frames per second)")
    if 1.0 / framerate > MAX_GAP_S:
        raise InvalidInput(
            f"framerate = {framerate} Hz leaves {1 / framerate:.2f} s gaps; pypot needs <= {MAX_GAP_S} s"
        )
    return int(framerate)


@dataclass(frozen=True)
class PypotMove:
    """A checked Move. Shapes: ``times`` (m,) [s]; ``q_deg`` (m, n) [deg]; ``qd_dps`` (m, n) [deg/s].

    Attributes:
        joint_names: the commanded joints (every leg joint, plus any other the motion drives).
        framerate: [Hz]; ``times[i] = i / framerate``.
        model: the model whose limits were checked (``"paper"``, ``"real"`` or a URDF path).
        allowed_deg: the allowed range of each joint [deg] (model limits and the real robot's range).
        lead_in_from: the named pose the file starts in (``None``: it starts in the motion's first frame).
        lead_in_s: [s] length of the lead-in (0 without one); the motion starts at this time.
    """

    times: np.ndarray
    joint_names: tuple[str, ...]
    q_deg: np.ndarray
    qd_dps: np.ndarray
    framerate: int
    model: str
    allowed_deg: dict[str, tuple[float, float]]
    lead_in_from: str | None = None
    lead_in_s: float = 0.0

    @property
    def duration(self) -> float:
        """[s] time of the last frame."""
        return float(self.times[-1])

    @property
    def start_pose_deg(self) -> dict[str, float]:
        """The first frame [deg]: the pose the robot must be in (within 5 deg per joint) before playing."""
        return {n: float(v) for n, v in zip(self.joint_names, self.q_deg[0])}

    def to_dict(self) -> dict:
        """The Move as pypot's ``Move.create`` reads it."""
        positions = {
            _key(t): {n: [float(a), float(s)] for n, a, s in zip(self.joint_names, q, qd)}
            for t, q, qd in zip(self.times, self.q_deg, self.qd_dps)
        }
        return {"framerate": self.framerate, "positions": positions}

    def start_info(self, move_name: str, closed_loop_gains: Mapping[str, MotorGains] | None = None) -> dict:
        """The companion file's content: the start pose and how to get there, the gains to play it with (this
        Move, open loop) and, where the caller gives them, the gains of the walk's closed loop (``play
        WALK.csv --loop closed``; the caller's, e.g. ``poppy_ctrl.walking.gains.recommended_gains``)."""
        pose = self.start_pose_deg
        tol = START_TOLERANCE_DEG
        rule = (
            f"Before playing {move_name}, the robot must be within {tol:g} deg of start_pose_deg on every joint "
            f"listed: pypot's MovePlayer sends any joint further away there at {START_MAX_SPEED_DPS:g} deg/s and "
            "leaves that speed limit set for the whole move, which then plays slowly."
        )
        if self.lead_in_from == "stand":
            how = (
                "Run pypot's stand_position (robot.stand_position.start(), then robot.stand_position.wait_to_stop()), "
                "then call robot.power_up(): stand_position's gotos leave speed limits set on the motors (its own "
                "power_up() is overridden by them until it ends). Then play the move: its first "
                f"{self.lead_in_s:g} s lead from the stand pose to the motion."
            )
        else:
            stand = np.array([STAND_POSE_DEG.get(n, 0.0) for n in self.joint_names])
            goto = max(2.0, math.ceil(float(np.max(np.abs(self.q_deg[0] - stand))) / GOTO_SPEED_DPS))
            how = (
                f"From the stand pose, robot.goto_position(start_pose_deg, {goto:g}, wait=True) brings every joint "
                f"there at most {GOTO_SPEED_DPS:g} deg/s; goto_position leaves that speed limit set, so call "
                "robot.power_up() (or set moving_speed = 0 on these motors) before playing."
            )
            if self.lead_in_from is not None:
                how += f" The first {self.lead_in_s:g} s lead from the {self.lead_in_from} pose to the motion."
        return {
            "move": move_name,
            "framerate": self.framerate,
            "duration_s": self.duration,
            "commanded_joints": list(self.joint_names),
            "start_pose": self.lead_in_from or "first frame of the motion",
            "start_pose_deg": pose,
            "start_tolerance_deg": tol,
            "how_to_start": rule + " " + how,
            "lead_in": None if self.lead_in_from is None else {"from": self.lead_in_from, "duration_s": self.lead_in_s},
            "goto_speed_dps": GOTO_SPEED_DPS,
            "recommended_gains": {
                **dataclasses.asdict(WALK_GAINS),
                "applies_to": "every commanded motor",
                "pypot": f"motor.pid = ({WALK_GAINS.p / 8:g}, 0, 0); motor.torque_limit = "
                f"{100 * WALK_GAINS.torque_limit:g}",
                "why": WALK_GAINS_SOURCE,
                "loop": "open (this Move, streamed as it is)",
            },
            **(
                {}
                if closed_loop_gains is None
                else {
                    "closed_loop_gains": {
                        "loop": "closed, estimated state (poppy-ctrl play WALK.csv --loop closed)",
                        "per_motor": {j: dataclasses.asdict(g) for j, g in closed_loop_gains.items()},
                        "pypot": "motor.pid = (P / 8, I * 1000 / 2048, D * 4 / 1000); "
                        "motor.torque_limit = 100 * torque_limit",
                    }
                }
            ),
            "units": "pypot user degrees (pypot applies each motor's orientation and offset)",
            "model": self.model,
            "allowed_range_deg": {n: list(self.allowed_deg[n]) for n in self.joint_names},
            "checks": "every frame inside allowed_range_deg (the model's limits and the real robot's range); "
            "no joint faster than its motor's no-load speed between frames; lead-in at most "
            f"{100 * LEAD_IN_SPEED_FRACTION:.0f} % of it",
        }


def _check_names(joint_names: Sequence[str], robot: RobotModel) -> tuple[str, ...]:
    names = tuple(str(n) for n in joint_names)
    if len(set(names)) != len(names):
        raise InvalidInput(f"joint names {list(names)} repeat a joint")
    for n in names:
        if n not in ROBOT_JOINTS:
            raise UnknownName("robot joint", n, ROBOT_JOINTS)
    missing = [n for n in LEG_JOINTS if n not in names]
    if missing:
        raise InvalidInput(
            f"a Move must command all ten leg joints (pypot leaves a missing joint uncommanded); missing {missing}"
        )
    for n in names:
        allowed_range_deg(robot, n)  # the joint is in the model
    return names


def quintic_lead_in(
    pose: np.ndarray, target: np.ndarray, speed_limit: np.ndarray, framerate: int
) -> tuple[np.ndarray, np.ndarray]:
    """Frames [rad] and speeds [rad/s] from ``pose`` to just before ``target`` (both (n,) rad), on the grid.

    A quintic (zero speed and acceleration at both ends) whose peak speed ``15/8 |delta| / T`` is at most
    :data:`LEAD_IN_SPEED_FRACTION` of ``speed_limit`` [rad/s] on every joint; ``T`` is at least
    :data:`LEAD_IN_MIN_S` and a whole number of frames. Shapes (k, n); frame ``k`` (= ``target``) is not included.
    """
    delta = target - pose
    T = max(LEAD_IN_MIN_S, float(np.max(15 / 8 * np.abs(delta) / (LEAD_IN_SPEED_FRACTION * speed_limit))))
    k = math.ceil(T * framerate - 1e-9)
    T = k / framerate
    s = (np.arange(k) / k)[:, None]
    q = pose + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    qd = delta / T * (30 * s**2 - 60 * s**3 + 30 * s**4)
    return q, qd


def _check_frames(move: PypotMove) -> None:
    """:class:`UnsafeMove` for the earliest frame outside a range, or the earliest too-fast step."""
    q = move.q_deg
    for k, name in enumerate(move.joint_names):
        lo, hi = move.allowed_deg[name]
        bad = np.flatnonzero((q[:, k] < lo - ANGLE_TOL_DEG) | (q[:, k] > hi + ANGLE_TOL_DEG))
        if bad.size:
            i = int(bad[0])
            t, a = float(move.times[i]), float(q[i, k])
            raise UnsafeMove(
                f"{name} = {a:.3f} deg at t = {t:.3f} s is outside its allowed range [{lo:g}, {hi:g}] deg "
                f"(the {move.model} model's limits and the real robot's range); no Move written",
                name,
                t,
                a,
                (lo, hi),
            )
        q[:, k] = np.clip(q[:, k], lo, hi)
    if len(q) > 1:
        speed = np.abs(np.diff(q, axis=0)) * move.framerate  # [deg/s] between frames
        for k, name in enumerate(move.joint_names):
            vmax = math.degrees(motor_speed_limit(name))
            bad = np.flatnonzero(speed[:, k] > vmax * (1 + 1e-9))
            if bad.size:
                i = int(bad[0])
                t, v = float(move.times[i]), float(speed[i, k])
                raise UnsafeMove(
                    f"{name} moves at {v:.1f} deg/s between t = {t:.3f} and {t + 1 / move.framerate:.3f} s, above "
                    f"its motor's no-load speed {vmax:.0f} deg/s; no Move written",
                    name,
                    t,
                    v,
                    (-vmax, vmax),
                )


def build_move(
    times,
    joint_names: Sequence[str],
    q,
    robot: RobotModel,
    *,
    qd=None,
    framerate: int = PYPOT_FRAMERATE,
    lead_in: tuple[str, Mapping[str, float]] | None = None,
) -> PypotMove:
    """A checked :class:`PypotMove` from joint samples.

    Args:
        times: (m,) [s], ``i / framerate`` (the motion's own clock, starting at 0).
        joint_names: (n,) the joints of ``q``'s columns: all ten leg joints, plus any other robot joint.
        q: (m, n) [rad] joint angles in the model's (= pypot's) convention.
        robot: the model whose joint limits the Move must respect (as well as the real robot's range).
        qd: (m, n) [rad/s] joint speeds written next to the angles (default: finite differences of ``q``).
        framerate: [Hz] frames per second.
        lead_in: ``(name, pose)`` with ``pose`` [rad] for every joint: the file starts in that pose and reaches
            the motion's first frame with :func:`quintic_lead_in`; the motion then starts at the lead-in's end.

    Raises :class:`InvalidInput` / :class:`UnknownName` for malformed samples and :class:`UnsafeMove` for a frame
    outside a joint's allowed range or a step faster than its motor (including the lead-in).
    """
    framerate = check_framerate(framerate)
    names = _check_names(joint_names, robot)
    n = len(names)
    t = np.asarray(times, dtype=float)
    q = np.array(q, dtype=float)
    if t.ndim != 1 or t.size < 1 or q.shape != (t.size, n):
        raise InvalidInput(f"samples: times {t.shape} and q {q.shape} must be (m,) and (m, {n}) for joints {names}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
        raise InvalidInput("samples contain NaN or inf")
    if np.max(np.abs(t - np.arange(t.size) / framerate)) > TIME_TOL_S:
        raise InvalidInput(f"times must be 0, 1/{framerate}, 2/{framerate}, ... s (pypot's uniform frames)")
    if qd is None:
        qd = np.gradient(q, 1.0 / framerate, axis=0) if t.size > 1 else np.zeros_like(q)
    qd = np.array(qd, dtype=float)
    if qd.shape != q.shape or not np.all(np.isfinite(qd)):
        raise InvalidInput(f"qd must be finite with q's shape {q.shape}; got {qd.shape}")
    lead_name, lead_s = None, 0.0
    if lead_in is not None:
        lead_name, pose = lead_in
        absent = [j for j in names if j not in pose]
        if absent:
            raise InvalidInput(f'lead-in pose "{lead_name}" has no angle for {absent}')
        p0 = np.array([float(pose[j]) for j in names])
        vmax = np.array([motor_speed_limit(j) for j in names])
        ql, qdl = quintic_lead_in(p0, q[0], vmax, framerate)
        lead_s = len(ql) / framerate
        q, qd = np.vstack([ql, q]), np.vstack([qdl, qd])
    # Hold the last frame END_HOLD_FRAMES more frames: MovePlayer looks the file up at its own (jittery) clock and
    # stops at len / framerate, so without a hold its last goal may fall short of the last frame.
    q = np.vstack([q, np.repeat(q[-1:], END_HOLD_FRAMES, axis=0)])
    qd = np.vstack([qd, np.zeros((END_HOLD_FRAMES, n))])
    m = len(q)
    move = PypotMove(
        times=np.arange(m) / framerate,
        joint_names=names,
        q_deg=np.degrees(q),
        qd_dps=np.degrees(qd),
        framerate=framerate,
        model=robot.model_name or robot.source,
        allowed_deg={j: allowed_range_deg(robot, j) for j in names},
        lead_in_from=lead_name,
        lead_in_s=lead_s,
    )
    _check_frames(move)
    return move


def companion_path(path: str | Path) -> Path:
    """``<move>.start.json`` next to the Move (``walk.json`` -> ``walk.start.json``)."""
    path = Path(path)
    stem = path.name[: -len(".json")] if path.name.endswith(".json") else path.name
    return path.with_name(stem + ".start.json")


def write_move(
    path: str | Path,
    move: PypotMove,
    start_path: str | Path | None = None,
    name: str | None = None,
    closed_loop_gains: Mapping[str, MotorGains] | None = None,
) -> tuple[Path, Path]:
    """Write the Move to ``path`` and its start pose to ``start_path`` (default :func:`companion_path`), each
    atomically; ``name`` is the Move's file name the start file refers to (default ``path``'s);
    ``closed_loop_gains`` go into the start file (:meth:`PypotMove.start_info`). Both paths."""
    path = check_output_path(path, "Move file")
    start = check_output_path(companion_path(path) if start_path is None else start_path, "Move start file")
    with atomic_write(path) as f:
        json.dump(move.to_dict(), f, indent=1)
        f.write("\n")
    with atomic_write(start) as f:
        json.dump(move.start_info(name or path.name, closed_loop_gains), f, indent=1)
        f.write("\n")
    return path, start
