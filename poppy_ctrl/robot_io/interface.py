"""The one robot interface the controller talks to: sensors in, goals and gains out, a 50 Hz clock.

A controller (the walk player, the closed-loop stabiliser, the state estimator) never imports a vendor
library; it reads :class:`Sensors` from a :class:`Robot` and writes goal positions and :class:`MotorGains`
to it, once per control period. Back ends implement :class:`Robot`:

- pypot (``poppy_ctrl.robot_io.pypot_robot``, the only pypot importer; a real Poppy or pypot's dummy robot);
- MuJoCo (``poppy_ctrl.sim``, the only mujoco importer), which steps its physics between two ticks.

Units and frames are the project's: joint angles in radians in the URDF's (= pypot's user) convention, the
joints named as the walk CSV names them, rates in rad/s, temperatures in degrees Celsius, voltages in volts,
the IMU's orientation as a unit quaternion (x, y, z, w) of the pelvis in the world frame (x forward, y left,
z up) and its angular rate in the pelvis frame. Degrees and pypot's raw motor angles exist only inside the
pypot back end.

Gains are the Dynamixel MX firmware's registers (integers 0-254: P, I, D) and the torque limit as a fraction
of the maximum torque (pypot's ``torque_limit`` / 100), so the simulator and the robot are given the same
numbers. pypot's ``motor.pid = (Kp, Ki, Kd)`` writes P = 8 Kp, I = Ki * 2048 / 1000, D = Kd * 1000 / 4
(pypot ``dynamixel/conversion.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, PoppyCtrlError

CONTROL_PERIOD = 0.02  # [s] pypot's synchronisation loop (50 Hz)
REGISTER_MAX = 254  # the MX firmware's P, I and D registers hold integers 0..254 (Robotis e-manual)
FIRMWARE_DEFAULT_P = 32  # MX-28 / MX-64 factory P register (pypot Kp 4)


class RobotUnavailable(PoppyCtrlError):
    """The robot cannot be reached: its back end's library is missing, or no robot answers (one-line message)."""


class RobotFault(PoppyCtrlError):
    """The robot failed while running (a motor stopped answering, the bus went away); names the motor."""


@dataclass(frozen=True)
class MotorGains:
    """One motor's position-loop registers and torque limit (see the module docstring)."""

    p: int = FIRMWARE_DEFAULT_P
    i: int = 0
    d: int = 0
    torque_limit: float = 1.0  # fraction of the motor's maximum torque, in [0, 1]

    def __post_init__(self):
        for name in ("p", "i", "d"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= REGISTER_MAX:
                raise InvalidInput(
                    f"{name.upper()} register {v!r} must be an integer in [0, {REGISTER_MAX}]"
                    " (the firmware holds integers)"
                )
        tl = self.torque_limit
        if isinstance(tl, bool) or not isinstance(tl, (int, float)) or not (math.isfinite(tl) and 0.0 <= tl <= 1.0):
            raise InvalidInput(f"torque limit {tl!r} must be a fraction in [0, 1]")


# The gains `poppy-ctrl play` sets for a walk played open loop unless told otherwise, and the .start.json
# recommends for a Move (firmware registers): P 128 = pypot Kp 16, inside poppy-muffin's stepping range (Kp 8-20,
# I = D = 0). In the project's MuJoCo model (play --robot sim on the ten shipped walks, docs/robot.md) open loop
# at P 128 keeps five of ten up (six before the firmware loops landed, when P 64 kept one and P 32 none). The
# closed loop's gains are poppy_ctrl.walking.gains.recommended_gains (P 48), not these.
WALK_GAINS = MotorGains(p=128, i=0, d=0, torque_limit=1.0)
WALK_GAINS_SOURCE = (
    "open loop: P 128 = pypot Kp 16 (poppy-muffin steps with Kp 8-20, I = D = 0); in the project's simulator "
    "open loop at P 128 keeps five of the ten shipped walks up, P 64 kept one and the firmware default P 32 none; "
    "the closed loop uses closed_loop_gains; restore Kp 4 (P 32) afterwards"
)


@dataclass(frozen=True)
class Imu:
    """A pelvis IMU reading: orientation (x, y, z, w) in the world frame, angular rate [rad/s] in the pelvis frame."""

    orientation: np.ndarray  # (4,)
    angular_rate: np.ndarray  # (3,)


@dataclass(frozen=True)
class Sensors:
    """What the robot measured at one tick: ``t`` [s] on the robot's clock, present joint positions [rad] in
    :attr:`Robot.joint_names` order (the encoders: quantised, and on a real robot about one tick old),
    temperatures [C] and the supply voltage [V] (NaN where a back end has none), the IMU if the robot has one.

    A motor that did not answer this tick has a NaN position. ``fallen`` is the simulator's fall flag (None
    where the back end cannot tell); ``com`` / ``com_velocity`` (3,) [m, m/s, world] are the CoM state where a
    back end measures it (the simulator's truth; None on a real robot, which needs the state estimator);
    ``soles`` (2, 3) [m, world] the left and right sole centres where a back end measures them (the simulator);
    ``extra`` other named values a back end measures (the simulator's pelvis pose and sole forces), logged as is."""

    t: float
    position: np.ndarray  # (n,)
    temperature: np.ndarray  # (n,)
    voltage: float
    imu: Imu | None = None
    fallen: bool | None = None
    com: np.ndarray | None = None
    com_velocity: np.ndarray | None = None
    soles: np.ndarray | None = None
    extra: Mapping[str, float] = field(default_factory=dict)


@runtime_checkable
class Robot(Protocol):
    """A robot the controller can run: a real Poppy through pypot, pypot's dummy robot, or the MuJoCo model.

    Lifecycle: ``read`` and ``set_gains`` may be called at any time; ``write_goals`` sends a goal to every
    joint of :attr:`joint_names`; ``wait_tick`` ends the current control period (a simulator steps its
    physics, a real robot sleeps until the next 50 Hz deadline) and returns False when the deadline was
    already missed; ``close`` releases the hardware (a back end is also a context manager).
    """

    @property
    def joint_names(self) -> Sequence[str]: ...

    @property
    def period(self) -> float: ...

    def read(self) -> Sensors: ...

    def write_goals(self, goals: np.ndarray) -> None: ...

    def gains(self) -> dict[str, MotorGains]: ...

    def set_gains(self, gains: Mapping[str, MotorGains]) -> None: ...

    def set_compliant(self, compliant: bool) -> None: ...

    def wait_tick(self) -> bool: ...

    def close(self) -> None: ...
