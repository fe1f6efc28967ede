"""CMAC receptive fields (SPEC §6, eqs 16–18) and the pure-CMAC approximator.

Block ``k`` of a network with inputs ``x_j`` fires ``b_k = Π_j exp(−(x_j − m_jk)² / v_jk²)``;
the feature vector is ``Θ = [b_1 … b_nc]``. [A12]: ``nb = nc = 8`` blocks per network, centres
evenly spaced over the expected range of each input, widths equal to the spacing.
The pure-CMAC baseline reads ``y = Ŵᵀ Θ`` (so it differs from CESN only by the reservoir).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsmooth_envs.compiled import jit, jit_inline
from nsmooth_envs.vmath import vexp_floored

__all__ = ["ReceptiveFields", "CMAC", "rbf_features", "readout", "adapt_weights"]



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


@jit
def _features_rows(x, n_inputs, centres, widths, out):
    for b in range(x.shape[0]):
        rbf_features(x[b], n_inputs, centres, widths, out[b])


@jit
def _adapt_rows(w, chi, drive, gain, leak, h):
    for b in range(w.shape[0]):
        adapt_weights(w[b], chi[b], drive[b], gain, leak, h)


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
        return len(self.ranges)

    @property
    def centres(self) -> np.ndarray:
        """``(n_inputs, n_blocks)``: evenly spaced over ``±range`` per input."""
        return np.stack([np.linspace(-r, r, self.n_blocks) for r in self.ranges])

    @property
    def widths(self) -> np.ndarray:
        """``(n_inputs, n_blocks)``: the centre spacing [A12]."""
        return np.repeat(2.0 * np.asarray(self.ranges, float)[:, None] / (self.n_blocks - 1),
                         self.n_blocks, axis=1)  # fmt: skip

    def features(self, x: np.ndarray) -> np.ndarray:
        """Θ for a batch ``x`` of shape ``(n, n_inputs)`` → ``(n, n_blocks)``."""
        x = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float64)
        if x.shape[1] != self.n_inputs:
            raise ValueError(f"expected {self.n_inputs} inputs, got shape {x.shape}")
        out = np.empty((x.shape[0], self.n_blocks))
        _features_rows(x, self.n_inputs, self.centres, self.widths, out)
        return out


class CMAC:
    """Pure CMAC approximator ``y = ŴᵀΘ`` with the leaky adaptive law; state is ``Ŵ (n, nc)``.

    :param fields: the receptive fields
    """

    def __init__(self, fields: ReceptiveFields) -> None:
        self.fields = fields
        self.n_features = fields.n_blocks

    def initial_state(self, n: int) -> np.ndarray:
        """Ŵ(0) = 0 for ``n`` envs."""
        return np.zeros((n, self.n_features))

    def regressor(self, x: np.ndarray, state: np.ndarray | None = None) -> np.ndarray:
        """χ = Θ(x) (the CMAC keeps no internal dynamics)."""
        return self.fields.features(x)

    def adapt(self, w: np.ndarray, chi: np.ndarray, drive: np.ndarray, gain: float, leak: float,
              h: float) -> None:  # fmt: skip
        """In-place ``Ŵ`` update, see :func:`adapt_weights`."""
        _adapt_rows(w, np.ascontiguousarray(chi), np.ascontiguousarray(drive, dtype=np.float64),
                    float(gain), float(leak), float(h))  # fmt: skip
