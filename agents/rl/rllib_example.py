"""Train RLlib's PPO on ``"nsmooth_envs:BLFPendulum-v0"``, on this machine or on a Ray cluster,
reporting the funnel metrics per iteration (extra ``rllib``).

    pip install torch==2.13.0     # on a CPU machine, the CPU build first (README)
    pip install -e ".[rllib]"
    python -m nsmooth.agents.rl.rllib_example [--iterations 40] [--env-runners 2] [--address HOST:PORT]

**Where it runs.** ``--address`` (default: the environment's ``RAY_ADDRESS``) joins an existing
cluster the way ``nsmooth sweep --backend ray`` does (:class:`nsmooth.agents.common.backends.Backend`): the
address must answer like Ray within 5 s, ``ray.init`` gets no ``num_cpus``, and if a node cannot
import the project or runs other code, the driver's ``nsmooth_envs``, ``controllers`` and
``agents`` are shipped to every worker in the job's ``runtime_env`` (``py_modules``; the env
runners are the job's actors, so they run the driver's code). Without an address a local Ray of
``--env-runners`` + 1 CPUs is started. Ray is shut down at the end, also on error.

**The env.** Made by its module-qualified id: RLlib's env runners are fresh processes that have
not imported ``nsmooth_envs``, and ``gymnasium.make("nsmooth_envs:BLFPendulum-v0")`` imports it
(and so registers the ids) there. The agent sees what the SB3 agents of
``agents/rl/hyperparams/ppo_repeat10.yml`` see: ``reward_type="shaped"``, each action held 10 plant
steps (100 Hz, :class:`~nsmooth.agents.rl.wrappers.ActionRepeat`), rescaled to [−1, 1]; and
:class:`~nsmooth.agents.rl.wrappers.FunnelStatistics` puts each episode's funnel metrics in its last
``info["episode"]``.
RLlib pins ``gymnasium==1.2.2``; the envs support it.

**The funnel metrics.** :func:`on_episode_end` (an RLlib callback of the new API stack: a
function given to ``AlgorithmConfig.callbacks``) logs, per episode, the share of the steps after
2 s inside the funnel (``inside_fraction_ss``; a fallen episode's missing steps counted outside),
the steady-state RMS tracking error (``rms_e_ss``, rad; episodes that did not fall only) and
whether it fell (``fell``), averaged over the last episodes as RLlib averages the return. They
are printed each iteration and returned (:func:`main`).

**The settings** are ``ppo_repeat10.yml``'s, with which SB3's PPO learned at 100 Hz (return and
inside share rising): learning rate 3e-4, γ 0.99, GAE λ 0.95, clip 0.2, batches of 4096 steps
(2 env runners × 4 envs × 512), 10 epochs of minibatches of 256, separate 64-64 tanh policy and
value nets, observations normalised (a running mean/std filter), gradients clipped at 0.5. Where
RLlib's defaults differ, SB3's are taken; measured at 82k steps (20 iterations), one at a time:

* the value net sharing the policy's layers (RLlib's default): no learning, episodes still of 13
  steps (a fall is charged the worst step reward for every step left, so returns run to −10⁴ and
  their value loss swamps the shared layers); separate nets: 1000 steps (no fall), return
  −2.7k;
* the value loss clipped at 10 (``vf_clip_param``): learns, slower (return −3.1k, RMS after 2 s
  495 mrad instead of 347);
* RLlib's KL term: no visible difference (return −3.0k);
* the example before these settings (RLlib's defaults, the ``"funnel"`` reward, batches of 2000):
  episodes of 12 → 22 steps over the same 82k steps, every episode a fall.

The learner (RLlib's local one) runs in this process, on one torch thread
(``--learner-threads``): Ray gives its env runners one thread each, and torch's default of one
per core, on cores the env runners share, stalled on the busy 2-core machine (iterations of
about 3 s took 10 to 46 s with two threads).

**Measured** (2026-12-16, local Ray on the 2 busy cores, the defaults, 40 iterations = 164k
steps in 2 to 2.5 min of training): the mean episode return rose from −11.6k to −2.2k, the episode
length from 13 steps (falls) to 1000 (from iteration 15 on, most episodes ran their 10 s), the
share of the steps after 2 s inside the funnel from 0 to 0.05 and the RMS error after 2 s from
514 mrad (the first episodes that did not fall) to 260 mrad. Trained on (60 iterations), the inside share kept
rising (0.07 at 246k steps) while falls came back late in the episodes (length 880): far from
holding the funnel, as SB3's PPO at 100 Hz was at this budget (its inside share passed 0.5
after about 550k steps, ``results/rl/pendulum/PPO@100Hz``).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import gymnasium as gym

from nsmooth.agents.common.backends import Backend
from nsmooth.agents.rl.wrappers import ActionRepeat, FunnelStatistics

__all__ = [
    "ENV_ID",
    "FUNNEL_METRICS",
    "make_env",
    "TrainEnv",
    "on_episode_end",
    "build_config",
    "train",
    "parse_args",
    "main",
]

ENV_ID = "nsmooth_envs:BLFPendulum-v0"
FUNNEL_METRICS = {
    "inside_fraction_ss": "funnel_inside_fraction_ss",
    "rms_e_ss": "funnel_rms_e_ss",
    "fell": "funnel_failed",
}
"""What :func:`on_episode_end` logs under ``result["env_runners"]["funnel"]``, and the entry of
``info["episode"]`` (:class:`~nsmooth.agents.rl.wrappers.FunnelStatistics`) it is read from."""


def make_env(env_config: dict[str, Any] | None = None) -> gym.Env:
    """The training env: ``env_id`` (default :data:`ENV_ID`) made with ``env_kwargs``, each action
    held ``action_repeat`` plant steps (default 10), :class:`~nsmooth.agents.rl.wrappers.FunnelStatistics`
    with the steady state after ``transient`` s (default 2), actions rescaled to [−1, 1]. Other
    keys (RLlib's ``num_envs``) are ignored."""
    cfg = dict(env_config or {})
    env = gym.make(cfg.get("env_id", ENV_ID), **cfg.get("env_kwargs", {}))
    env = ActionRepeat(env, int(cfg.get("action_repeat", 10)))
    env = FunnelStatistics(env, float(cfg.get("transient", 2.0)))
    return gym.wrappers.RescaleAction(env, -1.0, 1.0)


class TrainEnv(gym.Wrapper):
    """:func:`make_env` as a class, the form of a custom env that RLlib's
    ``AlgorithmConfig.environment`` takes without Ray Tune's env registry: its env runners call
    ``TrainEnv(env_config)``. (The registry keys an env by the Ray job id it saw first in this
    process, so after a reconnect, as :class:`~nsmooth.agents.common.backends.Backend` does to ship the
    project,
    or a second run, the env runners of the new job would not find it.)"""

    def __init__(self, env_config: dict[str, Any] | None = None) -> None:
        super().__init__(make_env(env_config))


def on_episode_end(*, episode: Any, env_runner: Any, metrics_logger: Any, **kwargs: Any) -> None:
    """RLlib's ``on_episode_end`` callback: log the ended episode's funnel metrics (from
    ``info["episode"]`` of its last step) under ``("funnel", name)`` for each name of
    :data:`FUNNEL_METRICS`, each a mean over the same window of episodes as RLlib's
    ``episode_return_mean``. ``rms_e_ss`` is logged only for an episode that did not fall and
    lived past the transient (a fall must not read as a small error)."""
    stats = episode.get_infos(-1).get("episode", {})
    if FUNNEL_METRICS["fell"] not in stats:  # not an env of make_env
        return
    config = env_runner.config
    window = max(1, math.ceil(config.metrics_num_episodes_for_smoothing / (config.num_env_runners or 1)))
    fell = float(stats[FUNNEL_METRICS["fell"]])
    for name, key in FUNNEL_METRICS.items():
        value = float(stats[key])
        if name == "rms_e_ss" and (fell or not math.isfinite(value)):
            continue
        metrics_logger.log_value(("funnel", name), value, window=window)


def _obs_filter(env: Any, spaces: Any = None, device: Any = None) -> Any:
    """The env-to-module connector: a running mean/std filter of the observations."""
    from ray.rllib.connectors.env_to_module import MeanStdFilter

    return MeanStdFilter()


def build_config(args: argparse.Namespace) -> Any:
    """RLlib's ``PPOConfig`` for the parsed command line (module docstring, *The settings*)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

    env_config = {
        "env_id": args.env,
        "action_repeat": args.action_repeat,
        "transient": args.transient,
        "env_kwargs": {"reward_type": "shaped", "episode_seconds": args.episode_seconds},
    }
    return (
        PPOConfig()
        .environment(TrainEnv, env_config=env_config)
        .env_runners(
            num_env_runners=args.env_runners,
            num_envs_per_env_runner=args.envs_per_runner,
            env_to_module_connector=_obs_filter,
        )
        .training(
            lr=args.lr,
            gamma=0.99,
            lambda_=0.95,
            clip_param=0.2,
            entropy_coeff=0.0,
            use_kl_loss=False,
            vf_clip_param=math.inf,
            grad_clip=0.5,
            train_batch_size_per_learner=args.batch,
            minibatch_size=args.minibatch,
            num_epochs=args.epochs,
        )
        .rl_module(
            model_config=DefaultModelConfig(
                fcnet_hiddens=[64, 64], fcnet_activation="tanh", vf_share_layers=False
            )
        )
        .callbacks(on_episode_end=on_episode_end)
        .debugging(seed=args.seed)
    )


def _summary(result: dict[str, Any], iteration: int, seconds: float) -> dict[str, Any]:
    """One iteration's numbers: RLlib's episode return and length and the funnel metrics (NaN
    where no episode has reported one yet)."""
    runners = result.get("env_runners", {})
    funnel = runners.get("funnel", {})
    row = {
        "iteration": iteration,
        "seconds": round(seconds, 1),
        "env_steps": int(runners.get("num_env_steps_sampled_lifetime", 0)),
        "episodes": int(runners.get("num_episodes_lifetime", 0)),
        "episode_return_mean": float(runners.get("episode_return_mean", math.nan)),
        "episode_len_mean": float(runners.get("episode_len_mean", math.nan)),
    }
    return row | {name: float(funnel.get(name, math.nan)) for name in FUNNEL_METRICS}


def _print_row(row: dict[str, Any], transient: float) -> None:
    after = f"after {transient:g} s"
    print(
        f"iteration {row['iteration']:3d} ({row['seconds']:6.1f} s, {row['env_steps']:7d} steps, "
        f"{row['episodes']:5d} episodes): return {row['episode_return_mean']:9.1f}  length "
        f"{row['episode_len_mean']:6.1f}  inside {after} {row['inside_fraction_ss']:.3f}  "
        f"RMS {after} {1e3 * row['rms_e_ss']:.1f} mrad  fell {row['fell']:.2f}",
        flush=True,
    )


def train(config: Any, iterations: int) -> dict[str, Any]:
    """Build the algorithm and train ``iterations`` times (on the Ray already connected).

    :return: the last iteration's RLlib result, with ``"history"`` (every iteration's printed
        numbers, a dict each), ``"funnel"`` (the last iteration's funnel metrics, NaN where no
        episode reported one) and ``"env_runner_nodes"`` (the ids of the Ray nodes the remote env
        runners ran on)
    """
    import ray

    algo = config.build_algo()
    try:
        start, history, result = time.monotonic(), [], {}
        for i in range(1, iterations + 1):
            result = algo.train()
            history.append(_summary(result, i, time.monotonic() - start))
            _print_row(history[-1], config.env_config["transient"])
        nodes = algo.env_runner_group.foreach_env_runner(
            lambda runner: ray.get_runtime_context().get_node_id(), local_env_runner=False
        )
    finally:
        algo.stop()
    funnel = {name: history[-1][name] for name in FUNNEL_METRICS} if history else {}
    return dict(result) | {"history": history, "funnel": funnel, "env_runner_nodes": sorted(set(nodes))}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line (``--help``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=40, help="training iterations (default 40)")
    parser.add_argument(
        "--address",
        default=None,
        help="an existing Ray cluster, host:port (default: $RAY_ADDRESS; unset: a local Ray)",
    )
    parser.add_argument(
        "--env-runners", type=int, default=2, help="RLlib env runners (Ray actors; default 2)"
    )
    parser.add_argument("--envs-per-runner", type=int, default=4, help="envs per env runner (default 4)")
    parser.add_argument("--env", default=ENV_ID, help=f"module-qualified env id (default {ENV_ID})")
    parser.add_argument("--action-repeat", type=int, default=10, help="plant steps per action (default 10)")
    parser.add_argument("--episode-seconds", type=float, default=10.0, help="episode length, s (default 10)")
    parser.add_argument(
        "--transient",
        type=float,
        default=2.0,
        help="the funnel metrics' steady state starts after this, s (default 2)",
    )
    parser.add_argument("--batch", type=int, default=4096, help="steps per training batch (default 4096)")
    parser.add_argument("--minibatch", type=int, default=256, help="SGD minibatch (default 256)")
    parser.add_argument("--epochs", type=int, default=10, help="epochs per batch (default 10)")
    parser.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    parser.add_argument(
        "--learner-threads",
        type=int,
        default=1,
        help="torch threads of the learner, which runs in this process (default 1)",
    )
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Train on a local Ray or the cluster at ``--address`` / ``RAY_ADDRESS`` (module docstring).

    :param argv: command-line arguments (default: the process's)
    :return: the last iteration's RLlib result with ``history``, ``funnel`` and
        ``env_runner_nodes`` (:func:`train`)
    """
    args = parse_args(argv)
    try:
        import ray.rllib  # noqa: F401
        import torch
    except ImportError as exc:  # pragma: no cover - the rllib extra is missing
        raise ImportError(f"needs the rllib extra (pip install -e '.[rllib]'): {exc}") from None
    torch.set_num_threads(args.learner_threads)  # module docstring, *The settings*
    with Backend("ray", jobs=args.env_runners + 1, address=args.address) as backend:
        where = f"the Ray cluster at {backend.address}" if backend.address else "a local Ray"
        shipped = " (the project shipped to its workers)" if backend.shipped else ""
        print(
            f"PPO on {args.env} on {where}{shipped}: {args.env_runners} env runners x "
            f"{args.envs_per_runner} envs, batches of {args.batch} steps",
            flush=True,
        )
        return train(build_config(args), args.iterations)


if __name__ == "__main__":
    main()
