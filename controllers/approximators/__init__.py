"""Approximators of the unknown dynamics (docs/model.md#cesn): CMAC receptive fields, the leaky echo-state
reservoir, the linear readout and its adaptive law (the leaf functions the DSC law calls; the
CESN is fields → reservoir → readout, the CMAC fields → readout)."""

from .cmac import ReceptiveFields, adapt_weights, rbf_features, readout
from .esn import EchoStateReservoir, ReservoirWeights, reservoir_step

__all__ = [
    "ReceptiveFields",
    "rbf_features",
    "readout",
    "adapt_weights",
    "EchoStateReservoir",
    "ReservoirWeights",
    "reservoir_step",
]
