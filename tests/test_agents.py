"""RL baselines: wrappers, a smoke training of each algorithm (save, load, evaluate), resume."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import controllers  # noqa: E402
from agents.train import TrainConfig, load_agent, make_train_env, train  # noqa: E402
from agents.wrappers import ActionRepeat, LagrangianPenalty, ResidualAction  # noqa: E402
from nsmooth_envs.evaluation import rollout  # noqa: E402

FAST = {"PPO": {"n_envs": 2, "n_steps": 64, "batch_size": 64, "n_epochs": 1},
        "SAC": {"learning_starts": 50, "batch_size": 32},
        "TD3": {"learning_starts": 50, "batch_size": 32}}


def test_action_repeat_averages_reward_and_sums_cost():
    base = gym.make("BLFPendulum-v0")
    rep = ActionRepeat(gym.make("BLFPendulum-v0"), 5)
    base.reset(seed=0)
    rep.reset(seed=0)
    action = np.array([300.0, -300.0])
    rewards, costs = [], []
    for _ in range(5):
        _, r, _, _, info = base.step(action)
        rewards.append(r)
        costs.append(info["cost"])
    _, r_rep, _, _, info_rep = rep.step(action)
    assert r_rep == pytest.approx(np.mean(rewards)) and info_rep["cost"] == pytest.approx(sum(costs))
    with pytest.raises(ValueError):
        ActionRepeat(base, 0)


def _looped_repeat(env, action, k):
    """ActionRepeat's fold written out: what the one-kernel repeat must equal bitwise."""
    total, cost, steps = 0.0, 0.0, 0
    for _ in range(k):
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += reward
        cost += info["cost"]
        if terminated or truncated:
            break
    return obs, total / steps, terminated, truncated, {**info, "cost": cost}


@pytest.mark.parametrize("kwargs", [
    {"episode_seconds": 0.0235},  # truncation inside a repeat
    {"episode_seconds": 0.5, "terminate_on_violation": True},  # termination inside a repeat
    {"episode_seconds": 0.0235, "obs_noise": 0.01, "param_spread": 0.2},  # noise refills
])  # fmt: skip
def test_held_action_repeat_equals_the_step_loop_bitwise(kwargs):
    held, looped = ActionRepeat(gym.make("BLFPendulum-v0", **kwargs), 7), gym.make("BLFPendulum-v0", **kwargs)
    rng = np.random.default_rng(1)
    ends = 0
    for episode in range(2):
        held.reset(seed=episode)
        looped.reset(seed=episode)
        for _ in range(400):
            action = rng.uniform(-60.0, 60.0, 2) if "obs_noise" in kwargs else np.zeros(2)
            a, b = held.step(action), _looped_repeat(looped, action, 7)
            assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4]
            assert a[4].keys() == b[4].keys()
            assert all(np.array_equal(a[4][key], b[4][key]) for key in a[4])
            if a[2] or a[3]:
                ends += 1
                break
    assert ends == 2
    assert held._held_step() is not None  # the comparison ran through the one-kernel path


def test_residual_with_zero_action_is_the_controller_and_the_shield_drops_the_residual():
    env = gym.make("BLFPendulum-v0")
    alone = rollout(controllers.make("BLF-CESN-WO", env), env, max_steps=300, record=True)
    residual = ResidualAction(gym.make("BLFPendulum-v0"), controllers.make("BLF-CESN-WO", env), 50.0)
    residual.reset(seed=0)
    for k in range(300):
        _, _, _, _, info = residual.step(np.zeros(2))
        assert np.array_equal(info["commanded_torque"], alone.traces["u"][k, 0])
    shielded = ResidualAction(gym.make("BLFPendulum-v0"), controllers.make("BLF-CESN-WO", env), 50.0,
                              shield_xi=0.5)  # fmt: skip
    shielded.reset(seed=0)  # ξ1(0) ≈ 0.83 > 0.5: the residual is dropped
    _, _, _, _, info = shielded.step(np.array([50.0, 50.0]))
    assert np.array_equal(info["commanded_torque"], alone.traces["u"][0, 0]) and shielded.shielded_steps == 1


def test_lagrangian_penalty_subtracts_lambda_times_cost():
    env = LagrangianPenalty(gym.make("BLFPendulum-v0", terminate_on_violation=False), lam=3.0)
    plain = gym.make("BLFPendulum-v0")
    env.reset(seed=0)
    plain.reset(seed=0)
    for _ in range(400):  # zero torque: the pendulum falls out of the funnel
        _, r, term, _, info = env.step(np.zeros(2))
        _, r0, _, _, _ = plain.step(np.zeros(2))
        assert r == pytest.approx(r0 - 3.0 * info["cost"])
        if term:
            break
    assert info["cost"] > 0


