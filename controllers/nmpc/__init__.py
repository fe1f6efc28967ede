"""A funnel-constrained nonlinear MPC oracle on CasADi and IPOPT (extra ``mpc``).

* :mod:`~controllers.nmpc.model`: the plants' equations in CasADi, held equal to the numba
  physics by ``tests/test_nmpc.py``;
* :mod:`~controllers.nmpc.horizon`: the funnel's bounds and the reference over the horizon;
* :mod:`~controllers.nmpc.ocp`: the multiple-shooting problem and its solver;
* :mod:`~controllers.nmpc.policy`: :class:`NMPC`, the batched ``predict`` policy.

Importing this package needs ``casadi`` (``pip install 'nsmooth-envs[mpc]'``).
"""

from .ocp import FunnelOCP, NMPCConfig
from .policy import NMPC, NMPCState

__all__ = ["NMPC", "NMPCConfig", "NMPCState", "FunnelOCP"]
