"""Env throughput as ratios to Gymnasium's own envs, measured in this one process.

    python benchmarks/env_throughput.py [--seconds 2] [--num-envs 4096]

Prints, each as a ratio to its baseline run in the same process (machines are shared and noisy,
so only ratios are comparable between runs; each ratio is the median over ``--rounds`` rounds
that time ours and the baseline back to back, so that a change of load hits both sides of a
round, with the range over the rounds):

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


def compare(ours, base, seconds: float, rounds: int) -> tuple[float, float, float, float, float]:
    """``ours()`` and ``base()`` (each timing a window of ``seconds`` and returning a rate)
    alternated over ``rounds`` rounds: median ratio, its min and max, median rates."""
    pairs = [(ours(seconds), base(seconds)) for _ in range(rounds)]
    ratios = sorted(a / b for a, b in pairs)
    return (
        float(np.median(ratios)),
        ratios[0],
        ratios[-1],
        float(np.median([a for a, _ in pairs])),
        float(np.median([b for _, b in pairs])),
    )


def single_env(env_id: str):
    """A timer of ``gymnasium.make(env_id)`` steps/s under a zero action (reset at the end)."""
    env = gym.make(env_id)
    env.reset(seed=0)
    action = np.zeros(env.action_space.shape)
    state = {"done": False}

    def step():
        if state["done"]:
            env.reset()
        _, _, terminated, truncated, _ = env.step(action)
        state["done"] = terminated or truncated

    return lambda seconds: _rate(step, seconds)


def vector_env(env_id: str, num_envs: int):
    """A timer of ``make_vec(env_id, num_envs)`` env-steps/s under a zero action."""
    env = gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    if isinstance(env.single_action_space, gym.spaces.Discrete):
        actions = np.zeros(num_envs, dtype=np.int64)
    else:
        actions = np.zeros((num_envs,) + env.single_action_space.shape)
    return lambda seconds: _rate(lambda: env.step(actions), seconds, per_call=num_envs)


def single_env_rate(env_id: str, seconds: float) -> float:
    return single_env(env_id)(seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="timing window per side and round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--num-envs", type=int, default=4096)
    args = parser.parse_args()
    ours, base = single_env("BLFPendulum-v0"), single_env("Pendulum-v1")
    ours(0.2)  # warm the compiled kernels (and their disk cache) before timing anything
    ratio, low, high, a, b = compare(ours, base, args.seconds, args.rounds)
    print(
        f"single env   BLFPendulum-v0 {a:12,.0f} steps/s | Pendulum-v1 {b:12,.0f} steps/s | "
        f"ratio {ratio:5.2f} [{low:.2f}, {high:.2f}] (target >= 1.0)"
    )
    ours_v, base_v = vector_env("BLFPendulum-v0", args.num_envs), vector_env("CartPole-v1", args.num_envs)
    ours_v(0.2)
    ratio, low, high, a, b = compare(ours_v, base_v, args.seconds, args.rounds)
    print(
        f"vector x{args.num_envs} BLFPendulum-v0 {a:12,.0f} env-steps/s | CartPole-v1 {b:12,.0f} "
        f"env-steps/s | ratio {ratio:5.2f} [{low:.2f}, {high:.2f}] (target >= 0.25)"
    )
    compiled_vs_interpreted(args.seconds)


def compiled_vs_interpreted(seconds: float) -> None:
    """The single env with its physics compiled vs the same source interpreted
    (``NUMBA_DISABLE_JIT=1`` in a child process): what numba pays for."""
    here = os.path.dirname(os.path.abspath(__file__))
    code = (
        f"import sys; sys.path.insert(0, {here!r}); import env_throughput as b; "
        f"print(b.single_env_rate('BLFPendulum-v0', {seconds!r}))"
    )
    slow = float(
        subprocess.run(
            [sys.executable, "-c", code],
            check=True,
            capture_output=True,
            text=True,
            env={**os.environ, "NUMBA_DISABLE_JIT": "1"},
        ).stdout.split()[-1]
    )
    fast = single_env_rate("BLFPendulum-v0", seconds)
    print(
        f"single env   compiled {fast:12,.0f} steps/s | interpreted (NUMBA_DISABLE_JIT=1) "
        f"{slow:10,.0f} steps/s | numba pays x{fast / slow:,.0f}"
    )


if __name__ == "__main__":
    main()
