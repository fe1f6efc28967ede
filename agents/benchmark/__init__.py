"""``nsmooth benchmark``: every contender on every scenario of a suite, the leaderboards; and
:func:`benchmark`, the same from Python (:mod:`nsmooth.agents.benchmark.api`)."""

from nsmooth.agents.benchmark.api import benchmark

__all__ = ["benchmark"]
