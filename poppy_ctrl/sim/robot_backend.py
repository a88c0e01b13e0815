"""The MuJoCo model as a :class:`~poppy_ctrl.robot_io.interface.Robot`: what ``play --robot sim`` runs.

The same physics as :func:`poppy_ctrl.sim.replay.replay`, step for step (the model of :mod:`poppy_ctrl.sim.model`,
the firmware loops of :mod:`poppy_ctrl.sim.firmware` run before every physics step): the robot is placed at rest
in a given pose (the walk's first pose) and settles ``settle`` seconds holding it, which is t = 0;
``write_goals`` sets the firmware's goals and ``wait_tick`` steps the physics one control period (20 ms), so a
tick's goal is held until the next one, as pypot's loop holds it. The clock is the simulator's: no sleeping, no
missed deadline.

What it measures, as a real Poppy would (:class:`poppy_ctrl.sim.sensors.SimSensors`, the replay's sensors):
present positions quantised to the MX encoder's resolution (0.088 deg) and one tick late; a pelvis IMU only if
given an :class:`~poppy_ctrl.sim.sensors.ImuSpec` (noisy, biased); no temperature model (NaN); the supply voltage
the model was built with. Beyond a real robot: the simulator's exact CoM state (``Sensors.com``,
``com_velocity``: what ``--state exact`` reads), and ``fallen`` (latched; the replay's criteria against the start
pose: pelvis ``FALL_HEIGHT_DROP`` lower, tilted more than ``FALL_TILT``, or a body part other than a sole on the
floor). ``Sensors.extra`` carries the pelvis pose and the soles' contact forces, so a ``play --log`` file is also a
``sim`` trajectory for the viewer.

Gains: ``set_gains`` writes each motor's P, I, D registers and torque limit into its firmware loop
(:meth:`poppy_ctrl.sim.firmware.Firmware.set_gains`); ``set_compliant(True)`` zeroes every loop's gains.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.robot_io.interface import CONTROL_PERIOD, MotorGains, Sensors
from poppy_ctrl.sim.model import FLOOR, ROOT_JOINT, SimModel
from poppy_ctrl.sim.replay import FALL_HEIGHT_DROP, FALL_TILT, SETTLE
from poppy_ctrl.sim.sensors import ImuSpec, SimSensors
from poppy_ctrl.sim.servo import ENCODER_RESOLUTION, SUPPLY_VOLTAGE

ENCODER_STEP = ENCODER_RESOLUTION  # [rad] MX-28 / MX-64 encoder resolution (Robotis e-manual)
FORCE_COLUMNS = ("l_force_x", "l_force_y", "l_force_z", "r_force_x", "r_force_y", "r_force_z")
BASE_COLUMNS = ("base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw")


class SimRobot:
    """The MuJoCo back end (see the module docstring).

    Args:
        sm: the compiled model (:func:`poppy_ctrl.sim.model.default_model`).
        base: (7,) the pelvis pose to start in, ``[x, y, z, qx, qy, qz, qw]`` (world).
        joints: joint name -> angle [rad] to start in (every actuated joint of ``sm``).
        settle: [s] of physics holding that pose before t = 0.
        quantise: round the present positions to the encoder's resolution.
    """

    def __init__(
        self,
        sm: SimModel,
        base: Sequence[float],
        joints: Mapping[str, float],
        settle: float = SETTLE,
        quantise: bool = True,
        voltage: float = SUPPLY_VOLTAGE,
        imu: ImuSpec | None = None,
        seed: int = 0,
    ):
        missing = [j for j in sm.joint_names if j not in joints]
        if missing:
            raise InvalidInput(f"the start pose has no angle for {missing}")
        self.sm, m = sm, sm.model
        self._names = tuple(sm.joint_names)
        self._voltage = float(voltage)
        self.d = mujoco.MjData(m)
        self._root_q = sm.qpos_index(ROOT_JOINT)
        self._qadr = np.array([sm.qpos_index(j) for j in self._names])
        self._root_body = sm.root_body
        self._root_v = sm.dof_index(ROOT_JOINT)
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, FLOOR)
        self._sole_geoms = sm.sole_geoms
        self._substeps = round(CONTROL_PERIOD / m.opt.timestep)
        if self._substeps < 1 or abs(self._substeps * m.opt.timestep - CONTROL_PERIOD) > 1e-9:
            raise InvalidInput(f"the model's timestep {m.opt.timestep} s does not divide {CONTROL_PERIOD} s")
        q0 = np.array([float(joints[j]) for j in self._names])
        b = np.asarray(base, float)
        # As poppy_ctrl.sim.replay.replay starts a run, step for step: the pose, the firmware, the settling.
        self.d.qpos[self._root_q : self._root_q + 7] = [*b[:3], b[6], b[3], b[4], b[5]]
        self.d.qpos[self._qadr] = q0
        mujoco.mj_forward(m, self.d)
        self._gains = {j: sm.gains[j] for j in self._names}
        self.fw = sm.firmware(self.d)
        self.fw.reset(q0)
        for _ in range(round(settle / m.opt.timestep)):
            self.fw.apply()
            mujoco.mj_step(m, self.d)
        self._sensors = SimSensors(
            self.d,
            self._qadr,
            self._root_q,
            self._root_v,
            imu=imu,
            seed=seed,
            resolution=ENCODER_STEP if quantise else 0.0,
        )
        self._start_z = float(b[2])
        self._compliant = False
        self.tick = 0
        self._fall: str | None = None
        self.closed = False

    # --------------------------------------------------------------------------------------------- interface
    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def period(self) -> float:
        return CONTROL_PERIOD

    @property
    def fall_cause(self) -> str | None:
        return self._fall

    def read(self) -> Sensors:
        d = self.d
        r = self._root_q
        pos = d.qpos[r : r + 3].copy()
        qw, qx, qy, qz = d.qpos[r + 3 : r + 7]
        quat = np.array([qx, qy, qz, qw])
        reading = self._sensors.read(self.tick * CONTROL_PERIOD)  # the encoders one tick late, the IMU if any
        com = d.subtree_com[self._root_body].copy()
        mujoco.mj_subtreeVel(self.sm.model, d)
        com_vel = d.subtree_linvel[self._root_body].copy()
        forces, body_contact = self._contacts()
        if self._fall is None:
            z_axis = np.array([2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)])
            if pos[2] < self._start_z - FALL_HEIGHT_DROP:
                self._fall = "pelvis height"
            elif math.acos(max(-1.0, min(1.0, float(z_axis[2])))) > FALL_TILT:
                self._fall = "pelvis tilt"
            elif body_contact:
                self._fall = "body contact"
        extra = {**dict(zip(BASE_COLUMNS, [*pos, *quat])), **dict(zip(FORCE_COLUMNS, forces.ravel()))}
        return Sensors(
            t=self.tick * CONTROL_PERIOD,
            position=reading.position,
            temperature=np.full(len(self._names), np.nan),
            voltage=self._voltage,
            imu=reading.imu,
            fallen=self._fall is not None,
            com=com,
            com_velocity=com_vel,
            soles=np.array([d.site_xpos[site] for site in self.sm.sole_sites]),
            extra=extra,
        )

    def write_goals(self, goals: np.ndarray) -> None:
        g = np.asarray(goals, float)
        if g.shape != (len(self._names),) or not np.isfinite(g).all():
            raise InvalidInput(f"goals must be {len(self._names)} finite angles [rad], got shape {g.shape}")
        self.fw.set_goal(g)

    def gains(self) -> dict[str, MotorGains]:
        return dict(self._gains)

    def set_gains(self, gains: Mapping[str, MotorGains]) -> None:
        for j in gains:
            if j not in self._names:
                raise UnknownName("joint", j, self._names)
        self._gains.update(gains)
        self._apply_gains()

    def set_compliant(self, compliant: bool) -> None:
        self._compliant = bool(compliant)
        self._apply_gains()

    def wait_tick(self) -> bool:
        m, d, fw = self.sm.model, self.d, self.fw
        for _ in range(self._substeps):  # the firmware's loop before every physics step, as the replay runs it
            fw.apply()
            mujoco.mj_step(m, d)
        self.tick += 1
        return True

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # --------------------------------------------------------------------------------------------- helpers
    def _apply_gains(self) -> None:
        off = MotorGains(p=0, i=0, d=0, torque_limit=1.0)
        gains = [off if self._compliant else self._gains[j] for j in self._names]
        self.fw.set_gains([self.sm.servos[j] for j in self._names], gains, self.sm.voltage)

    def _contacts(self) -> tuple[np.ndarray, bool]:
        """Contact force on each sole (2, 3) [N, world] and whether another body part touches the floor."""
        m, d = self.sm.model, self.d
        forces = np.zeros((2, 3))
        f6 = np.zeros(6)
        body = False
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = c.geom[0], c.geom[1]
            other = g2 if g1 == self._floor else g1 if g2 == self._floor else -1
            if other < 0:
                continue
            if other not in self._sole_geoms:
                body = True
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            f = c.frame.reshape(3, 3).T @ f6[:3]
            forces[self._sole_geoms.index(other)] += -f if other == g1 else f
        return forces, body
