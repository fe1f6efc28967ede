"""Policies stacked in one rollout (nsmooth compare's agents' seeds): each gets the rollout it would
have had alone, bitwise, a failing one included, and compare's rows do not change."""

import json

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401
from nsmooth import controllers
from nsmooth.agents.compare.stacked import rollout_stacked
from nsmooth_envs.evaluation import rollout

ENV = "BLFPendulum-v0"
SHORT = {"episode_seconds": 0.6}


def _alone(factory, episodes, seed=3, **kw):
    env = gym.make(ENV, **SHORT) if episodes == 1 else gym.make_vec(ENV, episodes, **SHORT)
    try:
        return rollout(factory(env), env, seed=seed, record=True, **kw)
    finally:
        env.close()


def _same(a, b):
    assert a.metrics.keys() == b.metrics.keys() and a.traces.keys() == b.traces.keys()
    for key in a.metrics:
        assert np.array_equal(a.metrics[key], b.metrics[key], equal_nan=key != "termination_reason"), key
    for key in a.traces:
        assert np.array_equal(a.traces[key], b.traces[key], equal_nan=True), key
    assert a.errors == b.errors


class _RaisesAt:
    """PD that raises on its ``k``-th call."""

    def __init__(self, env, k):
        self.inner, self.k, self.calls = controllers.make("PD", env), k, 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        if self.calls == self.k:
            raise RuntimeError("broke at call 40")
        return self.inner.predict(obs, state, episode_start, deterministic)


class _NaNAt(_RaisesAt):
    """PD whose ``k``-th action is NaN."""

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        action, state = self.inner.predict(obs, state, episode_start, deterministic)
        return (np.full_like(action, np.nan) if self.calls == self.k else action), state


def _broken(env):
    raise ValueError("cannot be built")


@pytest.mark.parametrize("episodes", [1, 2])
def test_each_stacked_policy_gets_the_rollout_it_would_have_alone(episodes):
    factories = [
        lambda env: controllers.make("BLF-CESN-WO", env),
        lambda env: _RaisesAt(env, 40),
        _broken,
        lambda env: controllers.make("PID-DZ", env),
        lambda env: _NaNAt(env, 25),
    ]
    ran = rollout_stacked(ENV, factories, episodes=episodes, seed=3, env_kwargs=SHORT, record=True)
    assert [p is None for p, _ in ran] == [False, False, True, False, False]
    assert "cannot be built" in str(ran[2][1])
    for factory, (_, result) in zip(factories, ran, strict=True):
        if factory is _broken:
            continue
        _same(result, _alone(factory, episodes))
    raised = ran[1][1]
    assert raised.metrics["failed"].all()
    assert set(raised.errors.values()) == {"RuntimeError: broke at call 40"}
    assert not ran[0][1].metrics["failed"].any()  # the others ran on
    assert "non-finite action" in next(iter(ran[4][1].errors.values()))


def test_compare_rows_of_a_stacked_group_are_the_seeds_own(tmp_path):
    from nsmooth.agents.compare.agent_folders import agent_factories
    from nsmooth.agents.compare.run import _Run, _run_one, compare_plant
    from nsmooth.agents.rl.config import AGENTS_ROOT

    every = agent_factories(str(AGENTS_ROOT / "pendulum"), ENV)
    factories = {name: f for name, f in every.items() if f.group == "SAC+LQR@100Hz"}
    assert len(factories) >= 2 and len({f.group for f in factories.values()}) == 1
    rows, results = compare_plant(ENV, factories, episode_seconds=0.6, record=True, progress=False)
    for name, factory in factories.items():
        kwargs, options = {"param_spread": 0.0, "episode_seconds": 0.6}, {"transient": 2.0, "record": True}
        run = _Run(ENV, 1, 0, kwargs, options, False)
        ((alone_row, alone),) = _run_one(run, name, factory).values()
        _same(results[name], alone)
        row = next(r for r in rows if r["policy"] == name)
        assert json.dumps(row, sort_keys=True) == json.dumps(alone_row, sort_keys=True)  # NaN as NaN
    assert rows[-1]["policy"].endswith(f"IQM ({len(factories)} seeds)")


class _BrokenActor:
    """A seed's actor that raises, or returns NaN, from its ``k``-th call on (not an
    :class:`~nsmooth.agents.rl.actor.Actor`: the group then calls each seed's own)."""

    def __init__(self, actor, k, how):
        self.actor, self.k, self.how, self.calls = actor, k, how, 0

    def act(self, obs):
        self.calls += 1
        action = self.actor.act(obs)
        if self.calls >= self.k:
            if self.how == "raise":
                raise RuntimeError(f"forward broke at call {self.k}")
            action = np.full_like(action, np.nan)
        return action


def _nan_weights(agent):
    """A seed whose actor's first layer holds a NaN (past the load's check): every action NaN."""
    agent.actor.weights[0][0, 0, 0] = np.nan


