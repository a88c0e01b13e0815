"""Forward kinematics of many configurations of one :class:`~poppy_ctrl.kinematics.robot.Chain` at once.

The chain's fixed joint placements and constant joint axes are read from its Pinocchio model once, then
every configuration is pushed through them with batched numpy products, which is several times faster
than a Python loop over ``Chain.fk`` (~5 us each). Joints outside the chain stay at the chain's ``q_ref``, as in
``Chain.fk``. A chain with a joint that is neither a pure rotation nor a pure translation about its origin
(e.g. a helical joint) falls back to that loop, so every chain is supported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import Chain

CHUNK = 65_536  # configurations per batched pass: bounds the temporary (chunk, 3, 3) arrays


@dataclass(frozen=True)
class _JointStep:
    rotation: np.ndarray  # (3, 3) parent joint frame -> this joint's frame at q = 0
    translation: np.ndarray  # (3,)
    axis: np.ndarray  # (3,) unit axis in this joint's frame
    revolute: bool


def _motion_subspace(jm, value: float) -> np.ndarray:
    jd = jm.createData()
    jm.calc(jd, np.array([value]))
    return np.asarray(jd.S, dtype=float).reshape(6)  # (linear, angular)


def _joint_steps(chain: Chain) -> list[_JointStep] | None:
    """Per chain joint, its placement and axis; ``None`` if a joint is not a pure rotation/translation."""
    steps = []
    for j in chain.joint_ids:
        jm = chain.model.joints[j]
        s0, s1 = _motion_subspace(jm, 0.0), _motion_subspace(jm, 1.0)
        if not np.allclose(s0, s1, atol=1e-12):
            return None
        lin, ang = s0[:3], s0[3:]
        if np.linalg.norm(ang) > 1e-12 and np.linalg.norm(lin) < 1e-12:
            axis, revolute = ang / np.linalg.norm(ang), True
        elif np.linalg.norm(lin) > 1e-12 and np.linalg.norm(ang) < 1e-12:
            axis, revolute = lin / np.linalg.norm(lin), False
        else:
            return None
        M = chain.model.jointPlacements[j]
        steps.append(_JointStep(M.rotation.copy(), M.translation.copy(), axis, revolute))
    return steps


def _placed_rotations(placement: np.ndarray, axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """``placement @ Rot(axis, angle)`` for each of ``angles`` (m,), shape (m, 3, 3).

    Rodrigues, Rot = I + sin K + (1 - cos) K^2, so the product is a sum of three constant matrices
    weighted per angle: elementwise work instead of a second stacked matrix product.
    """
    K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return placement + s * (placement @ K) + (1.0 - c) * (placement @ K @ K)


def _prefix(chain: Chain) -> pin.SE3:
    """Base frame -> the chain's first joint's parent joint, with the non-chain joints at ``q_ref``."""
    data = chain.model.createData()
    pin.forwardKinematics(chain.model, data, chain.q_ref)
    oMb = pin.updateFramePlacement(chain.model, data, chain.base_id)
    parent = chain.model.parents[chain.joint_ids[0]]
    return oMb.actInv(data.oMi[parent])


def batch_fk(chain: Chain, qs) -> np.ndarray:
    """Tip positions [m] in the chain's base frame for configurations ``qs`` of shape (m, n) -> (m, 3).

    ``qs`` are radians (metres for prismatic joints) in chain order; they are not limit-checked here.
    """
    Q = np.asarray(qs, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != chain.n:
        raise InvalidInput(f"configurations have shape {Q.shape}, expected (m, {chain.n}) for {chain.joint_names}")
    if not np.all(np.isfinite(Q)):
        raise InvalidInput("configurations contain NaN or inf")
    steps = _joint_steps(chain)
    if steps is None:
        return np.array([chain.fk(q) for q in Q]).reshape(len(Q), 3)
    pre = _prefix(chain)
    tip = chain.model.frames[chain.tip_id].placement
    out = np.empty((len(Q), 3))
    for start in range(0, len(Q), CHUNK):
        block = Q[start : start + CHUNK]
        m = len(block)
        R = np.broadcast_to(pre.rotation, (m, 3, 3)).copy()
        p = np.broadcast_to(pre.translation, (m, 3)).copy()
        for k, st in enumerate(steps):
            p = p + R @ st.translation
            if st.revolute:
                R = R @ _placed_rotations(st.rotation, st.axis, block[:, k])
            else:
                R = R @ st.rotation
                p = p + (R @ st.axis) * block[:, k, None]
        out[start : start + m] = p + R @ tip.translation
    return out
