"""Reference trajectories giving ``(yd, ẏd, ÿd)`` with exact derivatives.

A reference is data, so that the compiled env kernels evaluate it per env without calling back
into Python: each episode a :class:`Reference` produces a coefficient array of shape ``(2, L)``
(one row per output), of one of two kinds:

* ``SINES``: ``[offset, A1, ω1, φ1, A2, ω2, φ2, ...]`` → ``yd = offset + Σ Ak sin(ωk t + φk)``;
* ``WAYPOINTS``: ``[T, y0, y1, ...]`` → quintic smoothstep from ``yj`` to ``yj+1`` over
  ``[jT, (j+1)T]`` (C², so ÿd is continuous); the last waypoint is held.

Random references (:class:`MultiSine`, :class:`SmoothRandom`) draw their coefficients at reset
from the env's ``np_random`` and start at ``yd(0) = 0``, so the paper's initial error, and hence
the paper's funnel, stays valid for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .compiled import jit, jit_inline
from .vmath import vsincos

__all__ = [
    "Reference",
    "Sines",
    "MultiSine",
    "SmoothRandom",
    "SINES",
    "WAYPOINTS",
    "evaluate_reference",
    "reference_lanes",
    "REFERENCE_NAMES",
]

SINES, WAYPOINTS = 0, 1


@jit_inline
def evaluate_reference(kind, c, b, i, t):
    """``(yd, ẏd, ÿd)`` of output ``i`` of env ``b`` at time ``t`` (scalar), from the episode
    coefficients ``c (n, 2, L)`` (indexed in place: no view per env, see
    :func:`nsmooth_envs.integrate.load_lanes`)."""
    if kind == SINES:
        y, y_dot, y_ddot = c[b, i, 0], 0.0, 0.0
        for k in range((c.shape[2] - 1) // 3):
            y, y_dot, y_ddot = _add_sine(
                y, y_dot, y_ddot, c[b, i, 1 + 3 * k], c[b, i, 2 + 3 * k], c[b, i, 3 + 3 * k], t
            )
        return y, y_dot, y_ddot
    period, n_knots = c[b, i, 0], c.shape[2] - 1
    u = t / period
    j = int(math.floor(u))
    if j >= n_knots - 1:
        return c[b, i, n_knots], 0.0, 0.0
    if j < 0:
        return c[b, i, 1], 0.0, 0.0
    tau = u - j
    step = c[b, i, 2 + j] - c[b, i, 1 + j]
    s = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    s1 = 30.0 * tau * tau * (1.0 - tau) * (1.0 - tau)
    s2 = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return c[b, i, 1 + j] + step * s, step * s1 / period, step * s2 / (period * period)


@jit_inline
def _add_sine(y, y_dot, y_ddot, amp, omega, phase, t):
    """``(yd, ẏd, ÿd)`` plus the term ``amp sin(omega t + phase)`` and its derivatives."""
    s, co = vsincos(omega * t + phase)
    return y + amp * s, y_dot + amp * omega * co, y_ddot - amp * omega * omega * s


@jit_inline
def reference_lanes(kind, c, rows, m, times, stride, out, coef):
    """:func:`evaluate_reference` for both outputs of lanes ``j < m`` (env ``rows[j]`` at
    ``times[j]``) into the flat fields-first block ``out``: field ``3 i + d`` holds output
    ``i``'s ``d``-th derivative.

    For sines the lanes' coefficients are first copied into the fields-first block ``coef``
    (``c.shape[1] * c.shape[2]`` fields): an indexed read ``c[rows[j], ...]`` inside the loop over
    the lanes would keep LLVM from vectorizing it (3x slower at 4096 envs). The arithmetic is
    that of :func:`evaluate_reference`.
    """
    if kind == SINES:
        width = c.shape[2]
        for i in range(2):
            for f in range(width):
                base = (i * width + f) * stride
                for j in range(m):
                    coef[base + j] = c[rows[j], i, f]
        for i in range(2):
            y, y_dot, y_ddot = 3 * i * stride, (3 * i + 1) * stride, (3 * i + 2) * stride
            offset = i * width * stride
            for j in range(m):
                out[y + j], out[y_dot + j], out[y_ddot + j] = coef[offset + j], 0.0, 0.0
            for k in range((width - 1) // 3):
                amp, omega, phase = (
                    offset + (1 + 3 * k) * stride,
                    offset + (2 + 3 * k) * stride,
                    offset + (3 + 3 * k) * stride,
                )
                for j in range(m):
                    out[y + j], out[y_dot + j], out[y_ddot + j] = _add_sine(
                        out[y + j],
                        out[y_dot + j],
                        out[y_ddot + j],
                        coef[amp + j],
                        coef[omega + j],
                        coef[phase + j],
                        times[j],
                    )
        return
    for i in range(2):
        for j in range(m):
            value = evaluate_reference(kind, c, rows[j], i, times[j])
            out[3 * i * stride + j], out[(3 * i + 1) * stride + j], out[(3 * i + 2) * stride + j] = value


@jit
def _evaluate_grid(kind, coefficients, times):
    out = np.empty((3, times.shape[0], coefficients.shape[1]))
    for k in range(times.shape[0]):
        for i in range(coefficients.shape[1]):
            out[0, k, i], out[1, k, i], out[2, k, i] = evaluate_reference(kind, coefficients, 0, i, times[k])
    return out


class Reference:
    """Base class: a family of trajectories, one sample per episode.

    :attr kind: ``SINES`` or ``WAYPOINTS`` (how the kernels read the coefficients)
    :attr random: whether :meth:`sample` uses the generator
    """

    kind: int = SINES
    random: bool = False

    def sample(self, rng: np.random.Generator, duration: float) -> np.ndarray:
        """Coefficients ``(2, L)`` for one episode of ``duration`` seconds."""
        raise NotImplementedError

    def evaluate(self, t: np.ndarray, coefficients: np.ndarray | None = None):
        """``(yd, ẏd, ÿd)``, each ``(len(t), 2)``, at times ``t`` (s).

        :param coefficients: a sample from :meth:`sample`; may be omitted for a fixed reference
        """
        if coefficients is None:
            if self.random:
                raise ValueError(f"{self!r} is random: pass coefficients=ref.sample(rng, T)")
            coefficients = self.sample(np.random.default_rng(0), 0.0)
        times = np.atleast_1d(np.asarray(t, dtype=np.float64))
        return tuple(_evaluate_grid(self.kind, np.asarray(coefficients, np.float64)[None], times))


def _per_output(value, name: str) -> np.ndarray:
    """A scalar, ``(2,)`` or ``(2, K)`` value as a finite ``(2, K)`` array."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim < 2:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2 or arr.shape[0] not in (1, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, scalar, (2,) or (2, K); got {value!r}")
    return np.broadcast_to(arr, (2, arr.shape[1]))


