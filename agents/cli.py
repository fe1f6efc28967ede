"""``nsmooth``: the command line.

* ``nsmooth compare``: every controller ``controllers.available()`` lists (but
  :data:`agents.compare.EXCLUDED`) and the trained agents on both plants' paper scenarios, the
  plants in parallel processes → a table per plant on the terminal, and per plant
  ``results/compare/run-NNNN/<plant>/`` (``table.md``, ``table.csv``, ``metrics.json``,
  ``tracking.png``, ``torque.png``, ``headline.png``; ``results/compare/latest`` points at the
  last run) or ``--out DIR/<plant>/``; with ``--randomize SPREAD --episodes N`` a Monte-Carlo
  study batched through one vector env per policy (``montecarlo.png``).
* ``nsmooth evaluate POLICY --env ID``: one policy (a variant name, a saved controller ``.npz``
  or a trained agent's folder), the same metrics.
* ``nsmooth sweep``: a grid of scenarios (variant × spread × funnel width × reference × dt,
  ``--episodes`` each; ``--seeds`` is its deprecated name) on ``--backend serial | joblib |
  ray``, one tidy row per episode in ``OUT/sweep.csv`` (streamed; ``--resume``) and
  ``OUT/summary.png`` (:mod:`agents.sweep`).
* ``nsmooth benchmark``: every controller on every scenario of a suite
  (:mod:`nsmooth_envs.scenarios`: ``full`` or ``quick``) → ``results/benchmark/<plant>/``
  (``leaderboard.md``, ``.csv``, ``.json``, ``heatmap.png``; :mod:`agents.benchmark`); with
  ``--agents results/rl`` also one row per group of the RL recipe's finished runs
  (:mod:`agents.benchmark_agents`); ``--resume`` adds only the rows a leaderboard lacks.
* ``nsmooth train ALGO --env ID``: PPO, SAC or TD3 (stable-baselines3), TQC or CrossQ (sb3-contrib,
  100 Hz only); the ``rl`` extra; see
  :mod:`agents.train`; ``nsmooth compare --agents DIR`` adds every trained agent under ``DIR``.

Exit codes: 0 done; 1 ``evaluate``: a policy failed, ``sweep``: a task failed (its rows say
``task failed``; ``--resume`` reruns it); 2 bad usage, checked before any work (unknown variant or
env id: the message lists what exists; a bad number; an ``--out`` that is a file, unwritable,
being written by another run, or (compare) holding an earlier run without ``--overwrite``; an
unreachable Ray address).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import controllers
import nsmooth_envs
from nsmooth_envs.files import FolderBusyError, FolderLock, ensure_writable_dir

from .compare import (
    EXCLUDED,
    agent_folders,
    compare_plant,
    controller_factory,
    default_controllers,
    format_table,
)

COMPARE_ROOT = Path("results/compare")
"""Where ``nsmooth compare`` writes its numbered run folders unless ``--out`` says otherwise."""

__all__ = ["main", "build_parser", "HelpFormatter", "COMPARE_ROOT"]


def _env_ids(plant: str) -> list[str]:
    return [i for i, p in nsmooth_envs.ENV_IDS.items() if plant in ("all", p, i)]


def _policies(variants: str | None) -> dict[str, Any]:
    """The controllers' factories ``--variants`` names (default: :func:`default_controllers`;
    ``"none"``: no controller); KeyError for an unknown name, ValueError for a list that names
    none."""
    if variants is None:
        return {name: controller_factory(name) for name in default_controllers()}
    if variants.strip().lower() == "none":
        return {}
    names = _names(variants)
    if not names:
        raise ValueError(f"--variants {variants!r} names no variant")
    chosen = {}
    for name in names:
        if name not in controllers.available():
            raise KeyError(name)
        chosen[name] = controller_factory(name)
    return chosen


def _check_run_args(args: argparse.Namespace) -> str | None:
    """What is wrong with the options that compare and evaluate share (None: nothing)."""
    def finite(x: float | None) -> bool:
        return x is None or math.isfinite(x)

    if args.episodes < 1:
        return f"--episodes must be >= 1, got {args.episodes}"
    if not (finite(args.randomize) and 0 <= args.randomize < 1):
        return f"--randomize must be in [0, 1), got {args.randomize}"
    if args.seed < 0:
        return f"--seed must be >= 0 (a reset seed), got {args.seed}"
    for name in ("dt", "episode_seconds"):
        value = getattr(args, name)
        if value is not None and not (finite(value) and value > 0):
            return f"--{name.replace('_', '-')} must be a positive number of seconds, got {value}"
    if not (finite(args.transient) and args.transient >= 0):
        return f"--transient must be >= 0 s, got {args.transient}"
    return None


def _compare_out(args: argparse.Namespace, plants: list[str]) -> tuple[Path, FolderLock]:
    """The run's folder, checked writable and locked before any work: ``--out`` exactly (refused
    if it holds an earlier run's plant folders, unless ``--overwrite``), else a new numbered
    folder under :data:`COMPARE_ROOT`. OSError / FolderBusyError / FileExistsError otherwise."""
    if args.out is None:
        from .runs import new_run_dir

        run = new_run_dir(ensure_writable_dir(COMPARE_ROOT, what="the results folder"))
        return run, FolderLock(run).acquire()
    out = ensure_writable_dir(Path(args.out))
    lock = FolderLock(out).acquire()
    earlier = [out / p for p in plants if (out / p).exists()]
    if earlier and not args.overwrite:
        lock.release()
        raise FileExistsError(f"--out {out} holds an earlier run ({', '.join(str(p) for p in earlier)}): "
                              "--overwrite to replace it, or leave out --out for a new numbered folder "
                              f"under {COMPARE_ROOT}")
    return out, lock


def _compare(args: argparse.Namespace) -> int:
    problem, policies, agents = _check_run_args(args), {}, []
    try:
        policies = _policies(args.variants)
        agents = agent_folders(args.agents)
    except KeyError as exc:
        problem = f"unknown variant {exc}; available: {', '.join(controllers.available())}"
    except ValueError as exc:
        problem = str(exc)
    if problem is None and not policies and not agents:
        problem = "no controller (--variants none) and no agent (--agents): nothing to compare"
    if problem is None and args.jobs is not None and args.jobs < 1:
        problem = f"--jobs must be >= 1, got {args.jobs}"
    plants = [nsmooth_envs.ENV_IDS[i] for i in _env_ids(args.plant)]
    if problem is None:
        try:
            out_root, lock = _compare_out(args, plants)
        except (OSError, FolderBusyError) as exc:
            problem = str(exc)
    if problem is not None:
        print(f"nsmooth compare: {problem}", file=sys.stderr)
        return 2
    with lock:
        _compare_plants(args, list(policies), out_root)
    if args.out is None:
        from .runs import point_latest

        print(f"(results in {out_root}; {point_latest(COMPARE_ROOT, out_root)} points at it)")
    return 0


def _compare_plants(args: argparse.Namespace, names: list[str], out_root: Path) -> None:
    """Run the plants (in parallel processes: :func:`agents.runs.run_plants`), print each table."""
    from .runs import PlantJob, cpu_count, run_plants

    command = "nsmooth " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("nsmooth") else "nsmooth compare"
    scenario = ("paper scenario" if args.randomize == 0 else
                f"paper scenario, {args.episodes} plants with ±{100 * args.randomize:.0f} % parameters")
    options = {"episodes": args.episodes, "randomize": args.randomize, "seed": args.seed, "dt": args.dt,
               "transient": args.transient, "episode_seconds": args.episode_seconds}
    jobs = [PlantJob(env_id, tuple(names), args.agents, str(out_root / nsmooth_envs.ENV_IDS[env_id]), options,
                     {"scenario": scenario, "command": command}, figures=not args.no_figures)
            for env_id in _env_ids(args.plant)]
    workers = args.jobs if args.jobs is not None else min(len(jobs), cpu_count())
    start = time.perf_counter()
    for outcome in run_plants(jobs, workers):
        print(f"\n{outcome.env_id} — {scenario} ({outcome.seconds:.1f} s)")
        print(format_table(outcome.rows))
        print("wrote " + ", ".join(outcome.written))
    print(f"\n(seed {args.seed}, {time.perf_counter() - start:.1f} s in all)")


def _evaluate(args: argparse.Namespace) -> int:
    try:
        nsmooth_envs.plant_of(args.env)
    except ValueError as exc:
        print(f"nsmooth evaluate: {exc}", file=sys.stderr)
        return 2
    problem = _check_run_args(args)
    if problem is not None:
        print(f"nsmooth evaluate: {problem}", file=sys.stderr)
        return 2
    path = Path(args.policy)
    if path.is_dir() and ((path / "agent.json").exists() or (path / "config.json").exists()):
        from .trained import load_agent

        policies = {path.name: lambda env: load_agent(path, env)}
    elif path.suffix == ".npz" and path.exists():
        ctrl = controllers.load(path)

        def factory(env):
            plant = controllers.NominalPlant.from_env(env)
            saved = ctrl.plant
            if (plant.name, plant.dt, plant.obs_names) != (saved.name, saved.dt, saved.obs_names):
                raise ValueError(f"the saved controller was built for {ctrl.plant.name} at dt = "
                                 f"{ctrl.plant.dt} s, not {plant.name} at dt = {plant.dt} s")
            return ctrl

        policies = {path.stem: factory}
    else:
        try:
            policies = _policies(args.policy)
        except ValueError:
            print(f"nsmooth evaluate: the policy {args.policy!r} names no variant", file=sys.stderr)
            return 2
        except KeyError as exc:
            print(f"nsmooth evaluate: unknown policy {exc} (not a variant, not a saved .npz); "
                  f"available: {', '.join(controllers.available())}", file=sys.stderr)
            return 2
    rows, _ = compare_plant(args.env, policies, episodes=args.episodes, randomize=args.randomize,
                            seed=args.seed, dt=args.dt, transient=args.transient, record=False,
                            episode_seconds=args.episode_seconds)
    print(format_table(rows))
    return 1 if any(r["error"] for r in rows) else 0


def _floats(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"not a comma-separated list of numbers: {text!r}") from None


def _names(text: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in text.split(",") if v.strip())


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
    from nsmooth_envs.files import FolderBusyError

    from .compare import ProgressBar
    from .sweep import SweepSpec, failed_chunks, run_sweep, summary_figure

    episodes = _sweep_episodes(args)
    if episodes is None:
        return 2
    try:
        spec = SweepSpec(env_id=args.env, variants=_names(args.variants), spreads=_floats(args.spreads),
                         seeds=episodes, psi_ss_scales=_floats(args.psi_ss_scales),
                         references=_names(args.references), dts=_floats(args.dts),
                         episode_seconds=args.episode_seconds,
                         chunk_episodes=args.chunk_episodes)
        spec.validate()
    except ValueError as exc:
        print(f"nsmooth sweep: {exc}", file=sys.stderr)
        return 2
    bar = ProgressBar(len(spec.chunks()), f"sweep ({args.backend}) chunks")
    start = time.perf_counter()
    try:
        table = run_sweep(spec, args.out, backend=args.backend, jobs=args.jobs, address=args.address,
                          resume=args.resume, progress=lambda done, _total: bar.update(done))
    except (ValueError, OSError, FolderBusyError) as exc:  # OSError: ConnectionError, FileExistsError, ...
        bar.close()
        print(f"nsmooth sweep: {exc}", file=sys.stderr)
        return 2
    bar.close()
    figure = summary_figure(table, args.out)
    print(f"{spec.seeds * len(spec.scenarios())} episodes, {len(spec.chunks())} chunks, backend "
          f"{args.backend}: {time.perf_counter() - start:.1f} s -> {table}, {figure}")
    failed = failed_chunks(table)
    if failed:
        first = sorted(set(failed.values()))[:3]
        print(f"nsmooth sweep: {len(failed)} of {len(spec.chunks())} chunks failed (rows marked "
              f"'task failed'; --resume reruns them): {'; '.join(first)}", file=sys.stderr)
        return 1
    return 0


def _seed_list(text: str) -> list[int]:
    """``"0-9"`` or ``"0,3,5"`` → seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"bad --seeds {text!r}")
    return seeds


