"""The policy protocol (docs/design.md#policy-contract) and the batched per-env state every controller shares.

A controller is built from a :class:`NominalPlant`: what it may know of the plant (nominal
parameters, torque bound, the env's ``dt`` and observation layout), never the env's hidden
state. ``predict(obs, state, episode_start)`` takes one observation ``(obs_dim,)`` or a batch
``(n, obs_dim)`` and returns ``(torques, state)`` like stable-baselines3's models, so
``stable_baselines3.common.evaluation.evaluate_policy`` runs it unchanged.

State: the ``state`` argument/return value is the per-env controller state (an
:class:`ArrayState`). With ``state=None`` the controller keeps its own (``ctrl.state``), so a plain
``action, _ = ctrl.predict(obs)`` loop works. An env's part is reset where ``episode_start`` is
True, and also where the observation's time ``t`` is 0 (every episode starts at ``t = 0``), so a
loop that forgets ``episode_start`` after ``env.reset()`` still starts the controller afresh.

Refusals: an observation entry that is not finite or lies beyond :data:`OBS_LIMIT` (rad, rad/s, rad/s²;
the time ``t`` need only be finite), or outside a controller's own input range (the DSC's funnel:
``lower < 0 < upper``, each at least :data:`~nsmooth.controllers.dsc.policy.MIN_FUNNEL` wide), raises a
``ValueError`` naming the entries and env rows before any state changes. ``predict`` never returns a
non-finite torque: one that comes out non-finite raises ``FloatingPointError`` (the DSC's state faults:
:class:`~nsmooth.controllers.dsc.DSC`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsmooth_envs.compiled import jit
from nsmooth_envs.files import atomic_path, json_default
from nsmooth_envs.params import flatten, unflatten
from nsmooth_envs.plants import get_plant

__all__ = ["NominalPlant", "ArrayState", "StatefulPolicy", "POLICY_CLASSES", "load", "OBS_LIMIT"]

OBS_LIMIT = 1e6
"""The largest magnitude of an observation entry a controller takes (but ``t``, which need only be
finite): 10⁶ rad, rad/s or rad/s² is far beyond any state of the plants, and beyond it the nominal
models' products (a Coriolis ``q̇²``, a gain times an error) would overflow to inf or NaN."""


@jit
def _inside(obs, low, high):
    """Whether every entry of ``obs (n, d)`` lies in ``[low, high]`` (NaN does not): one compiled
    pass, where numpy's two compares, their ``&`` and ``all`` cost four temporaries (a third of a
    single env's ``predict``; benchmarks/controller_throughput.py)."""
    for b in range(obs.shape[0]):
        for k in range(obs.shape[1]):
            if not (low[k] <= obs[b, k] <= high[k]):
                return False
    return True


@jit
def _finite(u):
    """Whether every entry of ``u`` is finite (one compiled pass, no temporary)."""
    for v in u.flat:
        if not math.isfinite(v):
            return False
    return True


