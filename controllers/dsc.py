"""Dynamic surface control for ``n_i = 2`` with a Lyapunov choice: BLF (the paper) or QLF (SPEC §5).

Per joint ``i`` (subsystem ``x_i1 = q_i``, ``x_i2 = q̇_i``, ``g_i1 = 1``, ``g_i2 = 1/J_i``):

* step 1, error ``e = x1 − yd`` and funnel bound ``η`` (upper if ``e ≥ 0``, else lower; ``η`` has
  the sign of ``e``, so ``ξ = e/η ≥ 0``):

  - **BLF** (10), (32)–(34): ``F1 = ξ / ((1 − ξ²)² η)`` [A7], ``α1 = −c1 ξ η − Ŵ1ᵀχ1 −
    ρ̂1 sgn(e) ξ/(ξ + κ1) + ξ η̇ + ẏd`` [A8: sgn(e) added], ``ρ̂1' = γρ1 (|F1| ξ/(ξ + κ1) − kρ1 ρ̂1)``;
    ξ is clamped at ``xi_max`` (0.999) inside the formulas so that a sampled controller never
    evaluates the barrier past its pole [A8].
  - **QLF**: ``F1 = e``, ``α1 = −c1 e − Ŵ1ᵀχ1 − ρ̂1 e/(|e| + κ1) + ẏd``,
    ``ρ̂1' = γρ1 (e²/(|e| + κ1) − kρ1 ρ̂1)``.
  - ``Ŵ1' = Γ1 (F1 χ1 − kw1 Ŵ1)`` (33).

* first-order filter (26): ``Ts z2' + z2 = α1``, ``z2(0) = α1(0)``; ``S2 = x2 − z2``.
* step 2 (48)–(50): ``ud = J [−c2 S2 − Ŵ2ᵀχ2 − ρ̂2 S2/(|S2| + κ2) − F1 + z2']``,
  ``Ŵ2' = Γ2 (S2 χ2 − kw2 Ŵ2)``, ``ρ̂2' = γρ2 (S2²/(|S2| + κ2) − kρ2 ρ̂2)``.
* compensators (SPEC §7 [A14]): friction ``u = ud + θ̂ᵀφ(x2)``, ``θ̂' = −Γf (g2 S2 φ + σf θ̂)``;
  deadzone: ``u ← deadzone_inverse(u)`` with the nominal deadzone.

**Discretisation** (SPEC [A11]; one control period ``h`` = the env's ``dt``):

* *Half-sample prediction* (``prediction = 0.5``, the default): the env holds the torque over
  ``[t, t + h)`` (zero-order hold, no computation latency), i.e. on average half a sample after
  the measurement. The whole law is evaluated at the state predicted ``τ = prediction · h`` ahead,
  ``â = (x2[k] − x2[k−1]) / h``, ``x̃1 = x1 + τ x2 + τ²/2 â``, ``x̃2 = x2 + τ â``, and at ``t + τ``
  (``yd``, ``ẏd`` by their Taylor series from the observed ``ÿd``; the funnel bounds by their
  observed slopes). ``prediction = 0`` is the plain sampled (ZOH) law.
* *Filter*: exact update of the linear filter over one period with α1 held,
  ``z2 ← α1 + (z2 − α1) e^(−h/Ts)``; the law uses ``z2' = (α1 − z2)/Ts`` at the sample.
* *Adaptive laws*: one step per sample, semi-implicit in the leakage terms
  (``Ŵ ← (Ŵ + hΓ·drive·χ)/(1 + hΓ kw)``, same for ρ̂ and θ̂): stable for any ``h``, exact as h → 0.
  ρ̂1 is projected onto ``[0, rho1_max]``, ρ̂2 onto ``[0, rho2_max]``.
* *Projection of ρ̂1* (ours, ``rho1_max = 1`` rad/s; ``inf`` is the paper's law): ρ̂1 bounds the
  step-1 residual, a velocity (``ẋ1 = x2`` exactly, so it must dominate the virtual-control and
  filter errors). Its equilibrium ``|F1| ξ/((ξ + κ1) kρ1)`` grows like ``1/η``: in the arm's
  5 mrad funnel it reaches ~50 rad/s, the sampled robust term becomes a ±ρ̂1 relay, α1 jumps at
  every zero crossing of e and ``z2'`` turns that into ±40 N·m chattering (67 % of the 1 kHz
  steps saturated on the paper scenario). Projected onto [0, 1 rad/s] the arm saturates in 3
  steps, and the pendulum still holds (0 violations, max ξ 0.91).
* *Adaptation freeze* (ours, ``freeze_adaptation=True``): the BLF analysis assumes ξ < 1 and an
  unsaturated actuator. While the torque saturates or ξ is clamped, Ŵ and ρ̂ are held (a
  standard anti-windup); without it a violation on a randomized arm wound ρ̂1 up to ~10⁵ and the
  arm fell (15 of 200 episodes).
* The approximators advance once per sample (the reservoir is a discrete map, [A13]).

All of it runs in one compiled kernel per call, for any batch size; large batches are split
across threads by row (bitwise the same results).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numba import prange

from nsmooth_envs.compiled import jit, jit_inline, jit_threads, run_rows
from nsmooth_envs.params import flatten
from nsmooth_envs.plants import compiled_plant, plant_holding

from .approximators.cmac import ReceptiveFields, adapt_weights, rbf_features, readout
from .approximators.esn import EchoStateReservoir, reservoir_step
from .base import ArrayState, NominalPlant, StatefulPolicy
from .compensation import deadzone_inverse, friction_adapt, friction_feedforward, friction_regressor

__all__ = ["DSCGains", "DSCConfig", "DSC", "DSCState", "PENDULUM_GAINS", "SCORBOT_GAINS",
           "SCORBOT_QLF_GAINS", "SIGNALS"]  # fmt: skip

_PAIR = tuple[float, float]


def _pair(value: float) -> _PAIR:
    return (float(value), float(value))


@dataclass(frozen=True)
class DSCGains:
    """Design gains per joint ``(joint 1, joint 2)``; the paper's name in brackets (SPEC §5).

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
"""The paper's pendulum gains (SPEC §5: c·1 = 5, c·2 = 10, Γ·2 = 1, κ·2 = 0.1, Ts = 0.01 s; [A10])."""

