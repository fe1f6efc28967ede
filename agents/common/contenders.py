"""The contenders every application runs: the controllers by name (checked), the ones
``nsmooth compare`` leaves out by default and why, and how a name becomes a policy factory."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from nsmooth import controllers

__all__ = [
    "PolicyFactory",
    "EXCLUDED",
    "default_controllers",
    "controller_factory",
    "POLICY_FACTORIES",
    "contender_names",
]


PolicyFactory = Callable[[Any], Any]
"""``factory(env) -> policy`` (a controller, an SB3 model ...)."""


EXCLUDED: dict[str, str] = {
    "NMPC": "an oracle that the env waits for (not real time): in nsmooth benchmark instead",
    "PD": "naive (PID without its integral)",
    "zero": "naive (no torque: the plant falls)",
}
"""Names :func:`nsmooth.controllers.available` lists that ``nsmooth compare`` leaves out by default
(``--variants`` still takes them), and why."""


def default_controllers() -> list[str]:
    """The controllers' rows of ``nsmooth compare``: every name :func:`nsmooth.controllers.available`
    lists (the paper's variants, then the baselines), but :data:`EXCLUDED`."""
    return [name for name in controllers.available() if name not in EXCLUDED]


def controller_factory(name: str) -> PolicyFactory:
    """``nsmooth.controllers.make(name, env)``; the paper variants in safe mode, so that one diverging
    env of a Monte-Carlo batch is marked failed (zero torque, flagged) and the others go on."""
    if name in controllers.VARIANTS:
        return lambda env: controllers.make(name, env, safe_mode=True)
    return lambda env: controllers.make(name, env)


POLICY_FACTORIES: dict[str, PolicyFactory] = {
    name: controller_factory(name) for name in default_controllers()
}
"""The default controllers' rows of ``nsmooth compare`` (:func:`default_controllers`)."""


def contender_names(names: Sequence[str] | None = None) -> list[str]:
    """The contenders: ``names`` (checked) or every name :func:`nsmooth.controllers.available` lists now.

    :raises ValueError: an unknown name (the message lists the available ones), or none given
    """
    available = controllers.available()
    if names is None:
        return list(available)
    names = list(names)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown contender(s) {', '.join(unknown)}; available: {', '.join(available)}")
    if not names or len(set(names)) != len(names):
        raise ValueError(f"need one or more distinct contenders, got {names}")
    return names
