"""The kinematic state that tasks read: one configuration, its frame placements and Jacobians.

Two kinds, one interface (like pink's ``Configuration``):

- :class:`ChainState`: the joints of a :class:`~poppy_ctrl.kinematics.robot.Chain`; quantities are in the
  chain's base frame; the tangent space is the chain's joints (``nv = chain.n``), in chain order.
- :class:`FloatingState`: a floating-base :class:`~poppy_ctrl.kinematics.robot.RobotModel`; quantities
  are in the world frame; the tangent space is Pinocchio's (``nv = 6 + joints``: the root's linear and
  angular velocity in the root frame, then the joints).

:meth:`KinematicState.update` runs forward kinematics and the joint Jacobians once; every task query
afterwards reads from that computation. This module is the tasks' only adapter to Pinocchio.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.robot import Chain, RobotModel


def log3(R: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of the rotation matrix ``R`` (3, 3), shape (3,)."""
    return pin.log3(R)


def jlog3(R: np.ndarray) -> np.ndarray:
    """Jacobian (3, 3) of ``log3(R exp(w))`` with respect to ``w`` at ``w = 0``."""
    return pin.Jlog3(R)


class KinematicState(ABC):
    """A robot configuration and the kinematic quantities tasks need, computed once per :meth:`update`.

    Attributes:
        robot: the robot model.
        q: the configuration of the last update (read-only view; do not modify).
        nv: tangent-space dimension (the QP variable size).
        joint_names: names of the actuated joints, in ``joint_q`` order.
        joint_v_idx: tangent indices of those joints, shape (n_joints,).
        joints_are_tangent: whether the tangent space is exactly the joints in order (``dq = dq_joints``),
            which lets limits skip index gathers in hot loops.
    """

    joints_are_tangent: bool = False

    robot: RobotModel
    nv: int
    joint_names: list[str]
    joint_v_idx: np.ndarray

    def __init__(self, robot: RobotModel):
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self._com_valid = False

    # ----------------------------------------------------------------- configuration
    @abstractmethod
    def _model_q(self, q: np.ndarray) -> np.ndarray:
        """The full Pinocchio configuration for ``q``."""

    @abstractmethod
    def joint_q(self) -> np.ndarray:
        """Actuated joint positions of the current configuration, shape (n_joints,) [rad or m]."""

    @abstractmethod
    def integrate(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """The configuration reached from ``q`` by the tangent displacement ``dq`` (nv,)."""

    @property
    @abstractmethod
    def joint_lower(self) -> np.ndarray: ...

    @property
    @abstractmethod
    def joint_upper(self) -> np.ndarray: ...

    @property
    @abstractmethod
    def joint_velocity_limit(self) -> np.ndarray:
        """[rad/s or m/s] per actuated joint; ``inf`` where the description gives none."""

    def update(self, q: np.ndarray) -> None:
        """Compute forward kinematics and joint Jacobians at ``q`` (shape as :attr:`q`)."""
        self.q = q
        pin.computeJointJacobians(self.model, self.data, self._model_q(q))
        self._com_valid = False

    def frame_id(self, name: str) -> int:
        return self.robot.frame_id(name)

    # ----------------------------------------------------------------- frame queries
    @abstractmethod
    def placement(self, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(rotation (3, 3), translation (3,) [m]) of the frame in the reference frame."""

    def position(self, frame_id: int) -> np.ndarray:
        """Origin of the frame [m] in the reference frame, shape (3,)."""
        return self.placement(frame_id)[1]

    @abstractmethod
    def jacobian(self, frame_id: int) -> np.ndarray:
        """Frame Jacobian, shape (6, nv): (linear velocity of its origin, angular velocity),
        both in reference-frame axes."""

    def position_and_jacobian(self, frame_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`position` (3,), the linear rows of :meth:`jacobian` (3, nv)): the same numbers, one query."""
        return self.position(frame_id), self.jacobian(frame_id)[:3]

    def jacobian_local(self, frame_id: int) -> np.ndarray:
        """Frame Jacobian (6, nv) in the frame's own axes."""
        R, _ = self.placement(frame_id)
        J = self.jacobian(frame_id)
        return np.vstack((R.T @ J[:3], R.T @ J[3:]))

    @abstractmethod
    def com(self) -> np.ndarray:
        """Centre of mass [m] in the reference frame, shape (3,)."""

    @abstractmethod
    def com_jacobian(self) -> np.ndarray:
        """d(com)/d(dq), shape (3, nv)."""


class ChainState(KinematicState):
    """The joints of ``chain``; reference frame = the chain's base frame; ``q`` shape (chain.n,)."""

    def __init__(self, chain: Chain):
        super().__init__(chain.robot)
        self.chain = chain
        self.nv = chain.n
        self.joint_names = list(chain.joint_names)
        self.joint_v_idx = np.arange(chain.n)
        self.joints_are_tangent = True
        v = chain.v_idx
        contiguous = bool(np.all(np.diff(v) == 1))
        self._v_idx = slice(int(v[0]), int(v[-1]) + 1) if contiguous else v  # a slice avoids a gather
        qi = chain.q_idx
        contiguous_q = len(qi) > 0 and bool(np.all(np.diff(qi) == 1))
        self._q_idx = slice(int(qi[0]), int(qi[-1]) + 1) if contiguous_q else qi  # a slice avoids a scatter
        self._full = chain.q_ref.copy()
        self._vmax = np.where(chain.velocity_limit > 0, chain.velocity_limit, np.inf)
        # Joints above the base frame are not in the chain: the base is fixed, its placement computed once.
        pin.framesForwardKinematics(self.model, self.data, self._full)
        oMb = self.data.oMf[chain.base_id]
        self._base_identity = bool(np.allclose(oMb.rotation, np.eye(3), atol=0, rtol=0) and not np.any(oMb.translation))
        self._Rb_T = oMb.rotation.T.copy()
        self._pb = oMb.translation.copy()
        self.update(chain.neutral())

    def _model_q(self, q):
        self._full[self._q_idx] = q
        return self._full

    def update(self, q: np.ndarray) -> None:
        """:meth:`KinematicState.update` written out for the chain (an IK iteration calls it every time)."""
        self.q = q
        self._full[self._q_idx] = q
        pin.computeJointJacobians(self.model, self.data, self._full)
        self._com_valid = False

    def joint_q(self) -> np.ndarray:
        return self.q

    def integrate(self, q, dq):
        return q + dq

    @property
    def joint_lower(self):
        return self.chain.lower

    @property
    def joint_upper(self):
        return self.chain.upper

    @property
    def joint_velocity_limit(self):
        return self._vmax

    def placement(self, frame_id):
        oMf = pin.updateFramePlacement(self.model, self.data, frame_id)
        if self._base_identity:
            return oMf.rotation, oMf.translation
        return self._Rb_T @ oMf.rotation, self._Rb_T @ (oMf.translation - self._pb)

    def position(self, frame_id):
        t = pin.updateFramePlacement(self.model, self.data, frame_id).translation
        return t if self._base_identity else self._Rb_T @ (t - self._pb)

    def jacobian(self, frame_id):
        pin.updateFramePlacement(self.model, self.data, frame_id)  # getFrameJacobian reads it
        J = pin.getFrameJacobian(self.model, self.data, frame_id, pin.LOCAL_WORLD_ALIGNED)[:, self._v_idx]
        if self._base_identity:
            return J
        return np.vstack((self._Rb_T @ J[:3], self._Rb_T @ J[3:]))

    def position_and_jacobian(self, frame_id):
        # One frame update for both (the position task's every iteration): the numbers of position/jacobian.
        t = pin.updateFramePlacement(self.model, self.data, frame_id).translation
        J = pin.getFrameJacobian(self.model, self.data, frame_id, pin.LOCAL_WORLD_ALIGNED)[:3, self._v_idx]
        if self._base_identity:
            return t, J
        return self._Rb_T @ (t - self._pb), self._Rb_T @ J

    def _compute_com(self):
        if not self._com_valid:
            self._Jcom = pin.jacobianCenterOfMass(self.model, self.data, self._full, False)
            self._com_valid = True

    def com(self):
        self._compute_com()
        c = self.data.com[0]
        return c if self._base_identity else self._Rb_T @ (c - self._pb)

    def com_jacobian(self):
        self._compute_com()
        J = self._Jcom[:, self._v_idx]
        return J if self._base_identity else self._Rb_T @ J


class FloatingState(KinematicState):
    """A floating-base model; reference frame = the world; ``q`` shape (model.nq,), ``dq`` shape (model.nv,)."""

    def __init__(self, robot: RobotModel):
        if not robot.floating:
            raise InvalidInput(
                f'FloatingState needs a floating-base model; "{robot.source}" was built with floating=False'
            )
        super().__init__(robot)
        self.nv = self.model.nv
        root = self.model.joints[1]
        joint_ids = range(2, self.model.njoints)
        self.joint_names = [self.model.names[j] for j in joint_ids]
        self.joint_v_idx = np.array([self.model.joints[j].idx_v for j in joint_ids])
        self.joint_q_idx = np.array([self.model.joints[j].idx_q for j in joint_ids])
        self.root_nq, self.root_nv = root.nq, root.nv
        self._lower = self.model.lowerPositionLimit[self.joint_q_idx].copy()
        self._upper = self.model.upperPositionLimit[self.joint_q_idx].copy()
        vmax = self.model.velocityLimit[self.joint_v_idx]
        self._vmax = np.where(vmax > 0, vmax, np.inf)
        self.update(robot.neutral())

    def _model_q(self, q):
        return q

    def joint_q(self):
        return self.q[self.joint_q_idx]

    def integrate(self, q, dq):
        return pin.integrate(self.model, q, dq)

    @property
    def joint_lower(self):
        return self._lower

    @property
    def joint_upper(self):
        return self._upper

    @property
    def joint_velocity_limit(self):
        return self._vmax

    def placement(self, frame_id):
        oMf = pin.updateFramePlacement(self.model, self.data, frame_id)
        return oMf.rotation, oMf.translation

    def jacobian(self, frame_id):
        pin.updateFramePlacement(self.model, self.data, frame_id)
        return pin.getFrameJacobian(self.model, self.data, frame_id, pin.LOCAL_WORLD_ALIGNED)

    def _compute_com(self):
        if not self._com_valid:
            self._Jcom = pin.jacobianCenterOfMass(self.model, self.data, self.q, False)
            self._com_valid = True

    def com(self):
        self._compute_com()
        return self.data.com[0]

    def com_jacobian(self):
        self._compute_com()
        return self._Jcom
