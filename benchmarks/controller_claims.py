"""The controllers issue's full-length claims, measured (closed loop, batched through make_vec).

    python benchmarks/controller_claims.py [--only paper,table1,rate,robust] [--episodes 200]

* ``paper``: every paper variant and baseline on each plant's paper scenario at the env's
  default dt: funnel violations (steps with ``info["violation"]``), max ξ, peak and saturated
  torque, RMS error over the run and after 2 s.
* ``table1``: the paper's Table I claim, RMS of QLF-CESN-WO vs QLF-CMAC-WO.
* ``rate``: docs/paper.md#a11, BLF-CESN-WO on the pendulum at dt = 0.1, 0.2, 0.5, 1, 2, 3, 5 ms, with the
  half-sample prediction (default) and without (plain ZOH sampling), up to 5 ms.
* ``robust``: ``--episodes`` closed-loop episodes per BLF variant and plant with ±20 % random
  plant parameters (``param_spread=0.2``) and random initial errors inside the funnel
  (``|e_i(0)| ≤ 0.9 ψ0_i``): violating episodes and steps, non-finite or fallen episodes.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth import controllers
from nsmooth_envs.evaluation import rollout


class _SaturationCount:
    """Wraps a controller and counts, per env, the steps whose torque sits on the bound (the one
    figure :mod:`nsmooth_envs.evaluation` has no metric for). An env stops counting once it
    has been autoreset (its time is 0 again after the first call)."""

    def __init__(self, ctrl, n: int, u_max: float) -> None:
        self.ctrl, self.u_max = ctrl, u_max
        self.steps = np.zeros(n, dtype=int)
        self.done = np.zeros(n, dtype=bool)
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        action, state = self.ctrl.predict(obs, state, episode_start)
        if self.calls:
            self.done |= obs[:, -1] == 0.0
        self.calls += 1
        self.steps += (np.abs(action) >= self.u_max * (1 - 1e-9)).any(axis=1) & ~self.done
        return action, state


def closed_loop(
    env_id: str,
    name: str,
    n: int = 1,
    seed: int = 0,
    options: dict | None = None,
    env_kwargs: dict | None = None,
    **overrides,
) -> dict:
    """``n`` episodes of ``name`` at once through :func:`~nsmooth_envs.evaluation.rollout` (its
    metrics), plus the count of saturated steps."""
    env = gym.make_vec(env_id, n, **(env_kwargs or {}))
    policy = _SaturationCount(
        controllers.make(name, env, **overrides), n, env.unwrapped.nominal_params.torque_limit
    )
    m = rollout(policy, env, seed=seed, options=options).metrics
    return {
        "violation_steps": m["violation_steps"],
        "first_exit": m["first_exit_s"],
        "max_xi": m["max_xi"],
        "peak": m["peak_u"].max(axis=1),
        "saturated_steps": policy.steps,
        "rms": m["rms_e"],
        "rms_after_2s": m["rms_e_ss"],
        "failed": m["failed"],
        "length": m["steps"],
        "dt": env.unwrapped.dt,
    }


def _fmt(a) -> str:
    return np.array2string(np.asarray(a), precision=4, separator=" ", suppress_small=False)


def paper(names: list[str]) -> None:
    print("## Paper scenarios (default dt), one episode each")
    print(
        f"{'env':16s} {'controller':14s} {'viol':>6s} {'first_exit':>10s} {'max_xi':>16s} "
        f"{'peak_u':>7s} {'sat':>5s} {'rms':>18s} {'rms_after_2s':>20s} fail"
    )
    for env_id in nsmooth_envs.ENV_IDS:
        for name in names:
            r = closed_loop(env_id, name)
            print(
                f"{env_id:16s} {name:14s} {r['violation_steps'][0]:6d} {r['first_exit'][0]:10.3f} "
                f"{_fmt(r['max_xi'][0]):>16s} {r['peak'][0]:7.1f} {r['saturated_steps'][0]:5d} "
                f"{_fmt(r['rms'][0]):>18s} {_fmt(r['rms_after_2s'][0]):>20s} "
                f"{bool(r['failed'][0])}"
            )


def table1() -> None:
    print("## Table I: RMS tracking error, QLF-CESN-WO vs QLF-CMAC-WO (rad)")
    for env_id in nsmooth_envs.ENV_IDS:
        cesn, cmac = closed_loop(env_id, "QLF-CESN-WO"), closed_loop(env_id, "QLF-CMAC-WO")
        for key in ("rms", "rms_after_2s"):
            ratio = cesn[key][0] / cmac[key][0]
            print(
                f"{env_id:16s} {key:13s} CESN {_fmt(cesn[key][0])} CMAC {_fmt(cmac[key][0])} "
                f"CESN/CMAC {_fmt(ratio)}"
            )


def rate() -> None:
    print("## [A11] BLF-CESN-WO on the pendulum paper scenario vs control period")
    for dt in (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 3e-3, 5e-3):
        for prediction in (0.5, 0.0):
            r = closed_loop("BLFPendulum-v0", "BLF-CESN-WO", env_kwargs={"dt": dt}, prediction=prediction)
            print(
                f"dt {dt * 1e3:4.1f} ms prediction {prediction:3.1f}: violation steps "
                f"{r['violation_steps'][0]:6d} first exit {r['first_exit'][0]:7.3f} s max xi "
                f"{_fmt(r['max_xi'][0])} peak {r['peak'][0]:6.1f} N·m "
                f"failed {bool(r['failed'][0])}"
            )


def robust(episodes: int, seed: int) -> None:
    print(f"## Robustness: {episodes} episodes, param_spread 0.2, random |e(0)| <= 0.9 psi0")
    for env_id in nsmooth_envs.ENV_IDS:
        env = gym.make(env_id)
        psi0 = np.array(env.unwrapped.funnel.psi0, float)
        rng = np.random.default_rng(seed)
        q0 = rng.uniform(-0.9, 0.9, (episodes, 2)) * psi0  # yd(0) = 0 on the paper sines
        variants = [(name, {}) for name in ("BLF-CESN-WO", "BLF-CESN-WF", "BLF-CESN-WDF")]
        if env_id == "BLFScorbot-v0":
            variants += [(name, {"gravity_compensation": True}) for name, _ in variants]
        for name, overrides in variants:
            t0 = time.perf_counter()
            r = closed_loop(
                env_id, name, n=episodes, seed=seed, options={"param_spread": 0.2, "q0": q0}, **overrides
            )
            bad = r["violation_steps"] > 0
            label = name + (" +gravity" if overrides else "")
            print(
                f"{env_id:16s} {label:21s} violating episodes {bad.sum():4d}/{episodes} "
                f"violation steps {r['violation_steps'].sum():6d} failed (non-finite/fallen) "
                f"{r['failed'].sum():3d} max xi {r['max_xi'].max():.3f} peak {r['peak'].max():6.1f} "
                f"N·m ({time.perf_counter() - t0:.1f} s)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="paper,table1,rate,robust")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    parts = args.only.split(",")
    start = time.perf_counter()
    if "paper" in parts:
        paper(controllers.available())
    if "table1" in parts:
        table1()
    if "rate" in parts:
        rate()
    if "robust" in parts:
        robust(args.episodes, args.seed)
    print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