@pytest.mark.parametrize("path", ["stacked", "per-seed"])
@pytest.mark.parametrize("group", ["PPO@100Hz", "PPO+LQR+shield@1000Hz", "SAC+BLF-CESN-WO@100Hz"])
def test_a_group_of_trained_seeds_runs_as_one_policy_and_gives_each_seed_its_own_rollout(
    group, path, monkeypatch
):
    """The seeds of a shipped group go through :class:`SeedGroup` (one call a step for all of
    them), and each seed's rollout is bitwise its own: plain, residual with the shield, a paper
    base at 100 Hz. ``stacked``: the seeds' compiled actors as one kernel call, a seed with a NaN
    weight failing alone; ``per-seed``: actors the group cannot stack, one raising at its 7th
    forward pass and one turning NaN at its 12th, each failing alone with its own rollout's
    message."""
    from nsmooth.agents.compare import stacked
    from nsmooth.agents.rl.config import AGENTS_ROOT
    from nsmooth.agents.rl.trained import load_agent

    folders = sorted((AGENTS_ROOT / "pendulum" / group).iterdir())
    assert len(folders) >= 3

    def factory(folder, broken=None):
        def make(env):
            agent = load_agent(folder, env)
            if broken == "nan-weights":
                _nan_weights(agent)
            elif broken is not None:
                agent.actor = _BrokenActor(agent.actor, *broken)
            return agent

        return make

    if path == "stacked":
        plans = [None, None, "nan-weights"] + [None] * (len(folders) - 3)
    else:
        plans = [None, (7, "raise"), (12, "nan")] + [None] * (len(folders) - 3)
    factories = [factory(f, b) for f, b in zip(folders, plans, strict=True)]
    groups = []
    real = stacked.SeedGroup.__init__
    monkeypatch.setattr(
        stacked.SeedGroup, "__init__", lambda self, *a, **k: groups.append(self) or real(self, *a, **k)
    )
    ran = stacked.rollout_stacked(ENV, factories, episodes=2, seed=3, env_kwargs=SHORT, record=True)
    assert groups  # the group's path, not one call per seed
    assert (groups[0]._actor is not None) == (path == "stacked")
    for make, (_, result) in zip(factories, ran, strict=True):
        _same(result, _alone(make, 2))
    if path == "per-seed":
        assert set(ran[1][1].errors.values()) == {"RuntimeError: forward broke at call 7"}
    assert "non-finite torque" in next(iter(ran[2][1].errors.values()))
    assert not ran[0][1].metrics["failed"].any()  # the others ran on


def test_agents_that_differ_in_more_than_their_weights_are_not_one_group():
    from nsmooth.agents.compare.stacked import SeedGroup
    from nsmooth.agents.rl.config import AGENTS_ROOT
    from nsmooth.agents.rl.trained import load_agent

    root = AGENTS_ROOT / "pendulum"
    plain = [load_agent(f) for f in sorted((root / "PPO@100Hz").iterdir())[:2]]
    shielded = load_agent(sorted((root / "PPO+LQR+shield@1000Hz").iterdir())[0])
    assert SeedGroup.fits(plain)
    assert not SeedGroup.fits([*plain, shielded]) and not SeedGroup.fits([])
    assert not SeedGroup.fits([plain[0], controllers.make("PD", gym.make(ENV))])
    with pytest.raises(ValueError, match="differ in more than their weights"):
        SeedGroup([*plain, shielded], 1)


def test_a_seed_group_checks_its_input_and_continues_its_own_state():
    from nsmooth.agents.compare.stacked import SeedGroup
    from nsmooth.agents.rl.config import AGENTS_ROOT
    from nsmooth.agents.rl.trained import load_agent

    env = gym.make_vec(ENV, 4, **SHORT)
    agents = [load_agent(f, env) for f in sorted((AGENTS_ROOT / "pendulum" / "PPO@100Hz").iterdir())[:2]]
    group = SeedGroup(agents, 2)
    obs, _ = env.reset(seed=0)
    torques = []
    for _ in range(6):  # no state passed: the last call's, as a controller's predict does
        torque = group.predict(obs, episode_start=np.zeros(4, bool))[0]
        torques.append(torque)
        obs, *_ = env.step(torque)
    assert group.state.count.tolist() == [6] * 4  # continued, not restarted each call
    assert all(np.array_equal(t, torques[0]) for t in torques)  # a 10-period hold: one choice in 6 periods
    assert not np.array_equal(torques[0][0], torques[0][2])  # each seed's own weights
    with pytest.raises(ValueError, match=r"observation must be \(4, 23\)"):
        group.predict(obs[:3])
    with pytest.raises(ValueError, match="not a SeedGroup state"):
        group.predict(obs, state=object())
    with pytest.raises(ValueError, match="rows_each"):
        SeedGroup(agents, 0)
