"""Env throughput as ratios to Gymnasium's own envs, measured in this one process.

    python benchmarks/env_throughput.py [--seconds 2] [--num-envs 4096]

Prints, each as a ratio to its baseline run in the same process (machines are shared and noisy,
so only ratios are comparable between runs):

* single env: ``gymnasium.make("BLFPendulum-v0")`` steps/s ÷ ``gymnasium.make("Pendulum-v1")``
  steps/s (target ≥ 1.0), both through the wrappers ``make`` adds;
* vector env: ``gymnasium.make_vec("BLFPendulum-v0", N)`` env-steps/s ÷ CartPole-v1's vector env
  at the same N (target ≥ 0.25);
* what compiling pays: the single env with the same source interpreted (``NUMBA_DISABLE_JIT``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the ids)


def _rate(step, seconds: float, per_call: int = 1) -> float:
    """Calls of ``step`` per second over about ``seconds`` (after a warm-up), times per_call."""
    for _ in range(20):
        step()
    n, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        for _ in range(50):
            step()
        n += 50
    return n * per_call / elapsed


def single_env_rate(env_id: str, seconds: float) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape)
    state = {"done": False}

    def step():
        if state["done"]:
            env.reset()
        _, _, terminated, truncated, _ = env.step(action)
        state["done"] = terminated or truncated

    return _rate(step, seconds)


def vector_env_rate(env_id: str, num_envs: int, seconds: float) -> float:
    env = gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    if isinstance(env.single_action_space, gym.spaces.Discrete):
        actions = np.zeros(num_envs, dtype=np.int64)
    else:
        actions = np.zeros((num_envs,) + env.single_action_space.shape)
    return _rate(lambda: env.step(actions), seconds, per_call=num_envs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="timing window per case")
    parser.add_argument("--num-envs", type=int, default=4096)
    args = parser.parse_args()
    # warm the compiled kernels (and their disk cache) before timing anything
    single_env_rate("BLFPendulum-v0", 0.1)
    vector_env_rate("BLFPendulum-v0", args.num_envs, 0.1)

    ours = single_env_rate("BLFPendulum-v0", args.seconds)
    base = single_env_rate("Pendulum-v1", args.seconds)
    print(f"single env   BLFPendulum-v0 {ours:12,.0f} steps/s | Pendulum-v1 {base:12,.0f} "
          f"steps/s | ratio {ours / base:5.2f} (target >= 1.0)")  # fmt: skip
    ours_v = vector_env_rate("BLFPendulum-v0", args.num_envs, args.seconds)
    base_v = vector_env_rate("CartPole-v1", args.num_envs, args.seconds)
    print(f"vector x{args.num_envs} BLFPendulum-v0 {ours_v:12,.0f} env-steps/s | CartPole-v1 "
          f"{base_v:12,.0f} env-steps/s | ratio {ours_v / base_v:5.2f} (target >= 0.25)")  # fmt: skip
    compiled_vs_interpreted(args.seconds)


def compiled_vs_interpreted(seconds: float) -> None:
    """The single env with its physics compiled vs the same source interpreted
    (``NUMBA_DISABLE_JIT=1`` in a child process): what numba pays for."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = (f"import sys; sys.path.insert(0, {here!r}); import env_throughput as b; "
            f"print(b.single_env_rate('BLFPendulum-v0', {seconds!r}))")
    slow = float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                                text=True, env={**os.environ, "NUMBA_DISABLE_JIT": "1"}
                                ).stdout.split()[-1])  # fmt: skip
    fast = single_env_rate("BLFPendulum-v0", seconds)
    print(f"single env   compiled {fast:12,.0f} steps/s | interpreted (NUMBA_DISABLE_JIT=1) "
          f"{slow:10,.0f} steps/s | numba pays x{fast / slow:,.0f}")  # fmt: skip


if __name__ == "__main__":
    main()
