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

:func:`held_stance_growth` measures what the linearisation leaves out, the closed loop's own 20 ms feedback:
the first stance held in simulation with the loop running, the growth of the pelvis pitch error fitted.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np

from poppy_ctrl import arguments as arg
from poppy_ctrl.exceptions import InvalidInput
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


def integral_input(B: np.ndarray, kp, ki, dt: float) -> np.ndarray:
    """d (x', z') / d goal of :func:`with_integral`'s extended step for a goal change (the firmware's error and
    so its integral see it too): ``[B + dt B K; dt I]`` with ``K = diag(ki / kp)``; ``B`` unchanged without an I
    register."""
    if not np.any(ki > 0):
        return B
    nu = B.shape[1]
    BK = B * (ki / kp)[None, :]
    return np.vstack([B + dt * BK, dt * np.eye(nu)])


def cancelled_tick_map(A: np.ndarray, Bg: np.ndarray, dofs, canceller, substeps: int) -> np.ndarray:
    """The one-tick transition of the stance with the controller cancelling the I register: the physics step
    ``A`` (nX, nX) with the integral states and its goal input ``Bg`` (nX, nu) (:func:`with_integral`,
    :func:`integral_input`) run ``substeps`` times on a held goal; the goal set each tick by ``canceller`` (an
    :class:`~poppy_ctrl.walking.servo_integral.IntegralCanceller`, its code probed: it is linear away from its
    clips) from the encoder reading ``delay`` ticks old. State: [X, the joints' positions at the ``delay`` last
    ticks (newest first), the canceller's state]. The goals about the stance are deviations (0 at rest)."""
    nX, nu = Bg.shape
    d = canceller.delay
    ns = (d + 3) * nu
    Phi = np.linalg.matrix_power(A, substeps)
    Gam = np.zeros_like(Bg)
    P = np.eye(nX)
    for _ in range(substeps):
        Gam += P @ Bg
        P = A @ P
    Gs, Ss = np.zeros((nu, ns)), np.zeros((ns, ns))
    Gy, Sy = np.zeros((nu, nu)), np.zeros((ns, nu))
    zero = np.zeros(nu)
    for i in range(ns + nu):
        s0, y = np.zeros(ns), np.zeros(nu)
        if i < ns:
            s0[i] = 1.0
        else:
            y[i - ns] = 1.0
        canceller.set_state(s0)
        g = canceller.goal(zero, y)
        if i < ns:
            Gs[:, i], Ss[:, i] = g, canceller.state()
        else:
            Gy[:, i - ns], Sy[:, i - ns] = g, canceller.state()
    C = np.zeros((nu, nX))
    C[np.arange(nu), np.asarray(dofs)] = 1.0
    n = nX + d * nu + ns
    M = np.zeros((n, n))
    cs = slice(nX + d * nu, n)
    Y = np.zeros((nu, n))  # the reading: the oldest buffered position (d > 0) or the joints now
    if d:
        Y[:, nX + (d - 1) * nu : nX + d * nu] = np.eye(nu)
    else:
        Y[:, :nX] = C
    G = np.zeros((nu, n))  # the goal sent this tick
    G[:, cs] = Gs
    G += Gy @ Y
    M[:nX, :nX] = Phi
    M[:nX] += Gam @ G
    if d:
        M[nX : nX + nu, :nX] = C
        for j in range(1, d):
            M[nX + j * nu : nX + (j + 1) * nu, nX + (j - 1) * nu : nX + j * nu] = np.eye(nu)
    M[cs, cs] = Ss
    M[cs] += Sy @ Y
    return M


def stance_growth_rate(
    sm: SimModel, walk: PlannedWalk, settle: float = SETTLE, cancel_integral: bool = False
) -> StanceStability:
    """The linearised growth rate of ``walk``'s first pose on ``sm``'s servos (see the module docstring).
    ``cancel_integral``: with an I register, the controller's cancellation of it
    (:mod:`poppy_ctrl.walking.servo_integral`, as the closed loop runs it: 20 ms ticks, the encoders one tick
    late) is in the linearisation (:func:`cancelled_tick_map`); the other goals are still held."""
    if not isinstance(cancel_integral, bool):
        raise InvalidInput(f"cancel_integral {cancel_integral!r} must be True or False")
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
    dt = m.opt.timestep
    Ai = with_integral(A, B, dofs, kp, ki, dt)
    period = dt
    if cancel_integral and np.any(ki > 0):
        from poppy_ctrl.sim.replay import ENCODER_DELAY, GOAL_PERIOD
        from poppy_ctrl.walking.servo_integral import IntegralCanceller

        substeps = round(GOAL_PERIOD / dt)
        inf = np.full(len(kp), np.inf)
        canceller = IntegralCanceller(ki / kp, GOAL_PERIOD, -inf, inf, delay=ENCODER_DELAY)
        Ai = cancelled_tick_map(Ai, integral_input(B, kp, ki, dt), dofs, canceller, substeps)
        period = substeps * dt
    lam, vec = np.linalg.eig(Ai)
    rates = np.log(np.maximum(np.abs(lam), 1e-300)) / period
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


