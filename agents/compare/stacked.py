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

from nsmooth.agents.rl.actor import Actor
from nsmooth.agents.rl.fused import Failure, agent_fused
from nsmooth.agents.rl.loop import agent_rows
from nsmooth.controllers.dsc import FAULTS
from nsmooth_envs.closed_loop import Fused
from nsmooth_envs.evaluation import Rollout, rollout

__all__ = ["SeedGroup", "StackedPolicy", "rollout_stacked"]

OBSERVATION = FAULTS.index("observation")
"""The DSC's fault code of a refused observation (its ``predict`` raises on it)."""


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
        start = None if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        actions = np.zeros((n, 2))
        for k, policy in enumerate(self.policies):
            rows = slice(k * self.m, (k + 1) * self.m)
            if self._dead[k]:
                continue
            try:
                action, state.states[k] = policy.predict(
                    obs[rows],
                    state=state.states[k],
                    episode_start=None if start is None else start[rows],
                    deterministic=deterministic,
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

    def _fail(self, k: int, state: Any, message: str) -> None:
        """Policy ``k`` failed: not called again, its rows flagged and their error kept."""
        self._dead[k] = True
        state.fault[k * self.m : (k + 1) * self.m] = 1
        for row in range(k * self.m, (k + 1) * self.m):
            self.errors[row] = message


class _GroupState:
    """A :class:`SeedGroup`'s state: per row, the held action in ``[−1, 1]``, the periods since it
    was chosen, and the fault flag (a seed's base controller's, or its failure)."""

    def __init__(self, n: int) -> None:
        self.action, self.count = np.zeros((n, 2)), np.zeros(n, dtype=np.int64)
        self.fault = np.zeros(n, dtype=np.int64)


class SeedGroup:
    """The seeds of one trained agents' group on rows ``[k m, (k + 1) m)`` of one batch, as
    :class:`StackedPolicy` runs them, bitwise (``tests/test_compare_stacked.py``), with the work
    every seed repeats done once for all rows: the call and observation checks, the action
    repeat's count, the torque's scale and bound. Each seed's forward pass
    (:meth:`~nsmooth.agents.rl.trained.TrainedAgent.choose`) and residual base
    (:meth:`~nsmooth.agents.rl.trained.TrainedAgent.add_base`) run on its own rows, as in its
    own rollout; a seed whose call raises, whose observation is refused or whose torque is not
    finite fails alone, with the message its own rollout would give (:attr:`errors`).

    :param agents: :class:`~nsmooth.agents.rl.trained.TrainedAgent` s that :meth:`fits`
    :param rows_each: ``m``, the rows of each
    """

    def __init__(self, agents: Sequence[Any], rows_each: int) -> None:
        if not self.fits(agents):
            raise ValueError("SeedGroup: the agents differ in more than their weights (SeedGroup.fits)")
        if int(rows_each) != rows_each or rows_each < 1:
            raise ValueError(f"SeedGroup: rows_each must be a whole number >= 1, got {rows_each!r}")
        self.agents, self.m = list(agents), int(rows_each)
        self.state: _GroupState | None = None
        """The last call's state (what a call without ``state`` continues from)."""
        self.errors: dict[int, str] = {}
        self._dead = [False] * len(self.agents)
        head = self.agents[0]
        self._repeat, self._scale, self._limit = (
            head.config.action_repeat,
            head._scale,
            head.plant.torque_limit,
        )
        self._dim, self._t_col, self._half_dt = head._obs_dim, head._t_col, 0.5 * head.plant.dt
        self._rows = [slice(k * self.m, (k + 1) * self.m) for k in range(len(self.agents))]
        actors = [a.actor for a in self.agents]
        self._actor = Actor.stack(actors) if all(isinstance(a, Actor) for a in actors) else None
        """The seeds' compiled actors as one (row ``b`` by seed ``b // m``): one kernel call a step
        for every seed's due rows, the arithmetic of each seed's own :meth:`choose`."""
        self._seed_of = np.repeat(np.arange(len(self.agents), dtype=np.int64), self.m)
        self._bound: tuple | None = None

    @staticmethod
    def fits(policies: Sequence[Any]) -> bool:
        """Whether ``policies`` are trained agents acting alike but for their weights and statistics:
        the same plant interface, action repeat, torque scale, residual base and shield."""
        from nsmooth.agents.rl.trained import TrainedAgent

        if not policies or not all(type(p) is TrainedAgent for p in policies):
            return False

        def key(p: Any) -> tuple:
            c = p.config
            plant = (p.plant.dt, p.plant.obs_names, p.plant.torque_limit)
            return (plant, c.action_repeat, p._scale, c.residual, c.shield_xi, type(p.residual), p.guard)

        return len({key(p) for p in policies}) == 1

    def predict(
        self, observation: Any, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, _GroupState]:
        """Every seed's torques on its rows; ``(actions (n, 2), state)``."""
        obs = np.asarray(observation, dtype=np.float64)
        n = len(self.agents) * self.m
        if obs.shape != (n, self._dim):
            raise ValueError(f"SeedGroup: observation must be ({n}, {self._dim}), got shape {obs.shape}")
        obs = np.ascontiguousarray(obs)
        if state is None:
            state = self.state if self.state is not None else _GroupState(n)
        elif not isinstance(state, _GroupState) or state.fault.shape != (n,):
            raise ValueError(
                f"SeedGroup: state is not a SeedGroup state for {n} rows (pass what predict returned)"
            )
        head = self.agents[0]
        ok = (obs >= head._obs_low) & (obs <= head._obs_high)  # NaN fails both
        if not ok.all():  # a seed whose rows are refused fails
            for k, (agent, rows) in enumerate(zip(self.agents, self._rows, strict=True)):
                if not self._dead[k] and not ok[rows].all():
                    self._fail(k, state, f"ValueError: {agent._refuse(obs[rows], ok[rows])}")
        reset = obs[:, self._t_col] < self._half_dt
        if episode_start is not None:
            reset |= np.broadcast_to(np.asarray(episode_start, dtype=bool).reshape(-1), (n,))
        if self._actor is not None:
            torque = self._kernel_torques(obs, reset, state)
        else:
            torque = self._seed_torques(obs, reset, state)
        for k, (agent, rows) in enumerate(zip(self.agents, self._rows, strict=True)):
            if not self._dead[k] and not np.isfinite(torque[rows]).all():
                bad = np.flatnonzero(~np.isfinite(torque[rows]).all(axis=1)).tolist()
                self._fail(k, state, f"FloatingPointError: {agent.name}: non-finite torque in env(s) {bad}")
            if self._dead[k]:
                torque[rows] = 0.0
        self.state = state
        return torque, state

    def _kernel_torques(self, obs: np.ndarray, reset: np.ndarray, state: _GroupState) -> np.ndarray:
        """The torques of every live seed by one call of the agents' kernel
        (:func:`~nsmooth.agents.rl.loop.agent_rows`), each seed's base controller on its rows."""
        head, n = self.agents[0], obs.shape[0]
        base = np.zeros((n, 2))
        if head.residual is not None:
            for k, rows in enumerate(self._rows):
                if self._dead[k]:
                    continue
                try:
                    torques, base_state = self.agents[k].residual.predict(
                        obs[rows], episode_start=reset[rows]
                    )
                except Exception as exc:
                    self._fail(k, state, f"{type(exc).__name__}: {exc}")
                    continue
                base[rows] = torques
                state.fault[rows] = getattr(base_state, "fault", 0)
        live = np.repeat(~np.array(self._dead), self.m)
        torque = np.empty((n, 2))
        agent_rows(obs, reset, live, self._args(state), base, head.residual is not None, torque)
        return torque

    def _args(self, state: _GroupState) -> tuple:
        """The kernel's ``ag`` group on ``state`` (built once per state)."""
        if self._bound is None or self._bound[0] is not state:
            self._bound = (state, self.agents[0].kernel_args(state, self._actor, self._seed_of))
        return self._bound[1]

    def _seed_torques(self, obs: np.ndarray, reset: np.ndarray, state: _GroupState) -> np.ndarray:
        """The torques of each live seed by its own :meth:`choose` and :meth:`add_base` (agents
        whose actors do not stack)."""
        head = self.agents[0]
        state.count[reset] = 0
        due = state.count % self._repeat == 0
        for k, rows in enumerate(self._rows):
            if not self._dead[k] and due[rows].any():
                try:
                    state.action[rows][due[rows]] = self.agents[k].choose(obs[rows][due[rows]])
                except Exception as exc:
                    self._fail(k, state, f"{type(exc).__name__}: {exc}")
        state.count += 1
        torque = state.action * self._scale
        if head.residual is not None:
            for k, rows in enumerate(self._rows):
                if self._dead[k]:
                    continue
                try:
                    torque[rows] = self.agents[k].add_base(
                        obs[rows], reset[rows], torque[rows], state.fault[rows]
                    )
                except Exception as exc:
                    self._fail(k, state, f"{type(exc).__name__}: {exc}")
        return np.clip(torque, -self._limit, self._limit)

    def closed_loop(self, n: int) -> Fused | None:
        """The group's compiled loop with the env for its ``n`` rows (:mod:`nsmooth.agents.rl.loop`):
        plain agents and residuals over a classical law or the DSC, whose actors stack (one base
        controller for every row: a residual base is built from its name and the plant alone, so
        the seeds' bases are one controller); ``None`` otherwise
        (then :func:`~nsmooth_envs.evaluation.rollout` steps through :meth:`predict`). A seed that
        is refused, whose base raises or whose torque is not finite fails alone, as in
        :meth:`predict`."""
        if self._actor is None or n != len(self.agents) * self.m or any(self._dead):
            return None  # (a seed failed in an earlier rollout: predict fails its rows again)
        state = self.state if self.state is not None else _GroupState(n)
        self.state = state
        return agent_fused(self.agents[0], self._actor, self._seed_of, state, group=self._fail_seeds)

    def _fail_seeds(self, failed: Failure) -> np.ndarray:
        """The compiled loop stopped on a fault: fail the seeds :meth:`predict` would have failed
        at this step, in its order (refused, base raising, torque not finite); their rows."""
        head = self.agents[0]
        rows_failed = np.zeros(len(self.agents) * self.m, dtype=bool)
        for k, (agent, rows) in enumerate(zip(self.agents, self._rows, strict=True)):
            if self._dead[k] or not failed.active[rows].any():
                continue
            obs, active = failed.obs[rows], failed.active[rows]
            message = None
            codes = failed.base_faults(rows)
            if failed.refused[rows].any():
                ok = (obs >= head._obs_low) & (obs <= head._obs_high)
                if ok.all():  # inside the agent's range, outside its base's (the DSC's funnel)
                    base_ok = (obs >= head.residual._obs_low) & (obs <= head.residual._obs_high)
                    message = f"ValueError: {head.residual._refuse(obs, base_ok)}"
                else:
                    message = f"ValueError: {agent._refuse(obs, ok)}"
            elif (base := failed.base_error(rows, head.residual.name if head.residual else "")) is not None:
                message = f"FloatingPointError: {base}"
            elif codes is not None and (codes == OBSERVATION).any():
                base_ok = (obs >= head.residual._obs_low) & (obs <= head.residual._obs_high)
                message = f"ValueError: {head.residual._refuse(obs, base_ok)}"  # as the base's predict
            else:
                if codes is not None:  # the base's safe mode zeroed these rows: they fail, the seed runs on
                    self.state.fault[rows] = codes
                    rows_failed[rows] |= (codes != 0) & active
                if not np.isfinite(failed.u[rows][active]).all():
                    bad = np.flatnonzero(~np.isfinite(failed.u[rows]).all(axis=1)).tolist()
                    message = f"FloatingPointError: {agent.name}: non-finite torque in env(s) {bad}"
            if message is not None:
                self._fail(k, self.state, message)
                rows_failed[rows] = True
        return rows_failed

    _fail = StackedPolicy._fail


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
    stacked = SeedGroup(policies, episodes) if SeedGroup.fits(policies) else StackedPolicy(policies, episodes)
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
