"""Cancelling the servos' I register from the controller: the goal minus the firmware's integral, estimated.

A Dynamixel MX with an I register (poppy-humanoid writes I 4 at P 32) adds ``ki z`` to its torque, ``z`` the
integral of its position error ``goal - Q(q)`` (``Q``: its 12-bit encoder). Held on a stance, that integral
destabilises the robot (the stance's linearised growth rate rises, docs/physics.md). The controller knows what
the firmware integrates: the goals it sent and, one tick late, the same encoder readings. It integrates its own
estimate ``z_est`` and sends ``goal - (ki / kp) z_est``, so that the firmware's torque becomes
``kp (goal - Q(q)) + ki (z - z_est)``: a P servo plus the estimate's error.

Per 20 ms tick ``k`` (the reading is ``Q(q(t_{k-d}))``, ``d`` = ``delay`` ticks late):

- the integral up to the latest sample is updated with the goal that was in force over the last sampled tick and
  the trapezoid of its two end readings (``z_known``);
- the ``d`` ticks since the sample are added with the position held at the latest reading (``z_now``, the
  estimate at ``t_k``; corrected next tick when the real sample arrives, so the hold's error does not add up);
- the goal ``g`` sent for tick ``k`` cancels the estimate at mid-tick, ``(ki / kp) (z_now + dt / 2 (g - y))``
  (solved for ``g``), clipped at the firmware's own clamp of its I torque (``clamp``, in goal units: the torque
  limit over kp) and then to the joint limits (nothing sent leaves them). The goal actually sent is what is
  integrated.

Drift: the estimate's error ``w = z - z_est`` has no restoring term (the firmware's integral is not observable
from the goals it receives), so what the estimate misses stays. With the same encoder on both sides the
quantisation cancels while a joint sits within one step over a tick; the trapezoid's error telescopes (bounded
by ``dt |dq|`` over a tick's motion, not summed). What can add up is the firmware's sub-tick average of a
reading that crosses a step within a tick against the trapezoid of the two end readings: at most one step
(``0.088 deg``) per second, i.e. an offset ``(ki / kp) res t`` in goal units, ``0.488 x 0.088 deg`` per s at
P 32 / I 4 (``0.43 deg`` after 10 s) in the worst case; measured on a walk it stays far below (docs/physics.md).
The integral the firmware built before the controller started (``z0``, zero by default) is not seen either.

Joint order: the caller's (``n`` joints); SI units (rad, s). No vendor library: the simulator and the robot run
the same code.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from poppy_ctrl.exceptions import InvalidInput

MAX_DELAY = 5  # [ticks] the encoder delays the sensors allow
SOFT_DCM_SCALE_MAX = 2.0  # the largest factor soft_servo_dcm_scale gives (P 24 and below)


def soft_servo_dcm_scale(p_register: float) -> float:
    """The factor on the proportional DCM gain while the controller cancels an I register: ``min(2, 48 / P)``
    below P 48 (``DCM_REFERENCE_P``, the P the default gain was tuned at), else 1. With the integral cancelled
    the servos are P servos, and soft ones carry out less of the loop's correction: at P 32 the held stance
    (first stance held 20 s, closed loop, m1, the linearisation's smooth servos) grows at +0.12..+0.15 /s with
    the default 0.2 on every shipped walk and falls, with 0.3 (this factor) -0.18..-0.10 /s (docs/physics.md)."""
    from poppy_ctrl.walking.stabilizer import DCM_REFERENCE_P

    if not (isinstance(p_register, (int, float)) and not isinstance(p_register, bool) and 0 < p_register <= 254):
        raise InvalidInput(f"p_register {p_register!r} must be a number in (0, 254]")
    return min(SOFT_DCM_SCALE_MAX, max(1.0, DCM_REFERENCE_P / float(p_register)))


class IntegralCanceller:
    """The firmware-integral cancellation (module docstring) for ``n`` servos.

    Args:
        rate: ``ki / kp`` per joint (n,) [1/s], >= 0 (0: that joint has no I register and is passed through);
            the firmware's ``I * I_scale / P`` (Robotis: ``Ki = I 1000 / 2048``, ``Kp = P / 8``).
        dt: the control tick [s].
        lower, upper: joint limits (n,) [rad] the goals sent stay within.
        delay: how many ticks old the encoder reading is (0-5).
        clamp: the firmware's clamp of its I torque in goal units, ``torque_limit / kp`` (n,) [rad] (inf: none).
    """

    def __init__(self, rate, dt: float, lower, upper, delay: int = 1, clamp=None):
        rate = np.asarray(rate, dtype=float)
        if rate.ndim != 1 or not np.all(np.isfinite(rate)) or np.any(rate < 0):
            raise InvalidInput(f"integral rate ki / kp must be a 1-D array of finite values >= 0 [1/s], got {rate}")
        n = len(rate)
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise InvalidInput(f"tick dt {dt!r} must be a number > 0 [s]")
        if not (isinstance(delay, int) and not isinstance(delay, bool) and 0 <= delay <= MAX_DELAY):
            raise InvalidInput(f"encoder delay {delay!r} must be an integer number of ticks in [0, {MAX_DELAY}]")
        lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        clamp = np.full(n, np.inf) if clamp is None else np.asarray(clamp, dtype=float)
        for name, v in (("lower", lower), ("upper", upper), ("clamp", clamp)):
            if v.shape != (n,) or np.any(np.isnan(v)):
                raise InvalidInput(f"{name} must have shape ({n},) without NaN, got {v.shape}")
        if np.any(lower > upper) or np.any(clamp < 0):
            raise InvalidInput("joint limits must have lower <= upper and clamp >= 0")
        self.rate, self.dt, self.delay = rate, float(dt), delay
        self.lower, self.upper, self.clamp = lower, upper, clamp
        self.active = bool(np.any(rate > 0))
        self.n = n
        self.reset()

    def reset(self, z0=None) -> None:
        """A new run: the firmware's integral taken as ``z0`` (n,) [rad s] (default 0) at the first tick."""
        self.z_known = np.zeros(self.n) if z0 is None else np.array(z0, dtype=float)
        if self.z_known.shape != (self.n,) or not np.all(np.isfinite(self.z_known)):
            raise InvalidInput(f"z0 must be finite with shape ({self.n},)")
        self.y_last: np.ndarray | None = None
        self.goals: deque = deque()  # the goals sent since the sample before the latest (oldest first)
        self.integral = self.z_known.copy()  # [rad s] the estimate of the firmware's integral at the last tick

    def goal(self, goal, position) -> np.ndarray:
        """The goals (n,) [rad] to send this tick for the controller's ``goal`` (n,) [rad], from this tick's
        encoder reading ``position`` (n,) [rad] (NaN: the motor did not answer; its last reading is kept)."""
        goal = np.asarray(goal, dtype=float)
        y = np.asarray(position, dtype=float)
        if goal.shape != (self.n,) or y.shape != (self.n,):
            raise InvalidInput(f"goal and position must have shape ({self.n},), got {goal.shape} and {y.shape}")
        if not self.active:
            return goal.copy()
        fallback = goal if self.y_last is None else self.y_last
        y = np.where(np.isfinite(y), y, fallback)
        dt = self.dt
        if self.y_last is None:  # the first tick: before it the joints are taken to sit at their goals
            self.goals.extend(y.copy() for _ in range(self.delay))
        else:
            g_old = self.goals.popleft()  # the goal over the tick that ended at this reading's sample time
            self.z_known = self.z_known + dt * (g_old - 0.5 * (self.y_last + y))
        self.y_last = y
        z_now = self.z_known.copy()
        for g in self.goals:
            z_now += dt * (g - y)
        self.integral = z_now
        r = self.rate
        half = 0.5 * dt * r
        sent = (goal - r * z_now + half * y) / (1.0 + half)  # goal - r (z_now + dt / 2 (sent - y))
        offset = np.clip(goal - sent, -self.clamp, self.clamp)
        sent = np.clip(goal - offset, self.lower, self.upper)
        self.goals.append(sent.copy())
        return sent

    # ------------------------------------------------------------ the linearisation's view of the state
    def state(self) -> np.ndarray:
        """The canceller's state after a tick, as one vector: ``z_known``, the latest reading and the ``delay + 1``
        goals sent since the sample before it (oldest first): ((delay + 3) n,)."""
        if self.y_last is None:
            raise InvalidInput("the canceller has no state before its first tick")
        return np.concatenate([self.z_known, self.y_last, *self.goals])

    def set_state(self, s) -> None:
        """Set the state from :meth:`state`'s vector (the linearisation probes the tick with it)."""
        s = np.asarray(s, dtype=float)
        n, d = self.n, self.delay
        if s.shape != ((d + 3) * n,):
            raise InvalidInput(f"canceller state must have shape ({(d + 3) * n},), got {s.shape}")
        self.z_known = s[:n].copy()
        self.y_last = s[n : 2 * n].copy()
        self.goals = deque(s[(2 + i) * n : (3 + i) * n].copy() for i in range(d + 1))


class IntegralCancelling:
    """A closed loop (``goal(k, sensors)``, e.g. :class:`~poppy_ctrl.walking.stabilizer.SensorFeedback`) whose
    goals go through an :class:`IntegralCanceller` with the tick's encoder reading before they are sent. The
    wrapped loop's ``stabilizer`` and ``last_estimate`` are passed through."""

    def __init__(self, loop, canceller: IntegralCanceller):
        self.loop, self.canceller = loop, canceller

    @property
    def stabilizer(self):
        return self.loop.stabilizer

    @property
    def last_estimate(self):
        return self.loop.last_estimate

    def reset(self) -> None:
        self.loop.reset()
        self.canceller.reset()

    def goal(self, k: int, sensors) -> np.ndarray:
        return self.canceller.goal(self.loop.goal(k, sensors), sensors.position)