SCORBOT_GAINS = DSCGains(c1=(1.0, 0.5), c2=(0.1, 0.1), gamma2=(0.2, 0.1), kappa2=(0.001, 0.001),
                         Ts=0.002)  # fmt: skip
"""The paper's Scorbot gains (SPEC §5; Ts = "2" read as 2 ms [A9]; the rest [A10])."""

SCORBOT_QLF_GAINS = replace(SCORBOT_GAINS, c1=(100.0, 50.0), c2=(5.0, 5.0))
"""The paper's Scorbot QLF comparison gains (c11 = 100, c21 = 50, c·2 = 5)."""

# CMAC input ranges (position rad, velocity rad/s) per plant [A12: "the expected range"].
INPUT_RANGES = {"pendulum": (1.0, 4.0), "scorbot": (0.3, 1.0)}


@dataclass(frozen=True)
class DSCConfig:
    """One configuration of the controller; the seven paper variants differ only in the first
    four fields (:mod:`controllers.variants`).

    :param lyapunov: ``"BLF"`` (the paper) or ``"QLF"`` (the paper's baseline)
    :param approximator: ``"CESN"`` or ``"CMAC"``
    :param friction_compensation: adaptive static friction model (*-WF, *-WDF) [A14]
    :param deadzone_compensation: smooth deadzone inverse with the nominal deadzone (*-WDF)
    :param gains: :class:`DSCGains` (default: the paper's for the plant)
    :param prediction: fraction of a sample the law looks ahead (0.5: half-sample prediction,
        0: plain zero-order-hold sampling) [A11]
    :param xi_max: clamp of ξ inside the BLF formulas [A8]
    :param robust_sign: ``True``: step-1 robust term with ``sgn(e)`` [A8]; ``False``: literal
    :param rho1_max: projection bound of ρ̂1, rad/s (ours, see the module docstring; ``inf``:
        the paper's law, only ρ̂1 ≥ 0)
    :param rho2_max: projection bound of ρ̂2, rad/s² (``inf``: the paper's law)
    :param friction_gain: Γf of the friction estimate (SPEC §5 scratch: 1)
    :param friction_leak: σf (0.01)
    :param friction_eps: εv of ``tanh(v/εv)`` in φ, rad/s (0.01)
    :param friction_init: ``"nominal"`` (θ̂(0) = [Tc, Ts − Tc, Tv] of the nominal plant) or ``"zero"``
    :param deadzone_eps: smoothing ε of the deadzone inverse, N·m (SPEC §1: 0.5)
    :param reservoir_size: N (20), :class:`~controllers.approximators.esn.EchoStateReservoir`
    :param leak: β (0.7)
    :param wd_scale: σmax(Wd) / β (< 1)
    :param reservoir_seed: seed of the reservoir weights
    :param n_blocks: CMAC blocks per network (8) [A12]
    :param input_ranges: CMAC range (position rad, velocity rad/s); ``None``: per plant
    :param freeze_adaptation: hold Ŵ, ρ̂ while the torque saturates or ξ ≥ ``xi_max`` (ours)
    :param gravity_compensation: add the nominal holding torque (gravity, the pendulum's spring)
        at the predicted angles to the command (ours, off: the paper leaves all of f to the
        approximator; on the arm it stops the free fall of the first ~0.1 s that random
        initial errors above the reference suffer)
    :param safe_mode: on a non-finite internal state output zero torque for that env, flag it in
        :attr:`DSCState.fault` and restart its controller state, instead of raising
    """

    lyapunov: str = "BLF"
    approximator: str = "CESN"
    friction_compensation: bool = False
    deadzone_compensation: bool = False
    gains: DSCGains = field(default_factory=DSCGains)
    prediction: float = 0.5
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


