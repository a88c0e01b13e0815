"""The Dynamixel MX firmware's position loop and BAM's gearbox friction, computed every physics step.

MuJoCo has neither load-dependent friction nor backlash, so the servos are MuJoCo *motor* actuators (torque,
clipped at ``torque_limit x stall torque`` by the actuator's force range) whose torque this module computes
before each ``mj_step`` from the firmware law (:mod:`poppy_ctrl.sim.servo`):

    e   = goal - Q(q)                      Q: the 12-bit encoder, 0.088 deg steps
    u   = kp * dz(e + I / kp) - kd * q_dot  I = clip(ki * integral(e), +-torque_limit * stall)
    tau = clip(u, +-torque_limit * stall)  (MuJoCo's actuator force range)

``dz`` is a dead band of the backlash width (0.33 deg; half each side): the gear play lets the output
move that far with no torque from the motor, and under a steady load the joint sits half the play behind
the goal. This is a kinematic simplification of backlash (the rotor is not a separate body). The play acts on
the motor's torque, P and I terms together (the gears do not tell them apart): the output is free while that
torque reverses, wherever the error is. (The dead band used to take the P term alone, the I
torque bypassed the play; then a controller that cancels the integral, :mod:`poppy_ctrl.walking.servo_integral`,
moved the free band away from the goal.) At I = 0 the two are the same. The I term is
clamped to the torque limit (anti-windup; the firmware's own clamp is not documented). The D term uses the
joint speed. The back-EMF and viscous friction are the joints' (implicit) damping; the gearbox friction is
MuJoCo's joint friction loss, constant for ``m1`` and, for ``m6``, set every step from the motor torque, the
external torque on the joint and its speed (BAM's friction budget, as BAM's own MuJoCo controller does).

SI units: rad, rad/s, N m, s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import mujoco
import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.servo import SUPPLY_VOLTAGE, Servo, register_gains

_FRICTION_DOF = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
MIN_FRICTION_LOSS = 1e-9  # [N m] keeps every joint's friction row in MuJoCo's constraint set (a fixed layout)


def check_gains(joint_names, gains: Mapping[str, MotorGains] | MotorGains | None) -> dict[str, MotorGains]:
    """Per-joint :class:`MotorGains` for ``joint_names``: one value for all, a full mapping, or None (defaults)."""
    if gains is None:
        gains = MotorGains()
    if isinstance(gains, MotorGains):
        return {j: gains for j in joint_names}
    unknown = sorted(set(gains) - set(joint_names))
    missing = [j for j in joint_names if j not in gains]
    if unknown or missing:
        raise InvalidInput(
            f"gains must name exactly the joints {list(joint_names)} (missing {missing}, unknown {unknown})"
        )
    bad = [j for j in joint_names if not isinstance(gains[j], MotorGains)]
    if bad:
        raise InvalidInput(f"gains of {bad} must be MotorGains, got {type(gains[bad[0]]).__name__}")
    return {j: gains[j] for j in joint_names}


class Firmware:
    """The firmware loops of ``servos`` (one per joint, in actuator order) on MuJoCo model ``m`` / data ``d``.

    Args:
        m, d: the MuJoCo model and data; actuator ``i`` drives dof ``dofs[i]`` / qpos ``qadr[i]``.
        servos: the :class:`Servo` of each actuator.
        gains: the :class:`MotorGains` of each actuator.
        backlash, quantise: model the gear play and the encoder steps (on by default).
    """

    def __init__(
        self,
        m: mujoco.MjModel,
        d: mujoco.MjData,
        qadr,
        dofs,
        servos: list[Servo],
        gains: list[MotorGains],
        voltage: float = SUPPLY_VOLTAGE,
        backlash: bool = True,
        quantise: bool = True,
    ):
        self.m, self.d = m, d
        self.qadr = np.asarray(qadr, dtype=int)
        self.dofs = np.asarray(dofs, dtype=int)
        n = len(self.dofs)
        if len(servos) != n or len(gains) != n or m.nu != n:
            raise InvalidInput(f"{n} joints, {len(servos)} servos, {len(gains)} gains and {m.nu} actuators differ")
        k = np.array([register_gains(s, g.p, g.i, g.d, voltage) for s, g in zip(servos, gains, strict=True)])
        self.kp, self.ki, self.kd = k[:, 0].copy(), k[:, 1].copy(), k[:, 2].copy()
        self.tmax = np.array([s.stall_torque * g.torque_limit for s, g in zip(servos, gains, strict=True)])
        self.half_play = np.array([s.backlash / 2 if backlash else 0.0 for s in servos])
        self.res = np.array([s.encoder_resolution if quantise else 0.0 for s in servos])
        self._quantise = bool(quantise)
        self._has_i = bool(np.any(self.ki > 0))
        self._has_d = bool(np.any(self.kd > 0))
        self._set_inv_kp()
        self.dt = float(m.opt.timestep)
        m.actuator_forcerange[:, 0] = -self.tmax
        m.actuator_forcerange[:, 1] = self.tmax
        m.actuator_forcelimited[:] = 1
        m.dof_damping[self.dofs] = [s.damping for s in servos]
        m.dof_armature[self.dofs] = [s.armature for s in servos]
        self._static_friction = np.array([s.friction_static for s in servos])
        m.dof_frictionloss[self.dofs] = self._static_friction
        fr = [s.friction for s in servos]
        self.load_dependent = any(f.load_dependent for f in fr)
        if self.load_dependent:
            self._fp = [
                (
                    f.base,
                    f.stribeck,
                    f.load_external,
                    f.load_motor,
                    f.load_external_stribeck,
                    f.load_motor_stribeck,
                    f.quad_motor,
                    f.quad_external,
                    1.0 / f.dtheta_stribeck,
                    f.alpha,
                )
                for f in fr
            ]
            self._loss = [0.0] * n
            self._efc_rows = None
            self._back_emf = np.array([s.back_emf for s in servos])
        self.goal = np.zeros(n)
        self.integral = np.zeros(n)
        self._e = np.zeros(n)
        self._u = np.zeros(n)
        self._tmp = np.zeros(n)
        self._inv_res = np.where(self.res > 0, 1.0 / np.where(self.res > 0, self.res, 1.0), 0.0)
        self._q = _contiguous(self.qadr)
        self._v = _contiguous(self.dofs)
        self._efc_checked = False
        # Views into MjData (its buffers never move): no attribute look-up per step.
        self._qpos = d.qpos[self._q]
        self._qvel = d.qvel[self._v]
        self._ctrl = d.ctrl
        if isinstance(self._q, np.ndarray) or isinstance(self._v, np.ndarray):
            self._qpos = self._qvel = None  # not contiguous: index per step

    def set_gains(self, servos: list[Servo], gains: list[MotorGains], voltage: float = SUPPLY_VOLTAGE) -> None:
        """New registers and torque limits (one per actuator), the loops' state (goal, integral) kept."""
        if len(servos) != len(self.dofs) or len(gains) != len(self.dofs):
            raise InvalidInput(f"{len(self.dofs)} joints, {len(servos)} servos and {len(gains)} gains differ")
        k = np.array([register_gains(s, g.p, g.i, g.d, voltage) for s, g in zip(servos, gains, strict=True)])
        self.kp[:], self.ki[:], self.kd[:] = k[:, 0], k[:, 1], k[:, 2]
        self.tmax[:] = [s.stall_torque * g.torque_limit for s, g in zip(servos, gains, strict=True)]
        self._has_i = bool(np.any(self.ki > 0))
        self._has_d = bool(np.any(self.kd > 0))
        self._set_inv_kp()
        self.m.actuator_forcerange[:, 0] = -self.tmax
        self.m.actuator_forcerange[:, 1] = self.tmax

    def _set_inv_kp(self) -> None:
        """1 / kp where kp > 0 (else 0) and the mask of joints at P 0, for the I torque's share of the error."""
        on = self.kp > 0
        self._inv_kp = np.where(on, 1.0 / np.where(on, self.kp, 1.0), 0.0)
        self._p_less = (~on).astype(float)

    def reset(self, goal) -> None:
        """A new run: goals ``goal`` (n,) [rad], the integrator emptied, the joints' friction losses back at
        their rest values and ``d`` forwarded with them. (m6 writes its friction budget into the shared model
        every step: without this, a run's first steps saw the last run's friction and the outcome of a replay
        depended on what was simulated before it on the same model.)"""
        self.goal[:] = goal
        self.integral[:] = 0.0
        self.m.dof_frictionloss[self.dofs] = self._static_friction
        mujoco.mj_forward(self.m, self.d)

    def set_goal(self, goal) -> None:
        self.goal[:] = goal

    def encoder(self, q: np.ndarray) -> np.ndarray:
        """The encoder reading of joint angles ``q`` [rad] (steps of the resolution)."""
        if not self._quantise:
            return np.array(q, dtype=float)
        return np.round(q / self.res) * self.res

    def apply(self) -> None:
        """Write the motor torques for the next physics step into ``d.ctrl`` (and m6's friction losses)."""
        d, e, u, tmp = self.d, self._e, self._u, self._tmp
        q = d.qpos[self._q] if self._qpos is None else self._qpos
        if self._quantise:
            np.multiply(q, self._inv_res, out=tmp)
            np.rint(tmp, out=tmp)
            np.multiply(tmp, self.res, out=tmp)
            np.subtract(self.goal, tmp, out=e)
        else:
            np.subtract(self.goal, q, out=e)
        if self._has_i:
            # the motor's torque kp e + ki z goes through the gear play: the dead band acts on it (as the error
            # it equals, e + ki z / kp), not on the P term alone
            self.integral += e * self.dt
            i_torque = np.clip(self.ki * self.integral, -self.tmax, self.tmax)
            e = e + i_torque * self._inv_kp
        # dead band of the gear play: e - clip(e, -b/2, b/2)
        np.minimum(e, self.half_play, out=tmp)
        np.maximum(tmp, -self.half_play, out=tmp)
        np.subtract(e, tmp, out=u)
        np.multiply(u, self.kp, out=u)
        if self._has_i:
            u += self._p_less * i_torque  # a joint at P 0: its I torque alone
        if self._has_d:
            u -= self.kd * d.qvel[self._v]
        self._ctrl[:] = u
        if self.load_dependent:
            self._update_friction()

    def saturated(self, out: np.ndarray) -> np.ndarray:
        """Boolean (n,): the commanded torque is at or beyond the torque limit."""
        return np.greater_equal(np.abs(self._u), self.tmax, out=out)

    def _update_friction(self) -> None:
        """BAM's friction budget (m6: Stribeck, load-dependent, directional, quadratic) from the last step's
        motor torque, the external torque on each joint (bias and constraint forces, the joint's own friction
        loss taken out) and the joint speed. Scalar Python: for ~10 joints it is faster than numpy calls.

        The motor torque is the winding torque ``kt I``: the actuator's duty torque minus the back-EMF, which
        here is the joint's damping, not part of the actuator force (BAM's actuator applies ``kt I`` itself and
        feeds that to its friction budget; with the duty torque, a joint moving with its motor saw the back-EMF
        as gearbox load: a swinging m6 knee at 2 rad/s carried ~0.4 of stall of friction)."""
        d, v = self.d, self._v
        qd = d.qvel[v]
        motor = (d.qfrc_actuator[v] - self._back_emf * qd).tolist()
        external = (d.qfrc_constraint[v] - d.qfrc_bias[v]).tolist()
        if d.nefc:
            if not self._efc_checked:
                self._check_efc_layout()
            if self._efc_rows is None:
                fric = np.zeros(self.m.nv)
                sel = d.efc_type[: d.nefc] == _FRICTION_DOF
                fric[d.efc_id[: d.nefc][sel]] = d.efc_force[: d.nefc][sel]
                own = fric[self.dofs].tolist()
            else:
                own = d.efc_force[self._efc_rows].tolist()
            external = [a - b for a, b in zip(external, own, strict=True)]
        dq = qd.tolist()
        loss = self._loss
        exp = math.exp
        for i, (base, fs, le, lm, les, lms, qm, qe, inv_dth, alpha) in enumerate(self._fp):
            ext, mot = external[i], motor[i]
            s = exp(-((abs(dq[i]) * inv_dth) ** alpha))
            value = base + abs(ext * le - mot * lm) + s * (fs + abs(ext * les - mot * lms))
            if ext * mot < 0:
                ae, am = abs(ext), abs(mot)
                if ae < am:
                    value += s * qe * ae * ae
                elif ae > am:
                    value += s * qm * am * am
            loss[i] = value if value > MIN_FRICTION_LOSS else MIN_FRICTION_LOSS
        self.m.dof_frictionloss[v] = loss

    def _check_efc_layout(self) -> None:
        """The joints' friction-loss rows are the first of MuJoCo's constraint rows (its order: equality,
        friction, limits, contacts) when every joint has a friction loss > 0; else use the general lookup."""
        d, n = self.d, len(self.dofs)
        ok = (
            d.nefc >= n
            and bool(np.all(d.efc_type[:n] == _FRICTION_DOF))
            and bool(np.array_equal(d.efc_id[:n], self.dofs))
        )
        self._efc_rows = slice(0, n) if ok else None
        self._efc_checked = ok


def _contiguous(idx: np.ndarray):
    """A slice for consecutive indices (a view, no copy), else the index array."""
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx
