"""Checks of the values a user hands the package, by name: a wrong type raises ``TypeError``, a
value out of its documented range ``ValueError``, and both messages name the argument and what
it was given (``dt must be a real number (s), got True (bool)``).

Types are strict: a flag must be a ``bool`` (or ``numpy.bool_``), not ``"no"`` (which ``bool()``
would call True); a whole number must be an ``int`` (or a NumPy integer), not a bool nor a float;
a real number an ``int`` or ``float`` (or their NumPy kinds), not a bool nor a string. Each check
returns the value as a plain Python ``bool`` / ``int`` / ``float``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["check_flag", "check_int", "check_real", "check_str", "check_pair"]


def _short(value: Any) -> str:
    """``repr(value)``, cut to 80 characters (an int of 400 digits)."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _shown(value: Any) -> str:
    """``value`` and its type, for a message."""
    return f"{_short(value)} ({type(value).__name__})"


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


def check_flag(name: str, value: Any) -> bool:
    """``value`` if it is a bool (``True`` / ``False`` or a NumPy bool).

    :raises TypeError: anything else (``"no"``, 1, None)
    """
    if not _is_bool(value):
        raise TypeError(f"{name} must be True or False, got {_shown(value)}")
    return bool(value)


def check_int(name: str, value: Any, low: int, high: int | None = None, unit: str = "") -> int:
    """``value`` as an ``int`` if it is a whole number (an int or NumPy integer, not a bool) in
    ``[low, high]`` (``high=None``: no upper bound).

    :raises TypeError: not an integer (a bool, a float such as ``2.0``, a string)
    :raises ValueError: out of range
    """
    if _is_bool(value) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int{unit and f' ({unit})'}, got {_shown(value)}")
    value = int(value)
    if value < low or (high is not None and value > high):
        span = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValueError(f"{name} must be {span}{unit and f' ({unit})'}, got {_short(value)}")
    return value


def check_real(name: str, value: Any, low: float, high: float, *, low_open: bool = False,
               high_open: bool = False, unit: str = "") -> float:
    """``value`` as a ``float`` if it is a finite real number (an int or float, NumPy's too; not a
    bool nor a string) in the interval from ``low`` to ``high`` (closed unless ``low_open`` /
    ``high_open``).

    :raises TypeError: not a real number
    :raises ValueError: NaN, infinite, or out of range
    """
    if _is_bool(value) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number{unit and f' ({unit})'}, got {_shown(value)}")
    try:
        x = float(value)
    except (OverflowError, ValueError):  # an int too large for a float
        x = math.inf
    below = x <= low if low_open else x < low
    above = x >= high if high_open else x > high
    if not math.isfinite(x) or below or above:
        span = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be finite and in {span}{unit and f' {unit}'}, got {_short(value)}")
    return x


def check_str(name: str, value: Any, choices: Sequence[str]) -> str:
    """``value`` if it is one of the strings ``choices``.

    :raises TypeError: not a string
    :raises ValueError: another string
    """
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, one of {', '.join(map(repr, choices))}; "
                        f"got {_shown(value)}")
    if value not in choices:
        raise ValueError(f"{name} must be one of {', '.join(map(repr, choices))}, got {_short(value)}")
    return str(value)


def check_pair(name: str, value: Any, low: float, high: float, unit: str = "") -> tuple[float, float]:
    """``value`` as two floats: one real number (for both) or a sequence / array of exactly two,
    each finite and in ``[low, high]`` (:func:`check_real`).

    :raises TypeError: not a real number nor a sequence of two (a string, a dict, complex numbers)
    :raises ValueError: another length, or an entry out of range
    """
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise TypeError(f"{name} must be real numbers{unit and f' ({unit})'}, got an array of "
                            f"{value.dtype}")
        if value.shape not in ((), (2,)):
            raise ValueError(f"{name} must be one number or two, got an array of shape {value.shape}")
        value = value.item() if value.shape == () else value.tolist()
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if len(value) != 2:
            raise ValueError(f"{name} must be one number or two{unit and f' ({unit})'}, got {len(value)}: "
                             f"{_short(value)}")
        first, second = value
        return (check_real(f"{name}[0]", first, low, high, unit=unit),
                check_real(f"{name}[1]", second, low, high, unit=unit))
    x = check_real(name, value, low, high, unit=unit)
    return x, x
