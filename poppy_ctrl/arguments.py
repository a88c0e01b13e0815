"""Argument checks for the public Python API: each raises :class:`~poppy_ctrl.exceptions.InvalidInput` (or
:class:`~poppy_ctrl.exceptions.UnknownName`) naming the argument, the bad value and what is allowed.

Used by the constructors and functions of ``walking``, ``sim``, ``viewer`` and ``scenarios`` so that a wrong
type, NaN or inf, a negative duration, a zero rate, an unknown name or an empty sequence is refused where it
is given, never surfacing later as an AttributeError, a ZeroDivisionError or a solver's internal error.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from pathlib import Path

from poppy_ctrl.exceptions import InvalidInput, UnknownName


def real(name: str, value: object, lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
         unit: str = "") -> float:  # fmt: skip
    """``value`` as a float if it is a finite real number in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""
    u = f" {unit}" if unit else ""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidInput(f"{name} = {value!r} must be a number{u} (got {type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise InvalidInput(f"{name} = {value!r} must be a finite number{u}")
    low_ok = v > lo if lo_open else v >= lo
    if not (low_ok and v <= hi):
        left = "(" if lo_open else "["
        raise InvalidInput(f"{name} = {value!r}{u} is outside {left}{lo:g}, {hi:g}]")
    return v


def positive(name: str, value: object, unit: str = "", hi: float = math.inf) -> float:
    """``value`` as a float if it is a finite number > 0 (a duration, a rate, a gain)."""
    return real(name, value, 0.0, hi, lo_open=True, unit=unit)


def non_negative(name: str, value: object, unit: str = "", hi: float = math.inf) -> float:
    return real(name, value, 0.0, hi, unit=unit)


def integer(name: str, value: object, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` if it is an integer (not a bool) in ``[lo, hi]``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidInput(f"{name} = {value!r} must be an integer (got {type(value).__name__})")
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        low, high = ("-inf" if lo is None else lo), ("inf" if hi is None else hi)
        raise InvalidInput(f"{name} = {v} is outside [{low}, {high}]")
    return v


def one_of(kind: str, value: object, choices: Iterable[str]) -> str:
    """``value`` if it is one of ``choices`` (strings), else :class:`UnknownName` listing them."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        raise UnknownName(kind, value, choices)
    return value


def instance(name: str, value: object, cls: type | tuple[type, ...], what: str) -> object:
    """``value`` if it is an instance of ``cls``; else :class:`InvalidInput` saying ``what`` is expected."""
    if not isinstance(value, cls):
        raise InvalidInput(f"{name} must be {what}; got {type(value).__name__} {_short(value)}")
    return value


def path(name: str, value: object) -> Path:
    """``value`` as a Path if it is a str or a path (not bytes, not a number)."""
    if not isinstance(value, str | Path):
        raise InvalidInput(f"{name} must be a file path (str or pathlib.Path); got {type(value).__name__}")
    if str(value) == "":
        raise InvalidInput(f'{name} "" is not a file name; give a file path')
    return Path(value)


def _short(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
