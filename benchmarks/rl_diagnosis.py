"""Evidence for why the plain off-policy agents learn nothing: their critics against the rewards.

    python benchmarks/rl_diagnosis.py [--plant pendulum] [--groups SAC@100Hz,TD3@100Hz,SAC+LQR@100Hz]

For each trained run of the recipe (``results/rl/<plant>/<group>/s<seed>``, the whole policy with
its critics), one paper-scenario episode at the agent's rate: the critic's Q of the action the
actor takes (the smaller of the twin critics, as the targets use), the agent-step reward of the
reward type the run trained on (the plant steps' mean, as training sees it) and its range, the
share of actions at the bounds, and how the episode ended. A critic consistent with its rewards
has ``|Q| <= max|r| / (1 - gamma)`` (printed as *bound*); a critic far below it has learned the
fall charge (the worst step reward for every plant step left, charged in one step), not the
tracking task. Writes nothing but ``--out`` (a Markdown table of the rows; docs/rl.md includes
``results/rl/diagnosis/critics.md``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import nsmooth_envs
from nsmooth.agents.rl.agent_file import load_policy, read_agent
from nsmooth.agents.rl.trained import load_agent
from nsmooth_envs.files import atomic_write_text


def diagnose(folder: Path) -> dict:
    """The episode's numbers for one run folder (its actor, critic and normalisation)."""
    config, meta = read_agent(folder)
    policy, agent = load_policy(folder, meta), load_agent(folder)
    gamma = float(config.settings.get("gamma", 0.99))
    env = gym.make(
        config.env_id, reward_type=config.reward_type, **config.env_charge
    )  # the reward it was trained on
    obs, _ = env.reset(seed=0)
    state, q_values, rewards, actions, total, info = None, [], [], [], 0.0, {}
    repeat = config.action_repeat
    for k in range(env.unwrapped.episode_steps):
        if k % repeat == 0:
            seen = agent.obs_stats.normalise(obs[None]) if agent.obs_stats is not None else obs[None]
            seen = torch.as_tensor(seen.astype(np.float32))
            with torch.no_grad():
                action = torch.as_tensor(agent._forward(seen.numpy())[0].astype(np.float32))
                q_values.append(float(torch.min(torch.cat(policy.critic(seen, action), dim=1))))
            actions.append(action.numpy()[0])
            if k:
                rewards.append(total / repeat)
                total = 0.0
        torque, state = agent.predict(obs, state, episode_start=k == 0)
        obs, reward, terminated, truncated, info = env.step(torque)
        total += reward
        if terminated or truncated:
            break
    rewards.append(total / repeat)
    r, q = np.array(rewards), np.array(q_values)
    per_step = np.abs(r[:-1]).max() if r.size > 1 else np.abs(r).max()
    return {
        "gamma": gamma,
        "q": (q.mean(), q.min(), q.max()),
        "bound": per_step / (1.0 - gamma),
        "reward": (r.mean(), r.min(), r.max()),
        "at_bounds": float(np.mean(np.abs(np.array(actions)) > 0.99)),
        "ended": info.get("termination_reason") or ("fell" if terminated else "time"),
        "plant_steps": k + 1,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", default="pendulum", choices=tuple(nsmooth_envs.ENV_IDS.values()))
    parser.add_argument("--groups", default="SAC@100Hz,TD3@100Hz,SAC+LQR@100Hz")
    parser.add_argument("--root", type=Path, default=Path("results/rl"))
    parser.add_argument("--out", type=Path, default=None, help="also write the rows as a Markdown table here")
    args = parser.parse_args()
    rows = [
        "| run | γ | Q of the actor's action: mean [min, max] | agent-step reward: mean [min, max] | "
        "actions at the bounds | ended |",
        "|---|---|---|---|---|---|",
    ]
    for group in args.groups.split(","):
        for folder in sorted((args.root / args.plant / group).glob("s*")):
            d = diagnose(folder)
            print(
                f"{group} {folder.name}: gamma {d['gamma']}, Q mean {d['q'][0]:.0f} [{d['q'][1]:.0f}, "
                f"{d['q'][2]:.0f}] (bound ±{d['bound']:.0f}), agent-step reward {d['reward'][0]:.2f} "
                f"[{d['reward'][1]:.1f}, {d['reward'][2]:.2f}], actions at the bounds "
                f"{d['at_bounds']:.0%}, ended: {d['ended']} after {d['plant_steps']} plant steps"
            )
            q, r = d["q"], d["reward"]
            rows.append(
                f"| {group} {folder.name} | {d['gamma']} | {q[0]:.0f} [{q[1]:.0f}, {q[2]:.0f}] | "
                f"{r[0]:.2f} [{r[1]:.1f}, {r[2]:.2f}] | {d['at_bounds']:.0%} | "
                f"{d['ended']} after {d['plant_steps']} plant steps |"
            )
    if args.out is not None:
        atomic_write_text(args.out, "\n".join(rows) + "\n")  # a kill mid-write leaves the old table


if __name__ == "__main__":
    main()