def _train_configs(args: argparse.Namespace) -> list[Any]:
    """One :class:`~agents.config.TrainConfig` per seed (``ValueError``: a bad option)."""
    from .config import TrainConfig

    seeds = _seed_list(args.seeds) if args.seeds else [args.seed]
    configs = []
    for seed in seeds:
        default = f"results/rl/{args.algo}-{args.env.split('-')[0]}-s{seed}"
        out = default if not args.out else (args.out if len(seeds) == 1 else f"{args.out}/s{seed}")
        configs.append(TrainConfig(algo=args.algo, env_id=args.env, timesteps=args.timesteps, seed=seed,
                                   out=out, action_repeat=args.action_repeat, residual=args.residual,
                                   shield_xi=args.shield, cost_penalty=args.cost_penalty,
                                   reward_type=args.reward_type,
                                   param_spread=args.param_spread, reference=args.reference,
                                   eval_every=args.eval_every, checkpoint_every=args.checkpoint_every,
                                   keep_checkpoints=args.keep_checkpoints, progress_bar=args.progress))
    return configs


def _summary_lines(summaries: list[dict[str, Any]]) -> list[str]:
    lines = ["| seed | folder | violation fraction | after 2 s | RMS e after 2 s (rad) | train s |",
             "|---|---|---|---|---|---|"]
    for s in sorted(summaries, key=lambda s: s["config"]["seed"]):
        f = s["final"]
        lines.append(f"| {s['config']['seed']} | {s['config']['out']} | {f['violation_fraction']:.3f} | "
                     f"{f['violation_fraction_ss']:.3f} | {f['rms_e_ss_1']:.4g} {f['rms_e_ss_2']:.4g} | "
                     f"{s['train_seconds']:.0f} |")
    return lines


