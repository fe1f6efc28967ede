"""A trained agent's deterministic action, compiled: one numba kernel over rows, no torch
(docs/rl.md#actor).

:class:`Actor` holds the tensors ``predict`` uses (``actor.npz``:
:func:`nsmooth.agents.rl.agent_file.actor_keys`) as float64 arrays and computes, per row, what
SB3's ``predict(obs, deterministic=True)`` computes:

* the observation normalised with the training statistics, ``clip((obs − mean) / √(var + ε), ±clip)``
  (:class:`~nsmooth.agents.rl.agent_file.ObsStats`), then rounded to float32 as the policy sees it;
* the MLP: ``h ← act(W h + b)`` per hidden layer (Tanh or ReLU), then the output layer;
* the action: PPO's mean clipped to the action bounds; SAC's and TQC's squashed mean and TD3's
  output through ``tanh``, then unscaled to the bounds as SB3 does (``low + ½ (a + 1)(high − low)``);
* clipped to ``[−1, 1]``, what :meth:`~nsmooth.agents.rl.trained.TrainedAgent.choose` holds.

The arithmetic is float64 on the float32 weights, each sum taken in the order of its inputs: the
same on every machine (``tanh`` is the C library's, as the env's ``sin`` and ``exp`` are) and at
every batch size (a row depends on its own observation and
weights alone), where torch's float32 matrix products change with the CPU's kernels and the
batch (a shipped agent re-run on another machine moved its steady RMS by up to 4 %, a chaotic
closed loop amplifying the rounding). Against torch's float32 forward the actions agree to about
1e-6 (``tests/test_agent_loop.py``). Several seeds of one architecture stack into one :class:`Actor`
(``seed_of[row]`` picks a row's weights): a group of seeds in one call.

What it does not cover (:func:`supports`): CrossQ's batch-normalised actor, gSDE; those agents
run their torch policy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from nsmooth_envs.compiled import jit

if TYPE_CHECKING:
    from nsmooth.agents.rl.agent_file import ObsStats

__all__ = ["Actor", "ActorError", "TANH", "RELU", "supports", "actor_rows"]

TANH = 0
"""The hidden layers' activation code of ``Tanh``."""
RELU = 1
"""The hidden layers' activation code of ``ReLU``."""
_HIDDEN = {"Tanh": TANH, "ReLU": RELU}
_LAYERS = {  # algo: (hidden-layer prefix, output-layer prefix, index step of the hidden linears)
    "PPO": ("mlp_extractor.policy_net.", "action_net.", 2),
    "SAC": ("actor.latent_pi.", "actor.mu.", 2),
    "TQC": ("actor.latent_pi.", "actor.mu.", 2),
    "TD3": ("actor.mu.", None, 2),
}
_UNUSED = {"PPO": ("log_std",), "SAC": ("actor.log_std.",), "TQC": ("actor.log_std.",), "TD3": ()}
"""Tensors an actor file holds that the deterministic action does not read (the exploration noise)."""


class ActorError(ValueError):
    """Arrays that are not the actor of the architecture they claim (the message says which)."""


def supports(spec: Mapping[str, Any]) -> bool:
    """Whether an agent of this ``agent.json`` policy spec runs on :class:`Actor` (PPO, SAC, TQC,
    TD3 with Tanh or ReLU layers and no gSDE)."""
    kwargs = spec.get("kwargs", {}) or {}
    return spec.get("algo") in _LAYERS and spec.get("activation") in _HIDDEN and not kwargs.get("use_sde")


def _hidden_sizes(spec: Mapping[str, Any]) -> list[int]:
    arch = spec["net_arch"]
    return list(arch.get("pi", []) if isinstance(arch, dict) else arch)


