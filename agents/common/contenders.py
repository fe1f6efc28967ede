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
    "benchmark_names",
    "HOW_TUNED",
    "how_tuned",
    "ESTIMATED",
    "KF",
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


ESTIMATED = ("LQR", "PID-DZ", "CT-FF", "BLF-CESN-WO")
"""The contenders the benchmark also runs behind the state estimator, as ``NAME+KF``
(``nsmooth.controllers.make(NAME, env, estimator="kalman")``): the fielded ones and the paper's
best, so that a gain under a sensor or a delay is read as the estimator's or the law's."""
KF = "+KF"
"""The suffix of a contender behind the state estimator."""


def controller_factory(name: str) -> PolicyFactory:
    """``nsmooth.controllers.make(name, env)`` (``NAME+KF``: behind the state estimator); the paper
    variants in safe mode, so that one diverging env of a Monte-Carlo batch is marked failed (zero
    torque, flagged) and the others go on."""
    base, extra = (name[: -len(KF)], {"estimator": "kalman"}) if name.endswith(KF) else (name, {})
    if base in controllers.VARIANTS:
        return lambda env: controllers.make(base, env, safe_mode=True, **extra)
    return lambda env: controllers.make(base, env, **extra)


_TUNED = (
    "tuned by `benchmarks/tune_classical.py` on the TUNING scenario (nominal plant, e(0) within 80 % of the "
    "funnel, seeds 0–15; no benchmark episode), optuna TPE, 40 trials, objective: violating episodes, "
    "chattering as all violating, then RMS and torque effort"
)
HOW_TUNED: dict[str, str] = {
    **dict.fromkeys(
        (
            "QLF-CMAC-WO",
            "QLF-CESN-WO",
            "QLF-CESN-WF",
            "QLF-CESN-WDF",
            "BLF-CESN-WO",
            "BLF-CESN-WF",
            "BLF-CESN-WDF",
        ),
        "the paper's gains and the readings of what it leaves out (docs/paper.md#a10): no search",
    ),
    **dict.fromkeys(("PID-DZ", "CT-FF", "LQR", "FUNNEL-CT-KF"), _TUNED),
    **dict.fromkeys(("PID", "CT-PD", "PD", "zero"), "naive baseline, hand-set gains: no search"),
    "NMPC": "no gains to tune: the nominal model, the funnel as a constraint (an offline oracle)",
}
"""How each contender's gains were set, and on what (a leaderboard row's note). ``NAME+KF``: its
inner contender's, behind the estimator at its defaults (docs/controllers.md#estimation)."""


def how_tuned(name: str) -> str:
    """The leaderboard note on how contender ``name`` was tuned (empty: not one of ours)."""
    base = name[: -len(KF)] if name.endswith(KF) else name
    note = HOW_TUNED.get(base, "")
    return f"{note}; behind the state estimator at its defaults" if note and base != name else note


def benchmark_names() -> list[str]:
    """Every contender ``nsmooth benchmark`` runs by default: the names
    :func:`nsmooth.controllers.available` lists, then :data:`ESTIMATED` behind the estimator."""
    return [*controllers.available(), *(f"{name}{KF}" for name in ESTIMATED)]


POLICY_FACTORIES: dict[str, PolicyFactory] = {
    name: controller_factory(name) for name in default_controllers()
}
"""The default controllers' rows of ``nsmooth compare`` (:func:`default_controllers`)."""


def contender_names(names: Sequence[str] | None = None) -> list[str]:
    """The contenders: ``names`` (checked) or every name :func:`benchmark_names` lists now.

    :raises ValueError: an unknown name (the message lists the available ones), or none given
    """
    available = benchmark_names()
    if names is None:
        return list(available)
    names = list(names)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ValueError(f"unknown contender(s) {', '.join(unknown)}; available: {', '.join(available)}")
    if not names or len(set(names)) != len(names):
        raise ValueError(f"need one or more distinct contenders, got {names}")
    return names
