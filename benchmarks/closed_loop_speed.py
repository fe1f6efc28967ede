"""The compiled closed loop against the loop through ``predict``, measured in this one process.

    python benchmarks/closed_loop_speed.py [--names BLF-CESN-WO PD LQR+KF] [--batches 1 20 100 1024]
                                           [--steps 2000]

For each controller and batch size, ``rollout`` of ``make_vec("BLFPendulum-v0", n)`` (one env for
``n = 1``) over ``--steps`` steps, once through the controller's compiled loop
(:mod:`nsmooth_envs.closed_loop`) and once through ``predict`` (the controller behind a wrapper
without one), alternately ``--rounds`` times; prints the env-steps/s of each and their ratio
(median over the rounds, with the range), and the compiled loop's rate as a ratio to the env
alone stepped under zero torque at the same batch (the issue's target: at batch 1024 at least
1.5 M env-steps/s and 0.5 of the env alone).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers
from nsmooth_envs.evaluation import rollout


class _Plain:
    """The policy without its compiled loop: ``rollout`` steps it through ``predict``."""

    def __init__(self, policy):
        self.policy = policy

    def predict(self, *args, **kwargs):
        return self.policy.predict(*args, **kwargs)


def _env(env_id: str, n: int, seconds: float):
    if n == 1:
        return gym.make(env_id, episode_seconds=seconds)
    return gym.make_vec(env_id, n, vectorization_mode="vector_entry_point", episode_seconds=seconds)


def _rate(name: str, env_id: str, n: int, steps: int, compiled: bool, dt: float) -> float:
    env = _env(env_id, n, steps * dt)
    extra = {"estimator": "kalman"} if name.endswith("+KF") else {}  # NAME+KF: behind the estimator
    ctrl = controllers.make(name.removesuffix("+KF"), env, **extra)
    start = time.perf_counter()
    result = rollout(ctrl if compiled else _Plain(ctrl), env, seed=0)
    seconds = time.perf_counter() - start
    return float(result.metrics["steps"].sum()) / seconds


def _alone(env_id: str, n: int, steps: int, dt: float) -> float:
    env = _env(env_id, n, steps * dt)
    env.reset(seed=0)
    zero = np.zeros((n, 2) if n > 1 else 2)
    start = time.perf_counter()
    for _ in range(steps):
        env.step(zero)
    return n * steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--names", nargs="+", default=["BLF-CESN-WO", "PID", "PD"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 20, 100, 1024])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--env", default="BLFPendulum-v0")
    args = parser.parse_args()
    dt = float(gym.make(args.env).unwrapped.dt)
    for name in args.names:
        for n in args.batches:
            _rate(name, args.env, n, 50, True, dt)  # compile (or load) both paths first
            _rate(name, args.env, n, 50, False, dt)
            fused, plain, alone = [], [], []
            for _ in range(args.rounds):
                fused.append(_rate(name, args.env, n, args.steps, True, dt))
                plain.append(_rate(name, args.env, n, args.steps, False, dt))
                alone.append(_alone(args.env, n, min(args.steps, 500), dt))
            ratio = np.array(fused) / np.array(plain)
            of_env = np.array(fused) / np.array(alone)
            print(
                f"{name:12s} batch {n:5d}: compiled {np.median(fused) / 1e6:.3f} M env-steps/s, "
                f"predict loop {np.median(plain) / 1e6:.3f} M/s; ratio {np.median(ratio):.2f} "
                f"[{ratio.min():.2f}, {ratio.max():.2f}]; of the env alone {np.median(of_env):.2f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
