"""Episode loop for our controller's evaluation: violation checked from ``info`` directly.

    python benchmarks/combo_eval.py --plant pendulum --seeds 900:1000 --controllers LQR,PID-DZ

``evaluate(factory, plant, seeds, **env_kwargs)`` runs one batched vector env
(``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``), one episode per seed
(``reset(seed=[...])``), and counts per episode: violating (any step with the true error on or
outside a bound, ``e >= funnel_upper`` or ``e <= funnel_lower``, read from ``info``), failed
(a physical termination or a controller that raised), and the share of steps at the torque
bound (``|commanded_torque| >= 0.999 u_max`` on either joint). docs/model.md#funnel.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the env ids)
from nsmooth import controllers
from nsmooth.agents.common.stats import wilson_interval
from nsmooth_envs.scenarios import ENCODER_14BIT

ENV_IDS = {"pendulum": "BLFPendulum-v0", "scorbot": "BLFScorbot-v0"}
COMBO = {
    "action_delay": 1,
    "encoder_resolution": ENCODER_14BIT,
    "param_spread": 0.3,
    "reference": "smooth_random",
}
"""The combination of issue 24: one period of known latency, a 14-bit encoder, ±30 % plants,
smooth random references."""


def evaluate(
    factory: Callable[[Any], Any],
    plant: str,
    seeds: Any,
    options: dict | None = None,
    untold_delay: bool = False,
    **env_kwargs: Any,
) -> dict[str, Any]:
    """One episode per seed of ``factory(plant_or_env)`` on ``plant`` with ``env_kwargs``.

    :param factory: ``env -> policy`` (``env`` a NominalPlant when ``untold_delay``)
    :param untold_delay: build the controller from the env's NominalPlant with ``action_delay=0``
    :return: per-episode arrays ``violating``, ``failed``, ``max_xi`` and the totals
    """
    seeds = [int(s) for s in seeds]
    n = len(seeds)
    env = gym.make_vec(ENV_IDS[plant], n, vectorization_mode="vector_entry_point", **env_kwargs)
    target = env
    if untold_delay:
        target = dataclasses.replace(controllers.NominalPlant.from_env(env), action_delay=0)
    policy = factory(target)
    u_max = float(env.unwrapped._core.u_max) if hasattr(env.unwrapped, "_core") else None
    obs, info = env.reset(seed=seeds, options=options)
    steps = env.unwrapped._core.episode_steps if hasattr(env.unwrapped._core, "episode_steps") else None
    steps = steps or int(round(env_kwargs.get("episode_seconds", 10.0) / env.unwrapped.dt))
    violating = np.zeros(n, bool)
    failed = np.zeros(n, bool)
    active = np.ones(n, bool)
    at_bound = np.zeros(n)
    counted = np.zeros(n)
    max_xi = np.zeros(n)
    state, start = None, np.ones(n, bool)
    for _ in range(steps):
        try:
            action, state = policy.predict(obs, state, start)
        except Exception as exc:  # noqa: BLE001  a controller that raises fails its episodes
            print(f"  controller raised: {type(exc).__name__}: {exc}", file=sys.stderr)
            failed |= active
            break
        start = np.zeros(n, bool)
        obs, _, terminated, truncated, info = env.step(action)
        e = np.asarray(info["tracking_error"]).reshape(n, 2)
        upper = np.asarray(info["funnel_upper"]).reshape(n, 2)
        lower = np.asarray(info["funnel_lower"]).reshape(n, 2)
        outside = ((e >= upper) | (e <= lower)).any(axis=1)
        violating |= outside & active
        xi = np.where(e >= 0, e / upper, e / lower).max(axis=1)
        max_xi = np.where(active, np.maximum(max_xi, xi), max_xi)
        u = np.asarray(info["commanded_torque"]).reshape(n, 2)
        at_bound += active * (np.abs(u) >= 0.999 * u_max).any(axis=1)
        counted += active
        failed |= active & np.asarray(terminated, bool)
        active &= ~(np.asarray(terminated, bool) | np.asarray(truncated, bool))
        if not active.any():
            break
    env.close()
    return {
        "violating": violating,
        "failed": failed,
        "max_xi": max_xi,
        "bound_share": float(at_bound.sum() / max(counted.sum(), 1)),
        "n": n,
        "k": int(violating.sum()),
        "fails": int(failed.sum()),
    }


def build(name: str, env: Any) -> Any:
    """``controllers.make(name, env)``; a name ending in ``+KF`` puts the contender behind the
    Kalman estimator (``estimator="kalman"``)."""
    if name.endswith("+KF"):
        return controllers.make(name[:-3], env, estimator="kalman")
    return controllers.make(name, env)


def row(name: str, r: dict[str, Any]) -> str:
    """One line of the report: violating / N with Wilson 95 %, bound share, failures."""
    lo, hi = wilson_interval(r["k"], r["n"])
    return (
        f"{name:24s} {r['k']:3d}/{r['n']:<3d} [{lo:.3f}, {hi:.3f}]  at bound {100 * r['bound_share']:5.1f} %"
        f"  failed {r['fails']}  max xi {np.max(r['max_xi']):.3f}"
    )


def main(argv: list[str] | None = None) -> int:
    """CLI: evaluate named controllers on the combination (or a variant of it)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="pendulum,scorbot")
    ap.add_argument("--seeds", default="900:1000")
    ap.add_argument("--controllers", default="LQR")
    ap.add_argument("--scenario", default="combo", choices=["combo", "paper", "untold", "noise", "dt5ms"])
    args = ap.parse_args(argv)
    a, b = (int(x) for x in args.seeds.split(":"))
    kwargs: dict[str, Any] = dict(COMBO) if args.scenario != "paper" else {}
    untold = args.scenario == "untold"
    if args.scenario == "noise":
        kwargs["obs_noise"] = (1e-3, 0.0)
    if args.scenario == "dt5ms":
        kwargs["dt"] = 5e-3
    seeds = range(a, b) if args.scenario != "paper" else [0]
    for plant in args.plant.split(","):
        for name in args.controllers.split(","):
            t0 = time.perf_counter()
            r = evaluate(lambda env, name=name: build(name, env), plant, seeds, untold_delay=untold, **kwargs)
            print(row(f"{plant} {name}", r), f"({time.perf_counter() - t0:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
