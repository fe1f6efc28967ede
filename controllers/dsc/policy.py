"""The DSC as a batched policy (docs/design.md#policy-contract): :class:`DSC` and its per-env
:class:`DSCState`."""

from __future__ import annotations

from dataclasses import fields
from operator import attrgetter
from typing import Any

import numpy as np

from nsmooth_envs.closed_loop import Fused
from nsmooth_envs.compiled import run_rows, splits
from nsmooth_envs.params import flatten
from nsmooth_envs.plants import compiled_plant

from ..approximators.cmac import ReceptiveFields
from ..approximators.esn import EchoStateReservoir
from ..base import ArrayState, NominalPlant, StatefulPolicy
from .config import DSCConfig, DSCGains, input_ranges, joint_constants, switches
from .kernel import FAULTS, SIGNALS, STATE, check_observations, dsc_rows, dsc_threads
from .law import OBSERVED
from .loop import dsc_loop

__all__ = ["DSC", "DSCState", "MIN_FUNNEL"]

MIN_FUNNEL = 1e-9
"""rad: the narrowest funnel side (``upper`` and ``-lower``) the DSC takes; the barrier divides the
error by it (a side of 5e-324 rad overflowed its state to inf before the fault was seen)."""

_state_arrays = attrgetter(*STATE)  # the kernel's state tuple of a DSCState


class DSCState(ArrayState):
    """Per-env controller state of a batch of ``n`` envs (returned by and passed to ``predict``).

    Arrays (``j`` joint, ``s`` DSC step): readout weights ``w (n, 2, 2, NW)``, reservoir states
    ``x (n, 2, 2, N)``, readouts ``y (n, 2, 2)``, robust gains ``rho (n, 2, 2)``, filter states
    ``z2 (n, 2)``, previous velocities ``v_prev (n, 2)``, friction estimates ``theta (n, 2, 3)``,
    ``started (n,)`` (0 until the first sample of an episode), the last call's ``signals
    (n, 2, len(SIGNALS))`` and ``fault (n,)`` (index into :data:`~nsmooth.controllers.dsc.FAULTS`).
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
        self.signals = np.zeros((n, 2, len(SIGNALS)))
        self.fault = np.zeros(n, dtype=np.int64)


class DSC(StatefulPolicy):
    """BLF/QLF dynamic surface controller with a CESN or CMAC approximator, batched.

    Built from a :class:`~nsmooth.controllers.dsc.DSCConfig` and the
    :class:`~nsmooth.controllers.base.NominalPlant` (nominal inertia, torque bound, deadzone and
    friction, the env's ``dt`` and observation layout). Use :func:`nsmooth.controllers.make` for the
    paper's variants. ``predict`` follows docs/design.md#policy-contract.

    :param config: the configuration (variant, gains, discretisation)
    :param plant: what the controller may know of the plant
    :param name: label of the configuration (e.g. the paper variant)
    """

    def __init__(self, config: DSCConfig, plant: NominalPlant, name: str = "DSC") -> None:
        super().__init__(plant, name)
        self.config = config
        ranges = input_ranges(config, plant.name)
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
        for i in range(2):
            for s in range(2):
                wts = EchoStateReservoir(
                    nc, n_res, config.leak, config.wd_scale, seed=[config.reservoir_seed, i, s]
                ).weights
                self.w_in_t[i, s], self.w_d_t[i, s], self.w_fb[i, s], self.bias[i, s] = (
                    wts.w_in_t,
                    wts.w_d_t,
                    wts.w_fb,
                    wts.bias,
                )
        self._n_weights = nc if config.approximator == "CMAC" else n_res
        cols = np.array(
            [[plant.obs_names.index(f"{f}_{i}") for f in OBSERVED] for i in range(2)], dtype=np.int64
        )
        self._law = (
            cols,
            plant.dt,
            joint_constants(config, plant),
            switches(config),
            compiled_plant(plant.name).plant_id,
            flatten(plant.params),
        )
        for i in range(2):  # the funnel: lower < 0 < upper, each side at least MIN_FUNNEL
            self._obs_low[plant.obs_names.index(f"upper_{i}")] = MIN_FUNNEL
            self._obs_high[plant.obs_names.index(f"lower_{i}")] = -MIN_FUNNEL
        self._nets = (self.w_in_t, self.w_d_t, self.w_fb, self.bias, self.centres, self.widths)

    # -- StatefulPolicy hooks --
    def initial_state(self, n: int) -> DSCState:
        """A fresh state for ``n`` envs (every env starts on its next sample)."""
        return DSCState(n, self._n_weights, self.config.reservoir_size)

    def _compute(self, obs: np.ndarray, state: DSCState, reset: np.ndarray) -> np.ndarray:
        n = obs.shape[0]
        u = np.empty((n, 2))
        # the threads' row ranges of a split batch each check their own rows: the kernel's check
        # runs over all of them first, so that no range moves when another refuses
        if not splits(n) or check_observations(obs, self._law[0], u, state.fault):
            run_rows(
                dsc_rows,
                n,
                obs,
                reset,
                self._law,
                self._nets,
                _state_arrays(state),
                (u, state.signals, state.fault),
                threaded=dsc_threads,
            )
        self._faults(state)
        return u

    def _faults(self, state: DSCState) -> np.ndarray:
        """Raise what a faulted call raises (a refused observation, or a state gone non-finite
        unless ``safe_mode``); return the rows the safe mode zeroed."""
        if state.fault.any():
            observed = np.flatnonzero(state.fault == FAULTS.index("observation"))
            if observed.size:
                raise ValueError(
                    f"{self.name}: non-finite observation (or no funnel: not lower < 0 < upper) "
                    f"in env(s) {observed.tolist()}"
                )
            bad = np.flatnonzero(state.fault)
            what = FAULTS[int(state.fault[bad[0]])]
            if not self.config.safe_mode:
                raise FloatingPointError(
                    f"{self.name}: controller state {what!r} became non-finite in env(s) "
                    f"{bad.tolist()} (config.safe_mode=True outputs zero torque instead)"
                )
        return state.fault != 0

    def closed_loop(self, n: int) -> Fused:
        """The compiled loop of this controller and an env for ``n`` envs
        (:mod:`nsmooth_envs.closed_loop`; :func:`nsmooth_envs.evaluation.rollout` runs it), on
        the state ``predict(obs)`` would use."""
        state = self.state if self.state is not None and self.state.n == n else self._new_state(n)
        self.state = state
        u = np.zeros((n, 2))
        args = (self._law, self._nets, _state_arrays(state), (u, state.signals, state.fault))
        return Fused(
            dsc_loop,
            args,
            state,
            u,
            self._obs_low,
            self._obs_high,
            0.5 * self.plant.dt,
            lambda: self._faults(state),
        )

    def signals(self, state: DSCState | None = None) -> dict[str, np.ndarray]:
        """The internal signals of the last call, ``{name: (n, 2)}``
        (:data:`~nsmooth.controllers.dsc.SIGNALS`)."""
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
