"""CMAC receptive fields (docs/model.md#cmac, eqs 16–18), the linear readout and its adaptive law.

Block ``k`` of a network with inputs ``x_j`` fires ``b_k = Π_j exp(−(x_j − m_jk)² / v_jk²)``;
the feature vector is ``Θ = [b_1 … b_nc]``. [A12]: ``nb = nc = 8`` blocks per network, centres
evenly spaced over the expected range of each input, widths equal to the spacing.
The pure-CMAC baseline reads ``y = Ŵᵀ Θ`` (so it differs from CESN only by the reservoir).
The functions are compiled and inlined into the DSC kernel (:mod:`nsmooth.controllers.dsc.kernel`); they
also run from Python on arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsmooth_envs.compiled import jit_inline
from nsmooth_envs.vmath import vexp_floored

__all__ = ["ReceptiveFields", "rbf_features", "readout", "adapt_weights"]


@jit_inline
def rbf_features(x, n_inputs, centres, widths, out):
    """``out[k] = exp(−Σ_j ((x_j − m_jk) / v_jk)²)`` for the first ``n_inputs`` inputs.

    :param x: inputs ``(≥ n_inputs,)``
    :param centres: ``(≥ n_inputs, nc)``
    :param widths: ``(≥ n_inputs, nc)``
    :param out: ``(nc,)``, written
    """
    for k in range(out.shape[0]):
        s = 0.0
        for j in range(n_inputs):
            d = (x[j] - centres[j, k]) / widths[j, k]
            s += d * d
        out[k] = vexp_floored(-s)  # call-free (nsmooth_envs.vmath)


@jit_inline
def readout(w, chi):
    """``Ŵᵀ χ``."""
    y = 0.0
    for k in range(w.shape[0]):
        y += w[k] * chi[k]
    return y


@jit_inline
def adapt_weights(w, chi, drive, gain, leak, h):
    """One step of ``Ŵ' = Γ (drive · χ − kw Ŵ)``, semi-implicit in the leakage term:
    ``Ŵ ← (Ŵ + h Γ drive χ) / (1 + h Γ kw)`` (stable for any ``h Γ kw > 0``, exact as h → 0)."""
    hg = h * gain
    scale = 1.0 / (1.0 + hg * leak)
    for k in range(w.shape[0]):
        w[k] = (w[k] + hg * drive * chi[k]) * scale


@dataclass(frozen=True)
class ReceptiveFields:
    """Gaussian CMAC blocks over ``len(ranges)`` inputs ([A12]).

    :param ranges: half-width of the expected range of each input (centres span ``±range``)
    :param n_blocks: blocks (= features) per network, ``nb = nc = 8`` [A12]
    """

    ranges: tuple[float, ...]
    n_blocks: int = 8

    def __post_init__(self) -> None:
        if self.n_blocks < 2 or any(not r > 0 for r in self.ranges):
            raise ValueError(f"need n_blocks >= 2 and ranges > 0, got {self.n_blocks}, {self.ranges}")

    @property
    def n_inputs(self) -> int:
        """Inputs of the network (``len(ranges)``)."""
        return len(self.ranges)

    @property
    def centres(self) -> np.ndarray:
        """``(n_inputs, n_blocks)``: evenly spaced over ``±range`` per input."""
        return np.stack([np.linspace(-r, r, self.n_blocks) for r in self.ranges])

    @property
    def widths(self) -> np.ndarray:
        """``(n_inputs, n_blocks)``: the centre spacing [A12]."""
        return np.repeat(
            2.0 * np.asarray(self.ranges, float)[:, None] / (self.n_blocks - 1), self.n_blocks, axis=1
        )
