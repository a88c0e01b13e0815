"""The pypot back end: a real Poppy Humanoid (``PoppyHumanoid()``) or pypot's dummy robot
(``PoppyHumanoid(simulator='dummy')``) as a :class:`~poppy_ctrl.robot_io.interface.Robot`.

The only module of the package that imports pypot (and poppy-humanoid), through their public API: the motors'
``present_position``, ``goal_position``, ``pid``, ``torque_limit``, ``compliant``, ``present_temperature`` and
``present_voltage``, read and written by pypot's own 50 Hz synchronisation loop.

Units at this edge: pypot's user degrees (pypot applies each motor's orientation and offset); outside it
radians and the URDF's joint names (which are pypot's motor names). Gains: pypot's ``motor.pid = (Kp, Ki, Kd)``
writes the firmware registers P = 8 Kp, I = Ki * 2048 / 1000, D = Kd * 1000 / 4 (pypot
``dynamixel/conversion.py``); ``torque_limit`` is in percent.

- The ``robot`` extra missing: :class:`~poppy_ctrl.robot_io.interface.RobotUnavailable` naming
  ``pip install 'poppy_ctrl[robot]'``.
- No robot answering: :class:`RobotUnavailable` with one line (pypot's retries print tracebacks; they are
  caught here, not shown).
- A motor that stops answering: pypot's loop logs a timeout naming the motor ids (and keeps the stale value);
  this back end listens to pypot's logger and reports those motors' positions as NaN for ``LOST_WINDOW`` s.
- The dummy robot measures no temperature or voltage (pypot reports 0): they are NaN here.
- The dummy robot's motors follow their goals at 360 deg/s, moved by pypot's own loop thread. On a loaded host
  that thread can starve for 100 ms and more while the control loop runs, and its positions then freeze: the
  closed loop reacts to a robot that does not move, and the tracking monitor aborts. So :meth:`read` also runs
  the dummy's update, synchronised with pypot's thread by a lock: the dummy is up to date at every reading,
  whatever the host's load. The real robot's readings are never touched (a stale sync loop stays a fault there).
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import re
import threading
import time
from collections.abc import Mapping, Sequence

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.robot_io.interface import CONTROL_PERIOD, MotorGains, RobotFault, RobotUnavailable, Sensors

INSTALL_HINT = (
    "pip install 'poppy_ctrl[robot]' && pip install --no-deps pypot==5.0.2 poppy-humanoid==3.0.0 (docs/robot.md)"
)
LOST_WINDOW = 0.1  # [s] a motor named in a pypot timeout this recently counts as not answering
_IDS = re.compile(r"\d+")


def _pypot_pid(g: MotorGains) -> tuple[float, float, float]:
    """pypot's (Kp, Ki, Kd) for firmware registers (P, I, D)."""
    return (g.p / 8.0, g.i * 1000.0 / 2048.0, g.d * 4.0 / 1000.0)


def _registers(pid, torque_limit) -> MotorGains:
    """Firmware registers from pypot's ``pid`` and ``torque_limit`` [%] (the dummy robot starts with pid = 0)."""
    kp, ki, kd = pid if isinstance(pid, (tuple, list)) and len(pid) == 3 else (0.0, 0.0, 0.0)
    clip = lambda v: int(min(254, max(0, round(v))))  # noqa: E731
    return MotorGains(
        p=clip(8 * kp),
        i=clip(ki * 2048 / 1000),
        d=clip(kd * 1000 / 4),
        torque_limit=min(1.0, max(0.0, torque_limit / 100)),
    )


class _TimeoutListener(logging.Handler):
    """Remembers when pypot last logged a timeout for each motor id."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.last: dict[int, float] = {}

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if "Timeout" not in msg:
            return
        now = time.monotonic()
        for i in _IDS.findall(msg.split("from", 1)[-1] if "from" in msg else msg.split("motors", 1)[-1]):
            self.last[int(i)] = now


def _synchronised_dummy_updates(robot) -> list:
    """The update methods of ``robot``'s dummy motor controllers, each wrapped with a lock that pypot's own loop
    thread takes too (it calls ``self.update()``, which now finds the wrapper): callable from the control loop
    with no race on the motors' positions."""
    from pypot.robot.controller import DummyController

    updates = []
    for c in getattr(robot, "_controllers", []):
        if isinstance(c, DummyController):
            lock, update = threading.Lock(), c.update

            def locked(lock=lock, update=update):
                with lock:
                    update()

            c.update = locked
            updates.append(locked)
    return updates


