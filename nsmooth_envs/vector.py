"""``TrackingVectorEnv``: ``num_envs`` copies of :class:`~nsmooth_envs.env.TrackingEnv` in one
batched kernel (``gymnasium.make_vec(id, num_envs)``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .checks import reset_options
from .core import INFO_SLICES, OBS_NAMES, TERMINATION_REASONS, make_core
from .env import TaskAttributes, render_fps
from .funnel import FunnelParams
from .outcome import INFO_ARRAY_KEYS, step_outcome
from .references import Reference
from .task import INFO

__all__ = ["TrackingVectorEnv"]


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """An ``AutoresetMode`` from itself, its value (``"SameStep"``) or its name (``"SAME_STEP"``,
    ``"same_step"``)."""
    if isinstance(mode, str) and mode.upper() in AutoresetMode.__members__:
        return AutoresetMode[mode.upper()]
    try:
        return AutoresetMode(mode)
    except ValueError:
        raise ValueError(
            f"autoreset_mode must be an AutoresetMode or one of "
            f"{[m.name for m in AutoresetMode]}, got {mode!r}"
        ) from None


class TrackingVectorEnv(TaskAttributes, VectorEnv):
    """``num_envs`` independent tracking tasks stepped together; see
    :class:`~nsmooth_envs.env.TrackingEnv` for the task, spaces, reward and kwargs.

    * Seeding follows Gymnasium's vector envs: ``reset(seed=s)`` seeds env ``k`` with ``s + k``
      (or ``seed`` may be a list), so env ``k`` equals ``TrackingEnv`` reset with ``seed=s + k``;
      ``np_random_seed`` is the tuple of the envs' seeds, as ``SyncVectorEnv``'s.
    * ``autoreset_mode`` (``gymnasium.make_vec(id, n, autoreset_mode=...)``, an
      ``AutoresetMode`` or its value), as Gymnasium's ``SyncVectorEnv`` does it:

      - ``NEXT_STEP`` (default): the step after an env terminates or truncates returns its reset
        observation and info, reward 0, and ignores its action;
      - ``SAME_STEP``: an env that ends is reset in the same step; the step returns its reset
        observation and info, with the last observation and info in ``infos["final_obs"]``
        (an object array) and ``infos["final_info"]`` (masked to the envs that ended);
      - ``DISABLED``: nothing is reset; reset ended envs with
        ``reset(options={"reset_mask": mask})`` before stepping them again (stepping one raises).
    * ``infos`` holds every key of the single env's ``info`` batched along axis 0, each with
      the Gymnasium ``"_key"`` mask; ``termination_reason`` (an object array, ``None`` for the
      envs that did not terminate, masked to those that did) appears on steps where some env
      terminated.
    * ``reset(options=...)`` applies the options to every env being reset; ``q0`` and ``qdot0``
      may also be given per env, shape ``(num_envs, 2)``; ``options["reset_mask"]`` (a bool numpy
      array ``(num_envs,)`` with at least one True) resets only those envs (and seeds only those):
      the others keep their observations, and the infos hold only the envs reset (the others'
      ``"_key"`` masks False, their values zero), as ``SyncVectorEnv``'s. A mask that is not a
      numpy array or not bool raises ``TypeError``, one of another shape or all False
      ``ValueError`` (Gymnasium's own checks).
    * ``max_episode_steps`` (which ``make_vec`` passes on) truncates episodes after that many
      steps, as ``TimeLimit`` does for the single env.
    * ``render_mode="rgb_array"``: :meth:`render` returns a tuple of one frame per env, as
      ``SyncVectorEnv`` does (what Gymnasium's vector ``RecordVideo`` and ``HumanRendering`` take).

    ``tests/test_interop.py`` holds it to ``SyncVectorEnv`` over the single env, exactly, in every
    autoreset mode and under Gymnasium's vector wrappers.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        num_envs: int = 1,
        plant: str = "pendulum",
        *,
        dt: float | None = None,
        substeps: int | None = None,
        episode_seconds: float = 10.0,
        reference: str | Reference = "paper",
        funnel: FunnelParams | None = None,
        params: Any = None,
        param_spread: float = 0.0,
        obs_noise: float | Sequence[float] = 0.0,
        encoder_resolution: float = 0.0,
        action_delay: int = 0,
        terminate_on_violation: bool = False,
        reward_type: str = "funnel",
        charge_discount: float = 1.0,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
    ) -> None:
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self._core = make_core(
            plant,
            num_envs,
            dt=dt,
            substeps=substeps,
            episode_seconds=episode_seconds,
            reference=reference,
            funnel=funnel,
            params=params,
            param_spread=param_spread,
            obs_noise=obs_noise,
            encoder_resolution=encoder_resolution,
            action_delay=action_delay,
            terminate_on_violation=terminate_on_violation,
            reward_type=reward_type,
            charge_discount=charge_discount,
            max_episode_steps=max_episode_steps,
        )
        self.num_envs = self._core.n
        self.plant_name = self._core.plant.name
        u_max = self._core.u_max
        self.single_action_space = gym.spaces.Box(-u_max, u_max, (2,), np.float64)
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (len(OBS_NAMES),), np.float64)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.obs_names = OBS_NAMES
        self.render_mode = render_mode
        self.metadata = {
            **self.metadata,
            "autoreset_mode": self.autoreset_mode,
            "render_fps": render_fps(self._core.dt),
        }
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._last_obs, self._last_block = self._core.new_buffers()
        self._started = np.zeros(self.num_envs, dtype=bool)  # which envs have been reset once
        self._seeds: list[int | None] = [None] * self.num_envs  # each env's generator's seed
        self._ready = False  # every env has: step may run

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every env, or those ``options["reset_mask"]`` marks; ``seed``: one int (env ``k``
        gets ``seed + k``) or one seed per env. Returns ``(obs (n, 23), info)``.

        :raises TypeError: ``options`` not a dict (or None), a bad ``reset_mask`` or option type
        :raises ValueError: an unknown option, a seed list of another length, an initial error
            outside the funnel; on any error the envs are left as they were, generators included
        """
        core, n = self._core, self.num_envs
        options = reset_options(options, ("reset_mask",))
        mask = options.pop("reset_mask", None)
        rows = np.arange(n) if mask is None else np.flatnonzero(self._check_mask(mask))
        saved = (list(core.rngs), list(self._seeds), self._np_random)
        try:
            if seed is not None:
                given: list[int | None] = [None] * n
                seeds = [seed + k for k in range(n)] if isinstance(seed, int) else list(seed)
                if len(seeds) != n:
                    raise ValueError(f"seed must be an int or a list of {n} seeds, got {len(seeds)}")
                for k in rows:
                    given[k] = seeds[k]
                self._seed(given)
            self._seed_unknown(rows)
            obs, block = core.new_buffers()
            core.reset(rows, options, obs, block)
        except BaseException:
            core.rngs[:], self._seeds[:], self._np_random = saved
            raise
        self._np_random = core.rngs[0]
        self._started[rows] = True
        self._ready = bool(self._started.all())
        if mask is not None:  # envs not reset keep their last observation
            keep = np.setdiff1d(np.arange(n), rows)
            obs[keep], block[:, keep] = self._last_obs[keep], self._last_block[:, keep]
        self._autoreset[rows] = False
        self._last_obs, self._last_block = obs, block
        return obs, self._infos(block, np.zeros(n, dtype=np.int64), None if mask is None else mask.copy())

    def _seed(self, seeds: list[int | None]) -> None:
        """Seed env ``k`` with ``seeds[k]`` (None: keep its generator) and record the seeds."""
        self._core.seed(seeds)
        for k, s in enumerate(seeds):
            if s is not None:
                self._seeds[k] = s

    def _seed_unknown(self, rows: Any) -> None:
        """Give the envs of ``rows`` that have no known seed and have drawn nothing yet a random
        one, as a single env's ``np_random`` draws its own on first use: every seed
        :attr:`np_random_seed` reports is then one that reproduces the env's episodes."""
        if self._ready:  # every env has been reset, so seeded: nothing to do
            return
        fresh: list[int | None] = [None] * self.num_envs
        for k in np.asarray(rows, dtype=np.int64).tolist():
            if self._seeds[k] is None and not self._started[k]:
                fresh[k] = int(np.random.SeedSequence().entropy)
        if any(s is not None for s in fresh):
            self._seed(fresh)

    @property
    def np_random_seed(self) -> tuple[int, ...]:
        """Each env's seed, as ``SyncVectorEnv.np_random_seed`` gives them (a tuple, env ``k``'s
        at ``k``): ``(s, s + 1, ...)`` after ``reset(seed=s)``; an env reset without a seed
        keeps its seed; one never seeded gets a random seed on first use; -1 where the seed is
        unknown (Gymnasium's convention)."""
        self._seed_unknown(np.flatnonzero(~self._started))
        return tuple(-1 if s is None else s for s in self._seeds)

    def _check_mask(self, mask: Any) -> np.ndarray:
        """``options["reset_mask"]``, checked as ``SyncVectorEnv`` checks it (the same errors)."""
        n = self.num_envs
        if not isinstance(mask, np.ndarray):
            raise TypeError(f"options['reset_mask'] must be a numpy array, got {type(mask).__name__}")
        if mask.shape != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
        if mask.dtype != np.bool_:
            raise TypeError(f"options['reset_mask'] must have dtype=np.bool_, got {mask.dtype}")
        if not mask.any():
            raise ValueError("options['reset_mask'] must reset at least one env (it is all False)")
        return mask

    def step(self, actions: Any):
        """Step every env with ``actions (n, 2)``; returns ``(obs, rewards, terminations,
        truncations, info)``, the envs that ended reset as ``autoreset_mode`` says.

        :raises gymnasium.error.ResetNeeded: some env has never been reset (its state is no
            episode's), as the ``OrderEnforcing`` of ``SyncVectorEnv``'s envs raises it
        """
        if not self._ready:
            raise ResetNeeded(
                f"Cannot call step() before reset(): env(s) "
                f"{np.flatnonzero(~self._started).tolist()} have no episode yet"
            )
        core, mode = self._core, self.autoreset_mode
        resetting = self._autoreset if mode == AutoresetMode.NEXT_STEP else None
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise ValueError(
                f"env(s) {np.flatnonzero(self._autoreset).tolist()} ended: reset them with "
                "reset(options={'reset_mask': mask}) before stepping (autoreset_mode=DISABLED)"
            )
        some = resetting is not None and bool(resetting.any())
        stepping = ~resetting if some else None  # None: every env (no mask to apply)
        obs, block = core.new_buffers()
        core.step(actions, stepping, obs, block)
        if some:
            core.reset(np.flatnonzero(resetting), None, obs, block)
        rewards, terminated, truncated, status = step_outcome(core, block)
        rewards = rewards.copy()
        if some:
            truncated &= stepping
            terminated &= stepping
            rewards[resetting] = 0.0
        self._autoreset = terminated | truncated
        infos = self._infos(block, status)
        if mode == AutoresetMode.SAME_STEP and self._autoreset.any():
            obs, infos = self._reset_ended(obs, block, status)
        self._last_obs, self._last_block = obs, block
        return obs, rewards, terminated, truncated, infos

    def _reset_ended(self, obs: np.ndarray, block: np.ndarray, status: np.ndarray):
        """SAME_STEP: reset the envs that just ended, keeping their last step's observation and
        info in ``final_obs`` / ``final_info`` (masked to them), as ``SyncVectorEnv`` does."""
        ended = self._autoreset.copy()
        final_obs = np.full(self.num_envs, None, dtype=object)
        for k in np.flatnonzero(ended):
            final_obs[k] = obs[k].copy()
        new_obs, new_block = obs.copy(), block.copy()
        self._core.reset(np.flatnonzero(ended), None, new_obs, new_block)
        self._autoreset[:] = False
        infos = self._infos(new_block, np.zeros(self.num_envs, dtype=np.int64))
        infos["final_obs"], infos["_final_obs"] = final_obs, ended
        infos["final_info"], infos["_final_info"] = self._infos(block, status, ended.copy()), ended.copy()
        return new_obs, infos

    def _infos(
        self, block: np.ndarray, status: np.ndarray, present: np.ndarray | None = None
    ) -> dict[str, Any]:
        """The batched ``info`` of ``block``, Gymnasium's way (``VectorEnv._add_info``): every key
        with its ``"_key"`` mask, for the envs ``present`` (None: all; the others' values zero,
        or None in an object array)."""
        every = np.ones(self.num_envs, dtype=bool) if present is None else present
        infos: dict[str, Any] = {}
        for key in INFO_ARRAY_KEYS:
            infos[key], infos["_" + key] = block[INFO_SLICES[key]].T, every
        violation = block[INFO_SLICES["violation"]].astype(bool).T  # exactly 0.0 or 1.0
        infos["violation"], infos["_violation"] = violation, every
        infos["cost"], infos["_cost"] = block[INFO.cost].copy(), every
        if present is not None:
            absent = ~present
            for key in (*INFO_ARRAY_KEYS, "violation", "cost"):
                infos[key] = infos[key].copy()
                infos[key][absent] = 0
        ended = status != 0 if present is None else (status != 0) & present
        if ended.any():  # Gymnasium's convention: a key set for some envs, with its mask
            reasons = np.full(self.num_envs, None, dtype=object)
            reasons[ended] = np.asarray(TERMINATION_REASONS, dtype=object)[status[ended]]
            infos["termination_reason"], infos["_termination_reason"] = reasons, ended
        return infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """A frame per env (``render_mode="rgb_array"``), each as :meth:`TrackingEnv.render` draws
        it: ``VectorEnv.render``'s contract, ``SyncVectorEnv``'s frames."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        from .render import frame_of

        return tuple(frame_of(self._core, k, self._last_block[:, k]) for k in range(self.num_envs))
