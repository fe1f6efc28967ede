"""The control law of docs/model.md#dsc for one joint, one equation group per function (compiled, inlined
into :mod:`nsmooth.controllers.dsc.kernel`; each also runs from Python on scalars and NamedTuples).

The law reads a joint's constants as named floats, :class:`Constants` (loaded once per call by
:func:`load_constants`, the only code that knows their layout), and its observation as a
:class:`JointObservation`. In the order the kernel calls them:

* :func:`predicted_sample`: the state and the task half a sample ahead [A11];
* (the kernel advances the approximators, docs/model.md#cesn: χ and ``y = Ŵᵀχ`` of both networks);
* :func:`blf_step_one` (10), (32)–(34) [A7, A8], or :func:`qlf_step_one`;
* :func:`filter_rate` and :func:`filter_update`: the first-order filter (26);
* :func:`step_two` (48);
* :func:`commanded_torque`: the compensators [A14] and the actuator bound;
* :func:`adaptation_frozen`, then :func:`adapt_readouts` (33), (49) and
  :func:`adapt_robust_gains` (34), (50): semi-implicit in the leakage, ρ̂ projected.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import fields
from typing import NamedTuple

from nsmooth_envs.compiled import jit_inline
from nsmooth_envs.params import offsets

from ..approximators.cmac import adapt_weights
from ..compensation import deadzone_inverse, friction_adapt, friction_feedforward, friction_regressor
from .config import SWITCHES, JointConstants

__all__ = [
    "Constants",
    "On",
    "JointObservation",
    "OBSERVED",
    "Sample",
    "StepOne",
    "StepTwo",
    "load_constants",
    "load_switches",
    "load_observation",
    "predicted_sample",
    "held_angle",
    "blf_step_one",
    "qlf_step_one",
    "filter_rate",
    "filter_update",
    "step_two",
    "commanded_torque",
    "adaptation_frozen",
    "adapt_readouts",
    "adapt_robust_gains",
]

Constants = namedtuple("Constants", [f.name for f in fields(JointConstants)])
Constants.__doc__ = ":class:`~nsmooth.controllers.dsc.config.JointConstants` of one joint as named floats."

On = namedtuple("On", SWITCHES)
On.__doc__ = ":class:`~nsmooth.controllers.dsc.config.Switches` as named bools."

_AT = offsets(JointConstants)
_SWITCH = namedtuple("SwitchAt", SWITCHES)(*range(len(SWITCHES)))


class JointObservation(NamedTuple):
    """What the law reads of one joint's observation (the env's ``<name>_<joint>`` fields)."""

    q: float
    qdot: float
    yd: float
    yd_dot: float
    yd_ddot: float
    upper: float
    lower: float
    upper_dot: float
    lower_dot: float


OBSERVED = JointObservation._fields
"""The observation fields per joint, in the order of the kernel's column table."""
_OBSERVED = namedtuple("ObservedAt", OBSERVED)(*range(len(OBSERVED)))


class Sample(NamedTuple):
    """The joint at the prediction instant ``t + τ``: state, reference slope, error, funnel."""

    x1: float
    x2: float
    yd_dot: float
    e: float
    eta: float
    eta_dot: float


class StepOne(NamedTuple):
    """Step 1's results: ``ξ = e/η`` (unclamped), ``F1 = ∂V/∂e``, ``α1``, the drive of ρ̂1'."""

    xi: float
    f1: float
    alpha1: float
    rho_drive: float


class StepTwo(NamedTuple):
    """Step 2's results: ``S2``, its robust term ``S2/(|S2| + κ2)``, the desired torque ``ud``."""

    s2: float
    r2: float
    ud: float


@jit_inline
def load_constants(g, i):
    """Joint ``i``'s :class:`Constants` from row ``i`` of the kernel's constants ``g (2, size)``
    (:func:`~nsmooth.controllers.dsc.config.joint_constants`)."""
    at = _AT
    return Constants(
        c1=g[i, at.c1],
        c2=g[i, at.c2],
        gamma1=g[i, at.gamma1],
        gamma2=g[i, at.gamma2],
        kappa1=g[i, at.kappa1],
        kappa2=g[i, at.kappa2],
        gamma_rho1=g[i, at.gamma_rho1],
        gamma_rho2=g[i, at.gamma_rho2],
        kw1=g[i, at.kw1],
        kw2=g[i, at.kw2],
        k_rho1=g[i, at.k_rho1],
        k_rho2=g[i, at.k_rho2],
        Ts=g[i, at.Ts],
        rho1_max=g[i, at.rho1_max],
        rho2_max=g[i, at.rho2_max],
        inertia=g[i, at.inertia],
        torque_limit=g[i, at.torque_limit],
        friction_gain=g[i, at.friction_gain],
        friction_leak=g[i, at.friction_leak],
        friction_eps=g[i, at.friction_eps],
        stribeck_velocity=g[i, at.stribeck_velocity],
        dr=g[i, at.dr],
        dl=g[i, at.dl],
        mr=g[i, at.mr],
        ml=g[i, at.ml],
        deadzone_eps=g[i, at.deadzone_eps],
        xi_max=g[i, at.xi_max],
        prediction=g[i, at.prediction],
        leak=g[i, at.leak],
        theta0=(g[i, at.theta0], g[i, at.theta0 + 1], g[i, at.theta0 + 2]),
    )


