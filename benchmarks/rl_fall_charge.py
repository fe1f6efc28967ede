"""The diagnosis runs of docs/rl.md#diagnosis: plain SAC@100Hz on BLFPendulum-v0 with its
recipe settings (``agents/rl/hyperparams/sac_repeat10.yml``) and the terminal charge and reward
varied, one training setting changed at a time; each run's evaluation curve.

    python benchmarks/rl_fall_charge.py run VARIANT [--seed 0] [--steps 100000]
    python benchmarks/rl_fall_charge.py plot          # the figure and the table from the runs

VARIANT (a wrapper on the training env only; evaluation is always the env's own episode):

* ``env``: the env as the recipe trains on it (``reward_type="shaped"``; a fall charged the worst
  step reward for every plant step left, in one agent step);
* ``discounted``: that charge replaced by its discounted value over the agent steps left,
  ``r_worst (1 - γ^n) / (1 - γ)`` (what staying at the floor to the end would be worth);
* ``none``: no charge (a fall ends the episode, nothing more);
* ``graded``: the discounted charge and, in place of the shaped reward, the joints' shares graded
  in log ξ out to ξ = 1000 outside the funnel (the shaped reward is flat past ξ = 5: every action
  there earns the same), read at the agent step's last plant step, with no effort term.

Every 10 000 agent steps the deterministic policy runs the paper episode: the share of agent
steps after 2 s inside the funnel (a fallen episode's missing steps counted outside), the smaller
twin critic's Q of the actor's action over the episode (mean, min, max), the share of actions at
the bounds and when it fell. Results: ``results/rl/diagnosis/sac-<VARIANT>-s<SEED>.json``
(rewritten after each evaluation; a killed run restarts from scratch). Torch on one thread.
``plot`` draws ``docs/img/rl-fall-charge.png`` and writes ``results/rl/diagnosis/summary.md``, the
last evaluation of every run (docs/rl.md includes it).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import nsmooth_envs  # noqa: F401  (registers the ids)
from nsmooth.agents.rl.wrappers import ActionRepeat
from nsmooth_envs.files import atomic_write_text
from nsmooth_envs.task import worst_step_reward

K, GAMMA = 10, 0.995  # the recipe's action repeat and discount
VARIANTS = ("env", "discounted", "none", "graded")
ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "results" / "rl" / "diagnosis"


class Charge(gym.Wrapper):
    """The training env's terminal charge and reward as ``variant`` says (module docstring)."""

    def __init__(self, env: gym.Env, variant: str) -> None:
        super().__init__(env)
        self.variant, self.worst = variant, worst_step_reward(1)  # the shaped reward's worst step

    def step(self, action):
        core = self.env.unwrapped._core
        obs, r, term, trunc, info = self.env.step(action)
        after = int(core.steps[0])
        left = max(core.n_steps - after, 0)  # plant steps the fall leaves
        discounted = self.worst * (1 - GAMMA ** (left / K)) / (1 - GAMMA)
        if self.variant == "graded":
            xi = np.asarray(info["xi"], dtype=float)
            share = np.where(
                xi < 1.0,
                np.maximum(1.0 + np.log(np.maximum(1.0 - xi * xi, 1e-300)) / 5.0, 0.0),
                -1.0 - np.minimum(np.log(np.maximum(xi, 1.0)) / np.log(1000.0), 1.0),
            )
            return obs, float(share.sum()) + (discounted if term else 0.0), term, trunc, info
        if term and self.variant != "env":
            r -= self.worst * left / K  # ActionRepeat's fold took it in, over its K periods
            r += discounted if self.variant == "discounted" else 0.0
        return obs, r, term, trunc, info


def make(variant: str) -> gym.Env:
    env = ActionRepeat(gym.make("BLFPendulum-v0", reward_type="shaped"), K)
    return gym.wrappers.RescaleAction(Charge(env, variant), -1.0, 1.0)


def evaluate(model, norm) -> dict:
    """The paper episode, deterministic, at the agent's rate (module docstring)."""
    import torch

    env = make("env")
    obs, _ = env.reset(seed=0)
    n_agent, steady = env.unwrapped.episode_steps // K, int(2.0 / (K * env.unwrapped.dt))
    inside, qs, at_bound, fell = 0, [], 0, None
    for k in range(n_agent):
        seen = norm.normalize_obs(obs[None])
        action, _ = model.predict(seen, deterministic=True)
        with torch.no_grad():
            q = model.critic(*(torch.as_tensor(x, dtype=torch.float32) for x in (seen, action)))
            qs.append(float(torch.min(*q)))
        at_bound += int(np.any(np.abs(action) > 0.99))
        obs, _, term, trunc, info = env.step(action[0])
        inside += int(k >= steady and not np.any(info["violation"]))
        if term:
            fell = round((k + 1) * K * env.unwrapped.dt, 3)
            break
        if trunc:
            break
    return {
        "inside_after_2s": inside / (n_agent - steady),
        "q_mean": float(np.mean(qs)),
        "q_min": float(np.min(qs)),
        "q_max": float(np.max(qs)),
        "share_at_bound": at_bound / len(qs),
        "fell_at_s": fell,
    }