@dataclass(frozen=True)
class Sines(Reference):
    """``yd_i = offset_i + Σ_k A_ik sin(ω_ik t + φ_ik)``; a scalar or ``(2,)`` or ``(2, K)``.

    The paper: pendulum ``A = (0.5, 0.4)``, ``ω = (2π, π)``; Scorbot ``A = 0.1``,
    ``ω = 2.5132`` rad/s on both joints.
    """

    amplitude: tuple | float
    omega: tuple | float
    phase: tuple | float = 0.0
    offset: tuple | float = 0.0

    def sample(self, rng: np.random.Generator, duration: float) -> np.ndarray:
        """The ``SINES`` coefficients ``(2, 1 + 3K)`` of the fixed sines (``rng`` is unused)."""
        amp = _per_output(self.amplitude, "amplitude")
        k = amp.shape[1]
        omega = np.broadcast_to(_per_output(self.omega, "omega"), (2, k))
        phase = np.broadcast_to(_per_output(self.phase, "phase"), (2, k))
        offset = np.broadcast_to(np.asarray(self.offset, float), (2,))
        triples = np.stack([amp, omega, phase], axis=-1).reshape(2, 3 * k)
        return np.concatenate([offset[:, None], triples], axis=1)


@dataclass(frozen=True)
class MultiSine(Reference):
    """A random sum of ``n_components`` sines per output, starting at ``yd(0) = 0``.

    Amplitudes are positive weights normalised to sum to ``amplitude`` (so ``|yd| ≤ 2
    amplitude``), frequencies uniform in ``omega_range`` (rad/s), phases uniform.
    """

    amplitude: tuple | float
    omega_range: tuple[float, float]
    n_components: int = 3
    random = True

    def sample(self, rng: np.random.Generator, duration: float) -> np.ndarray:
        """``n_components`` sines per output drawn from ``rng``: coefficients ``(2, 1 + 3K)``,
        the offset chosen so that ``yd(0) = 0`` (``duration`` is unused)."""
        k = self.n_components
        weights = rng.uniform(0.2, 1.0, size=(2, k))
        amp = weights / weights.sum(axis=1, keepdims=True) * _per_output(self.amplitude, "amplitude")
        omega = rng.uniform(*self.omega_range, size=(2, k))
        phase = rng.uniform(0.0, 2.0 * np.pi, size=(2, k))
        offset = -(amp * np.sin(phase)).sum(axis=1)
        triples = np.stack([amp, omega, phase], axis=-1).reshape(2, 3 * k)
        return np.concatenate([offset[:, None], triples], axis=1)


@dataclass(frozen=True)
class SmoothRandom(Reference):
    """Random waypoints uniform in ``±amplitude`` every ``segment_seconds``, joined by quintic
    smoothsteps (zero velocity and acceleration at each waypoint); the first waypoint is 0."""

    amplitude: tuple | float
    segment_seconds: float = 1.0
    kind = WAYPOINTS
    random = True

    def sample(self, rng: np.random.Generator, duration: float) -> np.ndarray:
        """Waypoints covering ``duration`` seconds (and one segment more) drawn from ``rng``:
        the ``WAYPOINTS`` coefficients ``(2, 1 + n)``, ``[segment_seconds, 0, y1, y2, ...]``."""
        if not self.segment_seconds > 0:
            raise ValueError(f"segment_seconds must be > 0, got {self.segment_seconds}")
        n = int(math.ceil(duration / self.segment_seconds)) + 2
        amp = _per_output(self.amplitude, "amplitude")[:, :1]
        knots = rng.uniform(-1.0, 1.0, size=(2, n)) * amp
        knots[:, 0] = 0.0
        return np.concatenate([np.full((2, 1), float(self.segment_seconds)), knots], axis=1)


REFERENCE_NAMES = ("paper", "multisine", "smooth_random")
"""Names a plant's ``PlantSpec.make_reference`` takes: its paper scenario and its random families."""
