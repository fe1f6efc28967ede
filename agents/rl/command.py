"""``nsmooth train``: its options, every run folder checked before any run starts, and the runs."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth.agents.common.options import check_path
from nsmooth_envs.files import FolderBusyError

MAX_SEEDS = 10_000
"""Most runs one ``--seeds`` may name (each is a folder, trained one after another or in parallel)."""


def _seed_list(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,5"`` → seeds; ValueError naming the text for anything else (a range
    backwards, a seed twice, more than :data:`MAX_SEEDS`)."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        try:
            first, last = int(lo), int(hi) if sep else int(lo)
        except ValueError:
            raise ValueError(
                f"bad --seeds {text!r}: {part.strip()!r} is neither a seed nor a range FIRST-LAST"
            ) from None
        if len(seeds) + last - first + 1 > MAX_SEEDS:
            raise ValueError(f"--seeds {text!r} names more than {MAX_SEEDS} runs")
        seeds += range(first, last + 1)
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"bad --seeds {text!r}: no seed, or a seed twice")
    return seeds


def _charge_discount(text: str) -> float | str:
    """``--charge-discount``: ``agent`` or a number (its range is the config's check)."""
    if text == "agent":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1] or 'agent', got {text!r}") from None


def _train_configs(args: argparse.Namespace) -> list[Any]:
    """One :class:`~nsmooth.agents.rl.config.TrainConfig` per seed (``ValueError``: a bad option)."""
    from nsmooth.agents.rl.config import TrainConfig

    seeds = _seed_list(args.seeds) if args.seeds else [args.seed]
    configs = []
    for seed in seeds:
        default = f"results/rl/{args.algo}-{args.env.split('-')[0]}-s{seed}"
        out = default if not args.out else (args.out if len(seeds) == 1 else f"{args.out}/s{seed}")
        configs.append(
            TrainConfig(
                algo=args.algo,
                env_id=args.env,
                timesteps=args.timesteps,
                seed=seed,
                out=out,
                action_repeat=args.action_repeat,
                residual=args.residual,
                shield_xi=args.shield,
                cost_penalty=args.cost_penalty,
                reward_type=args.reward_type,
                charge_discount=args.charge_discount,
                param_spread=args.param_spread,
                reference=args.reference,
                eval_every=args.eval_every,
                checkpoint_every=args.checkpoint_every,
                keep_checkpoints=args.keep_checkpoints,
                progress_bar=args.progress,
            )
        )
    return configs


def _summary_lines(summaries: list[dict[str, Any]]) -> list[str]:
    """The table ``nsmooth train`` prints: one row per seed from its ``agent.json`` summary; an
    agent that fell says when (``fell at 1.36 s``), and a number it has none of reads ``–``."""
    lines = [
        "| seed | folder | fell | violation fraction | after 2 s | RMS e after 2 s (rad) | train s |",
        "|---|---|---|---|---|---|---|",
    ]

    def number(value: Any, spec: str) -> str:  # null in agent.json: no number (an agent that fell)
        return "–" if value is None or value != value else format(value, spec)

    for s in sorted(summaries, key=lambda s: s["config"]["seed"]):
        f = s["final"]
        at = f.get("fell_at_s") if f.get("failed") else None
        fell = "no" if at is None else f"fell at {at:.2f} s"
        lines.append(
            f"| {s['config']['seed']} | {s['config']['out']} | {fell} | "
            f"{number(f['violation_fraction'], '.3f')} | "
            f"{number(f['violation_fraction_ss'], '.3f')} | {number(f['rms_e_ss_1'], '.4g')} "
            f"{number(f['rms_e_ss_2'], '.4g')} | {s['train_seconds']:.0f} |"
        )
    return lines