@dataclass(frozen=True)
class NominalPlant:
    """What a controller knows: the plant's nominal parameters and the env's interface.

    :param name: plant name (``"pendulum"`` or ``"scorbot"``)
    :param dt: control period, s (the env's)
    :param obs_names: the env's observation field names
    :param params: nominal plant parameters (the env's ``nominal_params``)
    :param action_delay: the actuation latency, whole control periods (the env's; a real drive's
        latency is known from its data sheet)
    :param encoder_resolution: rad per count (0: q and q̇ measured directly)
    :param obs_noise: the measurement noise stds on q (rad) and q̇ (rad/s), the env's (a sensor's
        data sheet gives them; the estimator's measurement model uses them)
    """

    name: str
    dt: float
    obs_names: tuple[str, ...]
    params: Any
    action_delay: int = 0
    encoder_resolution: float = 0.0
    obs_noise: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if int(self.action_delay) != self.action_delay or self.action_delay < 0:
            raise ValueError(f"action_delay must be a whole number >= 0, got {self.action_delay}")
        if not (np.isfinite(self.encoder_resolution) and self.encoder_resolution >= 0):
            raise ValueError(f"encoder_resolution must be >= 0, got {self.encoder_resolution}")
        noise = tuple(float(v) for v in np.ravel(self.obs_noise))
        if len(noise) != 2 or not all(np.isfinite(v) and v >= 0 for v in noise):
            raise ValueError(f"obs_noise must be two stds >= 0 (q rad, q̇ rad/s), got {self.obs_noise}")
        object.__setattr__(self, "obs_noise", noise)

    @classmethod
    def from_env(cls, env: Any) -> NominalPlant:
        """From a single env, a gymnasium vector env, or an SB3 ``DummyVecEnv`` of them."""
        if isinstance(env, NominalPlant):
            return env
        inner = getattr(env, "unwrapped", None)
        if not hasattr(inner, "obs_names") and hasattr(env, "envs"):  # SB3 DummyVecEnv
            inner = env.envs[0].unwrapped
        if not hasattr(inner, "obs_names"):
            raise TypeError(f"{type(env).__name__} is not an nsmooth env (no unwrapped.obs_names)")
        return cls(
            inner.plant_name,
            float(inner.dt),
            tuple(inner.obs_names),
            inner.nominal_params,
            int(getattr(inner, "action_delay", 0)),
            float(getattr(inner, "encoder_resolution", 0.0)),
            tuple(getattr(inner, "obs_noise", (0.0, 0.0))),
        )

    @property
    def torque_limit(self) -> float:
        """Actuator bound, N·m."""
        return float(self.params.torque_limit)

    @property
    def inertia(self) -> tuple[float, float]:
        """Nominal inertia per joint, kg·m² (``1/g_i2``): the diagonal of the nominal M(q) at
        q = 0 (the pendulum's J; docs/model.md#pendulum, #scorbot)."""
        return get_plant(self.name).nominal_inertia(self.params)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able form (parameters flattened), what :func:`load` reads back with
        :meth:`from_dict`."""
        return {
            "name": self.name,
            "dt": self.dt,
            "obs_names": list(self.obs_names),
            "params": flatten(self.params).tolist(),
            "action_delay": self.action_delay,
            "encoder_resolution": self.encoder_resolution,
            "obs_noise": list(self.obs_noise),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NominalPlant:
        """The plant :meth:`to_dict` wrote (files saved before ``action_delay``,
        ``encoder_resolution`` and ``obs_noise`` existed read them as 0)."""
        params = unflatten(get_plant(d["name"]).params_cls, np.asarray(d["params"], float))
        return cls(
            d["name"],
            float(d["dt"]),
            tuple(d["obs_names"]),
            params,
            int(d.get("action_delay", 0)),
            float(d.get("encoder_resolution", 0.0)),
            tuple(d.get("obs_noise", (0.0, 0.0))),
        )  # (files saved before these fields: 0)


class ArrayState:
    """Named per-env arrays with a leading batch axis ``n`` (a controller's state)."""

    ARRAYS: tuple[str, ...] = ()

    @property
    def n(self) -> int:
        """Number of envs (the leading axis of every array)."""
        return getattr(self, self.ARRAYS[0]).shape[0]

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (:attr:`ARRAYS`'s order; what save and load write and read)."""
        return {name: getattr(self, name) for name in self.ARRAYS}

    def copy(self) -> ArrayState:
        """A deep copy of the arrays (same owner): a state to resume from."""
        new = type(self).__new__(type(self))
        for name, value in self.arrays().items():
            setattr(new, name, value.copy())
        if hasattr(self, "owner"):
            new.owner = self.owner
        return new


POLICY_CLASSES: dict[str, type] = {}
"""Class name → class, for :func:`load`."""


class StatefulPolicy:
    """Base of every controller: observation checks, batched state, ``predict``, save/load.

    Subclasses implement :meth:`initial_state` and :meth:`_compute`.

    :param plant: the nominal plant
    :param name: a label (the variant name)
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        POLICY_CLASSES[cls.__name__] = cls

    def __init__(self, plant: NominalPlant, name: str) -> None:
        self.plant = plant
        self.name = name
        self.state: Any = None
        self._obs_dim = len(plant.obs_names)
        self._identities: dict[int, tuple] = {}
        self._t_col = plant.obs_names.index("t")
        self._obs_low = np.full(self._obs_dim, -OBS_LIMIT)
        self._obs_high = np.full(self._obs_dim, OBS_LIMIT)
        self._obs_low[self._t_col], self._obs_high[self._t_col] = -np.finfo(float).max, np.finfo(float).max

    def initial_state(self, n: int) -> ArrayState:
        """A fresh state for ``n`` envs (what ``predict`` starts from and resets an env to).

        :param n: number of envs
        """
        raise NotImplementedError

    def _new_state(self, n: int) -> ArrayState:
        """:meth:`initial_state`, marked as this controller's (what :meth:`predict` checks)."""
        state = self.initial_state(n)
        state.owner = self._identity(n)
        return state

    def _identity(self, n: int) -> tuple:
        """What a state of this controller for ``n`` envs is: its class and array shapes (a state
        of another configuration would make the kernel read past its arrays)."""
        if n not in self._identities:
            fresh = self.initial_state(n)
            self._identities[n] = (
                type(fresh).__name__,
                tuple((k, v.shape, v.dtype.str) for k, v in fresh.arrays().items()),
            )
        return self._identities[n]

    def _owns(self, state: Any, n: int) -> bool:
        if not isinstance(state, ArrayState) or state.n != n:
            return False
        identity = self._identity(n)
        owner = getattr(state, "owner", None)
        if owner is identity:  # the common case, every call of a rollout: no tuple compared
            return True
        if owner == identity:  # a copy, or a deep copy of the controller with its state
            state.owner = identity
            return True
        # a state made otherwise (initial_state, a copy, a load): its shapes decide, once
        shapes = (type(state).__name__, tuple((k, v.shape, v.dtype.str) for k, v in state.arrays().items()))
        if shapes != identity:
            return False
        state.owner = identity
        return True

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    _ROLLBACK = False
    """Whether :meth:`predict` copies the state before :meth:`_compute` and restores it when the
    torques come out non-finite (the classical controllers: a few numbers per env)."""

    def _refuse(self, obs: np.ndarray, ok: np.ndarray) -> ValueError:
        """The error naming the observation entries outside ``[_obs_low, _obs_high]`` and their rows."""
        rows, cols = np.nonzero(~ok)
        entries = ", ".join(
            f"{self.plant.obs_names[c]}={obs[r, c].item()!r} in env {r}"
            for r, c in list(zip(rows.tolist(), cols.tolist(), strict=True))[:8]
        )
        return ValueError(
            f"{self.name}: non-finite observation, an entry beyond ±{OBS_LIMIT:g}, or no "
            f"funnel (not lower < 0 < upper) in env(s) {np.unique(rows).tolist()}: {entries}"
        )

    def reset(self) -> None:
        """Forget the internal state (the next call starts every env afresh)."""
        self.state = None

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """Torques for one observation ``(obs_dim,)`` or a batch ``(n, obs_dim)``.

        :param observation: raw env observation(s) (not normalised)
        :param state: the state returned by the previous call, or ``None`` to use ``self.state``
        :param episode_start: ``(n,)`` bools; True resets that env's controller state
        :param deterministic: ignored (the controllers are deterministic)
        :return: ``(torques, state)``, torques ``(2,)`` or ``(n, 2)`` in N·m within the bound
        """
        obs = np.asarray(observation, dtype=np.float64)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self._obs_dim:
            raise ValueError(
                f"{self.name}: observation must be ({self._obs_dim},) or "
                f"(n, {self._obs_dim}), got shape {obs.shape}"
            )
        single = obs.ndim == 1
        obs = np.ascontiguousarray(obs.reshape(-1, self._obs_dim))
        n = obs.shape[0]
        if not _inside(obs, self._obs_low, self._obs_high):
            raise self._refuse(obs, (obs >= self._obs_low) & (obs <= self._obs_high))  # NaN fails both
        if state is None:
            if self.state is None or self.state.n != n:
                self.state = self._new_state(n)
            state = self.state
        elif not self._owns(state, n):
            raise ValueError(
                f"{self.name}: state is not this controller's state for {n} env(s) (pass "
                "the state its predict returned, or None)"
            )
        reset = obs[:, self._t_col] < 0.5 * self.plant.dt  # a new array: the state may keep it
        if episode_start is not None:
            reset |= np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        before = state.copy() if self._ROLLBACK else None
        u = self._compute(obs, state, reset)
        if not _finite(u):
            if before is not None:
                for name, value in before.arrays().items():
                    getattr(state, name)[...] = value
            bad = np.flatnonzero(~np.isfinite(u).all(axis=1)).tolist()
            raise FloatingPointError(
                f"{self.name}: non-finite torque in env(s) {bad}"
                + (" (state unchanged)" if before is not None else "")
            )
        self.state = state
        return (u[0] if single else u), state

    # -- persistence --
    def _config_dict(self) -> dict[str, Any]:
        return {}

    @classmethod
    def _from_config_dict(cls, d: dict[str, Any], plant: NominalPlant, name: str) -> StatefulPolicy:
        return cls(plant, name=name, **d)

    def save(self, path: str | Path, state: ArrayState | None = None) -> Path:
        """Write configuration, nominal plant and state (``state`` or ``self.state``) to an ``.npz``.

        :return: the path written (``.npz`` appended if missing)
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        state = state if state is not None else self.state
        meta = {
            "class": type(self).__name__,
            "name": self.name,
            "config": self._config_dict(),
            "plant": self.plant.to_dict(),
        }
        arrays = {f"state.{k}": v for k, v in state.arrays().items()} if state is not None else {}
        with atomic_path(path) as tmp, tmp.open("wb") as f:  # a kill mid-save leaves the old file
            np.savez(f, meta=np.array(json.dumps(meta, default=json_default)), **arrays)
        return path

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, plant={self.plant.name!r}, dt={self.plant.dt})"


def load(path: str | Path) -> StatefulPolicy:
    """A controller saved with :meth:`StatefulPolicy.save`, its state restored (resume a run)."""
    with np.load(Path(path), allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        cls = POLICY_CLASSES[meta["class"]]
        ctrl = cls._from_config_dict(meta["config"], NominalPlant.from_dict(meta["plant"]), meta["name"])
        names = [k[len("state.") :] for k in data.files if k.startswith("state.")]
        if names:
            n = data[f"state.{names[0]}"].shape[0]
            state = ctrl.initial_state(n)
            for name in names:
                getattr(state, name)[...] = data[f"state.{name}"]
            ctrl.state = state
    return ctrl