@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3"])
def test_each_algorithm_trains_saves_loads_and_evaluates(tmp_path, algo):
    config = TrainConfig(algo=algo, timesteps=200, out=str(tmp_path / algo), eval_every=100,
                         checkpoint_every=100, hyperparams=FAST[algo], episode_seconds=1.0)  # fmt: skip
    trained = train(config)
    assert (tmp_path / algo / "model.zip").exists() and (tmp_path / algo / "vecnormalize.pkl").exists()
    curve = (tmp_path / algo / "curve.csv").read_text().splitlines()
    assert len(curve) >= 2  # header + at least one evaluation
    agent = load_agent(tmp_path / algo)
    assert agent.control_rate_hz == pytest.approx(100.0)
    env = gym.make("BLFPendulum-v0")
    a = rollout(agent, env, max_steps=200).metrics
    b = rollout(trained, env, max_steps=200).metrics
    assert np.array_equal(a["rms_e"], b["rms_e"])  # the loaded agent acts like the trained one
    final = json.loads((tmp_path / algo / "agent.json").read_text())["final"]
    assert 0 <= final["violation_fraction"] <= 1


def test_training_resumes_from_the_last_checkpoint(tmp_path):
    config = TrainConfig(algo="SAC", timesteps=150, out=str(tmp_path / "sac"), eval_every=0,
                         checkpoint_every=100, hyperparams=FAST["SAC"], episode_seconds=1.0)  # fmt: skip
    train(config)
    more = TrainConfig(**{**config.__dict__, "timesteps": 250})
    agent = train(more, resume=True)
    assert agent.model.num_timesteps == 250


def test_residual_agent_keeps_the_controller_in_the_loop(tmp_path):
    config = TrainConfig(algo="TD3", timesteps=120, out=str(tmp_path / "res"), eval_every=0,
                         checkpoint_every=0, hyperparams=FAST["TD3"], residual="BLF-CESN-WO",
                         residual_scale=0.02, shield_xi=0.9)  # fmt: skip
    agent = train(config)
    env = gym.make("BLFPendulum-v0")
    m = rollout(agent, env).metrics
    assert m["violation_steps"][0] == 0 and not m["failed"][0]  # ±10 N·m around a certified law
    assert isinstance(make_train_env(config).action_space, gym.spaces.Box)


def test_bad_training_config_is_rejected():
    with pytest.raises(ValueError, match="available: PPO"):
        TrainConfig(algo="DQN")
    with pytest.raises(ValueError, match="residual controller"):
        TrainConfig(algo="PPO", residual="BLF-MAGIC")


def test_many_seeds_in_parallel_each_get_a_folder_and_one_summary(tmp_path, capsys):
    pytest.importorskip("joblib")
    from agents.cli import main

    argv = ["train", "SAC", "--env", "BLFPendulum-v0", "--timesteps", "60", "--seeds", "0-1",
            "--backend", "joblib", "--jobs", "2", "--eval-every", "0",
            "--out", str(tmp_path / "sac")]
    assert main(argv) == 0
    for seed in (0, 1):
        assert (tmp_path / "sac" / f"s{seed}" / "model.zip").exists()
    summary = (tmp_path / "sac" / "summary.md").read_text()
    assert summary.count("\n") == 4  # header, rule, two seeds


@pytest.mark.parametrize("overrides", [
    {"episode_seconds": 0.1},  # truncation at agent step 10
    {"episode_seconds": 0.6, "reference": "multisine", "param_spread": 0.2},  # falls, randomized
])  # fmt: skip
def test_tracking_vec_env_is_bitwise_the_wrapper_stack_under_dummy_vec_env(overrides):
    from stable_baselines3.common.env_util import make_vec_env

    from agents.train import make_vec_train_env
    from agents.vec_env import TrackingVecEnv

    config = TrainConfig(algo="PPO", seed=3, **overrides)
    fast = make_vec_train_env(config, 3)
    slow = make_vec_env(lambda: make_train_env(config), n_envs=3, seed=config.seed)
    assert isinstance(fast, TrackingVecEnv)
    assert fast.action_space == slow.action_space and fast.observation_space == slow.observation_space
    assert np.array_equal(fast.reset(), slow.reset())
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(60):
        actions = rng.uniform(-1.0, 1.0, (3, 2)).astype(np.float32)
        (obs_f, rew_f, done_f, info_f), (obs_s, rew_s, done_s, info_s) = (
            fast.step(actions), slow.step(actions))  # fmt: skip
        assert np.array_equal(obs_f, obs_s) and rew_f.dtype == rew_s.dtype == np.float32
        assert np.array_equal(rew_f, rew_s) and np.array_equal(done_f, done_s)
        for a, b in zip(info_f, info_s, strict=True):
            assert a.keys() == b.keys()
            for key in a:
                if key == "episode":
                    assert (a[key]["r"], a[key]["l"]) == (b[key]["r"], b[key]["l"])
                    episodes += 1
                else:
                    assert np.array_equal(a[key], b[key]), key
    assert episodes >= 3  # the comparison crossed episode ends (and same-step resets)