def run(variant: str, seed: int, steps: int) -> Path:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    norm = VecNormalize(DummyVecEnv([lambda: make(variant)]), norm_obs=True, norm_reward=False, gamma=GAMMA)
    norm.seed(seed)
    model = SAC(  # agents/rl/hyperparams/sac_repeat10.yml
        "MlpPolicy",
        norm,
        seed=seed,
        device="cpu",
        learning_rate=1.4221199739697214e-3,
        buffer_size=300_000,
        batch_size=128,
        learning_starts=1000,
        gamma=GAMMA,
        tau=0.005,
        train_freq=8,
        gradient_steps=1,
        ent_coef="auto_0.01",
        policy_kwargs={"net_arch": [256, 256]},
    )
    OUT.mkdir(parents=True, exist_ok=True)
    path, curve, start = OUT / f"sac-{variant}-s{seed}.json", [], time.time()

    class Every(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 10_000 == 0:
                norm.training = False
                row = {"steps": self.num_timesteps, "wall_s": round(time.time() - start, 1)}
                row.update(evaluate(model, norm))
                norm.training = True
                curve.append(row)
                print(variant, row, flush=True)
                text = json.dumps({"variant": variant, "seed": seed, "curve": curve}, indent=1)
                path.with_suffix(".tmp").write_text(text)
                path.with_suffix(".tmp").replace(path)
            return True

    model.learn(steps, callback=Every())
    return path


def plot() -> Path:
    """``docs/img/rl-fall-charge.png``: per variant, the inside share after 2 s (a cross where the
    evaluated policy fell) and the critic's Q over the paper episode (mean, min–max shaded)
    against the range the shaped reward can give without a fall."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_in, ax_q) = plt.subplots(1, 2, figsize=(12, 4.4), constrained_layout=True)
    for variant in VARIANTS:
        for path in sorted(OUT.glob(f"sac-{variant}-s*.json")):
            curve = json.loads(path.read_text())["curve"]
            steps = np.array([r["steps"] for r in curve]) / 1e3
            inside = np.array([100 * r["inside_after_2s"] for r in curve])
            line = ax_in.plot(steps, inside, marker="o", ms=4, label=variant)[0]
            fell = np.array([r["fell_at_s"] is not None for r in curve])
            ax_in.plot(steps[fell], inside[fell], "x", ms=10, mew=2, color=line.get_color())
            ax_q.plot(
                steps, [r["q_mean"] for r in curve], marker="o", ms=4, color=line.get_color(), label=variant
            )
            low, high = [r["q_min"] for r in curve], [r["q_max"] for r in curve]
            ax_q.fill_between(steps, low, high, color=line.get_color(), alpha=0.12)
    ax_in.plot([], [], "x", ms=10, mew=2, color="0.3", label="the evaluated policy fell")
    low, high = worst_step_reward(1) / (1 - GAMMA), 2.0 / (1 - GAMMA)  # the shaped reward's range
    ax_q.axhspan(
        low, high, color="0.88", zorder=0, label=f"what the rewards can give without a fall (γ = {GAMMA})"
    )
    ax_in.set(xlabel="agent steps (thousands)", ylabel="agent steps inside after 2 s (%)")
    ax_in.set_title("paper episode: inside the funnel", fontsize=10)
    ax_q.set(xlabel="agent steps (thousands)", ylabel="Q of the actor's action (symlog)")
    ax_q.set_title("the critic over that episode (mean; min–max shaded)", fontsize=10)
    ax_q.set_yscale("symlog", linthresh=100)
    ax_in.legend(fontsize=8, loc="upper left")
    ax_q.legend(fontsize=8, loc="lower left", ncol=2)
    for ax in (ax_in, ax_q):
        ax.grid(alpha=0.3)
    title = "SAC@100Hz on BLFPendulum-v0, one seed per variant of the training env (the recipe's settings)"
    fig.suptitle(title, fontsize=10)
    out = ROOT / "docs" / "img" / "rl-fall-charge.png"
    fig.savefig(out, dpi=110)
    plt.close(fig)
    atomic_write_text(OUT / "summary.md", summary())  # a kill mid-write leaves the old table
    return out


DESCRIPTIONS = {
    "env": "the charge as the env gives it",
    "discounted": "the charge at its discounted value",
    "none": "no charge",
    "graded": "discounted, and the reward graded in log ξ to ξ = 1000",
}


def summary() -> str:
    """The last evaluation of every run as a Markdown table (``results/rl/diagnosis/summary.md``)."""
    lines = [
        "| variant (training env) | seed | agent steps | inside after 2 s | Q over the paper episode | "
        "fell at (s) | evaluations that fell |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant in VARIANTS:
        for path in sorted(OUT.glob(f"sac-{variant}-s*.json")):
            run = json.loads(path.read_text())
            last, fell = run["curve"][-1], sum(r["fell_at_s"] is not None for r in run["curve"])
            q = f"mean {last['q_mean']:.0f} [{last['q_min']:.0f}, {last['q_max']:.0f}]"
            at = "–" if last["fell_at_s"] is None else f"{last['fell_at_s']:.2f}"
            lines.append(
                f"| `{variant}`: {DESCRIPTIONS[variant]} | {run['seed']} | {last['steps']:,} | "
                f"{100 * last['inside_after_2s']:.1f} % | {q} | {at} | {fell} of {len(run['curve'])} |"
            )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True)
    go = sub.add_parser("run", help="one training run")
    go.add_argument("variant", choices=VARIANTS)
    go.add_argument("--seed", type=int, default=0)
    go.add_argument("--steps", type=int, default=100_000)
    sub.add_parser("plot", help="the figure from the runs")
    args = parser.parse_args()
    print(run(args.variant, args.seed, args.steps) if args.cmd == "run" else plot())


if __name__ == "__main__":
    main()