def _train(args: argparse.Namespace) -> int:
    """``nsmooth train``: every folder is checked before any run starts (never overwritten
    silently; ``--resume`` only continues the same run's checkpoint)."""
    from nsmooth_envs.files import atomic_write_text

    from .train import check_out, latest_checkpoint, train, train_run

    root = Path(args.out or f"results/rl/{args.algo}-{args.env.split('-')[0]}-seeds")
    try:
        configs = _train_configs(args)
        for config in configs:
            check_out(config, resume=args.resume, overwrite=args.overwrite)
        if len(configs) > 1 and (root / "summary.md").exists() and not (args.overwrite or args.resume):
            raise FileExistsError(f"{root / 'summary.md'} exists: --overwrite or --resume, or another --out")
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"nsmooth train: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    try:
        if len(configs) == 1:
            train(configs[0], resume=args.resume, overwrite=args.overwrite)
            summaries = [json.loads((Path(configs[0].out) / "agent.json").read_text())]
        else:
            import functools

            from .sweep import map_backend

            run = functools.partial(train_run, resume=args.resume, overwrite=args.overwrite)
            summaries = list(map_backend(run, configs, args.backend, args.jobs, args.address))
    except FolderBusyError as exc:
        print(f"nsmooth train: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        saved = [str(c) for c in (latest_checkpoint(cf.out) for cf in configs) if c is not None]
        print(f"nsmooth train: interrupted; checkpoints: {', '.join(saved) or 'none'} "
              "(--resume continues)", file=sys.stderr)
        return 130
    seconds = time.perf_counter() - start
    lines = _summary_lines(summaries)
    if len(configs) > 1:
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_text(root / "summary.md", "\n".join(lines) + "\n")
    how = args.backend if len(configs) > 1 else "serial"
    print(f"trained {args.algo} on {args.env}, {len(configs)} run(s) of {configs[0].timesteps} steps in "
          f"{seconds:.0f} s ({how})")
    print("\n".join(lines))
    return 0


def _benchmark_plan(args: argparse.Namespace) -> tuple[dict[str, list[Any]], list[str], dict[str, Any]]:
    """The scenarios per plant, the contenders the options name (``--contenders none``: none)
    and the agent groups per plant (``--agents``), every scenario checked on its plant
    (``ValueError`` with a clear message otherwise)."""
    from nsmooth_envs.scenarios import get_suite

    from .benchmark import contender_names, select_scenarios

    suite = get_suite(args.suite)
    plants = list(nsmooth_envs.ENV_IDS.values()) if args.plant == "all" else [args.plant]
    if args.plant != "all" and args.plant not in nsmooth_envs.ENV_IDS.values():
        raise ValueError(f"unknown --plant {args.plant!r}; available: all, "
                         f"{', '.join(nsmooth_envs.ENV_IDS.values())}")
    if args.contenders is not None and args.contenders.strip().lower() == "none":
        contenders = []
    else:
        contenders = contender_names(None if args.contenders is None else _names(args.contenders))
    names = None if args.scenarios is None else list(_names(args.scenarios))
    plan = {plant: select_scenarios(suite, plant, names) for plant in plants}
    if names is not None:
        unused = [n for n in names if not any(s.name == n for chosen in plan.values() for s in chosen)]
        if unused:
            raise ValueError(f"scenario(s) {', '.join(unused)} apply to none of {', '.join(plants)}")
    for plant, scenarios in plan.items():
        for scenario in scenarios:
            scenario.check(plant)
    plan = {p: s for p, s in plan.items() if s}
    return plan, contenders, _benchmark_agents(args, plan, contenders)


def _benchmark_agents(args: argparse.Namespace, plan: dict[str, list[Any]],
                      contenders: Sequence[str]) -> dict[str, Any]:
    """``--agents``: the agent groups per plant (:func:`agents.benchmark_agents.find_agent_groups`),
    the scenarios checked held out; ``ValueError`` for a missing folder, a missing rl extra, or
    nothing to run at all."""
    import importlib.util

    from .benchmark_agents import check_held_out, find_agent_groups

    found: dict[str, Any] = {}
    if args.agents is not None:
        if importlib.util.find_spec("stable_baselines3") is None:
            raise ValueError("--agents: trained agents need the rl extra (pip install -e '.[rl]')")
        for plant, scenarios in plan.items():
            found[plant] = find_agent_groups(args.agents, plant)
            if found[plant].groups:
                check_held_out(scenarios)
    if not contenders and not any(f.groups for f in found.values()):
        raise ValueError("--contenders none and no trained agent to run (--agents DIR: the RL recipe's "
                         "output, e.g. results/rl): nothing to do")
    return found


def _benchmark(args: argparse.Namespace) -> int:
    """``nsmooth benchmark``: every option and every output folder (writable, not being written)
    is checked before any work."""
    from .report import read_leaderboard

    locks: dict[str, FolderLock] = {}
    try:
        if args.jobs is not None and args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        plan, contenders, found = _benchmark_plan(args)
        if not contenders:  # only agents: a plant with none keeps its leaderboard as it is
            for plant in [p for p in plan if not (found.get(p) is not None and found[p].groups)]:
                print(f"nsmooth benchmark: {plant}: no contender and no agent group; its leaderboard "
                      "is left as it is", file=sys.stderr)
                del plan[plant]
        for plant, scenarios in plan.items():
            locks[plant] = FolderLock(ensure_writable_dir(Path(args.out) / plant)).acquire()
            if args.resume:  # a leaderboard of other scenarios: refused before any work
                read_leaderboard(Path(args.out) / plant, plant, scenarios, args.suite)
    except (ValueError, OSError, FolderBusyError) as exc:
        for lock in locks.values():
            lock.release()
        print(f"nsmooth benchmark: {exc}", file=sys.stderr)
        return 2
    command = f"nsmooth benchmark --suite {args.suite} --plant {args.plant}" + "".join(
        f" --{k} {v}" for k, v in (("contenders", args.contenders), ("scenarios", args.scenarios),
                                   ("agents", args.agents), ("out", args.out)) if v is not None) + (
        " --resume" if args.resume else "")
    from .runs import cpu_count

    jobs = args.jobs if args.jobs is not None else min(len(plan), cpu_count())
    start = time.perf_counter()
    work = [(plant, Path(args.out) / plant, scenarios, contenders, args.suite, command, found.get(plant),
             args.resume, str(args.agents)) for plant, scenarios in plan.items()]
    try:
        if jobs <= 1 or len(work) < 2:
            for item in work:
                _benchmark_one(*item, lock=locks[item[0]])
        else:  # the other plants in spawned processes (fork is unsafe once numba's threads ran);
            # this process holds every folder's lock, so a worker runs its plant with none of its own
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=min(jobs, len(work)) - 1, mp_context=context) as pool:
                held = contextlib.nullcontext()
                later = [pool.submit(_benchmark_one, *item, lock=held) for item in work[1:]]
                _benchmark_one(*work[0], lock=locks[work[0][0]])
                for future in later:
                    future.result()
    finally:
        for lock in locks.values():
            lock.release()
    print(f"nsmooth benchmark --suite {args.suite}: {time.perf_counter() - start:.1f} s in all")
    return 0


