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
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = ["check_flag", "check_int", "check_real", "check_str", "check_pair", "check_rows"]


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


def check_real(
    name: str,
    value: Any,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> float:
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
        raise TypeError(
            f"{name} must be a string, one of {', '.join(map(repr, choices))}; got {_shown(value)}"
        )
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
            raise TypeError(
                f"{name} must be real numbers{unit and f' ({unit})'}, got an array of {value.dtype}"
            )
        if value.shape not in ((), (2,)):
            raise ValueError(f"{name} must be one number or two, got an array of shape {value.shape}")
        value = value.item() if value.shape == () else value.tolist()
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        if len(value) != 2:
            raise ValueError(
                f"{name} must be one number or two{unit and f' ({unit})'}, got {len(value)}: {_short(value)}"
            )
        first, second = value
        return (
            check_real(f"{name}[0]", first, low, high, unit=unit),
            check_real(f"{name}[1]", second, low, high, unit=unit),
        )
    x = check_real(name, value, low, high, unit=unit)
    return x, x


DT_RANGE = (1e-6, 0.1)
"""Control periods ``dt`` accepted, s. 0.1 s is 10 Hz, 50× the coarsest period at which the
paper's controller still holds the pendulum's funnel (2 ms); coarser, a period is longer than
the stiff LuGre bristles' time scale and what a step means is lost (the RK4 substeps diverge).
1 µs is a thousand times the paper's 1 kHz servo rate; finer, a 10 s episode exceeds
:data:`MAX_EPISODE_STEPS` anyway and an encoder's velocity (counts / dt) grows without bound."""


MAX_SUBSTEPS = 10_000
"""Most RK4 steps per control period: 2 already match ``solve_ivp`` to < 1e-6 rad at 1 ms;
10 000 cost about 10 ms of compute per step and env, more would only look like a hang."""


MAX_EPISODE_SECONDS = 1e5
"""Longest episode, s (27.8 h; the paper's is 10 s): a ``smooth_random`` reference stores a
waypoint per segment (1 s) per env, 1.6 MB per env at this length."""


MAX_EPISODE_STEPS = 10**8
"""Most steps per episode (``round(episode_seconds / dt)``): a day at 1 kHz. Below it the step
counter and the time ``t = steps · dt`` the references and the funnel are evaluated at stay
exact enough, and the arrays sized by the episode stay small."""


MAX_ACTION_DELAY = 1000
"""Longest actuation latency, control periods (1 s at 1 kHz): the queue of pending commands is
``(num_envs, action_delay, 2)`` and shifted every step, so its cost grows with the delay."""


MAX_OBS_NOISE = 100.0
"""Largest measurement-noise std, rad on q and rad/s on q̇: 16 turns of angle noise is no
measurement any more; the bound keeps every noisy observation (and its square) finite."""


ENCODER_RESOLUTION_RANGE = (1e-12, 2 * math.pi)
"""Encoder resolutions accepted besides 0 (no encoder), rad per count: 1e-12 is 4000× finer than
a 32-bit encoder (2π/2³² ≈ 1.5e-9), still far from where ``q / δ`` loses meaning; 2π is one count
per turn (a larger value is most likely counts per turn given where rad per count is meant)."""


PARAM_SPREAD_RANGE = (0.0, 1.0)
"""``param_spread`` in ``[0, 1)``: every scale ``1 + U(−spread, spread)`` stays positive, so no
mass, inertia or friction parameter changes sign."""


_RESET_OPTIONS = ("q0", "qdot0", "params", "param_spread", "reference")


def check_rows(name: str, value: Any, n: int) -> np.ndarray:
    """A reset option ``options[name]`` given for all ``n`` envs ``(2,)`` or per env ``(n, 2)``,
    as ``(n, 2)`` floats."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "iuf" or arr.shape not in ((2,), (n, 2)):
        raise ValueError(
            f"options[{name!r}] must be real numbers of shape (2,) or ({n}, 2), "
            f"got {arr.dtype} of shape {arr.shape}"
        )
    return np.broadcast_to(arr.astype(np.float64), (n, 2))


def as_actions(action: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``action`` as float64 torques of exactly ``shape`` (no broadcast, no reshape: a transposed
    or flattened batch would scramble torques across envs).

    :raises TypeError: not real numbers (complex, bool, object), or a scalar (no array at all, as
        Gymnasium's vector envs refuse one)
    :raises ValueError: another shape
    """
    if type(action) is np.ndarray and action.dtype == np.float64 and action.shape == shape:
        return action  # the common case, checked in 0.1 µs (a single env steps in 8 µs)
    u = np.asarray(action)
    if u.dtype.kind not in "iuf":
        raise TypeError(f"action must be real numbers (commanded torques, N·m), got dtype {u.dtype}")
    if u.ndim == 0:
        raise TypeError(
            f"action must be an array of shape {shape} (commanded torques, N·m), got the scalar {action!r}"
        )
    if u.shape != shape:
        raise ValueError(f"action must have shape {shape} (commanded torques, N·m), got shape {u.shape}")
    return u.astype(np.float64, copy=False)


def reset_options(options: Any, extra: tuple[str, ...] = ()) -> dict[str, Any]:
    """``reset(options=...)`` checked as a copy: ``None`` or a mapping (a ``dict``) whose keys are
    all reset options (``q0``, ``qdot0``, ``params``, ``param_spread``, ``reference``, and the
    ``extra`` ones a caller takes itself, the vector env's ``reset_mask``).

    :raises TypeError: not a mapping (a list of options is not silently ignored)
    :raises ValueError: an unknown key, naming it and the valid ones
    """
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise TypeError(
            f"options must be a dict of reset options (or None), got {type(options).__name__}: {options!r}"[
                :200
            ]
        )
    valid = (*_RESET_OPTIONS, *extra)
    unknown = [key for key in options if not (isinstance(key, str) and key in valid)]
    if unknown:
        raise ValueError(
            f"unknown reset option(s) {', '.join(sorted(map(repr, unknown)))}; valid: {', '.join(valid)}"
        )
    return dict(options)
