"""The figure of docs/controllers.md#funnel-ct-kf: one episode of the combination on both plants.

    python benchmarks/figure_ours.py [--seed 950] [--out docs/img/funnel-ct-kf-combo.png]

FUNNEL-CT-KF beside the best fielded contender of each plant under the combination (the one of
PID-DZ, CT-FF and LQR with the fewest violating ``combo`` episodes on the shipped leaderboard,
``results/benchmark/<plant>/leaderboard.json``) and the paper's BLF-CESN-WO; per plant the tracking
error of each joint in its funnel (shaded; symmetric-log axis, linear within the steady-state
width) and the commanded torques below. The seed is a held-out development seed (900–999: not
tuned on, not a benchmark seed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import gymnasium as gym
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from nsmooth import controllers  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from combo_eval import COMBO, ENV_IDS  # noqa: E402

FIELDED = ("PID-DZ", "CT-FF", "LQR")
COLOURS = {"FUNNEL-CT-KF": "tab:blue", "BLF-CESN-WO": "tab:red", **dict.fromkeys(FIELDED, "tab:orange")}


def contenders(plant: str) -> tuple[str, str, str]:
    """FUNNEL-CT-KF, the fielded controller with the fewest violating ``combo`` episodes on the
    shipped leaderboard (ties: the order of :data:`FIELDED`), BLF-CESN-WO."""
    import json

    board = Path(__file__).resolve().parents[1] / "results" / "benchmark" / plant / "leaderboard.json"
    cells = json.loads(board.read_text())["cells"]
    best = min(FIELDED, key=lambda name: cells[name]["combo"]["violating"])
    return ("FUNNEL-CT-KF", best, "BLF-CESN-WO")


def episode(plant: str, name: str, seed: int) -> dict[str, np.ndarray]:
    """One combination episode's traces from ``info``: e, bounds, commanded torque ``(T, 2)``."""
    env = gym.make_vec(ENV_IDS[plant], 1, vectorization_mode="vector_entry_point", **COMBO)
    ctrl = controllers.make(name, env)
    obs, _ = env.reset(seed=[seed])
    keys = ("tracking_error", "funnel_upper", "funnel_lower", "commanded_torque")
    out: dict[str, list] = {k: [] for k in keys}
    for _ in range(env.unwrapped._core.n_steps):
        u, _ = ctrl.predict(obs)
        obs, _, term, trunc, info = env.step(u)
        for k in keys:
            out[k].append(np.asarray(info[k])[0].copy())
        if term[0] or trunc[0]:
            break
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    """CLI of the module docstring."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=950)
    ap.add_argument("--out", default="docs/img/funnel-ct-kf-combo.png")
    args = ap.parse_args(argv)
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    for c, plant in enumerate(("pendulum", "scorbot")):
        runs = {name: episode(plant, name, args.seed) for name in reversed(contenders(plant))}  # ours on top
        first = runs["FUNNEL-CT-KF"]
        t = 1e-3 * np.arange(1, len(first["tracking_error"]) + 1)
        u_max = 500.0 if plant == "pendulum" else 40.0
        for j in range(2):
            ax = axes[j, c]
            up, lo = first["funnel_upper"][:, j], first["funnel_lower"][:, j]
            ax.fill_between(t, lo, up, color="0.85", label="funnel")
            for name, r in runs.items():
                tt = t[: len(r["tracking_error"])]
                outside = (r["tracking_error"][:, j] >= r["funnel_upper"][:, j]) | (
                    r["tracking_error"][:, j] <= r["funnel_lower"][:, j]
                )
                ax.plot(
                    tt,
                    r["tracking_error"][:, j],
                    color=COLOURS[name],
                    lw=0.8,
                    label=f"{name} ({'leaves' if outside.any() else 'inside'})",
                )
            ax.set_yscale("symlog", linthresh=float(up[-1]))
            low, high = -1.5 * abs(lo[0]) - 1e-3, 1.5 * up[0]
            ax.set_ylim(low, high)
            ticks = [v for v in (-1.0, -0.1, -0.01, 0.0, 0.01, 0.1, 1.0) if low < v < high]
            ax.set_yticks(ticks, [f"{v:g}" for v in ticks])
            ax.set_ylabel(f"e{j + 1}, rad")
            ax.set_title(f"{plant}, joint {j + 1}: tracking error in the funnel", fontsize=10)
            ax.legend(fontsize=7, loc="upper right")
            ax = axes[2 + j, c]
            for name, r in runs.items():
                tt = t[: len(r["commanded_torque"])]
                ours = name == "FUNNEL-CT-KF"
                ax.plot(
                    tt,
                    r["commanded_torque"][:, j],
                    color=COLOURS[name],
                    lw=1.0 if ours else 0.5,
                    alpha=1.0 if ours else 0.6,
                    label=name,
                )
            ax.legend(fontsize=7, loc="lower right")
            ax.axhline(u_max, color="k", lw=0.5, ls=":")
            ax.axhline(-u_max, color="k", lw=0.5, ls=":")
            ax.set_ylabel(f"u{j + 1}, N·m")
            ax.set_title(f"{plant}, joint {j + 1}: commanded torque (bound dotted)", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("t, s")
    fig.suptitle(
        "The combination (1 period latency, 14-bit encoder, ±30 % plant, smooth random reference), "
        f"seed {args.seed}",
        fontsize=11,
    )
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
