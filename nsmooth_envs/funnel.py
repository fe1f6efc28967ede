"""Prescribed performance: the funnel the tracking error must stay in (docs/model.md#funnel, eqs 2–9).

Sign convention, written once here and used everywhere:

* tracking error ``e = y − yd`` (output minus reference);
* the funnel is ``lower < e < upper`` with ``lower < 0 < upper``;
* ``xi = e / eta`` with ``eta = upper`` if ``e ≥ 0`` else ``lower``, so ``xi ∈ [0, 1)`` inside;
* ``violation  ⇔  xi ≥ 1  ⇔  e ≥ upper or e ≤ lower`` (on a bound counts as outside);
* ``margin = min(upper − e, e − lower)``: **positive margin = inside**, in rad.

``ψ(t) = (ψ0 − ψss) e^(−a t) + ψss``. The branch is fixed at reset from ``sign(e(0))`` [A6]:
``e(0) ≥ 0`` gives ``upper = ψ, lower = −M ψ``; ``e(0) < 0`` gives ``upper = M ψ, lower = −ψ``.
(The paper says ``e2(0) < 0`` for pendulum 2, but θ2(0) = π/4 and yd2(0) = 0 give e2(0) > 0;
choosing by the actual sign is the only reading with ``xi(0) < 1``.)

All functions are branch-free arithmetic compiled by :func:`nsmooth_envs.compiled.jit`, so the
env kernels and user code (controllers, plots) evaluate the very same expressions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .compiled import jit_inline
from .vmath import vexp

__all__ = ["FunnelParams", "psi", "bounds", "branch_from_error", "xi", "margin", "violation"]


@dataclass(frozen=True)
class FunnelParams:
    """Performance function parameters per output (docs/model.md#funnel); each plant's paper funnel is its
    ``PlantSpec.funnel``.

    :param psi0: ψ(0) per output, rad
    :param psi_ss: steady-state width ψ∞ per output, rad
    :param M: ratio of the narrow side to ψ (the paper's Ml / Mh), in (0, 1]
    :param a: convergence rate, 1/s
    """

    psi0: tuple[float, float]
    psi_ss: tuple[float, float]
    M: float
    a: float

    def __post_init__(self) -> None:
        psi0, psi_ss = np.asarray(self.psi0, float), np.asarray(self.psi_ss, float)
        if psi0.shape != (2,) or psi_ss.shape != (2,):
            raise ValueError(f"psi0 and psi_ss need one value per output (2), got {self!r}")
        if not (np.all(psi_ss > 0) and np.all(psi0 >= psi_ss)):
            raise ValueError(f"the funnel needs psi0 >= psi_ss > 0, got {self!r}")
        if not (np.all(np.isfinite(psi0)) and np.all(np.isfinite(psi_ss)) and np.isfinite(self.a)):
            raise ValueError(f"the funnel's psi0, psi_ss and a must be finite, got {self!r}")
        if not (0 < self.M <= 1) or not (self.a >= 0):
            raise ValueError(f"the funnel needs 0 < M <= 1 and a >= 0, got {self!r}")

    def as_array(self) -> np.ndarray:
        """``(2, 4)`` rows ``[psi0, psi_ss, M, a]`` per output, as the kernels take it."""
        return np.array([[self.psi0[i], self.psi_ss[i], self.M, self.a] for i in range(2)])


@jit_inline
def psi(t, psi0, psi_ss, a):
    """``(ψ(t), ψ̇(t))`` (eq. 2); exp without a call (:func:`nsmooth_envs.vmath.vexp`)."""
    decay = (psi0 - psi_ss) * vexp(-a * t)
    return decay + psi_ss, -a * decay


@jit_inline
def branch_from_error(e0):
    """+1 where ``e(0) ≥ 0`` (wide side up), −1 where ``e(0) < 0`` [A6]."""
    return 2.0 * (e0 >= 0.0) - 1.0


@jit_inline
def bounds(t, branch, psi0, psi_ss, M, a):
    """``(upper, lower, upper_dot, lower_dot)`` at time ``t`` for a branch of ±1 [A6]."""
    value, rate = psi(t, psi0, psi_ss, a)
    up = 0.5 * (1.0 + branch)  # 1 on the e(0) >= 0 branch, 0 on the other
    upper_gain = up + (1.0 - up) * M
    lower_gain = -(up * M + (1.0 - up))
    return upper_gain * value, lower_gain * value, upper_gain * rate, lower_gain * rate


@jit_inline
def xi(e, upper, lower):
    """Normalised error ``e / eta``, ``eta = upper if e ≥ 0 else lower`` (eqs 5–6)."""
    positive = e >= 0.0
    return e / (positive * upper + (1.0 - positive) * lower)


@jit_inline
def margin(e, upper, lower):
    """Distance to the nearest bound, rad: positive inside, zero on a bound, negative outside."""
    return np.minimum(upper - e, e - lower)


@jit_inline
def violation(e, upper, lower):
    """True where the error is on or outside a bound, i.e. ``xi ≥ 1``."""
    return xi(e, upper, lower) >= 1.0
