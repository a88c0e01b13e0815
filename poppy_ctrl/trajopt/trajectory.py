"""Joint trajectories of one leg: evaluate q, qd, qdd (and jerk) and the sole pose at any time.

:class:`PiecewiseJerkTrajectory` is the optimiser's output: a C2 piecewise cubic in each joint
(constant jerk per interval), evaluated exactly. :class:`SampledTrajectory` is a trajectory known only
at uniform samples (the IK-tracked baseline); its derivatives are finite differences. Both give
:class:`Samples` on a uniform grid, which is what validation, CSV export and the pypot export read.

Units: seconds, radians (rad/s, rad/s^2, rad/s^3); sole positions in metres in the pelvis frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.io import write_csv
from poppy_ctrl.kinematics.robot import Chain

UNITS = ("rad", "deg")


@dataclass(frozen=True)
class Samples:
    """A trajectory on a time grid. Shapes: ``t`` (m,), ``q``/``qd``/``qdd``/``jerk`` (m, n)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    jerk: np.ndarray
    joint_names: tuple[str, ...]


def check_rate(rate) -> float:
    try:
        r = float(rate)
    except (TypeError, ValueError):
        raise InvalidInput(f"rate = {rate!r} is not a number; give samples per second > 0") from None
    if not (math.isfinite(r) and 0 < r <= 100_000):
        raise InvalidInput(f"rate = {rate!r} Hz is not allowed; it must be in (0, 100000]")
    return r


def uniform_times(duration: float, rate: float) -> np.ndarray:
    """``0, 1/rate, 2/rate, ...`` up to ``duration``, with ``duration`` itself as the last sample."""
    rate = check_rate(rate)
    m = math.floor(duration * rate + 1e-9)
    t = np.arange(m + 1) / rate
    if duration - t[-1] > 1e-9:
        t = np.append(t, duration)
    else:
        t[-1] = duration
    return t


class JointTrajectory:
    """Common interface; subclasses define :meth:`evaluate`."""

    chain: Chain
    duration: float

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.chain.joint_names)

    def evaluate(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, qdd, jerk) at times ``t`` (scalar or (m,)), each (m, n) (or (n,) for a scalar)."""
        raise NotImplementedError

    def q(self, t) -> np.ndarray:
        return self.evaluate(t)[0]

    def qd(self, t) -> np.ndarray:
        return self.evaluate(t)[1]

    def qdd(self, t) -> np.ndarray:
        return self.evaluate(t)[2]

    def sole_pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Sole position [m] (3,) and rotation (3, 3) in the pelvis frame at time ``t`` (Pinocchio FK)."""
        M = self.chain.placement(self.q(float(t)))
        return M.translation.copy(), M.rotation.copy()

    def sample(self, rate: float) -> Samples:
        """Uniform samples at ``rate`` [Hz] from 0 to the duration (both included)."""
        t = uniform_times(self.duration, rate)
        q, qd, qdd, jerk = self.evaluate(t)
        return Samples(t, q, qd, qdd, jerk, self.joint_names)

    def sole_positions(self, t: np.ndarray) -> np.ndarray:
        """Sole positions [m], shape (m, 3), at times ``t`` (Pinocchio FK)."""
        qs = self.evaluate(np.asarray(t, dtype=float))[0]
        return np.array([self.chain.fk(q) for q in qs])

    def to_csv(self, path, rate: float, units: str = "rad", model: str | None = None) -> None:
        """Write ``t, foot_x, foot_y, foot_z, <joint>...`` at ``rate`` [Hz]; angles in ``units``.

        The foot columns are the sole position [m, pelvis frame]. The file is written atomically, its first line
        the metadata comment (``kind=swing``, ``model`` when given, ``units``; see :mod:`poppy_ctrl.io`).
        """
        if units not in UNITS:
            from poppy_ctrl.exceptions import UnknownName

            raise UnknownName("units", units, UNITS)
        s = self.sample(rate)
        feet = np.array([self.chain.fk(q) for q in s.q])
        angles = np.degrees(s.q) if units == "deg" else s.q
        header = ["t", "foot_x", "foot_y", "foot_z", *self.joint_names]
        rows = [[float(t), *map(float, f), *map(float, a)] for t, f, a in zip(s.t, feet, angles)]
        write_csv(path, header, rows, meta={"kind": "swing", "model": model, "units": units})