def _benchmark_one(plant: str, out: Path, scenarios: Sequence[Any], contenders: Sequence[str], suite: str,
                   command: str, agents: Any, resume: bool, agents_dir: str, *, lock: Any) -> None:
    """One plant of ``nsmooth benchmark`` (here, or in a worker process: ``lock`` is then a no-op,
    the parent holding the folder's lock)."""
    from .report import benchmark_plant

    print(f"{plant}: {len(scenarios)} scenarios × {len(contenders)} contenders "
          f"({', '.join(contenders) or 'none'})", flush=True)
    if agents is not None:
        print(f"{plant}: {len(agents.groups)} RL agent group(s) under {agents_dir} "
              f"({', '.join(g.label for g in agents.groups) or 'none'}); "
              f"{len(agents.skipped)} unfinished run(s) skipped", flush=True)
        for s in agents.skipped:
            print(f"  skipped {s['group']} s{s['seed']}: {s['why']}", flush=True)
    result, written = benchmark_plant(plant, out, scenarios, contenders, suite=suite, command=command,
                                      lock=lock, progress=lambda line: print(line, flush=True),
                                      agents=agents, resume=resume)
    print(f"{plant}: {result.wall_s:.1f} s; wrote {', '.join(str(p) for p in written)}", flush=True)


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in its help: ``(default: VALUE)``, ``(default: off)`` for a flag,
    or the help's own words where it says "default" (a default of None would read "None")."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if "default" in (action.help or "") or action.default is argparse.SUPPRESS:
            return action.help
        if action.default is False:
            return f"{action.help} (default: off)"
        return super()._get_help_string(action)


