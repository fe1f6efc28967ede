"""Dynamic surface control for ``n_i = 2`` with a Lyapunov choice: BLF (the paper) or QLF (docs/model.md#dsc).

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
* compensators (docs/model.md#variants [A14]): friction ``u = ud + θ̂ᵀφ(x2)``, ``θ̂' = −Γf (g2 S2 φ + σf θ̂)``;
  deadzone: ``u ← deadzone_inverse(u)`` with the nominal deadzone.

**Discretisation** (docs/paper.md#a11; one control period ``h`` = the env's ``dt``):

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

The package: :mod:`~nsmooth.controllers.dsc.config` (gains, configuration, the paper's gain sets, the
kernel's constants), :mod:`~nsmooth.controllers.dsc.law` (the equations, one small function per group),
:mod:`~nsmooth.controllers.dsc.kernel` (the compiled loop over envs), :mod:`~nsmooth.controllers.dsc.policy`
(:class:`DSC` and :class:`DSCState`).
"""

from .config import (
    INPUT_RANGES,
    PAPER_GAINS,
    PENDULUM_GAINS,
    SCORBOT_GAINS,
    SCORBOT_QLF_GAINS,
    DSCConfig,
    DSCGains,
    paper_gains,
)
from .kernel import FAULTS, SIGNALS
from .policy import DSC, DSCState

__all__ = [
    "DSC",
    "DSCConfig",
    "DSCGains",
    "DSCState",
    "SIGNALS",
    "FAULTS",
    "PENDULUM_GAINS",
    "SCORBOT_GAINS",
    "SCORBOT_QLF_GAINS",
    "PAPER_GAINS",
    "INPUT_RANGES",
    "paper_gains",
]