# ---- the compiled law -------------------------------------------------------------------------

# per-joint parameter vector (one row per joint)
_G_FIELDS = ("c1", "c2", "gamma1", "gamma2", "kappa1", "kappa2", "gamma_rho1", "gamma_rho2", "kw1",
             "kw2", "k_rho1", "k_rho2", "Ts", "rho1_max", "J", "u_max", "gf", "sf", "ev", "vs",
             "th0", "th1", "th2", "dr", "dl", "mr", "ml", "dz_eps", "xi_max", "prediction", "leak",
             "rho2_max")
(_C1, _C2, _GAM1, _GAM2, _K1, _K2, _GR1, _GR2, _KW1, _KW2, _KR1, _KR2, _TS, _RHO1MAX, _J, _UMAX,
 _GF, _SF, _EV, _VS, _TH0, _, _, _DR, _DL, _MR, _ML, _DZEPS, _XIMAX, _PRED, _LEAK,
 _RHO2MAX) = range(len(_G_FIELDS))
_NG = len(_G_FIELDS)
# flags
_F_QLF, _F_CMAC, _F_FRICTION, _F_DEADZONE, _F_SIGN, _F_SAFE, _F_FREEZE, _F_HOLD = range(8)
# observation columns per joint, in this order
_OBS_FIELDS = ("q", "qdot", "yd", "yd_dot", "yd_ddot", "upper", "lower", "upper_dot", "lower_dot")

SIGNALS = ("xi", "S2", "alpha1", "z2_dot", "u_desired", "u", "rho1", "rho2", "W1_norm", "W2_norm")
"""Internal signals per env and joint after each call (:meth:`DSC.signals`)."""
_NS = len(SIGNALS)

FAULTS = ("", "observation", "W_hat", "rho_hat", "reservoir", "z2", "theta_hat", "torque")
"""Fault codes of :attr:`DSCState.fault`: the variable that became non-finite."""


@jit_inline
def _row_in(src, b, dst):
    """``dst[...] = src[b]`` for a ``(n, A, B, C)`` ``src``, element by element (no view)."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            for k in range(dst.shape[2]):
                dst[i, j, k] = src[b, i, j, k]


@jit_inline
def _row_out(src, dst, b):
    """``dst[b] = src[...]``, the inverse of :func:`_row_in`."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            for k in range(src.shape[2]):
                dst[b, i, j, k] = src[i, j, k]


