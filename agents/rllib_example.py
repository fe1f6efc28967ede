"""Train RLlib's PPO on ``"nsmooth_envs:BLFPendulum-v0"`` (extra ``rllib``).

    pip install -e ".[rllib]"
    python -m agents.rllib_example [--iterations 5] [--env-runners 1]

The env is made by its module-qualified id: RLlib's remote env runners are fresh processes that
have not imported ``nsmooth_envs``, and ``gymnasium.make("nsmooth_envs:BLFPendulum-v0")`` imports
it (and so registers the ids) there. The agent sees the same env as the SB3 agents of
:mod:`agents.train`: the action repeated 10 plant steps (100 Hz) and rescaled to [−1, 1].
RLlib pins ``gymnasium==1.2.2``; the envs support it.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym

from agents.wrappers import ActionRepeat

ENV_ID = "nsmooth_envs:BLFPendulum-v0"


def make_env(env_config: dict[str, Any] | None = None) -> gym.Env:
    """The training env (what :func:`agents.train.make_train_env` builds for plain RL)."""
    cfg = dict(env_config or {})
    env = gym.make(cfg.pop("env_id", ENV_ID), **cfg.pop("env_kwargs", {}))
    env = ActionRepeat(env, int(cfg.pop("action_repeat", 10)))
    return gym.wrappers.RescaleAction(env, -1.0, 1.0)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train for ``--iterations`` on a local Ray cluster (shut down at the end, also on error).

    :param argv: command-line arguments (default: the process's)
    :return: the last iteration's RLlib result
    """
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--env-runners", type=int, default=1)
    args = parser.parse_args(argv)
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.tune.registry import register_env

    register_env("nsmooth-pendulum", make_env)
    ray.init(include_dashboard=False, num_cpus=max(2, args.env_runners + 1))
    try:
        config = (PPOConfig()
                  .environment("nsmooth-pendulum", env_config={"env_id": ENV_ID})
                  .env_runners(num_env_runners=args.env_runners)
                  .training(train_batch_size_per_learner=2000, minibatch_size=250, num_epochs=5))
        algo = config.build_algo()
        result: dict[str, Any] = {}
        for i in range(args.iterations):
            result = algo.train()
            ret = result.get("env_runners", {}).get("episode_return_mean")
            print(f"iteration {i + 1}: episode_return_mean {ret}")
        algo.stop()
        return result
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