def _add_benchmark_parser(sub: Any) -> None:
    """The ``nsmooth benchmark`` options."""
    bench = sub.add_parser("benchmark", help="every controller on every scenario of a suite: leaderboards",
                           description="Every controller on every scenario of a suite, each scenario's "
                                       "episodes batched: a leaderboard and heatmap per plant.",
                           formatter_class=HelpFormatter)
    bench.add_argument("--suite", default="full",
                       help="scenario suite, full or quick (nsmooth_envs/scenarios.py)")
    bench.add_argument("--plant", default="all", help="pendulum, scorbot or all")
    bench.add_argument("--contenders", default=None,
                       help="comma-separated controllers, or none (default: every name "
                            f"controllers.available() lists: {', '.join(controllers.available())})")
    bench.add_argument("--scenarios", default=None,
                       help="comma-separated subset of the suite's scenarios (default: all of them)")
    bench.add_argument("--out", default="results/benchmark",
                       help="output folder: each plant's leaderboard goes to OUT/<plant>/, replacing an "
                            "earlier one (unless --resume); one run at a time per folder")
    bench.add_argument("--agents", default=None, metavar="DIR",
                       help="also the trained RL agents of the RL recipe's output DIR (DIR/<plant>/<group>/"
                            "s<seed>/, e.g. results/rl): one row per group, labelled GROUP (RL, n seeds), "
                            "the episodes of every finished seed pooled; unfinished runs are skipped and "
                            "listed; needs the rl extra (default: no agents)")
    bench.add_argument("--resume", action="store_true",
                       help="add to the leaderboard in OUT/<plant>/ (same suite and scenarios) instead of "
                            "replacing it: run only the contenders it lacks and the agent groups whose row "
                            "it lacks or whose trained files changed (e.g. the agents' rows apart: "
                            "--contenders none --agents results/rl --resume); the files are rewritten after "
                            "each group, so an interrupted run resumes where it stopped")
    bench.add_argument("--jobs", type=int, default=None,
                       help="processes, one plant each (default: one per plant, at most one per CPU)")


