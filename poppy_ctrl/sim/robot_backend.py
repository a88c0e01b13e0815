"""The MuJoCo model as a :class:`~poppy_ctrl.robot_io.interface.Robot`: what ``play --robot sim`` runs.

The same physics as :func:`poppy_ctrl.sim.replay.replay` (the model of :mod:`poppy_ctrl.sim.model`, the servo
models of :mod:`poppy_ctrl.sim.servo`): the robot is placed at rest in a given pose (the walk's first pose) and
settles ``settle`` seconds holding it, which is t = 0; ``write_goals`` sets the position actuators' goals and
``wait_tick`` steps the physics one control period (20 ms) at the model's timestep, so a tick's goal is held
until the next one, as pypot's loop holds it. The clock is the simulator's: no sleeping, no missed deadline.

What it measures, as a real Poppy would: present positions quantised to the MX encoder's resolution
(4096 per turn, 0.088 deg); no temperature model (NaN); the supply voltage the model was built with. Beyond a
real robot: the simulator's CoM state (``Sensors.com``, ``com_velocity``: the closed loop's input until the state
estimator runs on encoders and IMU), the pelvis orientation as an ideal IMU, and ``fallen`` (latched; the
replay's criteria against the start pose: pelvis ``FALL_HEIGHT_DROP`` lower, tilted more than ``FALL_TILT``, or a
body part other than a sole on the floor). ``Sensors.extra`` carries the pelvis pose and the soles' contact forces,
so a ``play --log`` file is also a ``sim`` trajectory for the viewer.

Gains: the servo model is P only (:mod:`poppy_ctrl.sim.servo`); ``set_gains`` sets each actuator's position
gain from the P register and its force range from the torque limit (a fraction of the stall torque); I and D are
kept and reported but not modelled. ``set_compliant(True)`` sets every position gain to 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.robot_io.interface import CONTROL_PERIOD, Imu, MotorGains, Sensors
from poppy_ctrl.sim.model import FLOOR, ROOT_JOINT, SimModel
from poppy_ctrl.sim.replay import FALL_HEIGHT_DROP, FALL_TILT, HOLD, SETTLE
from poppy_ctrl.sim.servo import SUPPLY_VOLTAGE

ENCODER_STEP = 2 * math.pi / 4096  # [rad] MX-28 / MX-64 encoder resolution (Robotis e-manual)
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
    ):
        missing = [j for j in sm.joint_names if j not in joints]
        if missing:
            raise InvalidInput(f"the start pose has no angle for {missing}")
        self.sm, m = sm, sm.model
        self._names = tuple(sm.joint_names)
        self._quantise = quantise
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
        self._stall = m.actuator_forcerange[:, 1].copy()
        q0 = np.array([float(joints[j]) for j in self._names])
        b = np.asarray(base, float)
        self.d.qpos[self._root_q : self._root_q + 7] = [*b[:3], b[6], b[3], b[4], b[5]]
        self.d.qpos[self._qadr] = q0
        self.d.ctrl[:] = q0
        mujoco.mj_forward(m, self.d)
        mujoco.mj_step(m, self.d, nstep=round(settle / m.opt.timestep))
        self._start_z = float(b[2])
        p = round(sm.p_gain)
        self._gains = {j: MotorGains(p=p) for j in self._names}
        self._compliant = False
        self._apply_gains()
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
        q = d.qpos[self._qadr].copy()
        if self._quantise:
            q = np.round(q / ENCODER_STEP) * ENCODER_STEP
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
        rate = d.qvel[self._root_v + 3 : self._root_v + 6].copy()  # a free joint's angular rate: body frame
        extra = {**dict(zip(BASE_COLUMNS, [*pos, *quat])), **dict(zip(FORCE_COLUMNS, forces.ravel()))}
        return Sensors(
            t=self.tick * CONTROL_PERIOD,
            position=q,
            temperature=np.full(len(self._names), np.nan),
            voltage=self._voltage,
            imu=Imu(orientation=quat, angular_rate=rate),
            fallen=self._fall is not None,
            com=com,
            com_velocity=com_vel,
            extra=extra,
        )

    def write_goals(self, goals: np.ndarray) -> None:
        g = np.asarray(goals, float)
        if g.shape != (len(self._names),) or not np.isfinite(g).all():
            raise InvalidInput(f"goals must be {len(self._names)} finite angles [rad], got shape {g.shape}")
        self.d.ctrl[:] = g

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
        mujoco.mj_step(self.sm.model, self.d, nstep=self._substeps)
        self.tick += 1
        return True

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def stabilizer(self, walk, model: str = "paper", gains=None, hold: float = HOLD):
        """The closed loop of ``walk`` (a :class:`~poppy_ctrl.walking.trajectory.WalkTrajectory`) as a player
        controller ``(tick, t, sensors) -> goals``: :class:`~poppy_ctrl.walking.stabilizer.WalkStabilizer` on the
        tick grid, fed with the measured CoM state, built exactly as ``simulate --loop closed`` builds it
        (:func:`poppy_ctrl.sim.replay.replay`), so both run the same loop on the same physics."""
        from poppy_ctrl.sim.replay import _interp, _plan_quat, _stabilizer
        from poppy_ctrl.sim.walk_csv import planned_walk, walk_robot
        from poppy_ctrl.walking.stabilizer import StabilizerGains

        pw = planned_walk(walk, walk_robot(model))
        t_file = pw.t - pw.t[0]
        n_ticks = math.floor((t_file[-1] + hold) / CONTROL_PERIOD + 1e-9) + 1
        t = np.arange(n_ticks) * CONTROL_PERIOD
        phase_idx = np.clip(np.searchsorted(t_file, t + 1e-9, side="right") - 1, 0, len(t_file) - 1)
        loop = _stabilizer(
            self.sm,
            pw,
            model,
            CONTROL_PERIOD,
            t,
            t_file,
            _interp(t, t_file, pw.base[:, :3]),
            _plan_quat(t, t_file, pw.base[:, 3:]),
            _interp(t, t_file, pw.com),
            [pw.phase[i] for i in phase_idx],
            StabilizerGains() if gains is None else gains,
        )

        def controller(k: int, t_now: float, sensors: Sensors) -> np.ndarray:
            return loop.goal(k, sensors.com, sensors.com_velocity)

        return controller

    # --------------------------------------------------------------------------------------------- helpers
    def _apply_gains(self) -> None:
        m = self.sm.model
        for i, j in enumerate(self._names):
            g = self._gains[j]
            kp = 0.0 if self._compliant else self.sm.servos[j].kp(g.p)
            m.actuator_gainprm[i, 0] = kp
            m.actuator_biasprm[i, 1] = -kp
            m.actuator_forcerange[i] = [-self._stall[i] * g.torque_limit, self._stall[i] * g.torque_limit]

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