class PypotRobot:
    """A Poppy through pypot (see the module docstring).

    Args:
        joint_names: the motors to drive (pypot motor names; all must exist on the robot).
        simulator: None for the real robot, ``"dummy"`` for pypot's dummy robot.
        config: the robot's pypot configuration JSON (real robot only; default poppy-humanoid's).
    """

    def __init__(self, joint_names: Sequence[str], simulator: str | None = None, config: str | None = None):
        if simulator not in (None, "dummy"):
            raise UnknownName("pypot simulator", simulator, ["dummy"])
        if simulator is not None and config is not None:
            raise InvalidInput("a configuration file applies to the real robot, not to pypot's dummy robot")
        try:
            from poppy_humanoid import PoppyHumanoid
        except ImportError as e:
            raise RobotUnavailable(
                f"pypot / poppy-humanoid are not installed ({e.name or e}); install the robot extra: {INSTALL_HINT}"
            ) from None
        self._listener = _TimeoutListener()
        self._logger = logging.getLogger("pypot")
        self._propagate = self._logger.propagate
        self._logger.addHandler(self._listener)
        self._logger.propagate = False  # pypot's warnings go to the listener, not to the user's terminal
        kwargs = {"simulator": simulator} if simulator else ({"config": str(config)} if config else {})
        try:
            with contextlib.redirect_stderr(io.StringIO()):  # pypot prints its retries' tracebacks
                self._robot = PoppyHumanoid(**kwargs)
        except Exception as e:  # pypot raises OSError / IndexError / DxlError / ValueError
            self._unhook()
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            where = "pypot's dummy robot" if simulator else "no Poppy answered"
            raise RobotUnavailable(
                f"{where}: {first} (check the power supply and the USB2AX / USB2Dynamixel cable)"
                if not simulator
                else f"{where} could not start: {first}"
            ) from None
        self.simulated = simulator is not None
        self._dummy_updates = _synchronised_dummy_updates(self._robot) if self.simulated else []
        motors = {m.name: m for m in self._robot.motors}
        unknown = [j for j in joint_names if j not in motors]
        if unknown:
            self.close()
            raise UnknownName("pypot motor", unknown[0], motors)
        self._names = tuple(joint_names)
        self._motors = [motors[j] for j in self._names]
        self._t0 = time.monotonic()
        self._next = self._t0 + CONTROL_PERIOD
        self._closed = False
        for m in self._motors:
            m.compliant = False  # torque on: goals are followed from the present position

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def period(self) -> float:
        return CONTROL_PERIOD

    @property
    def robot(self):
        """The pypot robot object (for tests and advanced users)."""
        return self._robot

    def read(self) -> Sensors:
        try:
            for update in self._dummy_updates:
                update()
            pos = np.radians([float(m.present_position) for m in self._motors])
            if self.simulated:
                temp = np.full(len(self._motors), np.nan)
                volts = math.nan
            else:
                temp = np.array([float(m.present_temperature) for m in self._motors])
                volts = float(np.mean([float(m.present_voltage) for m in self._motors]))
        except Exception as e:  # a closed or failed pypot robot
            raise RobotFault(f"reading the motors failed: {e}") from None
        now = time.monotonic()
        for k, m in enumerate(self._motors):
            if now - self._listener.last.get(int(m.id), -math.inf) < LOST_WINDOW:
                pos[k] = np.nan
                temp[k] = np.nan
        return Sensors(t=now - self._t0, position=pos, temperature=temp, voltage=volts)

    def write_goals(self, goals: np.ndarray) -> None:
        g = np.degrees(np.asarray(goals, float))
        if g.shape != (len(self._motors),) or not np.isfinite(g).all():
            raise InvalidInput(f"goals must be {len(self._motors)} finite angles [rad], got shape {g.shape}")
        for m, v in zip(self._motors, g):
            m.goal_position = float(v)

    def gains(self) -> dict[str, MotorGains]:
        return {j: _registers(m.pid, float(m.torque_limit)) for j, m in zip(self._names, self._motors)}

    def set_gains(self, gains: Mapping[str, MotorGains]) -> None:
        by_name = dict(zip(self._names, self._motors))
        for j, g in gains.items():
            if j not in by_name:
                raise UnknownName("joint", j, self._names)
            by_name[j].pid = _pypot_pid(g)
            by_name[j].torque_limit = 100.0 * g.torque_limit

    def set_compliant(self, compliant: bool) -> None:
        for m in self._motors:
            m.compliant = bool(compliant)

    def wait_tick(self) -> bool:
        """Sleep until the next 50 Hz deadline; False (and the schedule restarts from now) when it had passed."""
        now = time.monotonic()
        if now > self._next:
            self._next = now + CONTROL_PERIOD
            return False
        time.sleep(self._next - now)
        self._next += CONTROL_PERIOD
        return True

    def close(self) -> None:
        if getattr(self, "_closed", True):
            return
        self._closed = True
        try:
            self._robot.close()
        finally:
            self._unhook()

    def _unhook(self) -> None:
        self._logger.removeHandler(self._listener)
        self._logger.propagate = self._propagate

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