class Actor:
    """The deterministic actions of one architecture's MLP actors, one per seed, compiled.

    :param weights: per layer, ``(seeds, in, out)`` (the linear's weight transposed)
    :param biases: per layer, ``(seeds, out)``
    :param hidden: :data:`TANH` or :data:`RELU`
    :param squash: the output through ``tanh`` and unscaled (SAC, TQC, TD3), else clipped (PPO)
    :param low: action bounds ``(action_dim,)``
    :param high: action bounds
    :param mean: per seed, the observation statistics ``(seeds, obs_dim)`` (0 without any)
    :param std: ``√(var + ε)`` ``(seeds, obs_dim)`` (1 without statistics)
    :param clip: ``(seeds,)`` (∞ without statistics)
    """

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        hidden: int,
        squash: bool,
        low: np.ndarray,
        high: np.ndarray,
        mean: np.ndarray,
        std: np.ndarray,
        clip: np.ndarray,
    ) -> None:
        self.weights = tuple(np.ascontiguousarray(w, dtype=np.float64) for w in weights)
        self.biases = tuple(np.ascontiguousarray(b, dtype=np.float64) for b in biases)
        self.mean, self.std = np.ascontiguousarray(mean, np.float64), np.ascontiguousarray(std, np.float64)
        self.clip = np.ascontiguousarray(clip, np.float64)
        self.low, self.high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        self.hidden, self.squash = int(hidden), bool(squash)
        seeds = self.weights[0].shape[0]
        width = max(max(w.shape[1], w.shape[2]) for w in self.weights)
        self._scratch = np.zeros((2, width))
        shapes_ok = all(
            w.ndim == 3 and b.shape == (seeds, w.shape[2]) and w.shape[0] == seeds
            for w, b in zip(self.weights, self.biases, strict=True)
        ) and all(a.shape[2] == b.shape[1] for a, b in zip(self.weights[:-1], self.weights[1:], strict=True))
        dim, out = self.weights[0].shape[1], self.weights[-1].shape[2]
        if not shapes_ok or self.mean.shape != (seeds, dim) or self.std.shape != (seeds, dim):
            raise ActorError("Actor: layers, biases and statistics do not chain")
        if self.clip.shape != (seeds,) or self.low.shape != (out,) or self.high.shape != (out,):
            raise ActorError("Actor: clip or action bounds of the wrong size")
        self.seeds, self.obs_dim, self.action_dim = seeds, dim, out

    @classmethod
    def from_arrays(
        cls,
        spec: Mapping[str, Any],
        arrays: Mapping[str, np.ndarray],
        stats: Any = None,
        where: str = "actor",
    ) -> Actor:
        """One seed's actor from its ``actor.npz`` arrays (by ``state_dict`` key), its
        ``agent.json`` policy ``spec`` and its :class:`~nsmooth.agents.rl.agent_file.ObsStats`
        (or ``None``), checked: exactly the tensors of the architecture, each float32 of its
        shape and finite.

        :raises ActorError: anything else (the message names ``where`` and the tensor)
        """
        if not supports(spec):
            raise ActorError(
                f"{where}: {spec.get('algo')} / {spec.get('activation')} is not a compiled actor"
            )
        algo = spec["algo"]
        hidden_at, out_at, step = _LAYERS[algo]
        sizes = [spec["obs_dim"], *_hidden_sizes(spec), spec["action_dim"]]
        names = [f"{hidden_at}{step * i}" for i in range(len(sizes) - 2)]
        names.append(out_at[:-1] if out_at else f"{hidden_at}{step * (len(sizes) - 2)}")
        wanted = {f"{n}.{p}" for n in names for p in ("weight", "bias")}
        unused = {k for k in arrays if k.startswith(_UNUSED[algo])}
        if set(arrays) - unused != wanted:
            extra, missing = sorted(set(arrays) - unused - wanted), sorted(wanted - set(arrays))
            raise ActorError(
                f"{where}: does not fit the {algo} actor of {sizes} in agent.json "
                f"(unexpected {extra}, missing {missing})"
            )
        weights, biases = [], []
        for i, name in enumerate(names):
            for part, shape in (("weight", (sizes[i + 1], sizes[i])), ("bias", (sizes[i + 1],))):
                a = np.asarray(arrays[f"{name}.{part}"])
                if a.shape != shape or a.dtype != np.float32:
                    raise ActorError(
                        f"{where}: {name}.{part} is {a.dtype}{list(a.shape)}, "
                        f"the architecture's float32{list(shape)}"
                    )
                if not np.isfinite(a).all():
                    raise ActorError(f"{where}: {name}.{part} holds non-finite values")
            weights.append(np.asarray(arrays[f"{name}.weight"]).T[None])
            biases.append(np.asarray(arrays[f"{name}.bias"])[None])
        dim = sizes[0]
        if stats is None:
            mean, std, clip = np.zeros((1, dim)), np.ones((1, dim)), np.array([np.inf])
        else:
            mean, std = stats.mean[None], np.sqrt(stats.var + stats.epsilon)[None]
            clip = np.array([stats.clip])
        return cls(
            weights,
            biases,
            _HIDDEN[spec["activation"]],
            algo != "PPO",
            np.array(spec["action_low"]),
            np.array(spec["action_high"]),
            mean,
            std,
            clip,
        )

    @classmethod
    def from_policy(cls, policy: Any, spec: Mapping[str, Any], stats: ObsStats | None = None) -> Actor:
        """The actor of an SB3 policy module as it is now (e.g. while training), with ``stats``."""
        from nsmooth.agents.rl.agent_file import actor_arrays

        return cls.from_arrays(spec, actor_arrays(policy, spec["algo"]), stats, where=type(policy).__name__)

    @classmethod
    def stack(cls, actors: Sequence[Actor]) -> Actor | None:
        """One :class:`Actor` of several (seed ``k`` the ``k``-th's weights), or ``None`` where they
        differ in more than their weights and statistics."""
        head = actors[0]
        same = all(
            a.hidden == head.hidden
            and a.squash == head.squash
            and np.array_equal(a.low, head.low)
            and np.array_equal(a.high, head.high)
            and [w.shape[1:] for w in a.weights] == [w.shape[1:] for w in head.weights]
            for a in actors
        )
        if not same:
            return None
        return cls(
            [np.concatenate([a.weights[i] for a in actors]) for i in range(len(head.weights))],
            [np.concatenate([a.biases[i] for a in actors]) for i in range(len(head.biases))],
            head.hidden,
            head.squash,
            head.low,
            head.high,
            np.concatenate([a.mean for a in actors]),
            np.concatenate([a.std for a in actors]),
            np.concatenate([a.clip for a in actors]),
        )

    @property
    def args(self) -> tuple:
        """The kernel's ``actor`` argument (:func:`actor_rows`), with a scratch of its own (two
        threads acting through one actor do not share one)."""
        return (
            self.weights,
            self.biases,
            self.mean,
            self.std,
            self.clip,
            self.hidden,
            self.squash,
            self.low,
            self.high,
            np.zeros_like(self._scratch),
        )

    def act(self, obs: np.ndarray, seed_of: np.ndarray | None = None) -> np.ndarray:
        """The actions ``(m, action_dim)`` in ``[−1, 1]`` for raw observations ``(m, obs_dim)``; row
        ``i`` by seed ``seed_of[i]`` (default: seed 0)."""
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"Actor: observations must be (m, {self.obs_dim}), got shape {obs.shape}")
        m = obs.shape[0]
        seeds = np.zeros(m, dtype=np.int64) if seed_of is None else np.asarray(seed_of, dtype=np.int64)
        if seeds.shape != (m,) or (m and (seeds.min() < 0 or seeds.max() >= self.seeds)):
            raise ValueError(f"Actor: seed_of must be ({m},) indices below {self.seeds}")
        out = np.empty((m, self.action_dim))
        actor_rows(np.arange(m, dtype=np.int64), seeds, obs, self.args, out)
        return out


