"""``nsmooth``: the command line.

* ``nsmooth compare``: every controller ``nsmooth.controllers.available()`` lists (but
  :data:`nsmooth.agents.common.contenders.EXCLUDED`) and the trained agents on both plants' paper
  scenarios, the plants in parallel (``--backend``, by default spawned processes) → a table per
  plant on the terminal, and per plant
  ``results/compare/run-NNNN/<plant>/`` (``table.md``, ``table.csv``, ``metrics.json``,
  ``tracking.png``, ``torque.png``, ``headline.png``; ``results/compare/latest`` points at the
  last run) or ``--out DIR/<plant>/``; with ``--randomize SPREAD --episodes N`` a Monte-Carlo
  study batched through one vector env per policy (``montecarlo.png``).
* ``nsmooth evaluate POLICY --env ID``: one policy (a variant name, a saved controller ``.npz``
  or a trained agent's folder), the same metrics.
* ``nsmooth sweep``: a grid of scenarios (variant × spread × funnel width × reference × dt,
  ``--episodes`` each; ``--seeds`` is its deprecated name) on ``--backend serial | joblib |
  ray``, one tidy row per episode in ``OUT/sweep.csv`` (streamed; ``--resume``) and
  ``OUT/summary.png`` (:mod:`nsmooth.agents.sweep.run`).
* ``nsmooth benchmark``: every controller on every scenario of a suite
  (:mod:`nsmooth_envs.scenarios`: ``full`` or ``quick``) → ``runs/benchmark/run-NNNN/<plant>/``
  (``leaderboard.md``, ``.csv``, ``.json``, ``heatmap.png``; :mod:`nsmooth.agents.benchmark.run`;
  ``runs/benchmark/latest`` points at the last run; ``--out results/benchmark`` rewrites the
  shipped leaderboards); ``--contenders`` also takes a user's ``module:factory`` and a
  stable-baselines3 model ``sb3:PATH`` (docs/your-controller.md); with
  ``--agents results/rl`` also one row per group of the RL recipe's finished runs
  (:mod:`nsmooth.agents.benchmark.agent_rows`); ``--resume`` adds only the rows a leaderboard lacks.
* ``nsmooth train ALGO --env ID``: PPO, SAC or TD3 (stable-baselines3), TQC or CrossQ (sb3-contrib,
  100 Hz only); the ``rl`` extra; see
  :mod:`nsmooth.agents.rl.train`; ``nsmooth compare --agents DIR`` adds every trained agent under ``DIR``.

Exit codes: 0 done; 1 ``evaluate``: a policy failed, ``compare``: every agent row failed (the
tables are written all the same), ``sweep``: a task failed (its rows say ``task failed``;
``--resume`` reruns it); 2 bad usage, checked before any work (unknown variant or env id, or an
agent trained on an env this package does not register: the message lists what exists; a bad
number; an ``--out`` that is a file, unwritable, being written by another run, or (compare)
holding an earlier run without ``--overwrite``; an unreachable Ray address).
"""

from __future__ import annotations

import argparse
import sys

import nsmooth_envs
from nsmooth.agents.benchmark import command as benchmark_command
from nsmooth.agents.common.options import HelpFormatter
from nsmooth.agents.compare import command as compare_command
from nsmooth.agents.compare.command import COMPARE_ROOT
from nsmooth.agents.rl import command as rl_command
from nsmooth.agents.sweep import command as sweep_command

__all__ = ["main", "build_parser", "HelpFormatter", "COMPARE_ROOT", "WINGS"]

WINGS = (
    compare_command.add_parsers,
    sweep_command.add_parser,
    benchmark_command.add_parser,
    rl_command.add_parser,
)
"""Each wing's ``command`` module adds its sub-commands, each with ``run``: the function that runs
it (``compare`` and ``evaluate``, ``sweep``, ``benchmark``, ``train``, in the order of the help)."""


def build_parser() -> argparse.ArgumentParser:
    """The ``nsmooth`` parser and its sub-commands' parsers (``parser.subcommands[name]``)."""
    parser = argparse.ArgumentParser(
        prog="nsmooth",
        description="nsmooth: the Han & Lee (2014) plants, controllers and RL baselines from the command "
        "line; nsmooth COMMAND --help for each command",
    )
    parser.add_argument("--version", action="version", version=f"nsmooth {nsmooth_envs.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in WINGS:
        add(sub)
    parser.subcommands = dict(sub.choices)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``nsmooth`` with ``argv`` (default: the process's arguments); return the exit code."""
    args = build_parser().parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
