"""Compensators of the *-WF and *-WDF variants (docs/model.md#variants [A14]).

* Friction: an adaptive static model ``Tf ≈ θᵀφ(v)`` with
  ``φ = [tanh(v/εv), exp(−(v/vs)²) tanh(v/εv), v]`` (Coulomb, Stribeck excess, viscous), added
  to the desired torque, ``u = ud + θ̂ᵀφ(x2)``, and adapted by ``θ̂' = −Γf (g2 S2 φ + σf θ̂)``,
  which cancels the friction-error term of ``V̇`` for ``V ∋ S2²/2 + θ̃ᵀΓf⁻¹θ̃/2`` (the paper
  points to a Gaussian static model and observer from its refs 17–18, which are not given).
  One step per sample, semi-implicit in the σ-leakage like the other adaptive laws.
* Deadzone: the smooth inverse with the *nominal* deadzone,
  :func:`nsmooth_envs.nonsmooth.deadzone_inverse` (docs/model.md#nonsmooth).

The functions are compiled and inlined into the DSC kernel; they also run from Python on scalars.
"""

from __future__ import annotations

from nsmooth_envs.compiled import jit_inline
from nsmooth_envs.nonsmooth import deadzone_inverse
from nsmooth_envs.vmath import vexp_floored, vtanh

__all__ = ["friction_regressor", "friction_feedforward", "friction_adapt", "deadzone_inverse"]


@jit_inline
def friction_regressor(v, eps_v, vs, phi):
    """Write ``φ(v) = [tanh(v/εv), exp(−(v/vs)²) tanh(v/εv), v]`` into ``phi (3,)``."""
    sv = vtanh(v / eps_v)
    phi[0], phi[1], phi[2] = sv, vexp_floored(-((v / vs) ** 2)) * sv, v


@jit_inline
def friction_feedforward(theta, phi):
    """``θ̂ᵀφ``, N·m."""
    return theta[0] * phi[0] + theta[1] * phi[1] + theta[2] * phi[2]


@jit_inline
def friction_adapt(theta, phi, s2, g2, gain, leak, h):
    """One step of ``θ̂' = −Γf (g2 S2 φ + σf θ̂)``: ``θ̂ ← (θ̂ − hΓf g2 S2 φ) / (1 + hΓf σf)``."""
    hg = h * gain
    for k in range(3):
        theta[k] = (theta[k] - hg * g2 * s2 * phi[k]) / (1.0 + hg * leak)