def _add_train_parser(sub: Any) -> None:
    """The ``nsmooth train`` options."""
    from agents.config import ALGOS

    train = sub.add_parser("train", help=f"train an RL baseline ({', '.join(ALGOS)})")
    train.add_argument("algo", help=f"{', '.join(ALGOS)} (TQC and CrossQ: --action-repeat 10)")
    train.add_argument("--env", required=True, help=f"one of {', '.join(nsmooth_envs.ENV_IDS)}")
    train.add_argument("--timesteps", type=int, default=None,
                       help="agent steps (default: n_timesteps of agents/hyperparams/ALGO.yml)")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", default=None, help="output folder (default results/rl/ALGO-ENV-sSEED)")
    train.add_argument("--action-repeat", type=int, default=1,
                       help="plant steps per agent step (1: 1 kHz, the controllers' rate; 10: 100 Hz)")
    train.add_argument("--reward-type", choices=["funnel", "shaped"], default=None,
                       help="the env's reward (default: env_kwargs of the hyperparameter file, else funnel)")
    train.add_argument("--residual", default=None, help="learn a residual over this controller")
    train.add_argument("--shield", type=float, default=None, metavar="XI", help="with --residual")
    train.add_argument("--cost-penalty", action="store_true",
                       help="subtract an adaptive multiple of info['cost'] from the reward "
                            "(not constrained RL)")
    train.add_argument("--param-spread", type=float, default=0.0)
    train.add_argument("--reference", default="paper")
    train.add_argument("--eval-every", type=int, default=10_000)
    train.add_argument("--checkpoint-every", type=int, default=50_000,
                       help="checkpoint every this many agent steps (0: only at the end and on Ctrl-C)")
    train.add_argument("--keep-checkpoints", type=int, default=2,
                       help="keep the newest this many checkpoints (0: all; an off-policy one holds "
                            "the replay buffer, ~200 MB at 300 k steps)")
    train.add_argument("--resume", action="store_true",
                       help="continue this same run from its last checkpoint (an error if there is none)")
    train.add_argument("--overwrite", action="store_true", help="replace the run a folder holds")
    train.add_argument("--seeds", default=None, help="several seeds, e.g. 0-9: one folder each")
    train.add_argument("--backend", choices=["serial", "joblib", "ray"], default="serial",
                       help="with --seeds: run the seeds in parallel")
    train.add_argument("--jobs", type=int, default=None)
    train.add_argument("--address", default=None, help="an existing Ray cluster")
    train.add_argument("--progress", action="store_true", help="SB3's progress bar")



