"""Approximators of the unknown dynamics (SPEC §6): CMAC fields, echo-state reservoir, CESN."""

from .cesn import CESN, CESNState
from .cmac import CMAC, ReceptiveFields
from .esn import EchoStateReservoir

__all__ = ["CESN", "CESNState", "CMAC", "ReceptiveFields", "EchoStateReservoir"]
