"""Several policies in one rollout: policy ``k`` acts on its own rows of one vector env.

``nsmooth compare`` runs each trained agent's seed on the paper scenario. One rollout per seed
paid the env step, the rollout's bookkeeping and the per-step Python once per seed;
:func:`rollout_stacked` runs the seeds of a group side by side instead, each on its own rows of
one vector env (every row's reset seed the one its own rollout would get), and splits the result
into one :class:`~nsmooth_envs.evaluation.Rollout` per policy. A row of a vector env is bitwise
the single env, and each policy is called on its own rows alone, exactly as in its own rollout, so
each policy's rollout is the one it would have had alone (``tests/test_compare.py``), a policy
that raises or returns a non-finite action included: its rows fail with its error, the others
run on.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth_envs.evaluation import Rollout, rollout

__all__ = ["StackedPolicy", "rollout_stacked"]


class _StackedState:
    """The policies' states, and the rows a policy failed in (``fault``: nonzero there, which
    :func:`~nsmooth_envs.evaluation.rollout` fails as a controller fault)."""

    def __init__(self, states: list[Any], n: int) -> None:
        self.states, self.fault = states, np.zeros(n, dtype=np.int64)


class StackedPolicy:
    """``policies[k]`` on rows ``[k m, (k + 1) m)`` of a batch of ``len(policies) · m``.

    A policy that raises, returns a non-finite action or flags a fault in its state (``fault``) is
    not called again: its rows get zero torque and a nonzero ``fault`` in the returned state, and
    :attr:`errors` keeps its message by row.
    """

    def __init__(self, policies: Sequence[Any], rows_each: int) -> None:
        self.policies, self.m = list(policies), int(rows_each)
        self.errors: dict[int, str] = {}
        self._dead = [False] * len(self.policies)

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, _StackedState]:
        """Each policy's ``predict`` on its rows; ``(actions (n, 2), state)``."""
        obs = np.asarray(observation)
        n = obs.shape[0]
        if state is None:
            state = _StackedState([None] * len(self.policies), n)
        start = np.ones(n, bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        actions = np.zeros((n, 2))
        for k, policy in enumerate(self.policies):
            rows = slice(k * self.m, (k + 1) * self.m)
            if self._dead[k]:
                continue
            try:
                action, state.states[k] = policy.predict(
                    obs[rows], state=state.states[k], episode_start=start[rows], deterministic=deterministic
                )
                action = np.asarray(action, dtype=np.float64).reshape(self.m, 2)
                if not np.all(np.isfinite(action)):  # the message of a rollout of its own (one env: (2,))
                    shown = action.reshape(-1) if self.m == 1 else action
                    raise ValueError(f"policy returned a non-finite action {shown.tolist()}")
            except Exception as exc:  # as rollout fails a raising policy: its rows, with the error
                self._fail(k, state, f"{type(exc).__name__}: {exc}")
                continue
            actions[rows] = action
            fault = getattr(state.states[k], "fault", None)
            if fault is not None:
                state.fault[rows] = np.asarray(fault).reshape(-1)
        return actions, state

    def _fail(self, k: int, state: _StackedState, message: str) -> None:
        self._dead[k] = True
        state.fault[k * self.m : (k + 1) * self.m] = 1
        for row in range(k * self.m, (k + 1) * self.m):
            self.errors[row] = message


def _rows(result: Rollout, rows: slice, errors: dict[int, str]) -> Rollout:
    """The part of a stacked rollout that belongs to one policy, as its own rollout would give it."""
    metrics = {key: np.array(value[rows]) for key, value in result.metrics.items()}
    longest = int(metrics["steps"].max()) if metrics["steps"].size else 0  # as finish_traces cuts
    traces = {  # (T, n, ...) per row; (T,) fields (the time) are every row's
        key: np.array(value[:longest, rows] if value.ndim > 1 else value[:longest])
        for key, value in result.traces.items()
    }
    own = {}
    for row in range(rows.start, rows.stop):
        message = errors.get(row) or result.errors.get(row)
        if message is not None:
            own[row - rows.start] = message
            if row in errors:  # failed by its own error, not as a "controller fault"
                metrics["termination_reason"][row - rows.start] = message
    return Rollout(metrics, traces, own, result.dt)


def rollout_stacked(
    env_id: str,
    factories: Sequence[Any],
    *,
    episodes: int = 1,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    **options: Any,
) -> list[tuple[Any, Rollout | Exception]]:
    """Each of ``factories`` (``factory(env) -> policy``) on ``episodes`` episodes of ``env_id``
    (reset seeds ``seed … seed + episodes - 1``, as a rollout of its own on a vector env of
    ``episodes`` envs gives them), all in one vector env; ``options``: :func:`rollout`'s.

    :return: per factory, ``(policy, its rollout)``, or ``(None, the exception)`` for a factory
        that raised (the others run)
    """
    built: list[tuple[Any, Rollout | Exception]] = []
    policies = []
    kwargs = env_kwargs or {}
    probe = gym.make_vec(env_id, max(1, episodes), vectorization_mode="vector_entry_point", **kwargs)
    try:
        for factory in factories:
            try:
                policy = factory(probe)
            except ImportError:
                raise
            except Exception as exc:
                built.append((None, exc))
                continue
            built.append((policy, None))
            policies.append(policy)
    finally:
        probe.close()
    if not policies:
        return built
    env = gym.make_vec(env_id, episodes * len(policies), vectorization_mode="vector_entry_point", **kwargs)
    stacked = StackedPolicy(policies, episodes)
    try:
        seeds = [seed + k for k in range(episodes)] * len(policies)
        result = rollout(stacked, env, seed=seeds, **options)
    finally:
        env.close()
    out, k = [], 0
    for policy, error in built:
        if policy is None:
            out.append((None, error))
            continue
        out.append((policy, _rows(result, slice(k * episodes, (k + 1) * episodes), stacked.errors)))
        k += 1
    return out
