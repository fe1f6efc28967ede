"""CESN: CMAC receptive fields → leaky echo-state reservoir → linear readout (SPEC §6).

``Θ = fields(x)``, ``X ← reservoir(X, Θ, y)``, ``χ = X``, ``y = Ŵᵀ χ``; the readout adapts online
with the same leaky law as the CMAC (:func:`~controllers.approximators.cmac.adapt_weights`). State
per env: reservoir ``X (N,)``, previous readout ``y`` and weights ``Ŵ (N,)``.
"""

from __future__ import annotations

import numpy as np

from .cmac import ReceptiveFields, _adapt_rows
from .esn import EchoStateReservoir

__all__ = ["CESN", "CESNState"]


class CESNState:
    """Per-env state of a batch of CESNs: ``x (n, N)``, ``y (n,)``, ``w (n, N)``."""

    def __init__(self, n: int, size: int) -> None:
        self.x, self.y, self.w = np.zeros((n, size)), np.zeros(n), np.zeros((n, size))


class CESN:
    """A batch of CESN approximators sharing fields and reservoir weights.

    :param fields: receptive fields (the CMAC front end)
    :param reservoir: the echo-state reservoir (its ``n_inputs`` must equal ``fields.n_blocks``)
    """

    def __init__(self, fields: ReceptiveFields, reservoir: EchoStateReservoir) -> None:
        if reservoir.n_inputs != fields.n_blocks:
            raise ValueError(f"reservoir takes {reservoir.n_inputs} inputs, fields give {fields.n_blocks}")
        self.fields, self.reservoir = fields, reservoir
        self.n_features = reservoir.size

    def initial_state(self, n: int) -> CESNState:
        """X(0) = 0, y = 0 and Ŵ(0) = 0 (SPEC §6: Ŵ(0) = χᵀ yd(0) = 0 here)."""
        return CESNState(n, self.reservoir.size)

    def regressor(self, x: np.ndarray, state: CESNState) -> np.ndarray:
        """Advance the reservoirs with inputs ``x (n, n_inputs)``; return χ = X and set
        ``state.y = Ŵᵀχ``."""
        theta = self.fields.features(x)
        self.reservoir.step(state.x, theta, state.y)
        state.y[:] = np.einsum("nk,nk->n", state.w, state.x)
        return state.x.copy()

    def adapt(self, state: CESNState, chi: np.ndarray, drive: np.ndarray, gain: float,
              leak: float, h: float) -> None:  # fmt: skip
        """In-place readout update ``Ŵ' = Γ (drive χ − kw Ŵ)`` (semi-implicit, see cmac)."""
        _adapt_rows(state.w, np.ascontiguousarray(chi), np.ascontiguousarray(drive, dtype=np.float64),
                    float(gain), float(leak), float(h))  # fmt: skip