class PiecewiseJerkTrajectory(JointTrajectory):
    """q(t) with constant jerk on ``N`` equal intervals of a swing of ``duration`` [s].

    Args:
        chain: the leg (base -> sole) the angles drive.
        duration: [s].
        knots: (N + 1, 3n) knot states ``(q, qd, qdd)`` in seconds units (rad, rad/s, rad/s^2).
        jerks: (N, n) jerk per interval [rad/s^3].
    """

    def __init__(self, chain: Chain, duration: float, knots: np.ndarray, jerks: np.ndarray):
        self.chain = chain
        self.duration = float(duration)
        self.knots = np.asarray(knots, dtype=float)
        self.jerks = np.asarray(jerks, dtype=float)
        self.n = chain.n
        self.N = self.jerks.shape[0]
        if self.knots.shape != (self.N + 1, 3 * self.n) or self.jerks.shape != (self.N, self.n):
            raise InvalidInput(
                f"knots {self.knots.shape} / jerks {self.jerks.shape} do not match N={self.N}, n={self.n}"
            )
        self.h = self.duration / self.N

    @classmethod
    def from_normalised(cls, chain: Chain, duration: float, x: np.ndarray, j: np.ndarray):
        """From normalised-time states (``tau = t / T``, see :mod:`transcription`)."""
        n = chain.n
        T = float(duration)
        knots = np.hstack([x[:, :n], x[:, n : 2 * n] / T, x[:, 2 * n :] / T**2])
        return cls(chain, T, knots, np.asarray(j) / T**3)

    def evaluate(self, t):
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if np.any(~np.isfinite(t)) or np.any(t < -1e-12) or np.any(t > self.duration + 1e-12):
            raise InvalidInput(f"times must be in [0, {self.duration}] s; got min {t.min()}, max {t.max()}")
        t = np.clip(t, 0.0, self.duration)
        k = np.minimum((t / self.h).astype(int), self.N - 1)
        s = (t - k * self.h)[:, None]
        n = self.n
        x = self.knots[k]
        q, v, a = x[:, :n], x[:, n : 2 * n], x[:, 2 * n :]
        j = self.jerks[k]
        qq = q + s * v + s**2 / 2 * a + s**3 / 6 * j
        vv = v + s * a + s**2 / 2 * j
        aa = a + s * j
        out = (qq, vv, aa, j.copy())
        return tuple(o[0] for o in out) if scalar else out


class SampledTrajectory(JointTrajectory):
    """A trajectory known at uniform samples ``q`` (m, n) every ``dt`` [s] (the baseline's output).

    Between samples ``q`` is interpolated linearly; derivatives are central finite differences on the
    samples (one-sided at the ends), so they are only as good as the samples.
    """

    def __init__(self, chain: Chain, dt: float, q: np.ndarray):
        self.chain = chain
        self.dt = float(dt)
        self.qs = np.asarray(q, dtype=float)
        self.duration = self.dt * (len(self.qs) - 1)
        self._qd = np.gradient(self.qs, self.dt, axis=0)
        self._qdd = np.gradient(self._qd, self.dt, axis=0)
        self._jerk = np.gradient(self._qdd, self.dt, axis=0)

    def evaluate(self, t):
        scalar = np.ndim(t) == 0
        t = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        f = t / self.dt
        i = np.minimum(f.astype(int), len(self.qs) - 2)
        w = (f - i)[:, None]

        def lerp(arr):
            return (1 - w) * arr[i] + w * arr[i + 1]

        out = (lerp(self.qs), lerp(self._qd), lerp(self._qdd), lerp(self._jerk))
        return tuple(o[0] for o in out) if scalar else out

    def native_samples(self) -> Samples:
        """The samples themselves with their finite-difference derivatives."""
        t = np.arange(len(self.qs)) * self.dt
        return Samples(t, self.qs, self._qd, self._qdd, self._jerk, self.joint_names)