# ---------------------------------------------------------------- the held stance, closed loop in
HOLD_WINDOW = 2.0  # [s] the pelvis pitch error's RMS is taken over windows this long
HOLD_FIT_MAX = math.radians(10.0)  # [rad] a window with a larger RMS is no longer small-signal: left out
HOLD_FIT_MIN = 1e-5  # [rad] nor below this (numerical floor)
HOLD_MIN_WINDOWS = 3  # fewer fitted windows: no growth rate


@dataclass(frozen=True)
class HeldStance:
    """A stance held in simulation with the closed loop running: ``growth_rate`` [1/s] fitted to the log of
    the pelvis pitch error's RMS per ``HOLD_WINDOW`` (None if fewer than ``HOLD_MIN_WINDOWS`` windows are small
    and before the fall), ``fall_time`` [s] or None, ``pitch_rms`` (K,) [rad] per window."""

    growth_rate: float | None
    fall_time: float | None
    pitch_rms: np.ndarray


def pitch_error_growth(
    t: np.ndarray, error: np.ndarray, fall_time: float | None = None, window: float = HOLD_WINDOW
) -> tuple[float | None, np.ndarray]:
    """(growth rate [1/s] or None, RMS per window (K,) [rad]) of a pitch error ``error`` (M,) [rad] sampled at
    ``t`` (M,) [s]: a least-squares line through log(RMS) of the windows after the first (its transient), each
    window's RMS within [HOLD_FIT_MIN, HOLD_FIT_MAX] and the window over before ``fall_time``."""
    t, error = np.asarray(t, dtype=float), np.asarray(error, dtype=float)
    if t.ndim != 1 or t.shape != error.shape or len(t) < 2:
        raise InvalidInput(f"t and error must be 1-D of the same length >= 2, got {t.shape} and {error.shape}")
    if not (math.isfinite(window) and window > 0):
        raise InvalidInput(f"window {window} s must be > 0")
    edges = np.arange(t[0], t[-1] + 1e-9, window)
    starts, rms = [], []
    for a in edges:
        sel = (t >= a) & (t < a + window)
        if a + window <= t[-1] + 1e-9 and sel.any():
            starts.append(a)
            rms.append(float(np.sqrt(np.mean(error[sel] ** 2))))
    starts, rms = np.array(starts), np.array(rms)
    use = (starts >= t[0] + window) & (rms <= HOLD_FIT_MAX) & (rms >= HOLD_FIT_MIN)
    if fall_time is not None:
        use &= starts + window <= fall_time
    if use.sum() < HOLD_MIN_WINDOWS:
        return None, rms
    return float(np.polyfit(starts[use], np.log(rms[use]), 1)[0]), rms


def smooth_servos(sm: SimModel) -> SimModel:
    """``sm`` with its servos made smooth, as the linearisation has them (no gearbox friction, no backlash, no
    encoder steps; kp, damping and the torque limit kept). Changes ``sm`` in place and returns it."""
    zero = {f: 0.0 for f in ("base", "stribeck", "load_motor", "load_external", "load_motor_stribeck",
                             "load_external_stribeck", "quad_motor", "quad_external")}  # fmt: skip
    sm.servos = {j: replace(s, friction=replace(s.friction, **zero)) for j, s in sm.servos.items()}
    sm.backlash = False
    sm.quantise = False
    return sm


def held_stance_growth(
    sm: SimModel,
    walk: PlannedWalk,
    hold: float,
    closed_loop,
    model: str,
    state: str = "estimated",
    imu=None,
) -> HeldStance:
    """The first ``hold`` s of ``walk`` (its first double support must last that long: make the walk with a
    long ``timing.start``) replayed on ``sm`` with the closed loop ``closed_loop`` (StabilizerGains, or None
    for goals held), and the growth of the pelvis pitch error against the plan (:func:`pitch_error_growth`).
    The closed loop's own feedback is in it, which :func:`stance_growth_rate` leaves out; with
    :func:`smooth_servos` the servos are the linearisation's."""
    from poppy_ctrl.sim.replay import replay

    arg.positive("hold", hold, "s")
    t = walk.t - walk.t[0]
    first_single = next((t[k] for k, p in enumerate(walk.phase) if p != "double"), t[-1])
    if first_single < hold:
        raise InvalidInput(
            f"the walk's first double support lasts {first_single:.2f} s, shorter than hold {hold:g} s: "
            f"make it with timing.start >= {hold:g} s"
        )
    held = walk.head(int(np.searchsorted(t, hold, side="right")))
    r = replay(sm, held, hold=0.0, closed_loop=closed_loop, model=model, state=state, imu=imu)
    err = _pitch(r.base) - _pitch(r.plan_base)
    rate, rms = pitch_error_growth(r.t, err, r.fall_time)
    return HeldStance(growth_rate=rate, fall_time=r.fall_time, pitch_rms=rms)


def _pitch(base: np.ndarray) -> np.ndarray:
    """Pelvis pitch [rad] of poses (M, 7) [x, y, z, qx, qy, qz, qw]."""
    x, y, z, w = base[:, 3], base[:, 4], base[:, 5], base[:, 6]
    return np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
