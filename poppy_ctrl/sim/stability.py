"""The linearised stability of a stance: does the robot, holding one pose on its servos, drift away from it?

About the walk's first pose (both soles on the floor), held by the servos of a :class:`SimModel` (their
firmware P, I and D registers and servo model), with gravity pre-compensated (each goal = the pose plus the
torque the pose needs divided by kp, so the pose is an equilibrium) and the Coulomb friction, the backlash,
the encoder steps and the torque limit left out (they are not smooth): MuJoCo's finite-difference transition
matrix (``mjd_transitionFD``) of one physics step, its eigenvalues ``lambda``, and the growth rate
``max log|lambda| / dt`` [1/s]. > 0: a mode grows (the stance falls without feedback); <= 0: stable.
With an I register the firmware's integral of the position error is part of the state (one per joint, the
firmware's update order: the integral first, then the torque ``ki * integral``). The goals are held: the
closed loop's 20 ms feedback (the stabiliser) is not in this linearisation.
The dominant mode's joint shape (largest component 1) says which joints move together.

The stance is the pose after ``SETTLE`` s on the soles (the contacts carry the weight then).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from poppy_ctrl.sim.model import ROOT_JOINT, SimModel
from poppy_ctrl.sim.walk_csv import PlannedWalk

SETTLE = 0.1  # [s] on the soles before the linearisation
FD_EPS = 1e-6  # finite-difference step of mjd_transitionFD
GROWTH_TOL = 0.02  # [1/s] |growth| below this is the free drift of the floating base (a zero eigenvalue)


@dataclass(frozen=True)
class StanceStability:
    """growth_rate [1/s] of the least stable mode; mode: joint -> its share (largest |component| = 1);
    pelvis_pitch / pelvis_roll: the mode's pelvis rotation relative to its largest joint component."""

    growth_rate: float
    stable: bool
    mode: dict[str, float]
    pelvis_pitch: float
    pelvis_roll: float


def with_integral(A: np.ndarray, B: np.ndarray, dofs, kp, ki, dt: float) -> np.ndarray:
    """The one-step transition ``A`` (nx, nx) of the P-D servos extended by the firmware's integral states z
    (one per actuator, ``ki`` [N m/(rad s)] > 0 anywhere; else ``A`` unchanged): ``z' = z - dt q_j``, then the
    torque ``ki z'`` enters as the ctrl offset ``ki z' / kp`` through ``B`` (nx, nu) = d x' / d ctrl (a goal
    fixed, so the error's change is minus the joint's, ``q_j`` the joints' position tangents ``dofs``)."""
    if not np.any(ki > 0):
        return A
    nx, nu = B.shape
    C = np.zeros((nu, nx))
    C[np.arange(nu), np.asarray(dofs)] = 1.0
    BK = B * (ki / kp)[None, :]
    return np.block([[A - dt * BK @ C, BK], [-dt * C, np.eye(nu)]])


def stance_growth_rate(sm: SimModel, walk: PlannedWalk, settle: float = SETTLE) -> StanceStability:
    """The linearised growth rate of ``walk``'s first pose on ``sm``'s servos (see the module docstring)."""
    spec_model = sm.spec.compile()  # a fresh copy: the linearisation changes actuators and friction
    m = spec_model
    d = mujoco.MjData(m)
    root_q = sm.qpos_index(ROOT_JOINT)
    qadr = np.array([sm.qpos_index(j) for j in sm.joint_names])
    dofs = np.array([sm.dof_index(j) for j in sm.joint_names])
    cols = [walk.joint_names.index(j) for j in sm.joint_names]
    pose = walk.q[0, cols]
    bx = walk.base[0]
    d.qpos[root_q : root_q + 7] = [*bx[:3], bx[6], bx[3], bx[4], bx[5]]
    d.qpos[qadr] = pose
    fw = sm.firmware(d)
    fw.reset(pose)
    fw.m = m  # the firmware writes this copy's friction and force ranges
    mujoco.mj_forward(m, d)
    for _ in range(round(settle / m.opt.timestep)):
        fw.apply()
        mujoco.mj_step(m, d)
    # Smooth servo: force = kp (ctrl - q) - kd q_dot, unlimited; no Coulomb friction, no noslip.
    kp = np.array([sm.kp(j) for j in sm.joint_names])
    kd = np.array([sm.kd(j) for j in sm.joint_names])
    ki = np.array([sm.ki(j) for j in sm.joint_names])
    m.actuator_gaintype[:] = mujoco.mjtGain.mjGAIN_FIXED
    m.actuator_biastype[:] = mujoco.mjtBias.mjBIAS_AFFINE
    m.actuator_gainprm[:, 0] = kp
    m.actuator_biasprm[:, :3] = np.stack([np.zeros_like(kp), -kp, -kd], axis=1)
    m.actuator_forcelimited[:] = 0
    m.dof_frictionloss[:] = 0.0
    m.opt.noslip_iterations = 0
    d.qvel[:] = 0.0
    d.qacc[:] = 0.0
    mujoco.mj_inverse(m, d)
    tau = d.qfrc_inverse[dofs].copy()  # joint torques that hold the pose (qacc = 0) with these contacts
    d.ctrl[:] = d.qpos[qadr] + tau / kp
    mujoco.mj_forward(m, d)
    nv = m.nv
    nx = 2 * nv + m.na
    A = np.zeros((nx, nx))
    B = np.zeros((nx, m.nu))
    mujoco.mjd_transitionFD(m, d, FD_EPS, True, A, B, None, None)
    A = with_integral(A, B, dofs, kp, ki, m.opt.timestep)
    lam, vec = np.linalg.eig(A)
    rates = np.log(np.maximum(np.abs(lam), 1e-300)) / m.opt.timestep
    i = int(np.argmax(rates))
    growth = float(rates[i])
    v = np.real(vec[:nv, i] * np.exp(-1j * np.angle(vec[dofs[np.argmax(np.abs(vec[dofs, i]))], i])))
    joint = v[dofs]
    scale = float(np.max(np.abs(joint))) or 1.0
    root_v = sm.dof_index(ROOT_JOINT)
    return StanceStability(
        growth_rate=growth,
        stable=growth <= GROWTH_TOL,
        mode={j: float(joint[k] / scale) for k, j in enumerate(sm.joint_names)},
        pelvis_pitch=float(v[root_v + 4] / scale),
        pelvis_roll=float(v[root_v + 3] / scale),
    )
