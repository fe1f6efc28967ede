"""``nsmooth sweep``: its options and the run."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Any

import nsmooth_envs
from nsmooth.agents.common.options import HelpFormatter, check_path, float_list, name_list


def _sweep_episodes(args: argparse.Namespace) -> int | None:
    """``--episodes``, or the deprecated ``--seeds`` with a warning; None (after a message) if
    both are given."""
    if args.seeds_deprecated is None:
        return 10 if args.episodes is None else args.episodes
    if args.episodes is not None:
        print("nsmooth sweep: give --episodes only (--seeds is its deprecated name)", file=sys.stderr)
        return None
    print("nsmooth sweep: --seeds N is deprecated (it counts episodes): use --episodes N", file=sys.stderr)
    return args.seeds_deprecated


def _sweep(args: argparse.Namespace) -> int:
    from nsmooth.agents.common.output import ProgressBar
    from nsmooth.agents.sweep.run import SweepSpec, failed_chunks, run_sweep
    from nsmooth.agents.sweep.summary import summary_figure
    from nsmooth_envs.files import FolderBusyError

    episodes = _sweep_episodes(args)
    if episodes is None:
        return 2
    try:
        spec = SweepSpec(
            env_id=args.env,
            variants=name_list(args.variants),
            spreads=float_list(args.spreads),
            seeds=episodes,
            psi_ss_scales=float_list(args.psi_ss_scales),
            references=name_list(args.references),
            dts=float_list(args.dts),
            episode_seconds=args.episode_seconds,
            chunk_episodes=args.chunk_episodes,
        )
        spec.validate()
        empty = check_path(args.out)
        if empty is not None:
            raise ValueError(empty)
    except ValueError as exc:
        print(f"nsmooth sweep: {exc}", file=sys.stderr)
        return 2
    bar = ProgressBar(len(spec.chunks()), f"sweep ({args.backend}) chunks")
    start = time.perf_counter()
    try:
        table = run_sweep(
            spec,
            args.out,
            backend=args.backend,
            jobs=args.jobs,
            address=args.address,
            resume=args.resume,
            progress=lambda done, _total: bar.update(done),
        )
    except (ValueError, OSError, FolderBusyError) as exc:  # OSError: ConnectionError, FileExistsError, ...
        bar.close()
        print(f"nsmooth sweep: {exc}", file=sys.stderr)
        return 2
    bar.close()
    figure = summary_figure(table, args.out)
    print(
        f"{spec.seeds * len(spec.scenarios())} episodes, {len(spec.chunks())} chunks, backend "
        f"{args.backend}: {time.perf_counter() - start:.1f} s -> {table}, {figure}"
    )
    failed = failed_chunks(table)
    if failed:
        first = sorted(set(failed.values()))[:3]
        print(
            f"nsmooth sweep: {len(failed)} of {len(spec.chunks())} chunks failed (rows marked "
            f"'task failed'; --resume reruns them): {'; '.join(first)}",
            file=sys.stderr,
        )
        return 1
    return 0


def add_parser(sub: Any) -> None:
    """The ``sweep`` sub-command, its options and what runs it."""
    sweep = sub.add_parser(
        "sweep",
        help="a grid of scenarios, batched, on serial/joblib/ray",
        description="A grid of scenarios (variant x spread x funnel width x reference "
        "x dt), one row per episode in OUT/sweep.csv, and OUT/summary.png.",
        formatter_class=HelpFormatter,
    )
    sweep.add_argument("--env", default="BLFPendulum-v0", help=f"one of {', '.join(nsmooth_envs.ENV_IDS)}")
    sweep.add_argument(
        "--variants",
        default="BLF-CESN-WO",
        metavar="NAMES",
        help="comma-separated controllers of controllers.available()",
    )
    sweep.add_argument("--spreads", default="0", help="comma-separated plant parameter spreads")
    sweep.add_argument(
        "--episodes", type=int, default=None, help="episodes per scenario, seeds 0..N-1 (default: 10)"
    )
    sweep.add_argument(
        "--seeds",
        type=int,
        default=None,
        dest="seeds_deprecated",
        metavar="N",
        help="deprecated: the old name of --episodes (an episode count, not a seed list as "
        "train --seeds is); warns",
    )
    sweep.add_argument(
        "--psi-ss-scales", default="1", help="comma-separated scales of the funnel's steady width"
    )
    sweep.add_argument(
        "--references", default="paper", help="comma-separated references (paper, multisine, smooth_random)"
    )
    sweep.add_argument("--dts", default="0", help="comma-separated control periods, s (0: the env's)")
    sweep.add_argument("--episode-seconds", type=float, default=10.0, help="episode length, s")
    sweep.add_argument("--chunk-episodes", type=int, default=50, help="episodes per task")
    sweep.add_argument(
        "--backend",
        choices=["serial", "processes", "joblib", "ray"],
        default="serial",
        help="where the tasks run",
    )
    sweep.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per CPU)")
    sweep.add_argument(
        "--address",
        default=None,
        help="an existing Ray cluster, host:port (must answer in 5 s; default: a local one); "
        "nodes without this version of the project get it shipped",
    )
    sweep.add_argument("--out", default="sweeps/sweep", help="output folder; one run at a time per folder")
    sweep.add_argument(
        "--resume",
        action="store_true",
        help="keep the complete chunks of OUT/sweep.csv; rerun the missing, partial and failed ones",
    )
    sweep.set_defaults(run=_sweep)