@jit_inline
def load_switches(flags):
    """The :class:`On` switches from the kernel's int array
    (:func:`~nsmooth.controllers.dsc.config.switches`)."""
    at = _SWITCH
    return On(
        qlf=flags[at.qlf] == 1,
        cmac=flags[at.cmac] == 1,
        friction=flags[at.friction] == 1,
        deadzone=flags[at.deadzone] == 1,
        robust_sign=flags[at.robust_sign] == 1,
        safe_mode=flags[at.safe_mode] == 1,
        freeze=flags[at.freeze] == 1,
        hold=flags[at.hold] == 1,
    )


@jit_inline
def load_observation(ob, i):
    """Joint ``i``'s :class:`JointObservation` from ``ob (2, len(OBSERVED))``."""
    at = _OBSERVED
    return JointObservation(
        q=ob[i, at.q],
        qdot=ob[i, at.qdot],
        yd=ob[i, at.yd],
        yd_dot=ob[i, at.yd_dot],
        yd_ddot=ob[i, at.yd_ddot],
        upper=ob[i, at.upper],
        lower=ob[i, at.lower],
        upper_dot=ob[i, at.upper_dot],
        lower_dot=ob[i, at.lower_dot],
    )


@jit_inline
def predicted_sample(o, v_prev, first, k, h):
    """The state and the task ``τ = prediction · h`` ahead [A11]: the env holds the torque over
    ``[t, t + h)``, on average half a sample after the measurement, so the whole law is
    evaluated at ``â = (x2[k] − x2[k−1]) / h`` (0 at an episode's first sample),
    ``x̃1 = x1 + τ x2 + τ²/2 â``, ``x̃2 = x2 + τ â``; ``yd``, ``ẏd`` by their Taylor series from
    the observed ``ÿd``; the funnel bound ``η`` (upper if ``ẽ ≥ 0``, else lower, so that
    ``ξ = e/η ≥ 0``) by its observed slope.

    :param v_prev: the velocity observed at the previous sample, rad/s
    :param first: the episode's first sample
    """
    tau = k.prediction * h
    a_hat = 0.0 if first else (o.qdot - v_prev) / h
    x1 = o.q + (tau * o.qdot + 0.5 * tau * tau * a_hat)
    x2 = o.qdot + tau * a_hat
    yd = o.yd + (tau * o.yd_dot + 0.5 * tau * tau * o.yd_ddot)
    yd_dot = o.yd_dot + tau * o.yd_ddot
    e = x1 - yd
    if e >= 0.0:
        eta, eta_dot = o.upper + tau * o.upper_dot, o.upper_dot
    else:
        eta, eta_dot = o.lower + tau * o.lower_dot, o.lower_dot
    return Sample(x1, x2, yd_dot, e, eta, eta_dot)


@jit_inline
def held_angle(o, k, h):
    """The angle at which gravity compensation evaluates the holding torques: ``q + τ q̇``."""
    return o.q + k.prediction * h * o.qdot


@jit_inline
def blf_step_one(s, y1, rho1, k, robust_sign):
    """BLF step 1: ``Vb = ξ²/(2(1 − ξ²))`` (10), its error gain ``F1 = ξ / ((1 − ξ²)² η)`` [A7],

    ``α1 = −c1 ξ η − Ŵ1ᵀχ1 − ρ̂1 sgn(e) ξ/(ξ + κ1) + ξ η̇ + ẏd`` (32) [A8: sgn(e) added], and the
    drive ``|F1| ξ/(ξ + κ1)`` of ``ρ̂1'`` (34). ξ is clamped at ``xi_max`` inside the formulas,
    so that a sampled controller never evaluates the barrier past its pole [A8].

    :param y1: ``Ŵ1ᵀχ1``
    :param robust_sign: ``False``: the literal robust term, without ``sgn(e)``
    """
    xi = s.e / s.eta
    xi_c = min(xi, k.xi_max)
    one_minus = 1.0 - xi_c * xi_c
    f1 = xi_c / (one_minus * one_minus * s.eta)
    r1 = xi_c / (xi_c + k.kappa1)
    sgn = (1.0 if s.e >= 0.0 else -1.0) if robust_sign else 1.0
    alpha1 = -k.c1 * xi_c * s.eta - y1 - rho1 * sgn * r1 + xi_c * s.eta_dot + s.yd_dot
    return StepOne(xi, f1, alpha1, abs(f1) * r1)


