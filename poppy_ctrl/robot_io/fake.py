"""A :class:`~poppy_ctrl.robot_io.interface.Robot` without hardware or physics, with faults on request.

Each joint follows its goal with a first-order lag (``lag``: the fraction of the remaining error closed per
tick), the clock is simulated (``wait_tick`` returns at once), and faults are injected at given times [s] on
the robot's clock:

- ``heat``: ``{joint: (t0, rate)}``, that motor's temperature rises by ``rate`` C/s from ``t0``;
- ``lose``: ``{joint: t0}``, that motor stops answering from ``t0`` (NaN position and temperature);
- ``voltage_drop``: ``(t0, volts)``, the supply reads ``volts`` from ``t0``;
- ``sigint_at``: the process receives SIGINT (a Ctrl-C) when the clock passes this time;
- ``late_ticks``: tick numbers whose deadline is reported missed.

Everything sent is recorded (``goals_sent``, ``gains_log``, ``compliant_log``) for the tests to inspect.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Mapping, Sequence

import numpy as np

from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.robot_io.interface import CONTROL_PERIOD, MotorGains, Sensors

AMBIENT_C = 35.0  # [C] a motor's temperature before any injected heating
SUPPLY_V = 12.0  # [V]


class FakeRobot:
    """See the module docstring. ``initial`` (n,) [rad] is the pose the robot is in at start (default zeros)."""

    def __init__(
        self,
        joint_names: Sequence[str],
        initial: np.ndarray | None = None,
        lag: float = 0.5,
        heat: Mapping[str, tuple[float, float]] | None = None,
        lose: Mapping[str, float] | None = None,
        voltage_drop: tuple[float, float] | None = None,
        sigint_at: float | None = None,
        late_ticks: Sequence[int] = (),
        gains: Mapping[str, MotorGains] | None = None,
    ):
        self._names = tuple(joint_names)
        n = len(self._names)
        for faults in (heat or {}, lose or {}):
            for j in faults:
                if j not in self._names:
                    raise UnknownName("joint", j, self._names)
        if not 0 < lag <= 1:
            raise InvalidInput(f"lag {lag} must be in (0, 1]")
        self.q = np.zeros(n) if initial is None else np.array(initial, dtype=float)
        self.goal = self.q.copy()
        self.lag = lag
        self.heat = dict(heat or {})
        self.lose = dict(lose or {})
        self.voltage_drop = voltage_drop
        self.sigint_at = sigint_at
        self.late_ticks = set(late_ticks)
        self._gains = dict(gains) if gains is not None else {j: MotorGains() for j in self._names}
        self.tick = 0
        self.goals_sent: list[np.ndarray] = []
        self.gains_log: list[dict[str, MotorGains]] = []
        self.compliant_log: list[bool] = []
        self.closed = False

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self._names

    @property
    def period(self) -> float:
        return CONTROL_PERIOD

    @property
    def t(self) -> float:
        return self.tick * CONTROL_PERIOD

    def _lost(self) -> np.ndarray:
        return np.array([j in self.lose and self.t >= self.lose[j] for j in self._names])

    def read(self) -> Sensors:
        t = self.t
        temp = np.array(
            [
                AMBIENT_C + (max(0.0, t - self.heat[j][0]) * self.heat[j][1] if j in self.heat else 0.0)
                for j in self._names
            ]
        )
        pos = self.q.copy()
        lost = self._lost()
        pos[lost] = np.nan
        temp[lost] = np.nan
        volts = SUPPLY_V if self.voltage_drop is None or t < self.voltage_drop[0] else float(self.voltage_drop[1])
        return Sensors(t=t, position=pos, temperature=temp, voltage=volts)

    def write_goals(self, goals: np.ndarray) -> None:
        g = np.asarray(goals, dtype=float)
        if g.shape != (len(self._names),) or not np.isfinite(g).all():
            raise InvalidInput(f"goals must be {len(self._names)} finite angles, got {g}")
        self.goal = g.copy()
        self.goals_sent.append(g.copy())

    def gains(self) -> dict[str, MotorGains]:
        return dict(self._gains)

    def set_gains(self, gains: Mapping[str, MotorGains]) -> None:
        for j, g in gains.items():
            if j not in self._names:
                raise UnknownName("joint", j, self._names)
            self._gains[j] = g
        self.gains_log.append(dict(self._gains))

    def set_compliant(self, compliant: bool) -> None:
        self.compliant_log.append(bool(compliant))

    def wait_tick(self) -> bool:
        moving = ~self._lost()
        self.q[moving] += self.lag * (self.goal[moving] - self.q[moving])
        late = self.tick in self.late_ticks
        self.tick += 1
        if self.sigint_at is not None and self.t >= self.sigint_at:
            self.sigint_at = None
            os.kill(os.getpid(), signal.SIGINT)
        return not late

    def close(self) -> None:
        self.closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
