"""The RL recipe: every RL baseline on both plants, five seeds each, in resumable parts.

    python benchmarks/train_baselines.py [--jobs 2] [--minutes 85] [--out results/rl]
    python benchmarks/train_baselines.py --backend ray --address HOST:PORT  # on a Ray cluster
    python benchmarks/train_baselines.py --status        # what is finished, what resumes
    python benchmarks/train_baselines.py --summary-only  # rewrite summary.* and the figures
    python benchmarks/train_baselines.py --ship          # copy the finished agents into the package

The grid, the budgets and the resume rules are :mod:`nsmooth.agents.rl.recipe`; the report (IQM and
bootstrap intervals over seeds, learning curves, performance profiles) is
:mod:`nsmooth.agents.rl.report`. Kill it at any moment: the next start skips the finished runs and
continues every other one from its last checkpoint. ``--ship`` copies the finished agents (their
``agent.json``, ``policy.pth``, ``obs_stats.npz``) into ``agents/rl/shipped/``, the package data
``nsmooth compare`` reads (:func:`nsmooth.agents.rl.recipe.ship`). ``--minutes`` bounds one part (no run
starts
after it; running ones checkpoint and stop at it), so the recipe runs as parts of at most 90 min.
``--backend`` / ``--address`` say where the runs train (:class:`nsmooth.agents.common.backends.Backend`,
as for ``nsmooth benchmark``); on a Ray cluster every node must see ``--out`` (a shared file
system), and a node that dies mid-run loses only the steps since that run's last checkpoint (Ray
reruns its task, which resumes it).
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

from nsmooth.agents.common.backends import BACKENDS, check_ray_address
from nsmooth.agents.rl.config import AGENTS_ROOT
from nsmooth.agents.rl.recipe import GRID, grid, record_evaluation, run_recipe, run_status, ship
from nsmooth.agents.rl.report import summarise
from nsmooth_envs.files import FolderBusyError


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--out", default="results/rl", help="the recipe's folder")
    parser.add_argument("--jobs", type=int, default=2, help="runs trained at once (one worker each)")
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="processes",
        help="where the runs train: spawned processes, this process (serial), joblib's processes "
        "or Ray (ray: a local one, or --address)",
    )
    parser.add_argument(
        "--address",
        default=None,
        help="with --backend ray: an existing Ray cluster, host:port (must answer in 5 s); its "
        "nodes write --out on their own file system, so it must be shared by them",
    )
    parser.add_argument("--minutes", type=float, default=85.0, help="length of this part (0: no bound)")
    parser.add_argument(
        "--only", default=None, help="train only the groups containing this text, e.g. PPO@1000"
    )
    parser.add_argument("--plant", default=None, choices=["pendulum", "scorbot"], help="train one plant only")
    parser.add_argument("--status", action="store_true", help="print each run's status and exit")
    parser.add_argument("--summary-only", action="store_true", help="only rewrite the summary and figures")
    parser.add_argument(
        "--ship",
        action="store_true",
        help=f"only copy the finished agents into {AGENTS_ROOT} (the package's agents)",
    )
    parser.add_argument(
        "--record-evaluations",
        action="store_true",
        help=f"only re-record the evaluation in every agent.json under {AGENTS_ROOT}",
    )
    args = parser.parse_args()
    if args.record_evaluations:
        for meta in sorted(Path(AGENTS_ROOT).glob("*/*/s*/agent.json")):
            got = record_evaluation(meta.parent)
            print(f"{meta.parent}: inside {got['inside_fraction_ss']:.4f}, rms {got['rms_e_ss_1']:.4g}")
        return
    if args.jobs < 1:
        parser.error(f"--jobs must be >= 1, got {args.jobs}")
    if args.address and args.backend != "ray":
        parser.error(f"--address is for --backend ray only, not {args.backend}")
    if args.backend in ("joblib", "ray") and importlib.util.find_spec(args.backend) is None:
        parser.error(f"--backend {args.backend} needs {args.backend} installed")
    runs = [
        r
        for r in (GRID if args.only is None else grid())
        if (args.only is None or args.only in r.group) and (args.plant is None or r.plant == args.plant)
    ]
    if args.status:
        for r in runs:
            print(f"{r.plant:9s} {r.group:28s} s{r.seed}: {run_status(r, args.out)}")
        return
    if args.ship:
        shipped = ship(args.out, AGENTS_ROOT)
        print(f"shipped {len(shipped)} finished agents into {AGENTS_ROOT}")
        return
    if not args.summary_only:
        start = time.perf_counter()
        try:
            if args.address:  # an address that does not answer: refused in seconds, before any work
                check_ray_address(args.address)
            run_recipe(
                args.out,
                runs,
                jobs=args.jobs,
                minutes=args.minutes or None,
                backend=args.backend,
                address=args.address,
            )
        except (FolderBusyError, ValueError, ConnectionError) as exc:
            raise SystemExit(f"train_baselines: {exc}") from None
        print(f"part done in {(time.perf_counter() - start) / 60:.1f} min", flush=True)
    summary = summarise(args.out)
    print(
        f"wrote {args.out}/summary.json, summary.md and figures for "
        f"{sum(len(g) for g in summary['plants'].values())} groups"
    )


if __name__ == "__main__":
    main()