def _train(args: argparse.Namespace) -> int:
    """``nsmooth train``: every folder is checked before any run starts (never overwritten
    silently; ``--resume`` only continues the same run's checkpoint)."""
    from nsmooth.agents.common.backends import Backend, check_ray_address
    from nsmooth.agents.rl.checkpoints import check_out, latest_checkpoint, unstarted_run
    from nsmooth.agents.rl.train import train, train_run
    from nsmooth_envs.files import atomic_write_text, check_writable_dir

    root = Path(args.out or f"results/rl/{args.algo}-{args.env.split('-')[0]}-seeds")
    try:
        empty = None if args.out is None else check_path(args.out)
        if empty is not None:
            raise ValueError(empty)
        configs = _train_configs(args)
        backend = Backend(args.backend, args.jobs, args.address)  # a bad --jobs or --address
        if backend.address and len(configs) > 1:
            check_ray_address(backend.address, backend.connect_timeout)
        for config in configs:
            check_writable_dir(config.out)  # every folder, before any is made
            check_out(config, resume=args.resume, overwrite=args.overwrite)
            if not args.overwrite and unstarted_run(config):
                print(
                    f"nsmooth train: {config.out} holds this run, killed before its first "
                    "checkpoint: it starts again from step 0",
                    file=sys.stderr,
                )
        if len(configs) > 1 and (root / "summary.md").exists() and not (args.overwrite or args.resume):
            raise FileExistsError(f"{root / 'summary.md'} exists: --overwrite or --resume, or another --out")
    except (ValueError, OSError) as exc:  # OSError: FileExistsError, a folder not writable, ...
        print(f"nsmooth train: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        if len(configs) == 1:
            train(configs[0], resume=args.resume, overwrite=args.overwrite)
            summaries = [json.loads((Path(configs[0].out) / "agent.json").read_text())]
        else:
            import functools

            from nsmooth.agents.common.backends import map_backend

            run = functools.partial(train_run, resume=args.resume, overwrite=args.overwrite)
            summaries = list(map_backend(run, configs, args.backend, args.jobs, args.address))
    except FolderBusyError as exc:
        print(f"nsmooth train: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        saved = [str(c) for c in (latest_checkpoint(cf.out) for cf in configs) if c is not None]
        print(
            f"nsmooth train: interrupted; checkpoints: {', '.join(saved) or 'none'} (--resume continues)",
            file=sys.stderr,
        )
        return 130
    seconds = time.perf_counter() - start
    lines = _summary_lines(summaries)
    if len(configs) > 1:
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(root / "summary.md", "\n".join(lines) + "\n")
    how = args.backend if len(configs) > 1 else "serial"
    print(
        f"trained {args.algo} on {args.env}, {len(configs)} run(s) of {configs[0].timesteps} steps in "
        f"{seconds:.0f} s ({how})"
    )
    print("\n".join(lines))
    return 0


def add_parser(sub: Any) -> None:
    """The ``train`` sub-command, its options and what runs it."""
    from nsmooth.agents.rl.config import ALGOS
    from nsmooth_envs.references import REFERENCE_NAMES

    train = sub.add_parser("train", help=f"train an RL baseline ({', '.join(ALGOS)})")
    train.add_argument("algo", help=f"{', '.join(ALGOS)} (TQC and CrossQ: --action-repeat 10)")
    train.add_argument("--env", required=True, help=f"one of {', '.join(nsmooth_envs.ENV_IDS)}")
    train.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="agent steps (default: n_timesteps of agents/rl/hyperparams/ALGO.yml)",
    )
    train.add_argument(
        "--seed",
        type=int,
        default=0,
        help="the run's seed (default: 0; training seeds stay below 1000, the benchmark's start at 10000)",
    )
    train.add_argument("--out", default=None, help="output folder (default results/rl/ALGO-ENV-sSEED)")
    train.add_argument(
        "--action-repeat",
        type=int,
        default=1,
        help="plant steps per agent step (1: 1 kHz, the controllers' rate; 10: 100 Hz)",
    )
    train.add_argument(
        "--reward-type",
        choices=["funnel", "shaped"],
        default=None,
        help="the env's reward (default: env_kwargs of the hyperparameter file, else funnel)",
    )
    train.add_argument(
        "--charge-discount",
        type=_charge_discount,
        default=None,
        metavar="GAMMA",
        help="the env's terminal-charge discount per plant step in [0, 1], or 'agent': the agent's "
        "own gamma per plant step (default: env_kwargs of the hyperparameter file, else 1: every "
        "step left charged in full)",
    )
    train.add_argument("--residual", default=None, help="learn a residual over this controller")
    train.add_argument("--shield", type=float, default=None, metavar="XI", help="with --residual")
    train.add_argument(
        "--cost-penalty",
        action="store_true",
        help="subtract an adaptive multiple of info['cost'] from the reward (not constrained RL)",
    )
    train.add_argument(
        "--param-spread",
        type=float,
        default=0.0,
        help="train on true plants within ± this fraction of the nominal parameters (default: 0)",
    )
    train.add_argument(
        "--reference",
        default="paper",
        help=f"the training reference, one of {', '.join(REFERENCE_NAMES)} (default: paper)",
    )
    train.add_argument(
        "--eval-every",
        type=int,
        default=10_000,
        help="evaluate on the paper scenario every this many agent steps, into curve.csv (default: 10000)",
    )
    _add_run_options(train)
    train.set_defaults(run=_train)


def _add_run_options(train: Any) -> None:
    """``train``'s options of how a run is kept and where it runs: checkpoints, resume, seeds,
    backend."""
    train.add_argument(
        "--checkpoint-every",
        type=int,
        default=50_000,
        help="checkpoint every this many agent steps (0: only at the end and on Ctrl-C)",
    )
    train.add_argument(
        "--keep-checkpoints",
        type=int,
        default=2,
        help="keep the newest this many checkpoints (0: all; an off-policy one holds "
        "the replay buffer, ~200 MB at 300 k steps)",
    )
    train.add_argument(
        "--resume",
        action="store_true",
        help="continue this same run from its last checkpoint (this run killed before its first "
        "checkpoint starts again from step 0, as a plain rerun does; an error if the folder "
        "holds no checkpoint of it)",
    )
    train.add_argument("--overwrite", action="store_true", help="replace the run a folder holds")
    train.add_argument("--seeds", default=None, help="several seeds, e.g. 0-9: one folder each")
    train.add_argument(
        "--backend",
        choices=["serial", "processes", "joblib", "ray"],
        default="serial",
        help="with --seeds: run the seeds in parallel",
    )
    train.add_argument("--jobs", type=int, default=None, help="with --seeds: workers (default: one per CPU)")
    train.add_argument("--address", default=None, help="an existing Ray cluster")
    train.add_argument("--progress", action="store_true", help="SB3's progress bar")