@jit
def actor_rows(rows, seed_of, obs, actor, out):
    """Rows ``rows`` of ``out (n, action_dim)``: row ``b``'s action from ``obs[b]`` by the weights of
    seed ``seed_of[b]`` (the module docstring's arithmetic); other rows untouched."""
    weights, biases, mean, std, clip, hidden, squash, low, high, scratch = actor
    h, g = scratch[0], scratch[1]
    dim, layers = obs.shape[1], len(weights)
    for r in range(rows.shape[0]):
        b = rows[r]
        s = seed_of[b]
        for c in range(dim):
            v = (obs[b, c] - mean[s, c]) / std[s, c]
            if v < -clip[s]:
                v = -clip[s]
            elif v > clip[s]:
                v = clip[s]
            h[c] = np.float64(np.float32(v))  # the policy's float32 input
        width = dim
        for layer in range(layers):
            w, bias = weights[layer], biases[layer]
            n_out = w.shape[2]
            for o in range(n_out):
                g[o] = 0.0
            for i in range(width):
                x = h[i]
                for o in range(n_out):
                    g[o] += w[s, i, o] * x
            hidden_layer = layer < layers - 1
            for o in range(n_out):
                v = g[o] + bias[s, o]
                if hidden_layer:
                    if hidden == 0:
                        v = math.tanh(v)
                    elif v < 0.0:  # ReLU (a NaN stays NaN)
                        v = 0.0
                h[o] = v
            width = n_out
        for a in range(out.shape[1]):
            v = h[a]
            if squash:
                v = low[a] + 0.5 * (math.tanh(v) + 1.0) * (high[a] - low[a])
            elif v < low[a]:
                v = low[a]
            elif v > high[a]:
                v = high[a]
            if v < -1.0:
                v = -1.0
            elif v > 1.0:
                v = 1.0
            out[b, a] = v
