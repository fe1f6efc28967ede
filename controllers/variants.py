"""The paper's seven variants as configurations of one :class:`~nsmooth.controllers.dsc.DSC`, plus the
funnel-unaware baselines, behind ``make(name, env, **overrides)`` (docs/model.md#variants)."""

from __future__ import annotations

from dataclasses import fields, replace
from typing import Any

from .base import NominalPlant, StatefulPolicy
from .classical import PD, PID, ComputedTorqueFF, ComputedTorquePD, PIDDeadzone, ZeroTorque
from .dsc import DSC, DSCConfig, DSCGains, paper_gains
from .estimation import ESTIMATORS, Estimated
from .funnel_ct import FunnelComputedTorque
from .lqr import LQR
from .oracles import ORACLES, make_oracle

__all__ = ["VARIANTS", "TUNED", "BASELINES", "OURS", "make", "available", "paper_config"]

# name: (lyapunov, approximator, friction compensation, deadzone compensation)   docs/model.md#variants
VARIANTS: dict[str, tuple[str, str, bool, bool]] = {
    "QLF-CMAC-WO": ("QLF", "CMAC", False, False),
    "QLF-CESN-WO": ("QLF", "CESN", False, False),
    "QLF-CESN-WF": ("QLF", "CESN", True, False),
    "QLF-CESN-WDF": ("QLF", "CESN", True, True),
    "BLF-CESN-WO": ("BLF", "CESN", False, False),
    "BLF-CESN-WF": ("BLF", "CESN", True, False),
    "BLF-CESN-WDF": ("BLF", "CESN", True, True),
}

BASELINES: dict[str, type] = {
    "PID-DZ": PIDDeadzone,
    "CT-FF": ComputedTorqueFF,
    "LQR": LQR,
    "PID": PID,
    "CT-PD": ComputedTorquePD,
    "PD": PD,
    "zero": ZeroTorque,
}
"""Controllers that know nothing of the funnel: the fielded classical ones (nominal model,
deadzone inverse, tuned gains), then the naive ones (:mod:`nsmooth.controllers.classical`)."""

OURS: dict[str, type] = {"FUNNEL-CT-KF": FunnelComputedTorque}
"""This project's own contenders (docs/controllers.md#funnel-ct-kf): not in the paper."""

TUNED: dict[str, tuple[str, dict[str, dict[str, tuple[float, float]]]]] = {
    "BLF-CESN-WO-TUNED": (
        "BLF-CESN-WO",
        {
            "pendulum": {
                "c1": (21.21, 21.21),
                "c2": (98.61, 98.61),
                "gamma1": (0.003308, 0.003308),
                "gamma2": (0.1206, 0.1206),
                "kappa1": (0.01602, 0.01602),
                "gamma_rho1": (4.92, 4.92),
                "kappa2": (0.01602, 0.01602),
                "gamma_rho2": (4.92, 4.92),
            },
            "scorbot": {
                "c1": (1.228, 1.228),
                "c2": (87.74, 87.74),
                "gamma1": (0.1001, 0.1001),
                "gamma2": (1.569, 1.569),
                "kappa1": (0.02962, 0.02962),
                "gamma_rho1": (0.8229, 0.8229),
                "kappa2": (0.02962, 0.02962),
                "gamma_rho2": (0.8229, 0.8229),
            },
        },
    )
}
"""Paper variants with their free gains (c1, c2 and the [A10] guesses, docs/paper.md#a10)
searched on the benchmark's tuning scenario by the same search and budget as the fielded
contenders (``benchmarks/tune_classical.py --controllers BLF-CESN-WO --stem blf``;
docs/benchmark/index.md#tuning): ``name: (variant, {plant: gains})``, a row beside the
paper-gain one."""

_VARIANT_FIELDS = {"lyapunov", "approximator", "friction_compensation", "deadzone_compensation"}
_CONFIG_FIELDS = {f.name for f in fields(DSCConfig)} - _VARIANT_FIELDS
_GAIN_FIELDS = {f.name for f in fields(DSCGains)}


