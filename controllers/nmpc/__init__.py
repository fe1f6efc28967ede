"""A funnel-constrained nonlinear MPC oracle on CasADi (extra ``mpc``): ``nsmooth.controllers.make("NMPC",
env)``.

* :mod:`~nsmooth.controllers.nmpc.model`: the plants' equations in CasADi, held equal to the numba
  physics by ``tests/test_nmpc.py`` (≤ 1e-9; measured ~1e-13);
* :mod:`~nsmooth.controllers.nmpc.horizon`: the funnel's bounds and the reference over the horizon;
* :mod:`~nsmooth.controllers.nmpc.ocp`: the multiple-shooting problem and its solvers;
* :mod:`~nsmooth.controllers.nmpc.compiled`: the SQP on compiled C (``compiled=True``, what the
  full benchmark suite runs: the same plans, bitwise, faster);
* :mod:`~nsmooth.controllers.nmpc.policy`: :class:`NMPC`, the batched ``predict`` policy.

**Design.** CasADi directly, not do-mpc: the problem is small (15 intervals, 156 unknowns) and
what makes it fast is under our hand here: one solver per plant and configuration, built once
per process and shared by every env of a batch; the primal *and* dual warm start shifted by one
interval; CasADi's SQP method with the active-set QP solver qrqp (one or two iterations per
solve from the warm start) and IPOPT only as a rescue. do-mpc wraps the same CasADi objects in
its own model and time-varying-parameter templates (one solver per controller, IPOPT) and would
add a dependency for none of this.

* 100 Hz: the plan's torque is held over 10 env steps (1 ms); RK4 with two steps per 10 ms
  interval (the bristle rate reaches ~200 1/s on the pendulum at 10 rad/s: one step is at
  RK4's stability edge);
* the deadzone: the plan is in *applied* torque, commanded through the nominal deadzone's exact
  inverse, so the prediction is smooth in its input;
* LuGre: the bristle states are in the prediction (``|v|`` smoothed at 1e-3 rad/s) and observed
  from the measured velocity;
* a disturbance observer (offset-free MPC): on the ±20 % plants it was the difference between
  leaving the funnel (at 3.3 s, pendulum robust episode 2) and not.

**Measured** (10 s episodes, dt = 1 ms, this repository's 2-core machine shared with other
jobs, so wall times are above CPU times): paper scenario, 0 violating steps on both plants,
max ξ = ξ(0) (0.831 pendulum, 0.749 arm), steady RMS 5.5e-5 rad (pendulum) and 4e-7 rad (arm),
peak |u| 73 and 37 N·m, median solve 9.7 ms wall / 5.8 ms CPU (pendulum), 3.9 / 3.5 ms (arm);
robust (±20 % plants, e(0) within 80 % of the funnel), first 5 episodes: 0 violating on both
plants, max ξ ≤ 0.72 (pendulum) and ≤ 0.60 (arm), steady RMS 0.17–0.30 mrad and 4–8 µrad.
"""

from .ocp import FunnelOCP, NMPCConfig
from .policy import NMPC, NMPCState

__all__ = ["NMPC", "NMPCConfig", "NMPCState", "FunnelOCP"]
