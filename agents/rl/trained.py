"""A trained agent as a ``predict`` policy. Loading runs no code.

``load_agent(folder)`` gives a :class:`TrainedAgent`, a policy on the raw 1 kHz env like the
controllers: it holds each action for ``action_repeat`` plant steps, normalises the observation
with the training statistics and rescales the action (``nsmooth evaluate`` / ``compare`` run it).
The folder's formats (``agent.json`` with the whole policy's ``policy.pth`` or the actor's
``actor.npz``, and ``obs_stats.npz``) are :mod:`nsmooth.agents.rl.agent_file`'s; SB3's
``model.zip`` and ``vecnormalize.pkl`` (the older format, and the training checkpoints) are
never read here. This module imports no training code; torch and SB3's policy classes are
imported when an agent is loaded.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth import controllers
from nsmooth.agents.rl.actor import Actor, ActorError, supports
from nsmooth.agents.rl.agent_file import (
    ACTOR_FILE,
    ACTOR_FORMAT,
    AGENT_FILE,
    STATS_FILE,
    AgentFileError,
    ObsStats,
    check_spec,
    load_policy,
    read_agent,
    read_checked,
)
from nsmooth.agents.rl.config import TrainConfig, residual_base
from nsmooth.agents.rl.fused import agent_fused
from nsmooth.agents.rl.loop import GUARD_FIELDS, agent_rows, combine_rows
from nsmooth.controllers.base import ArrayState, NominalPlant, StatefulPolicy
from nsmooth_envs.closed_loop import FIRST_ROW, Fused
from nsmooth_envs.params import flatten
from nsmooth_envs.plants import compiled_plant

__all__ = ["GUARD_HORIZON", "TrainedAgent", "load_agent"]


GUARD_HORIZON = 0.02
"""How far ahead the descent guard predicts, s (docs/rl.md#guard). Chosen on the pendulum's
shipped residual agents (2026-12-24; violating episodes of a seed's own base alone → of the
guarded seed): predicting one plant period (1 ms) ahead, PPO+LQR+shield's first seed left
`initial-error` more often than its base (27 against 23 of 100) and its third seed left `paper`,
which its base holds; from 10 ms on all three held `paper`, and at 50 ms the first seed left
`initial-error` 21 times. Over BLF-CESN-WO the residual kept its gain at 20 ms (`paper` steady
RMS −43 % against its base; −42 % unguarded) and lost it at 50 ms (−4 %). A torque's effect on the
error grows with the square of the time it acts: one plant period sees only its first step, not
the velocity it adds and the overshoot that follows. Chosen on benchmark episodes (`paper` and
the first 100 of `initial-error`): the guard's one setting is in-sample there, unlike the
controllers' gains, which are tuned on the tuning scenario alone."""


class _AgentState(ArrayState):
    ARRAYS = ("action", "count", "fault")

    def __init__(self, n: int) -> None:
        self.action = np.zeros((n, 2))
        self.count = np.zeros(n, dtype=np.int64)
        self.fault = np.zeros(n, dtype=np.int64)  # the residual base's (rollout flags these failed)


class TrainedAgent(StatefulPolicy):
    """A trained policy on the raw env (plant rate), like the controllers.

    :param model: anything with SB3's ``predict(obs, deterministic=True)``: the SB3 model while
        training, the policy module once loaded
    :param config: its :class:`TrainConfig`
    :param plant: the env's nominal plant
    :param obs_stats: the training normalisation, or ``None``
    :param guard: a residual agent's *descent guard* (docs/rl.md#guard): the residual is dropped
        at every step where, predicted :data:`GUARD_HORIZON` ahead on the nominal inertia, it would leave
        the largest normalised error ``max ξ`` higher than the base controller's torque alone
        (applied at evaluation, after the training shield; not for a plain agent)

    A residual agent's base controller runs at the plant rate as in training; a paper variant
    runs in safe mode (as :func:`nsmooth.agents.common.contenders.controller_factory` builds the
    controllers): the
    same torques, but an env whose base state turns non-finite gets zero base torque and its
    fault in the returned state's ``fault`` (so :func:`~nsmooth_envs.evaluation.rollout` fails
    that episode alone) instead of an exception that would fail every episode of the batch.
    """

    def __init__(
        self,
        model: Any,
        config: TrainConfig,
        plant: NominalPlant,
        obs_stats: ObsStats | None = None,
        name: str | None = None,
        guard: bool = False,
        actor: Actor | None = None,
    ) -> None:
        super().__init__(plant, name or f"{config.algo}-s{config.seed}")
        if guard and not config.residual:
            raise ValueError(f"{self.name}: the descent guard is for a residual agent; this one is plain")
        if model is None and actor is None:
            raise ValueError(f"{self.name}: a model or a compiled actor is needed")
        self.model, self.config, self.obs_stats, self.guard = model, config, obs_stats, bool(guard)
        if isinstance(actor, Actor) and (actor.obs_dim != len(plant.obs_names) or actor.action_dim != 2):
            raise ValueError(
                f"{self.name}: its actor maps {actor.obs_dim} values to {actor.action_dim}; "
                f"{plant.name} observes {len(plant.obs_names)} and takes 2 torques"
            )
        self.actor = actor
        """The compiled actor (:class:`~nsmooth.agents.rl.actor.Actor`) that :meth:`choose` runs,
        with ``obs_stats`` in it; ``None``: the model's own ``predict`` (torch)."""
        self._forward = None if model is None else model.predict
        self.control_rate_hz = 1.0 / (plant.dt * config.action_repeat)
        self.residual = None
        if config.residual:
            safe = {"safe_mode": True} if config.residual in controllers.VARIANTS else {}
            self.residual = residual_base(config.residual, plant, **safe)
        u_max = plant.torque_limit
        self._scale = config.residual_scale * u_max if self.residual is not None else u_max
        names = plant.obs_names  # the shield's and the guard's fields of the observation
        cols = np.array([[names.index(f"{f}_{i}") for i in range(2)] for f in GUARD_FIELDS], dtype=np.int64)
        shield = math.inf if config.shield_xi is None else float(config.shield_xi)
        self._combine = (
            shield,
            self.guard,
            GUARD_HORIZON,
            cols,
            compiled_plant(plant.name).plant_id,
            flatten(plant.params),
        )
        """:func:`~nsmooth.agents.rl.loop.combine_rows`' group: the shield's ``max ξ`` (∞: none),
        the guard and its horizon, the observation columns, the nominal inertia's plant and
        parameters."""

    def initial_state(self, n: int) -> ArrayState:
        """Per env: the steps since the held action was chosen, and the held action."""
        return _AgentState(n)

    def save(self, path: Any, state: Any = None) -> Any:
        """Refused: a trained agent is its training folder (:func:`load_agent` reads it).

        :raises TypeError: always
        """
        raise TypeError(
            f"{self.name}: a trained agent is its training folder; load it with "
            "nsmooth.agents.rl.trained.load_agent(folder)"
        )

    def kernel_args(self, state: Any, actor: Actor | None = None, seed_of: np.ndarray | None = None) -> tuple:
        """:func:`~nsmooth.agents.rl.loop.agent_rows`' ``ag`` group on ``state`` (its held actions
        and counts, changed in place), with this agent's compiled actor, or ``actor`` (several
        seeds stacked, row ``b`` by seed ``seed_of[b]``)."""
        n = state.count.shape[0]
        actor = actor if actor is not None else self.actor
        seeds = np.zeros(n, dtype=np.int64) if seed_of is None else seed_of
        return (
            actor.args,
            seeds,
            state.action,
            state.count,
            np.int64(self.config.action_repeat),
            float(self._scale),
            float(self.plant.torque_limit),
            np.zeros(n, dtype=np.int64),
            self._combine,
        )

    def _compute(self, obs: np.ndarray, state: Any, reset: np.ndarray) -> np.ndarray:
        if not isinstance(self.actor, Actor):  # the model's own predict (torch), or a stand-in actor
            state.count[reset] = 0
            due = state.count % self.config.action_repeat == 0
            if due.any():
                state.action[due] = self.choose(obs[due])
            state.count += 1
            torque = state.action * self._scale
            if self.residual is not None:
                torque = self.add_base(obs, reset, torque, state.fault)
            return np.clip(torque, -self.plant.torque_limit, self.plant.torque_limit)
        n = obs.shape[0]
        base = np.zeros((n, 2))
        if self.residual is not None:
            base, base_state = self.residual.predict(obs, episode_start=reset)
            state.fault[:] = getattr(base_state, "fault", 0)
        u = np.empty((n, 2))
        agent_rows(
            obs,
            reset,
            np.ones(n, dtype=np.bool_),
            self.kernel_args(state),
            base,
            self.residual is not None,
            u,
        )
        return u

    def choose(self, obs: np.ndarray) -> np.ndarray:
        """The policy's actions ``(m, 2)`` in ``[−1, 1]`` for raw observations ``(m, obs_dim)``
        (normalised with the training statistics, one forward pass): what is held next. The
        compiled actor where there is one, else the model's ``predict``."""
        if self.actor is not None:
            return self.actor.act(obs)
        seen = obs if self.obs_stats is None else self.obs_stats.normalise(obs)
        action, _ = self._forward(seen.astype(np.float32), deterministic=True)
        return np.clip(np.asarray(action, np.float64).reshape(-1, 2), -1.0, 1.0)

    def add_base(
        self, obs: np.ndarray, reset: np.ndarray, residual: np.ndarray, fault: np.ndarray
    ) -> np.ndarray:
        """A residual agent's torque before the bound: its base controller's on ``obs`` (that
        controller's own state, ``reset`` rows afresh; its faults written into ``fault``) plus
        ``residual`` (N·m), zeroed where the shield is up (``max ξ`` of ``obs`` above
        ``shield_xi``) and, with the guard, where it does not descend (:meth:`descends`); the
        arithmetic of :func:`~nsmooth.agents.rl.loop.combine_rows`."""
        base, base_state = self.residual.predict(obs, episode_start=reset)
        fault[:] = getattr(base_state, "fault", 0)
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        residual = np.ascontiguousarray(residual, dtype=np.float64)
        u = np.empty_like(residual)
        combine_rows(FIRST_ROW, obs.shape[0], obs, residual, np.ascontiguousarray(base), self._combine, u)
        return u

    def descends(self, obs: np.ndarray, residual: np.ndarray) -> np.ndarray:
        """The descent guard's test, per row: whether ``residual`` (N·m) leaves the predicted
        ``max ξ`` a time ``h`` ahead (:data:`GUARD_HORIZON`) no higher than the base torque alone
        does (:func:`~nsmooth.agents.rl.loop.combine_rows`). Both
        predictions extrapolate the error and the bounds from the observation
        (``e + h ė``, ``upper + h upper_dot``, ``lower + h lower_dot``); the residual's adds
        ``h²/2 · M(q)⁻¹ r``, its acceleration on the nominal inertia. The base's own
        acceleration is left out of both: an approximation (``max ξ`` bends where an error
        crosses zero and where the worst joint changes, so it would move some decisions), not
        a term that cancels. A residual that is not finite is reported as descending (it passes:
        the torque check then fails the step)."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        residual = np.ascontiguousarray(residual, dtype=np.float64)
        u = np.empty_like(residual)
        guarded = (math.inf, True, *self._combine[2:])  # the guard alone, the shield off
        combine_rows(FIRST_ROW, obs.shape[0], obs, residual, np.zeros_like(residual), guarded, u)
        return (u == residual).all(axis=1) | ~np.isfinite(residual).all(axis=1)

    def closed_loop(self, n: int) -> Fused | None:
        """The compiled loop of this agent and an env for ``n`` envs (:mod:`nsmooth.agents.rl.loop`;
        :func:`nsmooth_envs.evaluation.rollout` runs it), on the state ``predict(obs)`` would use;
        ``None`` without a compiled actor or with a base controller that has no compiled loop."""
        if not isinstance(self.actor, Actor):
            return None
        state = self.state if self.state is not None and self.state.n == n else self._new_state(n)
        self.state = state
        return agent_fused(self, self.actor, np.zeros(n, dtype=np.int64), state)


def _chain(*modules: Any) -> list[Any] | None:
    """The ``torch.nn`` modules of an MLP as the functions their ``forward`` calls (``F.linear``
    with the layer's own weight and bias, ``F.relu``, ``torch.tanh`` ...), in order: the same
    arithmetic without ``Module.__call__``'s hooks and dispatch (a third of a small MLP's time);
    ``None`` for any other module (then the modules themselves run)."""
    import functools

    import torch
    from torch import nn
    from torch.nn import functional as F

    simple = {nn.ReLU: F.relu, nn.Tanh: torch.tanh}
    ops: list[Any] = []
    for module in modules:
        for m in module if isinstance(module, nn.Sequential) else (module,):
            if type(m) is nn.Linear:
                ops.append(functools.partial(_linear, m))
            elif type(m) in simple and not getattr(m, "inplace", False):
                ops.append(simple[type(m)])
            elif type(m) is nn.Identity:
                continue
            else:
                return None
    return ops


def _linear(layer: Any, h: Any) -> Any:
    """``nn.Linear.forward``: ``F.linear`` with the layer's current weight and bias."""
    from torch.nn import functional as F

    return F.linear(h, layer.weight, layer.bias)


class _EvalForward:
    """SB3's ``BasePolicy.predict(obs, deterministic=...)`` of a flat-Box policy module that is
    only evaluated (a loaded agent): the same ``_predict`` and the same action post-processing
    (clipped to the action space, or unscaled from a squashed output), without the per-call
    switch to eval mode (made once, here) and the observation checks. A deterministic action of
    PPO, SAC, TQC or TD3 is computed as SB3 computes its distribution's mode, without building
    the distribution (:meth:`_mode`: the same modules on the same tensors, so the same action,
    bitwise; ``tests/test_agents.py``). A batch of a vector env's episodes in about half the time
    of SB3's ``predict``, a single observation in about a third."""

    def __init__(self, policy: Any) -> None:
        import torch

        policy.set_training_mode(False)
        self.policy, self._torch = policy, torch
        space = policy.action_space
        self._low, self._high, self._shape = space.low, space.high, space.shape
        self._mode = self._mode_of(policy)

    @staticmethod
    def _mode_of(policy: Any) -> Any:
        """``mode(obs_tensor) -> actions``, the deterministic action as SB3's distributions give it,
        or ``None`` where this policy's is not one of the plain cases (then ``_predict`` runs)."""
        import torch
        from stable_baselines3.common.distributions import (
            DiagGaussianDistribution,
            SquashedDiagGaussianDistribution,
        )

        if getattr(policy, "use_sde", False):
            return None
        actor = getattr(policy, "actor", None)
        kind = type(actor).__module__ if actor is not None else ""
        if isinstance(getattr(policy, "action_dist", None), DiagGaussianDistribution):  # PPO: the mean
            chain = _chain(policy.mlp_extractor.policy_net, policy.action_net)
        elif kind in ("stable_baselines3.sac.policies", "sb3_contrib.tqc.policies") and isinstance(
            actor.action_dist, SquashedDiagGaussianDistribution
        ):
            chain = _chain(actor.latent_pi, actor.mu)  # the squashed mean: tanh below
            chain = chain and [*chain, torch.tanh]
        elif kind == "stable_baselines3.td3.policies":
            chain = _chain(actor.mu)  # deterministic: its forward is its action
        else:
            return None
        if not chain:
            return None

        def mode(obs: Any) -> Any:
            h = obs.float()  # SB3's preprocessing of a Box observation; the flatten of a flat one is a view
            for op in chain:
                h = op(h)
            return h

        return mode

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """Actions ``(n, action_dim)`` for observations ``(n, obs_dim)``, as SB3's ``predict``."""
        obs = np.asarray(obs).reshape((-1, *self.policy.observation_space.shape))
        with self._torch.no_grad():
            tensor = self._torch.as_tensor(obs)
            if deterministic and self._mode is not None:
                actions = self._mode(tensor)
            else:
                actions = self.policy._predict(tensor, deterministic=deterministic)
        actions = actions.cpu().numpy().reshape((-1, *self._shape))
        if self.policy.squash_output:
            return self.policy.unscale_action(actions), None
        return np.clip(actions, self._low, self._high), None


def load_agent(path: str | Path, env: Any | None = None, guard: bool = False) -> TrainedAgent:
    """The agent in folder ``path`` (written by :func:`~nsmooth.agents.rl.agent_file.write_agent`) as a
    policy on ``env`` (default: a fresh env of the agent's id).
    Reads JSON, ``.npz`` plain arrays and tensors only.

    :param guard: a residual agent with the descent guard (:class:`TrainedAgent`)
    :raises AgentFileError: a missing, altered or mismatched file (the message names it)
    """
    path = Path(path)
    config, meta = read_agent(path)
    spec = meta.get("policy")
    check_spec(spec, path / AGENT_FILE)
    stats = None
    if config.normalize_obs:
        data = read_checked(path / STATS_FILE, meta["files"][STATS_FILE])
        stats = ObsStats.read(path / STATS_FILE, size=spec["obs_dim"], data=data)
    env = env if env is not None else gym.make(config.env_id)
    plant = NominalPlant.from_env(env)
    if len(plant.obs_names) != spec["obs_dim"]:
        raise AgentFileError(
            f"{path / AGENT_FILE}: the policy observes {spec['obs_dim']} values, "
            f"{config.env_id} gives {len(plant.obs_names)}"
        )
    name = f"{config.algo}-s{config.seed}"
    if supports(spec) and meta["format"] == ACTOR_FORMAT:  # no torch
        data = read_checked(path / ACTOR_FILE, meta["files"][ACTOR_FILE])
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {k: np.array(npz[k]) for k in npz.files}
        except (OSError, ValueError, EOFError) as exc:  # also a pickled object array: refused
            raise AgentFileError(f"{path / ACTOR_FILE}: not an npz of plain arrays: {exc}") from None
        try:
            actor = Actor.from_arrays(spec, arrays, stats, where=str(path / ACTOR_FILE))
        except ActorError as exc:
            raise AgentFileError(str(exc)) from None
        return TrainedAgent(None, config, plant, stats, name=name, guard=guard, actor=actor)
    import torch

    torch.set_num_threads(1)  # one small MLP forward pass per call: threads only add overhead
    policy = load_policy(path, meta)
    actor = Actor.from_policy(policy, spec, stats) if supports(spec) else None
    agent = TrainedAgent(policy, config, plant, stats, name=name, guard=guard, actor=actor)
    agent._forward = _EvalForward(policy).predict  # evaluated only: eval mode once, not per call
    return agent
