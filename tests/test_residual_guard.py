"""The residual agents' descent guard (docs/rl.md#guard): the residual passes exactly where it
does not raise the predicted largest normalised error (on the pendulum, whose nominal inertia is
diagonal: each joint's torque moves its own error), and a non-finite residual is not hidden."""

import gymnasium as gym
import numpy as np
import pytest

import nsmooth_envs  # noqa: F401
from nsmooth.agents.rl.config import AGENTS_ROOT
from nsmooth.agents.rl.trained import load_agent
from nsmooth_envs.funnel import xi
from nsmooth_envs.plants import get_plant

ENV = "BLFPendulum-v0"
GROUP = AGENTS_ROOT / "pendulum" / "PPO+LQR+shield@1000Hz"


def _obs(agent, e, e_dot=(0.0, 0.0), q=(0.1, -0.2)):
    """An observation with the given errors, error rates and angles, a symmetric funnel of ±0.05."""
    names = agent.plant.obs_names
    obs = np.zeros((1, len(names)))
    for j in range(2):
        obs[0, names.index(f"e_{j}")], obs[0, names.index(f"e_dot_{j}")] = e[j], e_dot[j]
        obs[0, names.index(f"q_{j}")] = q[j]
        obs[0, names.index(f"upper_{j}")], obs[0, names.index(f"lower_{j}")] = 0.05, -0.05
    return obs


def test_the_guard_passes_a_residual_that_pulls_the_worst_joint_in_and_stops_one_that_pushes_it_out():
    agent = load_agent(sorted(GROUP.iterdir())[0], guard=True)
    obs = _obs(agent, e=(0.03, 0.01))  # joint 0 the worst, above the reference
    inverse = np.linalg.inv(get_plant("pendulum").mass_matrix(obs[:, [0, 11]], agent.plant.params)[0])
    inward = -np.linalg.solve(inverse, [1.0, 0.0])  # a torque whose acceleration is (−1, 0)
    assert agent.descends(obs, inward[None] * 20)[0]
    assert not agent.descends(obs, -inward[None] * 20)[0]
    assert agent.descends(obs, np.zeros((1, 2)))[0]  # no residual: the base's own prediction
    # the other joint may be pushed out while it stays below the worst; at a tie it may not
    outward_second = np.linalg.solve(inverse, [0.0, 1.0])[None] * 20
    assert agent.descends(obs, outward_second)[0]
    tie = _obs(agent, e=(0.03, 0.03))
    assert not agent.descends(tie, outward_second)[0] and agent.descends(tie, -outward_second)[0]
    # below the reference (e < 0) the inward direction flips
    below = _obs(agent, e=(-0.03, 0.01))
    assert agent.descends(below, -inward[None] * 20)[0] and not agent.descends(below, inward[None] * 20)[0]


def test_the_guarded_torque_is_the_base_alone_where_the_residual_is_stopped():
    env = gym.make_vec(ENV, 8, episode_seconds=0.3, param_spread=0.2)
    folder = sorted(GROUP.iterdir())[0]
    plain, guarded = load_agent(folder, env), load_agent(folder, env, guard=True)
    base = load_agent(folder, env)
    base.actor.weights[-1][...] = 0.0  # the same agent, its output layer zero: no residual
    base.actor.biases[-1][...] = 0.0
    limit = plain.plant.torque_limit
    obs, _ = env.reset(seed=3)
    stopped = passed = 0
    for _ in range(60):
        u_plain, _ = plain.predict(obs)
        u_guard, _ = guarded.predict(obs)
        u_base, _ = base.predict(obs)
        residual = plain.state.action * plain._scale  # the agent's held residual, before the shield
        names = plain.plant.obs_names
        e, upper, lower = (
            obs[:, [names.index(f"{f}_{j}") for j in range(2)]] for f in ("e", "upper", "lower")
        )
        shielded = xi(e, upper, lower).max(axis=1) > plain.config.shield_xi
        residual = np.where(shielded[:, None], 0.0, residual)
        keep = guarded.descends(obs, residual) & ~shielded  # where the guard alone decides
        free = ~keep & ~shielded
        np.testing.assert_array_equal(u_guard[shielded], u_base[shielded])
        np.testing.assert_array_equal(u_guard[free], u_base[free])
        np.testing.assert_array_equal(u_guard[keep], u_plain[keep])
        stopped, passed = stopped + int(free.sum()), passed + int(keep.sum())
        assert np.all(np.abs(u_guard) <= limit)
        obs, *_ = env.step(u_plain)  # the same states for all three
    assert stopped > 0 and passed > 0  # both branches ran


def test_the_guard_is_for_residual_agents_and_a_guarded_group_is_not_an_unguarded_one():
    from nsmooth.agents.compare.stacked import SeedGroup

    with pytest.raises(ValueError, match="for a residual agent"):
        load_agent(sorted((AGENTS_ROOT / "pendulum" / "PPO@1000Hz").iterdir())[0], guard=True)
    folders = sorted(GROUP.iterdir())[:2]
    assert not SeedGroup.fits([load_agent(folders[0]), load_agent(folders[1], guard=True)])
    assert SeedGroup.fits([load_agent(f, guard=True) for f in folders])


def test_a_guarded_agent_whose_residual_turns_nan_fails_instead_of_becoming_its_base():
    env = gym.make_vec(ENV, 2, episode_seconds=0.3)
    agent = load_agent(sorted(GROUP.iterdir())[0], env, guard=True)
    agent.actor.weights[0][...] = np.nan  # past the load's check: every action NaN
    obs, _ = env.reset(seed=1)
    with pytest.raises(FloatingPointError, match="non-finite torque"):
        agent.predict(obs)
