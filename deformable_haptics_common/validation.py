"""Argument validation shared by every package: one wording for one kind of mistake.

Each check returns the value converted (``float``, ``int``, a float64 array or an
Enum member) so a caller writes ``self.k = check_real('stiffness_n_per_m', k, lo=0.0)``
and stores what came back. Errors name the argument, the accepted range and the
value received:

- a value of the wrong type (``bool`` counts as wrong for numbers, so ``True`` is
  never silently 1.0) raises :class:`NumberTypeError`, which is both a ``TypeError``
  and a ``ValueError`` so a caller catching either sees it;
- a value of the right type outside the range, NaN or inf raises ``ValueError``.
"""
from __future__ import annotations

import enum
import math
import numbers
from typing import Iterable, Optional, Type, TypeVar

import numpy as np

E = TypeVar('E', bound=enum.Enum)


class NumberTypeError(TypeError, ValueError):
    """An argument that should be a number (or vector of numbers) is of another type."""


def _interval(lo, hi, lo_open: bool, hi_open: bool) -> str:
    left = '(' if lo_open else '['
    right = ')' if hi_open else ']'
    return f'{left}{"-inf" if lo is None else lo}, {"inf" if hi is None else hi}{right}'


def check_real(name: str, value, *, lo: Optional[float] = None, hi: Optional[float] = None,
               lo_open: bool = False, hi_open: bool = False) -> float:
    """Return ``value`` as a finite float inside the interval, or raise.

    Args:
        name: the argument's name as the caller's user knows it (a parameter or field).
        value: any ``numbers.Real`` except ``bool`` (numpy scalars included).
        lo, hi: bounds, ``None`` for unbounded.
        lo_open, hi_open: exclude the bound itself (``lo=0, lo_open=True`` means > 0).
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise NumberTypeError(f'{name} must be a real number, '
                              f'got {type(value).__name__} {value!r}')
    v = float(value)
    ok = math.isfinite(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        interval = _interval(lo, hi, lo_open, hi_open)
        raise ValueError(f'{name} must be a finite number in {interval}, '
                         f'got {value!r}')
    return v


def check_int(name: str, value, *, lo: Optional[int] = None, hi: Optional[int] = None) -> int:
    """Return ``value`` as an int in ``[lo, hi]``; integral floats are refused too."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise NumberTypeError(f'{name} must be an integer, got {type(value).__name__} {value!r}')
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        interval = _interval(lo, hi, False, False)
        raise ValueError(f'{name} must be an integer in {interval}, got {v}')
    return v


def check_vector(name: str, value, shape: tuple = (3,), *, nonzero: bool = False) -> np.ndarray:
    """Return ``value`` as a new finite float64 array of ``shape`` (-1 = any length)."""
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise NumberTypeError(f'{name} must be numbers of shape {shape}, got {value!r}') from None
    if a.ndim != len(shape) or any(s not in (-1, n) for s, n in zip(shape, a.shape)):
        raise ValueError(f'{name} must have shape {shape}, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} must be finite, got {value!r}')
    if nonzero and not np.any(a):
        raise ValueError(f'{name} must not be all zeros')
    return a


def check_choice(name: str, value, choices: Type[E]) -> E:
    """Return the member of Enum ``choices`` that ``value`` is or names (by value or name)."""
    if isinstance(value, choices):
        return value
    for member in choices:
        if value == member.value or (isinstance(value, str) and value == member.name):
            return member
    allowed = ', '.join(repr(m.value) for m in choices)
    raise ValueError(f'{name} must be one of {allowed}, got {value!r}')


def choice_values(choices: Iterable[enum.Enum]) -> list:
    """The values of an Enum, for a parameter description or a help text."""
    return [m.value for m in choices]
