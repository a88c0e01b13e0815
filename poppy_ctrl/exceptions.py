"""One exception root for the project; subclasses carry the bad value and the valid choices.

Every error a user can cause is a :class:`PoppyCtrlError`, so the CLI maps all of them to exit
code 2 with a one-line message and no traceback.
"""

from __future__ import annotations

from collections.abc import Iterable


class PoppyCtrlError(Exception):
    """Root of every error the project raises on purpose."""


class InvalidInput(PoppyCtrlError, ValueError):
    """A value given by the user is malformed (NaN, wrong shape, negative weight, ...)."""


class UnknownName(InvalidInput, KeyError):
    """A name (frame, joint, solver, backend, ...) is not one of the valid choices."""

    def __init__(self, kind: str, name: object, choices: Iterable[str]):
        self.kind = kind
        self.name = name
        self.choices = sorted(str(c) for c in choices)
        shown = self.choices if len(self.choices) <= 30 else [*self.choices[:30], "..."]
        super().__init__(f'{kind} "{name}" is not one of {shown}')

    def __str__(self) -> str:  # KeyError would otherwise quote the message
        return str(self.args[0])


class FrameNotFound(UnknownName):
    def __init__(self, name: object, choices: Iterable[str]):
        super().__init__("frame", name, choices)


class ModelLoadError(PoppyCtrlError):
    """A robot description could not be read or is not usable (file missing, bad XML, bad chain)."""


class OutputError(PoppyCtrlError):
    """An output file could not be written (disk full, I/O error, permissions changed under the run); every
    output of the command is left as it was before the run. ``path`` is the file that could not be written."""

    def __init__(self, message: str, path: object = None, reason: str = ""):
        self.path, self.reason = path, reason or message
        super().__init__(message)


class SolverFailed(PoppyCtrlError):
    """A numerical solver reported a failure; ``status`` keeps what it said."""

    def __init__(self, message: str, status: object = None):
        self.status = status
        super().__init__(message)


class JointLimitViolation(PoppyCtrlError):
    """Raised before a configuration outside the joint limits could be returned or written."""


class TrajectoryInfeasible(SolverFailed):
    """A trajectory optimisation found no solution meeting every requirement (nothing is returned).

    ``status`` keeps the solver's return status, ``requirement`` names what could not be met
    (e.g. ``"clearance"``), and ``violations`` maps each requirement to its worst violation.
    """

    def __init__(self, message: str, status: object = None, requirement: str = "", violations: dict | None = None):
        self.requirement = requirement
        self.violations = dict(violations or {})
        super().__init__(message, status)


class WalkInfeasible(TrajectoryInfeasible):
    """A written walk fails an independent check (balance, slip, limits, torque, ...).

    ``requirement`` names the failed check, ``time`` [s] and ``where`` (a joint or a foot) say where
    its worst value happens, ``violations`` maps every failed check to its worst value.
    """

    def __init__(self, message: str, requirement: str, time: float | None, where: str, violations: dict):
        self.time = time
        self.where = where
        super().__init__(message, status="check failed", requirement=requirement, violations=violations)


class UnsafeMove(PoppyCtrlError):
    """A robot file (pypot Move) would ask a joint for an angle or a speed the robot cannot safely reach.

    ``joint``, ``time`` [s], ``value`` (deg or deg/s) and ``allowed`` (the allowed range) name the first offence.
    """

    def __init__(self, message: str, joint: str = "", time: float = 0.0, value: float = 0.0, allowed=()):
        self.joint, self.time, self.value, self.allowed = joint, time, value, tuple(allowed)
        super().__init__(message)
