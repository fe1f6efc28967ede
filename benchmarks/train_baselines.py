"""The RL recipe: each algorithm × seeds on the pendulum, curves and metrics in results/rl/.

    python benchmarks/train_baselines.py [--seeds 0,1,2] [--out results/rl] [--budget-scale 1]

Budget (2-core machine, one run at a time, ≤ 15 min per algorithm for its three seeds): PPO
300 k agent steps (3 M plant steps at 100 Hz, ~3–4 min a seed), SAC and TD3 10 k each (0.1 M
plant steps; one gradient step per agent step makes them ~25× slower per step than PPO), plus
one residual TD3 over BLF-CESN-WO (seed 0, 10 k). Each run writes its folder (``policy.pth``,
``obs_stats.npz``, ``config.json``, ``agent.json``, ``curve.csv``, and ``checkpoints/`` that git
ignores; see :mod:`agents.train`; an existing run's folder is refused unless ``--overwrite``); this
script then writes
``curves.png`` (paper-scenario violation fraction after 2 s vs. steps, per algorithm and seed),
``summary.md`` and
``summary.json`` (final metrics, best seed and mean over seeds), and the wall time of each run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from agents.train import TrainConfig, train

BUDGET = {"PPO": 300_000, "SAC": 10_000, "TD3": 10_000}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--out", default="results/rl")
    parser.add_argument("--budget-scale", type=float, default=1.0)
    parser.add_argument("--algos", default="PPO,SAC,TD3")
    parser.add_argument("--no-residual", action="store_true")
    parser.add_argument("--overwrite", action="store_true", help="replace runs already in --out")
    args = parser.parse_args()
    out = Path(args.out)
    runs = [(algo, int(s), None) for algo in args.algos.split(",") for s in args.seeds.split(",")]
    if not args.no_residual:
        runs.append(("TD3", 0, "BLF-CESN-WO"))
    for algo, seed, residual in runs:
        name = f"{algo}{'-residual' if residual else ''}-s{seed}"
        config = TrainConfig(algo=algo, env_id="BLFPendulum-v0", seed=seed, out=str(out / name),
                             timesteps=int(BUDGET[algo] * args.budget_scale), residual=residual,
                             residual_scale=0.05, shield_xi=0.9 if residual else None,
                             eval_every=max(int(BUDGET[algo] * args.budget_scale) // 10, 1),
                             checkpoint_every=0, tensorboard=False)
        start = time.perf_counter()
        train(config, overwrite=args.overwrite)
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    summarise(out)


def summarise(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {}
    for meta in sorted(out.glob("*/agent.json")):
        runs[meta.parent.name] = json.loads(meta.read_text())
    fig, ax = plt.subplots(figsize=(9, 5))
    colors = {"PPO": "tab:blue", "SAC": "tab:orange", "TD3": "tab:green", "TD3-residual": "tab:red"}
    for name in runs:
        data = np.genfromtxt(out / name / "curve.csv", delimiter=",", names=True)
        data = np.atleast_1d(data)
        group = name.rsplit("-s", 1)[0]
        frac = np.where(np.isnan(data["violation_fraction_ss"]), 1.0, data["violation_fraction_ss"])
        ax.plot(data["timesteps"], 100 * (1 - frac), marker="o", ms=3, color=colors.get(group, "k"),
                label=name)
    ax.set_xlabel("agent steps (100 Hz)")
    ax.set_ylabel("steps inside the funnel after t = 2 s (%)\n(paper scenario; fallen = 0)")
    ax.set_xscale("symlog", linthresh=1000)
    ax.set_ylim(-2, 102)
    ax.axhline(95, color="0.5", ls=":", lw=1, label="target 95 %")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    ax.set_title("BLFPendulum-v0: RL learning curves (evaluation on the paper scenario)")
    fig.tight_layout()
    fig.savefig(out / "curves.png", dpi=110)
    plt.close(fig)
    groups: dict[str, list] = {}
    for name, r in runs.items():
        groups.setdefault(name.rsplit("-s", 1)[0], []).append((name, r))
    summary, lines = {}, ["| algorithm | runs | inside after 2 s: best seed (%) | mean over seeds (%) | "
                          "RMS e after 2 s, best seed (mrad) | train time per run (s) |",
                          "|---|---|---|---|---|---|"]
    for group, members in groups.items():
        fractions = [r["final"]["violation_fraction_ss"] for _, r in members]
        inside = [100 * (1 - (f if f == f else 1.0)) for f in fractions]  # NaN (fell early): 0 %
        best = int(np.argmax(inside))
        bname, brun = members[best]
        rms = [1e3 * brun["final"]["rms_e_ss_1"], 1e3 * brun["final"]["rms_e_ss_2"]]
        seconds = [r["train_seconds"] for _, r in members]
        summary[group] = {"runs": [n for n, _ in members], "inside_pct": inside, "best": bname,
                          "mean_inside_pct": float(np.mean(inside)), "best_rms_e_ss_mrad": rms,
                          "train_seconds": seconds}
        lines.append(f"| {group} | {len(members)} | {inside[best]:.1f} ({bname}) | {np.mean(inside):.1f} | "
                     f"{rms[0]:.1f}, {rms[1]:.1f} | {np.mean(seconds):.0f} |")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