def _common(p: argparse.ArgumentParser) -> None:
    """The options that compare and evaluate share."""
    p.add_argument("--episodes", type=int, default=1, help="episodes per policy, batched in one vector env")
    p.add_argument("--randomize", type=float, default=0.0, metavar="SPREAD",
                   help="plant parameter spread of each episode, e.g. 0.2 for ±20%%")
    p.add_argument("--seed", type=int, default=0,
                   help="reset seed of the first episode (episode k: SEED + k)")
    p.add_argument("--dt", type=float, default=None, help="control period, s (default: the env's, 1 ms)")
    p.add_argument("--transient", type=float, default=2.0, help="the steady state starts after this, s")
    p.add_argument("--episode-seconds", type=float, default=None,
                   help="episode length, s (default: the env's, 10 s)")


def _add_compare_parser(sub: Any) -> None:
    """The ``nsmooth compare`` options."""
    compare = sub.add_parser("compare", help="all policies on the paper scenarios: tables, figures",
                             description="Every controller (and the trained agents) on each plant's paper "
                                         "scenario: a table, metrics and figures per plant.",
                             formatter_class=HelpFormatter)
    compare.add_argument("--plant", default="all", help="all, pendulum, scorbot (or an env id)")
    excluded = "; ".join(f"{name}: {why}" for name, why in EXCLUDED.items())
    compare.add_argument("--variants", default=None, metavar="NAMES",
                         help="the controllers' rows only: comma-separated names of controllers.available() "
                              f"({', '.join(controllers.available())}), or none "
                              f"(default: all but {excluded})")
    compare.add_argument("--agents", default=None, metavar="DIRS",
                         help="the trained agents' rows only: comma-separated folders, each an agent's (its "
                              "agent.json) or one holding agents below it, or none (default: every agent "
                              "shipped in the package, agents/shipped/; needs the rl extra)")
    compare.add_argument("--out", default=None, metavar="DIR",
                         help="write exactly into DIR/<plant>/ (refused if it holds an earlier run, unless "
                              f"--overwrite) (default: a new numbered folder {COMPARE_ROOT}/run-NNNN, with "
                              f"{COMPARE_ROOT}/latest pointing at the last finished one)")
    compare.add_argument("--overwrite", action="store_true",
                         help="write into an --out that holds an earlier run, removing the files of that run "
                              "that this one does not write (e.g. stale figures)")
    compare.add_argument("--no-figures", action="store_true",
                         help="write the tables and metrics only (default: also the figures)")
    compare.add_argument("--jobs", type=int, default=None,
                         help="processes, one plant each (default: one per plant, at most one per CPU)")
    _common(compare)


