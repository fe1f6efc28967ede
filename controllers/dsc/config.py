"""Gains and configuration of the dynamic surface controller (docs/model.md#dsc, #variants), the paper's gain
sets
per plant, and the per-joint constants its compiled kernel reads.

Per-plant tables (:data:`PAPER_GAINS`, :data:`INPUT_RANGES`) are read through
:func:`nsmooth_envs.plants.per_plant`: a plant without an entry is refused by name.

The kernel takes one joint's constants as a row of floats: :class:`JointConstants` flattened by
:func:`nsmooth_envs.params.flatten`, whose offsets :func:`nsmooth_envs.params.offsets` derives
from the same dataclass (:func:`nsmooth.controllers.dsc.law.load_constants` reads them by name). The
behaviour switches are one int per name of :class:`Switches`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from nsmooth_envs.params import flatten
from nsmooth_envs.plants import per_plant

from ..base import NominalPlant

__all__ = [
    "DSCGains",
    "DSCConfig",
    "PENDULUM_GAINS",
    "SCORBOT_GAINS",
    "SCORBOT_QLF_GAINS",
    "PAPER_GAINS",
    "INPUT_RANGES",
    "paper_gains",
    "input_ranges",
    "JointConstants",
    "Switches",
    "SWITCHES",
    "joint_constants",
    "switches",
]

_PAIR = tuple[float, float]


@dataclass(frozen=True)
class DSCGains:
    """Design gains per joint ``(joint 1, joint 2)``; the paper's name in brackets (docs/model.md#gains).

    :param c1: step-1 gain [c_i1]
    :param c2: step-2 gain [c_i2]
    :param gamma1: step-1 readout adaptation rate [Γ_i1; A10: not given, 0.01]
    :param gamma2: step-2 readout adaptation rate [Γ_i2]
    :param kappa1: step-1 robust-term boundary [κ_i1; A10: 0.1]
    :param kappa2: step-2 robust-term boundary [κ_i2]
    :param gamma_rho1: ρ̂1 adaptation rate [γρ; A10: 1]
    :param gamma_rho2: ρ̂2 adaptation rate [γρ; A10: 1]
    :param kw1: Ŵ1 leakage [A10: 0.01]
    :param kw2: Ŵ2 leakage [A10: 0.01]
    :param k_rho1: ρ̂1 leakage [A10: 0.5]
    :param k_rho2: ρ̂2 leakage [A10: 0.5]
    :param Ts: first-order filter time constant, s [Ts; A9 for the Scorbot]
    """

    c1: _PAIR = (5.0, 5.0)
    c2: _PAIR = (10.0, 10.0)
    gamma1: _PAIR = (0.01, 0.01)
    gamma2: _PAIR = (1.0, 1.0)
    kappa1: _PAIR = (0.1, 0.1)
    kappa2: _PAIR = (0.1, 0.1)
    gamma_rho1: _PAIR = (1.0, 1.0)
    gamma_rho2: _PAIR = (1.0, 1.0)
    kw1: _PAIR = (0.01, 0.01)
    kw2: _PAIR = (0.01, 0.01)
    k_rho1: _PAIR = (0.5, 0.5)
    k_rho2: _PAIR = (0.5, 0.5)
    Ts: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != "Ts":
                value = tuple(float(v) for v in np.broadcast_to(np.asarray(value, float), (2,)))
                object.__setattr__(self, f.name, value)
            values = np.atleast_1d(np.asarray(value, float))
            if not np.all(np.isfinite(values)):
                raise ValueError(f"gain {f.name} must be finite, got {value}")
        if not self.Ts > 0:
            raise ValueError(f"filter time constant Ts must be > 0 s, got {self.Ts}")
        for name in ("c1", "c2", "kappa1", "kappa2"):
            if min(getattr(self, name)) <= 0:
                raise ValueError(f"gain {name} must be > 0, got {getattr(self, name)}")
        for f in fields(self):
            if f.name != "Ts" and min(getattr(self, f.name)) < 0:
                raise ValueError(f"gain {f.name} must be >= 0, got {getattr(self, f.name)}")


PENDULUM_GAINS = DSCGains()
"""The paper's pendulum gains (docs/model.md#gains: c·1 = 5, c·2 = 10, Γ·2 = 1, κ·2 = 0.1, Ts = 0.01 s;
[A10])."""

SCORBOT_GAINS = DSCGains(c1=(1.0, 0.5), c2=(0.1, 0.1), gamma2=(0.2, 0.1), kappa2=(0.001, 0.001), Ts=0.002)
"""The paper's Scorbot gains (docs/model.md#gains; Ts = "2" read as 2 ms [A9]; the rest [A10])."""

