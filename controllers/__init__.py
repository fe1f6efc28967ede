"""The paper's controllers as batched, SB3-compatible policies (docs/design.md#policy-contract).

``nsmooth.controllers.make("BLF-CESN-WO", env)`` builds a paper variant (docs/model.md#variants) with the
paper's gains
for the env's plant; ``nsmooth.controllers.available()`` lists every name, the paper variants, then the
baselines (the fielded classical ``PID-DZ``, ``CT-FF``, ``LQR`` and the naive ``PID``, ``CT-PD``,
``PD``, ``zero``). ``action, state =
ctrl.predict(obs, state, episode_start)`` for one observation or a batch.
"""

if __name__ != "nsmooth.controllers":  # e.g. `import controllers` from the repository's root folder
    # Imported under a second name, the compiled kernels would share numba's cache files with the
    # installed name's and each load the other's, which fails (docs/design.md#import-names).
    raise ImportError(
        f"this folder installs as nsmooth.controllers: `from nsmooth import controllers`, "
        f"not `import {__name__}`"
    )

from .base import ArrayState, NominalPlant, StatefulPolicy, load
from .classical import PD, PID, ComputedTorqueFF, ComputedTorquePD, PIDDeadzone, ZeroTorque
from .dsc import DSC, SIGNALS, DSCConfig, DSCGains, DSCState
from .estimation import Estimated, KalmanEstimator
from .funnel_ct import FunnelComputedTorque
from .lqr import LQR
from .variants import BASELINES, OURS, TUNED, VARIANTS, available, make, paper_config

__all__ = [
    "make",
    "available",
    "load",
    "paper_config",
    "VARIANTS",
    "BASELINES",
    "DSC",
    "DSCConfig",
    "DSCGains",
    "DSCState",
    "SIGNALS",
    "NominalPlant",
    "StatefulPolicy",
    "ArrayState",
    "PD",
    "PID",
    "ComputedTorquePD",
    "ZeroTorque",
    "PIDDeadzone",
    "ComputedTorqueFF",
    "LQR",
    "OURS",
    "TUNED",
    "FunnelComputedTorque",
    "Estimated",
    "KalmanEstimator",
]
