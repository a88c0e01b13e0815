"""Symbolic forward kinematics of a :class:`~poppy_ctrl.kinematics.robot.Chain` for CasADi.

The pip wheel of Pinocchio has no ``pinocchio.casadi``, so the chain's kinematics is rebuilt here from
the Pinocchio model itself: each chain joint's placement in its parent (``model.jointPlacements``), its
type and axis (``RX/RY/RZ``, ``RevoluteUnaligned``, ``PX/PY/PZ``, ``PrismaticUnaligned``), and the
placements of the base and tip frames on their parent joints (``model.frames``). Nothing is specific
to Poppy's legs; tests check the result against Pinocchio to 1e-9 on random configurations.

The placement of the tip in the base frame is

    bMt = (jbMb)^-1 * prod_k (parentMj_k * motion_k(q_k)) * jtMt

where ``jb``/``jt`` are the base's and the tip's parent joints. Joints above the base cancel out,
so the result depends on the chain joints only (as :meth:`Chain.placement` does).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from poppy_ctrl.exceptions import ModelLoadError
from poppy_ctrl.kinematics.robot import Chain

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def joint_kind(chain: Chain, joint_id: int) -> tuple[str, np.ndarray]:
    """(``"revolute"`` or ``"prismatic"``, unit axis in the joint frame, shape (3,)) of one chain joint."""
    jm = chain.model.joints[joint_id]
    short = jm.shortname()
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return "revolute", np.array(_AXES[short[-1]])
    if short in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return "prismatic", np.array(_AXES[short[-1]])
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jm.extract().axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        return ("revolute" if short.startswith("JointModelRevolute") else "prismatic"), axis
    raise ModelLoadError(
        f'joint "{chain.model.names[joint_id]}" has type {short}; the symbolic FK supports '
        "RX/RY/RZ, RevoluteUnaligned, PX/PY/PZ and PrismaticUnaligned joints"
    )


def _rotation(axis: np.ndarray, angle):
    """Rodrigues' formula: rotation by ``angle`` about the unit ``axis``; entries exactly 0/1 stay exact."""
    K = ca.DM([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1.0 - ca.cos(angle)) * (K @ K)


def _se3(M) -> tuple[ca.DM, ca.DM]:
    return ca.DM(np.asarray(M.rotation)), ca.DM(np.asarray(M.translation))


def symbolic_placement(chain: Chain, q) -> tuple:
    """Tip position (3, 1) and rotation (3, 3) in the base frame, as CasADi expressions of ``q`` (n, 1)."""
    model = chain.model
    if q.shape != (chain.n, 1):
        raise ModelLoadError(f"symbolic configuration has shape {q.shape}; expected ({chain.n}, 1)")
    base_frame = model.frames[chain.base_id]
    tip_frame = model.frames[chain.tip_id]
    # Start in the base frame: (jbMb)^-1.
    R_bj, p_bj = _se3(base_frame.placement.inverse())
    R, p = R_bj, p_bj
    for k, j in enumerate(chain.joint_ids):
        R_pj, p_pj = _se3(model.jointPlacements[j])
        p = p + R @ p_pj
        R = R @ R_pj
        kind, axis = joint_kind(chain, j)
        if kind == "revolute":
            R = R @ _rotation(axis, q[k])
        else:
            p = p + R @ (ca.DM(axis) * q[k])
    R_jt, p_jt = _se3(tip_frame.placement)
    p = p + R @ p_jt
    R = R @ R_jt
    return p, R


def fk_function(chain: Chain, name: str = "fk") -> ca.Function:
    """A CasADi function ``q (n,) -> (p (3,), R (3, 3))``: the tip's placement in the base frame [m]."""
    q = ca.SX.sym("q", chain.n)
    p, R = symbolic_placement(chain, q)
    return ca.Function(name, [q], [ca.simplify(p), ca.simplify(R)], ["q"], ["p", "R"])