def _add_run_commands(sub: Any) -> None:
    """The compare, evaluate and sweep sub-commands and their options."""
    _add_compare_parser(sub)
    evaluate = sub.add_parser("evaluate", help="one policy, the same metrics",
                              description="One policy on one env: the compare table's metrics.",
                              formatter_class=HelpFormatter)
    evaluate.add_argument("policy",
                          help="a controller name, a saved controller .npz or a trained agent's folder")
    evaluate.add_argument("--env", required=True, help=f"one of {', '.join(nsmooth_envs.ENV_IDS)} (required)")
    _common(evaluate)
    sweep = sub.add_parser("sweep", help="a grid of scenarios, batched, on serial/joblib/ray",
                           description="A grid of scenarios (variant x spread x funnel width x reference "
                                       "x dt), one row per episode in OUT/sweep.csv, and OUT/summary.png.",
                           formatter_class=HelpFormatter)
    sweep.add_argument("--env", default="BLFPendulum-v0", help=f"one of {', '.join(nsmooth_envs.ENV_IDS)}")
    sweep.add_argument("--variants", default="BLF-CESN-WO", metavar="NAMES",
                       help="comma-separated controllers of controllers.available()")
    sweep.add_argument("--spreads", default="0", help="comma-separated plant parameter spreads")
    sweep.add_argument("--episodes", type=int, default=None,
                       help="episodes per scenario, seeds 0..N-1 (default: 10)")
    sweep.add_argument("--seeds", type=int, default=None, dest="seeds_deprecated", metavar="N",
                       help="deprecated: the old name of --episodes (an episode count, not a seed list as "
                            "train --seeds is); warns")
    sweep.add_argument("--psi-ss-scales", default="1",
                       help="comma-separated scales of the funnel's steady width")
    sweep.add_argument("--references", default="paper", help="comma-separated references (paper, multisine, "
                                                             "smooth_random)")
    sweep.add_argument("--dts", default="0", help="comma-separated control periods, s (0: the env's)")
    sweep.add_argument("--episode-seconds", type=float, default=10.0, help="episode length, s")
    sweep.add_argument("--chunk-episodes", type=int, default=50, help="episodes per task")
    sweep.add_argument("--backend", choices=["serial", "joblib", "ray"], default="serial",
                       help="where the tasks run")
    sweep.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per CPU)")
    sweep.add_argument("--address", default=None,
                       help="an existing Ray cluster, host:port (must answer in 5 s; default: a local one); "
                            "nodes without this version of the project get it shipped")
    sweep.add_argument("--out", default="sweeps/sweep", help="output folder; one run at a time per folder")
    sweep.add_argument("--resume", action="store_true",
                       help="keep the complete chunks of OUT/sweep.csv; rerun the missing, partial and "
                            "failed ones")


def build_parser() -> argparse.ArgumentParser:
    """The ``nsmooth`` parser and its sub-commands' parsers (``parser.subcommands[name]``)."""
    parser = argparse.ArgumentParser(prog="nsmooth", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"nsmooth {nsmooth_envs.__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run_commands(sub)
    _add_benchmark_parser(sub)
    _add_train_parser(sub)
    parser.subcommands = dict(sub.choices)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``nsmooth`` with ``argv`` (default: the process's arguments); return the exit code."""
    args = build_parser().parse_args(argv)
    if args.command == "train":
        return _train(args)
    if args.command == "sweep":
        return _sweep(args)
    if args.command == "benchmark":
        return _benchmark(args)
    if args.command == "compare":
        if not _env_ids(args.plant):
            print(f"nsmooth compare: unknown plant {args.plant!r}; available: all, "
                  f"{', '.join(nsmooth_envs.ENV_IDS.values())}, {', '.join(nsmooth_envs.ENV_IDS)}",
                  file=sys.stderr)
            return 2
        return _compare(args)
    return _evaluate(args)


if __name__ == "__main__":
    sys.exit(main())