SCORBOT_QLF_GAINS = replace(SCORBOT_GAINS, c1=(100.0, 50.0), c2=(5.0, 5.0))
"""The paper's Scorbot QLF comparison gains (c11 = 100, c21 = 50, c·2 = 5)."""

PAPER_GAINS: dict[str, dict[str, DSCGains]] = {
    "pendulum": {"BLF": PENDULUM_GAINS, "QLF": PENDULUM_GAINS},
    "scorbot": {"BLF": SCORBOT_GAINS, "QLF": SCORBOT_QLF_GAINS},
}
"""The paper's gains per plant and Lyapunov choice (docs/model.md#gains)."""

INPUT_RANGES: dict[str, tuple[float, float]] = {"pendulum": (1.0, 4.0), "scorbot": (0.3, 1.0)}
"""CMAC input ranges (position rad, velocity rad/s) per plant [A12: "the expected range"]."""


def paper_gains(plant: str, lyapunov: str) -> DSCGains:
    """The paper's gains for ``plant`` and ``lyapunov`` (``"BLF"`` or ``"QLF"``).

    :raises ValueError: for a plant without paper gains (named, with the known ones)
    """
    return per_plant(PAPER_GAINS, plant, "paper gains")[lyapunov]


@dataclass(frozen=True)
class DSCConfig:
    """One configuration of the controller; the seven paper variants differ only in the first
    four fields (:mod:`nsmooth.controllers.variants`).

    :param lyapunov: ``"BLF"`` (the paper) or ``"QLF"`` (the paper's baseline)
    :param approximator: ``"CESN"`` or ``"CMAC"``
    :param friction_compensation: adaptive static friction model (*-WF, *-WDF) [A14]
    :param deadzone_compensation: smooth deadzone inverse with the nominal deadzone (*-WDF)
    :param gains: :class:`DSCGains` (default: the paper's for the plant)
    :param compensate_delay: look ahead also over the plant's known actuation delay
        (``NominalPlant.action_delay`` whole periods more than ``prediction``) [A16]
    :param prediction: fraction of a sample the law looks ahead (0.5: half-sample prediction,
        0: plain zero-order-hold sampling) [A11]
    :param xi_max: clamp of ξ inside the BLF formulas [A8]
    :param robust_sign: ``True``: step-1 robust term with ``sgn(e)`` [A8]; ``False``: literal
    :param rho1_max: projection bound of ρ̂1, rad/s (ours, see :mod:`nsmooth.controllers.dsc`; ``inf``:
        the paper's law, only ρ̂1 ≥ 0)
    :param rho2_max: projection bound of ρ̂2, rad/s² (``inf``: the paper's law)
    :param friction_gain: Γf of the friction estimate (docs/model.md#variants: 1)
    :param friction_leak: σf (0.01)
    :param friction_eps: εv of ``tanh(v/εv)`` in φ, rad/s (0.01)
    :param friction_init: ``"nominal"`` (θ̂(0) = [Tc, Ts − Tc, Tv] of the nominal plant) or ``"zero"``
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (docs/model.md#nonsmooth: 0.5)
    :param reservoir_size: N (20), :class:`~nsmooth.controllers.approximators.esn.EchoStateReservoir`
    :param leak: β (0.7)
    :param wd_scale: σmax(Wd) / β (< 1)
    :param reservoir_seed: seed of the reservoir weights
    :param n_blocks: CMAC blocks per network (8) [A12]
    :param input_ranges: CMAC range (position rad, velocity rad/s); ``None``: per plant
        (:data:`INPUT_RANGES`)
    :param freeze_adaptation: hold Ŵ, ρ̂ while the torque saturates or ξ ≥ ``xi_max`` (ours)
    :param gravity_compensation: add the nominal holding torque (gravity, the pendulum's spring)
        at the predicted angles to the command (ours, off: the paper leaves all of f to the
        approximator; on the arm it stops the free fall of the first ~0.1 s that random
        initial errors above the reference suffer)
    :param safe_mode: on a non-finite internal state output zero torque for that env, flag it in
        :attr:`~nsmooth.controllers.dsc.DSCState.fault` and restart its controller state, instead of raising
    """

    lyapunov: str = "BLF"
    approximator: str = "CESN"
    friction_compensation: bool = False
    deadzone_compensation: bool = False
    gains: DSCGains = field(default_factory=DSCGains)
    prediction: float = 0.5
    compensate_delay: bool = True
    xi_max: float = 0.999
    robust_sign: bool = True
    rho1_max: float = 1.0
    rho2_max: float = math.inf
    friction_gain: float = 1.0
    friction_leak: float = 0.01
    friction_eps: float = 0.01
    friction_init: str = "nominal"
    deadzone_eps: float = 0.5
    reservoir_size: int = 20
    leak: float = 0.7
    wd_scale: float = 0.9
    reservoir_seed: int = 0
    n_blocks: int = 8
    input_ranges: tuple[float, float] | None = None
    safe_mode: bool = False
    freeze_adaptation: bool = True
    gravity_compensation: bool = False

    def __post_init__(self) -> None:
        if self.lyapunov not in ("BLF", "QLF"):
            raise ValueError(f"lyapunov must be 'BLF' or 'QLF', got {self.lyapunov!r}")
        if self.approximator not in ("CESN", "CMAC"):
            raise ValueError(f"approximator must be 'CESN' or 'CMAC', got {self.approximator!r}")
        if self.friction_init not in ("nominal", "zero"):
            raise ValueError(f"friction_init must be 'nominal' or 'zero', got {self.friction_init!r}")
        if not 0.0 <= self.prediction <= 2.0:
            raise ValueError(f"prediction must be in [0, 2] samples, got {self.prediction}")
        if not 0.0 < self.xi_max < 1.0:
            raise ValueError(f"xi_max must be in (0, 1), got {self.xi_max}")
        positive = ("friction_eps", "deadzone_eps", "rho1_max", "rho2_max")
        for name in ("friction_gain", "friction_leak", *positive):
            value = getattr(self, name)
            if not value >= 0 or (name in positive and value == 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not isinstance(self.gains, DSCGains):
            raise TypeError(f"gains must be a DSCGains, got {type(self.gains).__name__}")


def input_ranges(config: DSCConfig, plant: str) -> tuple[float, float]:
    """The CMAC input ranges of ``config``: its own, or the plant's (:data:`INPUT_RANGES`)."""
    if config.input_ranges is not None:
        return config.input_ranges
    return per_plant(INPUT_RANGES, plant, "CMAC input ranges")


# ---- what the compiled kernel reads ------------------------------------------------------------


@dataclass(frozen=True)
class JointConstants:
    """One joint's constants of the compiled law (flattened in this order by
    :func:`nsmooth_envs.params.flatten`; the first twelve are :class:`DSCGains` of the joint).

    :param inertia: nominal inertia ``J = 1/g_i2``, kg·m²
    :param torque_limit: actuator bound, N·m
    :param stribeck_velocity: ``vs`` of the nominal friction, rad/s (in φ, [A14])
    :param dr: nominal deadzone right break point, N·m (and ``dl``, ``mr``, ``ml``)
    :param theta0: θ̂(0) of the friction estimate, N·m, N·m, N·m·s/rad
    """

    c1: float
    c2: float
    gamma1: float
    gamma2: float
    kappa1: float
    kappa2: float
    gamma_rho1: float
    gamma_rho2: float
    kw1: float
    kw2: float
    k_rho1: float
    k_rho2: float
    Ts: float
    rho1_max: float
    rho2_max: float
    inertia: float
    torque_limit: float
    friction_gain: float
    friction_leak: float
    friction_eps: float
    stribeck_velocity: float
    dr: float
    dl: float
    mr: float
    ml: float
    deadzone_eps: float
    xi_max: float
    prediction: float
    leak: float
    theta0: tuple[float, float, float] = (0.0, 0.0, 0.0)


def joint_constants(config: DSCConfig, plant: NominalPlant) -> np.ndarray:
    """The kernel's constants, one flat :class:`JointConstants` row per joint: ``(2, size)``."""
    gains, fr, dz = config.gains, plant.params.friction, plant.params.deadzone
    rows = []
    nominal = config.friction_init == "nominal"
    for i in range(2):
        pairs = {f.name: getattr(gains, f.name)[i] for f in fields(gains) if f.name != "Ts"}
        theta0 = (fr.Tc[i], fr.Ts[i] - fr.Tc[i], fr.Tv[i]) if nominal else (0.0, 0.0, 0.0)
        rows.append(
            flatten(
                JointConstants(
                    **pairs,
                    Ts=gains.Ts,
                    rho1_max=config.rho1_max,
                    rho2_max=config.rho2_max,
                    inertia=plant.inertia[i],
                    torque_limit=plant.torque_limit,
                    friction_gain=config.friction_gain,
                    friction_leak=config.friction_leak,
                    friction_eps=config.friction_eps,
                    stribeck_velocity=fr.vs[i],
                    dr=dz.dr[i],
                    dl=dz.dl[i],
                    mr=dz.mr[i],
                    ml=dz.ml[i],
                    deadzone_eps=config.deadzone_eps,
                    xi_max=config.xi_max,
                    prediction=config.prediction + (plant.action_delay if config.compensate_delay else 0),
                    leak=config.leak,
                    theta0=theta0,
                )
            )
        )
    return np.stack(rows)


@dataclass(frozen=True)
class Switches:
    """The behaviour switches of one configuration; the kernel takes them as an int array in
    this order (:data:`SWITCHES`) and reads them by name (:func:`nsmooth.controllers.dsc.law.load_switches`).

    :param qlf: QLF step 1 (else BLF)
    :param cmac: χ = Θ (else the reservoir state)
    :param friction: friction compensation
    :param deadzone: deadzone inverse
    :param robust_sign: sgn(e) in the BLF robust term [A8]
    :param safe_mode: zero torque and a restart on a non-finite state (else the caller raises)
    :param freeze: freeze the adaptation while saturated or clamped
    :param hold: add the nominal holding torques (gravity compensation)
    """

    qlf: bool
    cmac: bool
    friction: bool
    deadzone: bool
    robust_sign: bool
    safe_mode: bool
    freeze: bool
    hold: bool


SWITCHES = tuple(f.name for f in fields(Switches))
"""The names of the switches, in the order of the kernel's int array."""


def switches(config: DSCConfig) -> np.ndarray:
    """``config``'s :class:`Switches` as the kernel's int64 array (order :data:`SWITCHES`)."""
    on = Switches(
        qlf=config.lyapunov == "QLF",
        cmac=config.approximator == "CMAC",
        friction=config.friction_compensation,
        deadzone=config.deadzone_compensation,
        robust_sign=config.robust_sign,
        safe_mode=config.safe_mode,
        freeze=config.freeze_adaptation,
        hold=config.gravity_compensation,
    )
    return np.array([getattr(on, name) for name in SWITCHES], dtype=np.int64)
