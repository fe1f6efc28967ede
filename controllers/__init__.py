"""The paper's controllers as policies (``predict`` like stable-baselines3).

For now: the funnel-unaware PD baseline. The BLF/QLF-DSC-CESN variants come with the
controllers issue; they will speak the same protocol.
"""

from .classical import PD, ZeroTorque

__all__ = ["PD", "ZeroTorque"]
