"""Controller cost as ratios to the env, measured in this one process.

    python benchmarks/controller_throughput.py [--seconds 2] [--num-envs 1024] [--name BLF-CESN-WO]

Prints (machines are shared and noisy, so only same-run ratios are comparable):

* ``predict`` at batch 1: time per ``ctrl.predict(obs)`` ÷ time per ``env.step`` of
  ``gymnasium.make("BLFPendulum-v0")`` (target ≤ 3);
* closed loop at batch N: env-steps/s of ``make_vec("BLFPendulum-v0", N)`` driven by the batched
  controller (target ≥ 0.5 M/s on the 2-core machine), and as a ratio to the env alone at N
  (zero action), and as a ratio to CartPole-v1's vector env at N (gymnasium's numpy code, the
  same in every checkout: the denominator an A/B of this package's changes needs, since the env
  alone moves with them).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
from env_throughput import _rate, vector_env

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth import controllers


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--name", default="BLF-CESN-WO")
    parser.add_argument("--env", default="BLFPendulum-v0")
    args = parser.parse_args()

    env = gym.make(args.env)
    obs, _ = env.reset(seed=0)
    action = np.zeros(2)
    state = {"obs": obs, "k": 0}

    def env_step():
        state["k"] += 1
        if state["k"] % 5000 == 0:
            env.reset()
        env.step(action)

    env_rate = _rate(env_step, args.seconds)
    ctrl = controllers.make(args.name, env)
    ctrl.predict(obs)
    predict_rate = _rate(lambda: ctrl.predict(obs), args.seconds)
    print(
        f"predict at batch 1: {1e6 / predict_rate:.1f} µs, env.step {1e6 / env_rate:.1f} µs; "
        f"ratio {env_rate / predict_rate:.2f} (target <= 3)"
    )

    n = args.num_envs
    venv = gym.make_vec(args.env, n)
    obs_v, _ = venv.reset(seed=0)
    zeros = np.zeros((n, 2))
    alone = _rate(lambda: venv.step(zeros), args.seconds, per_call=n)
    vctrl = controllers.make(args.name, venv)
    box = {"obs": obs_v}

    def closed_step():
        a, _ = vctrl.predict(box["obs"])
        box["obs"] = venv.step(a)[0]

    closed = _rate(closed_step, args.seconds, per_call=n)
    cartpole = vector_env("CartPole-v1", n)(args.seconds)
    print(
        f"closed loop at batch {n}: {closed / 1e6:.3f} M env-steps/s (target >= 0.5), env alone "
        f"{alone / 1e6:.3f} M/s; ratio {closed / alone:.2f}"
    )
    print(
        f"closed loop ÷ CartPole-v1 x{n}: {closed / 1e6:.3f} M vs {cartpole / 1e6:.3f} M "
        f"env-steps/s; ratio {closed / cartpole:.3f}"
    )


if __name__ == "__main__":
    main()