@jit_inline
def _row_in3(src, b, dst):
    """:func:`_row_in` for a ``(n, A, B)`` ``src``."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[b, i, j]


@jit_inline
def _row_out3(src, dst, b):
    """:func:`_row_out` for a ``(n, A, B)`` ``dst``."""
    for i in range(src.shape[0]):
        for j in range(src.shape[1]):
            dst[b, i, j] = src[i, j]


@jit
def _dsc_rows(lo, hi, obs, cols, reset, h, g, flags, plant_id, p_nom, w_in_t, w_d_t, w_fb, bias,
              centres, widths, w, xr, y, rho, z2, v_prev, theta, started, u_out, sig, fault):  # fmt: skip
    # Thread-local copies of the shared constants, and each row's state copied into local
    # arrays and back: a view of a shared array costs an atomic reference count that the
    # threads of a large batch contend for (nsmooth_envs.core._observe).
    g, cols, flags, p_nom = g.copy(), cols.copy(), flags.copy(), p_nom.copy()
    w_in_t, w_d_t, w_fb, bias = w_in_t.copy(), w_d_t.copy(), w_fb.copy(), bias.copy()
    centres, widths = centres.copy(), widths.copy()
    wl, xl = np.empty(w.shape[1:]), np.empty(xr.shape[1:])
    thl, sigl = np.empty(theta.shape[1:]), np.empty(sig.shape[1:])
    nc = centres.shape[3]
    n_res = xr.shape[3]
    feats = np.empty((2, nc))
    scratch = np.empty(n_res)
    inputs = np.empty(2)
    phi = np.empty(3)
    qlf, cmac = flags[_F_QLF] == 1, flags[_F_CMAC] == 1
    for b in range(lo, hi):
        if reset[b] or started[b] == 0.0:
            w[b] = 0.0
            xr[b] = 0.0
            y[b] = 0.0
            rho[b] = 0.0
            for i in range(2):
                for k in range(3):
                    theta[b, i, k] = g[i, _TH0 + k]
            started[b] = 0.0
        _row_in(w, b, wl)
        _row_in(xr, b, xl)
        _row_in3(theta, b, thl)
        fault[b] = 0
        ok_obs = True
        for i in range(2):
            for c in range(cols.shape[1]):
                if not math.isfinite(obs[b, cols[i, c]]):
                    ok_obs = False
        if not ok_obs:
            fault[b] = 1
            u_out[b] = 0.0
            continue
        hold = (0.0, 0.0)
        if flags[_F_HOLD] == 1:  # at the predicted angles
            q1 = obs[b, cols[0, 0]] + g[0, _PRED] * h * obs[b, cols[0, 1]]
            q2 = obs[b, cols[1, 0]] + g[1, _PRED] * h * obs[b, cols[1, 1]]
            hold = plant_holding(plant_id, q1, q2, p_nom)
        for i in range(2):
            gi = g[i]
            x1, x2 = obs[b, cols[i, 0]], obs[b, cols[i, 1]]
            yd, yd_dot, yd_ddot = obs[b, cols[i, 2]], obs[b, cols[i, 3]], obs[b, cols[i, 4]]
            upper, lower = obs[b, cols[i, 5]], obs[b, cols[i, 6]]
            upper_dot, lower_dot = obs[b, cols[i, 7]], obs[b, cols[i, 8]]
            a_hat = (x2 - v_prev[b, i]) / h if started[b] != 0.0 else 0.0
            v_prev[b, i] = x2
            tau = gi[_PRED] * h
            x1 += tau * x2 + 0.5 * tau * tau * a_hat
            x2 += tau * a_hat
            yd += tau * yd_dot + 0.5 * tau * tau * yd_ddot
            yd_dot += tau * yd_ddot
            e = x1 - yd
            if e >= 0.0:
                eta, eta_dot = upper + tau * upper_dot, upper_dot
            else:
                eta, eta_dot = lower + tau * lower_dot, lower_dot
            # approximator outputs (the regressors advance once per sample)
            inputs[0], inputs[1] = x1, x2
            for s in range(2):
                rbf_features(inputs, s + 1, centres[i, s], widths[i, s], feats[s])
                if cmac:
                    y[b, i, s] = readout(wl[i, s], feats[s])
                else:
                    reservoir_step(xl[i, s], feats[s], y[b, i, s], w_in_t[i, s], w_d_t[i, s],
                                   w_fb[i, s], bias[i, s], gi[_LEAK],
                                   scratch)  # fmt: skip
                    y[b, i, s] = readout(wl[i, s], xl[i, s])
            # step 1
            xi_raw = e / eta
            if qlf:
                f1 = e
                r1 = e / (abs(e) + gi[_K1])
                alpha1 = -gi[_C1] * e - y[b, i, 0] - rho[b, i, 0] * r1 + yd_dot
                rho_drive1 = e * r1
            else:
                xi_c = min(xi_raw, gi[_XIMAX])
                one_minus = 1.0 - xi_c * xi_c
                f1 = xi_c / (one_minus * one_minus * eta)
                r1 = xi_c / (xi_c + gi[_K1])
                sgn = (1.0 if e >= 0.0 else -1.0) if flags[_F_SIGN] == 1 else 1.0
                alpha1 = (-gi[_C1] * xi_c * eta - y[b, i, 0] - rho[b, i, 0] * sgn * r1
                          + xi_c * eta_dot + yd_dot)  # fmt: skip
                rho_drive1 = abs(f1) * r1
            # filter and step 2
            if started[b] == 0.0:
                z2[b, i] = alpha1
            z2_dot = (alpha1 - z2[b, i]) / gi[_TS]
            s2 = x2 - z2[b, i]
            r2 = s2 / (abs(s2) + gi[_K2])
            ud = gi[_J] * (-gi[_C2] * s2 - y[b, i, 1] - rho[b, i, 1] * r2 - f1 + z2_dot)
            u = ud + hold[i]
            if flags[_F_FRICTION] == 1:
                friction_regressor(x2, gi[_EV], gi[_VS], phi)
                u += friction_feedforward(thl[i], phi)
                friction_adapt(thl[i], phi, s2, 1.0 / gi[_J], gi[_GF], gi[_SF], h)
            if flags[_F_DEADZONE] == 1:
                u = deadzone_inverse(u, gi[_DR], gi[_DL], gi[_MR], gi[_ML], gi[_DZEPS])
            saturated = abs(u) >= gi[_UMAX]
            u = min(max(u, -gi[_UMAX]), gi[_UMAX])
            u_out[b, i] = u
            # adaptive laws (semi-implicit leakage), then the exact filter update; frozen while
            # the torque saturates or ξ is clamped (freeze_adaptation)
            frozen = flags[_F_FREEZE] == 1 and (saturated or (not qlf and xi_raw >= gi[_XIMAX]))
            if not frozen:
                chi1 = feats[0] if cmac else xl[i, 0]
                chi2 = feats[1] if cmac else xl[i, 1]
                adapt_weights(wl[i, 0], chi1, f1, gi[_GAM1], gi[_KW1], h)
                adapt_weights(wl[i, 1], chi2, s2, gi[_GAM2], gi[_KW2], h)
                hr1, hr2 = h * gi[_GR1], h * gi[_GR2]
                rho1 = (rho[b, i, 0] + hr1 * rho_drive1) / (1.0 + hr1 * gi[_KR1])
                rho2 = (rho[b, i, 1] + hr2 * s2 * r2) / (1.0 + hr2 * gi[_KR2])
                rho[b, i, 0] = min(max(rho1, 0.0), gi[_RHO1MAX])
                rho[b, i, 1] = min(max(rho2, 0.0), gi[_RHO2MAX])
            z2[b, i] = alpha1 + (z2[b, i] - alpha1) * math.exp(-h / gi[_TS])
            out = sigl[i]
            out[0], out[1], out[2], out[3], out[4], out[5] = xi_raw, s2, alpha1, z2_dot, ud, u
            out[6], out[7] = rho[b, i, 0], rho[b, i, 1]
            out[8] = math.sqrt(readout(wl[i, 0], wl[i, 0]))
            out[9] = math.sqrt(readout(wl[i, 1], wl[i, 1]))
        started[b] = 1.0
        _row_out(wl, w, b)
        _row_out(xl, xr, b)
        _row_out3(thl, theta, b)
        _row_out3(sigl, sig, b)
        # non-finite internal state: name the first variable that broke (scalar checks: a NaN
        # or inf in Ŵ shows in its norm, in the reservoir in the readout y = Ŵᵀχ)
        w_sum, rho_sum, y_sum, z2_sum, th_sum, u_sum = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        for i in range(2):
            w_sum += sigl[i, 8] + sigl[i, 9]
            rho_sum += rho[b, i, 0] + rho[b, i, 1]
            y_sum += y[b, i, 0] + y[b, i, 1]
            z2_sum += z2[b, i]
            th_sum += thl[i, 0] + thl[i, 1] + thl[i, 2]
            u_sum += u_out[b, i]
        if not math.isfinite(w_sum):
            fault[b] = 2
        elif not math.isfinite(rho_sum):
            fault[b] = 3
        elif not math.isfinite(y_sum):
            fault[b] = 4
        elif not math.isfinite(z2_sum):
            fault[b] = 5
        elif not math.isfinite(th_sum):
            fault[b] = 6
        elif not math.isfinite(u_sum):
            fault[b] = 7
        if fault[b] != 0 and flags[_F_SAFE] == 1:
            u_out[b] = 0.0
            started[b] = 0.0  # restart this env's controller on the next call
    return -1


@jit_threads
def _dsc_threads(edges, *args):
    """:func:`_dsc_rows` on the row ranges ``edges`` in numba's threads (see
    :func:`nsmooth_envs.compiled.run_rows`)."""
    out = np.empty(edges.shape[0] - 1, dtype=np.int64)
    for t in prange(edges.shape[0] - 1):
        out[t] = _dsc_rows(edges[t], edges[t + 1], *args)
    return out


class DSCState(ArrayState):
    """Per-env controller state of a batch of ``n`` envs (returned by and passed to ``predict``).

    Arrays (``j`` joint, ``s`` DSC step): readout weights ``w (n, 2, 2, NW)``, reservoir states
    ``x (n, 2, 2, N)``, readouts ``y (n, 2, 2)``, robust gains ``rho (n, 2, 2)``, filter states
    ``z2 (n, 2)``, previous velocities ``v_prev (n, 2)``, friction estimates ``theta (n, 2, 3)``,
    ``started (n,)`` (0 until the first sample of an episode), the last call's ``signals
    (n, 2, len(SIGNALS))`` and ``fault (n,)`` (index into :data:`FAULTS`).
    """

    ARRAYS = ("w", "x", "y", "rho", "z2", "v_prev", "theta", "started", "signals", "fault")

    def __init__(self, n: int, n_weights: int, n_reservoir: int) -> None:
        self.w = np.zeros((n, 2, 2, n_weights))
        self.x = np.zeros((n, 2, 2, n_reservoir))
        self.y = np.zeros((n, 2, 2))
        self.rho = np.zeros((n, 2, 2))
        self.z2 = np.zeros((n, 2))
        self.v_prev = np.zeros((n, 2))
        self.theta = np.zeros((n, 2, 3))
        self.started = np.zeros(n)
        self.signals = np.zeros((n, 2, _NS))
        self.fault = np.zeros(n, dtype=np.int64)


class DSC(StatefulPolicy):
    """BLF/QLF dynamic surface controller with a CESN or CMAC approximator, batched.

    Built from a :class:`DSCConfig` and the :class:`~controllers.base.NominalPlant` (nominal
    inertia, torque bound, deadzone and friction, the env's ``dt`` and observation layout).
    Use :func:`controllers.make` for the paper's variants. ``predict`` follows DESIGN §3.

    :param config: the configuration (variant, gains, discretisation)
    :param plant: what the controller may know of the plant
    :param name: label of the configuration (e.g. the paper variant)
    """

    def __init__(self, config: DSCConfig, plant: NominalPlant, name: str = "DSC") -> None:
        super().__init__(plant, name)
        self.config = config
        ranges = config.input_ranges or INPUT_RANGES[plant.name]
        fields1 = ReceptiveFields((ranges[0],), config.n_blocks)
        fields2 = ReceptiveFields(tuple(ranges), config.n_blocks)
        nc, n_res = config.n_blocks, config.reservoir_size
        self.centres = np.zeros((2, 2, 2, nc))
        self.widths = np.ones((2, 2, 2, nc))
        for i in range(2):
            self.centres[i, 0, :1], self.widths[i, 0, :1] = fields1.centres, fields1.widths
            self.centres[i, 1], self.widths[i, 1] = fields2.centres, fields2.widths
        self.w_in_t = np.zeros((2, 2, nc, n_res))
        self.w_d_t = np.zeros((2, 2, n_res, n_res))
        self.w_fb = np.zeros((2, 2, n_res))
        self.bias = np.zeros((2, 2, n_res))
        self.reservoirs = []
        for i in range(2):
            for s in range(2):
                res = EchoStateReservoir(nc, n_res, config.leak, config.wd_scale,
                                         seed=[config.reservoir_seed, i, s])  # fmt: skip
                self.reservoirs.append(res)
                wts = res.weights
                self.w_in_t[i, s], self.w_d_t[i, s], self.w_fb[i, s], self.bias[i, s] = (
                    wts.w_in_t, wts.w_d_t, wts.w_fb, wts.bias)
        self._n_weights = nc if config.approximator == "CMAC" else n_res
        self._g = self._joint_parameters()
        self._plant_id = compiled_plant(plant.name).plant_id
        self._p_nom = flatten(plant.params)
        self._flags = np.array([config.lyapunov == "QLF", config.approximator == "CMAC",
                                config.friction_compensation, config.deadzone_compensation,
                                config.robust_sign, config.safe_mode, config.freeze_adaptation,
                                config.gravity_compensation], dtype=np.int64)  # fmt: skip
        self._cols = np.array([[plant.obs_names.index(f"{f}_{i}") for f in _OBS_FIELDS]
                               for i in range(2)], dtype=np.int64)  # fmt: skip

    def _joint_parameters(self) -> np.ndarray:
        c, gains, plant = self.config, self.config.gains, self.plant
        g = np.zeros((2, _NG))
        for i in range(2):
            row = g[i]
            for idx, name in ((_C1, "c1"), (_C2, "c2"), (_GAM1, "gamma1"), (_GAM2, "gamma2"),
                              (_K1, "kappa1"), (_K2, "kappa2"), (_GR1, "gamma_rho1"),
                              (_GR2, "gamma_rho2"), (_KW1, "kw1"), (_KW2, "kw2"), (_KR1, "k_rho1"),
                              (_KR2, "k_rho2")):  # fmt: skip
                row[idx] = getattr(gains, name)[i]
            row[_TS], row[_RHO1MAX], row[_RHO2MAX] = gains.Ts, c.rho1_max, c.rho2_max
            row[_J], row[_UMAX] = plant.inertia[i], plant.torque_limit
            row[_GF], row[_SF], row[_EV] = c.friction_gain, c.friction_leak, c.friction_eps
            fr, dz = plant.params.friction, plant.params.deadzone
            row[_VS] = fr.vs[i]
            if c.friction_init == "nominal":
                row[_TH0:_TH0 + 3] = fr.Tc[i], fr.Ts[i] - fr.Tc[i], fr.Tv[i]
            row[_DR], row[_DL], row[_MR], row[_ML] = dz.dr[i], dz.dl[i], dz.mr[i], dz.ml[i]
            row[_DZEPS], row[_XIMAX], row[_PRED] = c.deadzone_eps, c.xi_max, c.prediction
            row[_LEAK] = c.leak
        return g

    # -- StatefulPolicy hooks --
    def initial_state(self, n: int) -> DSCState:
        """A fresh state for ``n`` envs (every env starts on its next sample)."""
        return DSCState(n, self._n_weights, self.config.reservoir_size)

    def _compute(self, obs: np.ndarray, state: DSCState, reset: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        u = np.empty((n, 2))
        run_rows(_dsc_rows, n, obs, self._cols, reset, self.plant.dt, self._g, self._flags,
                 self._plant_id, self._p_nom, self.w_in_t, self.w_d_t, self.w_fb, self.bias,
                 self.centres, self.widths, state.w, state.x, state.y, state.rho, state.z2,
                 state.v_prev, state.theta, state.started, u, state.signals, state.fault,
                 threaded=_dsc_threads)  # fmt: skip
        if state.fault.any():
            observed = np.flatnonzero(state.fault == 1)
            if observed.size:
                raise ValueError(f"{self.name}: non-finite observation in env(s) {observed.tolist()}")
            bad = np.flatnonzero(state.fault)
            what = FAULTS[int(state.fault[bad[0]])]
            if not self.config.safe_mode:
                raise FloatingPointError(
                    f"{self.name}: controller state {what!r} became non-finite in env(s) "
                    f"{bad.tolist()} (config.safe_mode=True outputs zero torque instead)")
        return u

    def signals(self, state: DSCState | None = None) -> dict[str, np.ndarray]:
        """The internal signals of the last call, ``{name: (n, 2)}`` (:data:`SIGNALS`)."""
        state = state if state is not None else self.state
        if state is None:
            raise RuntimeError("no call to predict yet")
        return {name: state.signals[:, :, k].copy() for k, name in enumerate(SIGNALS)}

    def _config_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self.config, f.name) for f in fields(self.config) if f.name != "gains"}
        d["gains"] = {f.name: getattr(self.config.gains, f.name) for f in fields(self.config.gains)}
        return d

    @classmethod
    def _from_config_dict(cls, d: dict[str, Any], plant: NominalPlant, name: str) -> DSC:
        d = dict(d)
        gains = DSCGains(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.pop("gains").items()})
        if d.get("input_ranges") is not None:
            d["input_ranges"] = tuple(d["input_ranges"])
        return cls(DSCConfig(gains=gains, **d), plant, name)