def available() -> list[str]:
    """Every name :func:`make` accepts: the seven paper variants, the baselines, the oracles
    (``"LQR"`` and ``"NMPC"`` are listed even without python-control or CasADi; :func:`make`
    then says which extra to install)."""
    return [*VARIANTS, *TUNED, *BASELINES, *OURS, *ORACLES]


def paper_config(name: str, plant: str) -> DSCConfig:
    """The configuration of paper variant ``name`` with the paper's gains for ``plant``
    (:data:`~nsmooth.controllers.dsc.PAPER_GAINS`; a plant without paper gains is refused by name)."""
    lyapunov, approximator, friction, deadzone = VARIANTS[name]
    return DSCConfig(
        lyapunov=lyapunov,
        approximator=approximator,
        friction_compensation=friction,
        deadzone_compensation=deadzone,
        gains=paper_gains(plant, lyapunov),
    )


def make(name: str, env: Any, **overrides: Any) -> StatefulPolicy:
    """Controller ``name`` for ``env`` (an nsmooth env, vector env, SB3 VecEnv or
    :class:`~nsmooth.controllers.base.NominalPlant`), with the paper's defaults for that plant.

    :param overrides: for the paper variants, any :class:`~nsmooth.controllers.dsc.DSCConfig` field
        (``prediction=0``, ``rho1_max=math.inf``, ``gains=DSCGains(...)``) or any
        :class:`~nsmooth.controllers.dsc.DSCGains` field (``c1=(5, 5)``, ``Ts=0.005``); for the
        baselines, their gains (``kp``, ``ki``, ``kd``; the LQR's ``angle_tol``, ``rate_tol``,
        ``torque_tol``) and options (``deadzone_eps``, CT-FF's ``friction_velocity``)
    :param estimator: ``"kalman"`` puts any contender behind the state estimator and delay
        predictor (:class:`~nsmooth.controllers.estimation.Estimated`); ``estimator_options``: its keywords
    :raises ImportError: ``"LQR"`` without python-control (the extra ``control``)
    """
    estimator = overrides.pop("estimator", None)
    if estimator is not None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; available: {', '.join(ESTIMATORS)}")
        options = overrides.pop("estimator_options", None) or {}
        return Estimated(lambda plant: make(name, plant, **overrides), NominalPlant.from_env(env), **options)
    if name in OURS:
        return OURS[name](NominalPlant.from_env(env), name=name, **overrides)
    if name in ORACLES:  # told more than the nominal plant: built from the env itself
        return make_oracle(name, env, **overrides)
    plant = NominalPlant.from_env(env)
    if name in BASELINES:
        return BASELINES[name](plant, name=name, **overrides)
    if name in TUNED:
        variant, per_plant = TUNED[name]
        if plant.name not in per_plant:
            raise ValueError(f"{name} has tuned gains for {', '.join(per_plant)} only, not {plant.name}")
        return _variant(variant, plant, {**per_plant[plant.name], **overrides}, label=name)
    if name not in VARIANTS:
        raise ValueError(f"unknown controller {name!r}; available: {', '.join(available())}")
    return _variant(name, plant, overrides, label=name)


def _variant(name: str, plant: NominalPlant, overrides: dict[str, Any], label: str) -> DSC:
    """Paper variant ``name`` on ``plant`` with ``overrides`` (:func:`make`'s), called ``label``."""
    config = paper_config(name, plant.name)
    unknown = set(overrides) - _CONFIG_FIELDS - _GAIN_FIELDS
    if unknown:
        raise TypeError(
            f"unknown override(s) {sorted(unknown)} for {name}; config fields: "
            f"{sorted(_CONFIG_FIELDS)}; gain fields: {sorted(_GAIN_FIELDS)}"
        )
    gain_overrides = {k: v for k, v in overrides.items() if k in _GAIN_FIELDS}
    config_overrides = {k: v for k, v in overrides.items() if k in _CONFIG_FIELDS}
    gains = config_overrides.pop("gains", config.gains)
    if gain_overrides:
        gains = replace(gains, **gain_overrides)
    return DSC(replace(config, gains=gains, **config_overrides), plant, name=label)