@jit_inline
def qlf_step_one(s, y1, rho1, k):
    """QLF step 1 (docs/model.md#qlf, the paper's baseline): ``V = e²/2``, ``F1 = e``,
    ``α1 = −c1 e − Ŵ1ᵀχ1 − ρ̂1 e/(|e| + κ1) + ẏd``, drive ``e²/(|e| + κ1)`` of ``ρ̂1'``."""
    r1 = s.e / (abs(s.e) + k.kappa1)
    alpha1 = -k.c1 * s.e - y1 - rho1 * r1 + s.yd_dot
    return StepOne(s.e / s.eta, s.e, alpha1, s.e * r1)


@jit_inline
def filter_rate(alpha1, z2, k):
    """The first-order filter (26), ``Ts z2' + z2 = α1``: ``z2' = (α1 − z2)/Ts`` at the sample."""
    return (alpha1 - z2) / k.Ts


@jit_inline
def filter_update(alpha1, z2, k, h):
    """The filter (26) over one period with ``α1`` held, exactly: ``z2 ← α1 + (z2 − α1) e^(−h/Ts)``."""
    return alpha1 + (z2 - alpha1) * math.exp(-h / k.Ts)


@jit_inline
def step_two(x2, z2, z2_dot, f1, y2, rho2, k):
    """Step 2 (48) with ``S2 = x2 − z2`` and ``g2 = 1/J``, ``g1 = 1``:
    ``ud = J [−c2 S2 − Ŵ2ᵀχ2 − ρ̂2 S2/(|S2| + κ2) − F1 + z2']``.

    :param y2: ``Ŵ2ᵀχ2``
    """
    s2 = x2 - z2
    r2 = s2 / (abs(s2) + k.kappa2)
    return StepTwo(s2, r2, k.inertia * (-k.c2 * s2 - y2 - rho2 * r2 - f1 + z2_dot))


@jit_inline
def commanded_torque(ud, hold, x2, s2, theta, phi, k, on, h):
    """The command from ``ud`` (docs/model.md#variants [A14]): plus the holding torque ``hold`` (0 unless
    gravity compensation is on); friction compensation ``u = ud + θ̂ᵀφ(x2)``, advancing
    ``θ̂' = −Γf (g2 S2 φ + σf θ̂)`` one step; the smooth deadzone inverse of the nominal
    deadzone; then the actuator bound. Returns ``(u, saturated)``.

    :param theta: the joint's friction estimate θ̂ ``(3,)``, updated; ``phi (3,)`` is overwritten
    """
    u = ud + hold
    if on.friction:
        friction_regressor(x2, k.friction_eps, k.stribeck_velocity, phi)
        u += friction_feedforward(theta, phi)
        friction_adapt(theta, phi, s2, 1.0 / k.inertia, k.friction_gain, k.friction_leak, h)
    if on.deadzone:
        u = deadzone_inverse(u, k.dr, k.dl, k.mr, k.ml, k.deadzone_eps)
    saturated = abs(u) >= k.torque_limit
    return min(max(u, -k.torque_limit), k.torque_limit), saturated


@jit_inline
def adaptation_frozen(saturated, xi, k, on):
    """The freeze rule (ours, ``freeze_adaptation``): the BLF analysis assumes ξ < 1 and an
    unsaturated actuator, so Ŵ and ρ̂ are held while the torque saturates or ξ is clamped (a
    standard anti-windup)."""
    return on.freeze and (saturated or (not on.qlf and xi >= k.xi_max))


@jit_inline
def adapt_readouts(w1, w2, chi1, chi2, f1, s2, k, h):
    """One step of ``Ŵ1' = Γ1 (F1 χ1 − kw1 Ŵ1)`` (33) and ``Ŵ2' = Γ2 (S2 χ2 − kw2 Ŵ2)`` (49),
    semi-implicit in the leakage (:func:`~nsmooth.controllers.approximators.cmac.adapt_weights`)."""
    adapt_weights(w1, chi1, f1, k.gamma1, k.kw1, h)
    adapt_weights(w2, chi2, s2, k.gamma2, k.kw2, h)


@jit_inline
def adapt_robust_gains(rho1, rho2, drive1, s2, r2, k, h):
    """One step of ``ρ̂1' = γρ1 (drive1 − kρ1 ρ̂1)`` (34) and ``ρ̂2' = γρ2 (S2²/(|S2| + κ2) −
    kρ2 ρ̂2)`` (50), semi-implicit in the leakage (``ρ̂ ← (ρ̂ + hγ drive)/(1 + hγ kρ)``: stable
    for any h), then projected onto ``[0, rho1_max]`` and ``[0, rho2_max]``."""
    hr1, hr2 = h * k.gamma_rho1, h * k.gamma_rho2
    rho1 = (rho1 + hr1 * drive1) / (1.0 + hr1 * k.k_rho1)
    rho2 = (rho2 + hr2 * s2 * r2) / (1.0 + hr2 * k.k_rho2)
    return min(max(rho1, 0.0), k.rho1_max), min(max(rho2, 0.0), k.rho2_max)
