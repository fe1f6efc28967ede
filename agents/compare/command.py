"""``nsmooth compare`` and ``nsmooth evaluate``: their options, checked before any work, and
the run."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

import nsmooth_envs
from nsmooth import controllers
from nsmooth.agents.common.backends import BACKENDS, Backend, backend_for, check_ray_address
from nsmooth.agents.common.contenders import EXCLUDED, controller_factory, default_controllers
from nsmooth.agents.common.options import MAX_BATCH, HelpFormatter, check_path, env_ids, name_list
from nsmooth.agents.compare.agent_folders import agent_env_id, agent_folders, rl_missing_note
from nsmooth.agents.compare.run import compare_plant, env_kwargs, format_table
from nsmooth_envs.checks import DT_RANGE, MAX_EPISODE_SECONDS
from nsmooth_envs.files import FolderBusyError, FolderLock, ensure_writable_dir

COMPARE_ROOT = Path("results/compare")
"""Where ``nsmooth compare`` writes its numbered run folders unless ``--out`` says otherwise."""


def _policies(variants: str | None) -> dict[str, Any]:
    """The controllers' factories ``--variants`` names (default: :func:`default_controllers`;
    ``"none"``: no controller); KeyError for an unknown name, ValueError for a list that names
    none."""
    if variants is None:
        return {name: controller_factory(name) for name in default_controllers()}
    if variants.strip().lower() == "none":
        return {}
    names = name_list(variants)
    if not names:
        raise ValueError(f"--variants {variants!r} names no variant")
    chosen = {}
    for name in names:
        if name not in controllers.available():
            raise KeyError(name)
        chosen[name] = controller_factory(name)
    return chosen


def _check_run_args(args: argparse.Namespace, env_ids: Sequence[str]) -> str | None:
    """What is wrong with the options that compare and evaluate share (None: nothing), the env
    kwargs they give checked by each plant's env (``env_ids``), as the run would build it."""

    def finite(x: float | None) -> bool:
        return x is None or math.isfinite(x)

    if args.episodes < 1:
        return f"--episodes must be >= 1, got {args.episodes}"
    if args.episodes > MAX_BATCH:
        return f"--episodes must be at most {MAX_BATCH} (batched in one vector env), got {args.episodes}"
    if not (finite(args.randomize) and 0 <= args.randomize < 1):
        return f"--randomize must be in [0, 1), got {args.randomize}"
    if args.seed < 0:
        return f"--seed must be >= 0 (a reset seed), got {args.seed}"
    for name, high in (("dt", DT_RANGE[1]), ("episode_seconds", MAX_EPISODE_SECONDS)):
        value, option = getattr(args, name), "--" + name.replace("_", "-")
        if value is not None and not (finite(value) and value > 0):
            return f"{option} must be a positive number of seconds, got {value}"
        if value is not None and value > high:
            return f"{option} must be at most {high:g} s, got {value}"
    if not (finite(args.transient) and args.transient >= 0):
        return f"--transient must be >= 0 s, got {args.transient}"
    kwargs = env_kwargs(args.randomize, args.dt, args.episode_seconds)
    for env_id in env_ids:
        try:
            gym.make(env_id, **kwargs).close()
        except (TypeError, ValueError) as exc:
            return f"{env_id} refuses these options: {exc}"
    return None


def _compare_out(args: argparse.Namespace, plants: list[str]) -> tuple[Path, FolderLock]:
    """The run's folder, checked writable and locked before any work: ``--out`` exactly (refused
    if it holds an earlier run's plant folders, unless ``--overwrite``), else a new numbered
    folder under :data:`COMPARE_ROOT`. OSError / FolderBusyError / FileExistsError otherwise
    (ValueError: an empty ``--out``), and then nothing has been made."""
    if args.out is None:
        from nsmooth.agents.common.output import new_run_dir

        run = new_run_dir(ensure_writable_dir(COMPARE_ROOT, what="the results folder"))
        return run, FolderLock(run).acquire()
    empty = check_path(args.out)
    if empty is not None:
        raise ValueError(empty)
    out = Path(args.out)

    def refuse_an_earlier_run() -> None:
        earlier = [out / p for p in plants if (out / p).exists()]
        if earlier and not args.overwrite:
            raise FileExistsError(
                f"--out {out} holds an earlier run ({', '.join(str(p) for p in earlier)}): "
                "--overwrite to replace it, or leave out --out for a new numbered folder "
                f"under {COMPARE_ROOT}"
            )

    refuse_an_earlier_run()  # before the folder or its lock file is made
    lock = FolderLock(ensure_writable_dir(out)).acquire()
    try:
        refuse_an_earlier_run()  # again, held: a run that finished meanwhile
    except FileExistsError:
        lock.release()
        raise
    return out, lock


def _compare(args: argparse.Namespace) -> int:
    if not env_ids(args.plant):
        print(
            f"nsmooth compare: unknown plant {args.plant!r}; available: all, "
            f"{', '.join(nsmooth_envs.ENV_IDS.values())}, {', '.join(nsmooth_envs.ENV_IDS)}",
            file=sys.stderr,
        )
        return 2
    problem, policies, agents = _check_run_args(args, env_ids(args.plant)), {}, []
    try:
        policies = _policies(args.variants)
        agents = agent_folders(args.agents)
    except KeyError as exc:
        problem = f"unknown variant {exc}; available: {', '.join(controllers.available())}"
    except ValueError as exc:
        problem = str(exc)
    if problem is None and not policies and not agents:
        problem = "no controller (--variants none) and no agent (--agents): nothing to compare"
    trained_on = [(folder, agent_env_id(folder / "agent.json")) for folder, _ in agents]
    unknown = [
        f"{folder} ({env})"
        for folder, env in trained_on
        if env is not None and env not in nsmooth_envs.ENV_IDS
    ]
    if problem is None and unknown:
        problem = (
            f"agent(s) trained on an env this package does not register: {', '.join(unknown)}; "
            f"available: {', '.join(nsmooth_envs.ENV_IDS)}"
        )
    plants = [nsmooth_envs.ENV_IDS[i] for i in env_ids(args.plant)]
    connected = contextlib.ExitStack()
    if problem is None:
        try:
            backend = backend_for(args.backend, args.jobs, args.address, len(plants))
            if backend.address:  # a Ray address that does not answer: refused before a folder is made
                check_ray_address(backend.address, backend.connect_timeout)
            connected.enter_context(backend)  # a cluster whose nodes cannot run the project: refused
            out_root, lock = _compare_out(args, plants)
        except (ValueError, OSError, FolderBusyError) as exc:  # OSError: also ConnectionError
            connected.close()
            problem = str(exc)
    if problem is not None:
        print(f"nsmooth compare: {problem}", file=sys.stderr)
        return 2
    note = rl_missing_note(args.agents, agents)
    if note:  # once here, not in each plant's process
        print(note, file=sys.stderr)
    with connected, lock:
        failed_agents = _compare_plants(args, list(policies), out_root, backend)
    if args.out is None:
        from nsmooth.agents.common.output import point_latest

        print(f"(results in {out_root}; {point_latest(COMPARE_ROOT, out_root)} points at it)")
    if failed_agents:
        print(f"nsmooth compare: every agent row failed ({'; '.join(failed_agents[:3])})", file=sys.stderr)
        return 1
    return 0


def _compare_plants(
    args: argparse.Namespace, names: list[str], out_root: Path, backend: Backend
) -> list[str]:
    """Run the plants on ``backend`` (:func:`nsmooth.agents.compare.jobs.run_plants`), print each
    table; the agents' errors if there were agent rows and every one of them failed (else ``[]``)."""
    from nsmooth.agents.compare.jobs import PlantJob, run_plants

    command = "nsmooth " + " ".join(sys.argv[1:]) if sys.argv[0].endswith("nsmooth") else "nsmooth compare"
    scenario = (
        "paper scenario"
        if args.randomize == 0
        else f"paper scenario, {args.episodes} plants with ±{100 * args.randomize:.0f} % parameters"
    )
    options = {
        "episodes": args.episodes,
        "randomize": args.randomize,
        "seed": args.seed,
        "dt": args.dt,
        "transient": args.transient,
        "episode_seconds": args.episode_seconds,
    }
    jobs = [
        PlantJob(
            env_id,
            tuple(names),
            args.agents,
            str(out_root / nsmooth_envs.ENV_IDS[env_id]),
            options,
            {"scenario": scenario, "command": command},
            figures=not args.no_figures,
        )
        for env_id in env_ids(args.plant)
    ]
    start = time.perf_counter()
    agent_rows = []
    for outcome in run_plants(jobs, backend):
        print(f"\n{outcome.env_id} — {scenario} ({outcome.seconds:.1f} s)")
        print(format_table(outcome.rows))
        print("wrote " + ", ".join(outcome.written))
        agent_rows += [r for r in outcome.rows if r["policy"] not in names]
    print(f"\n(seed {args.seed}, {time.perf_counter() - start:.1f} s in all)")
    if agent_rows and all(r["error"] for r in agent_rows):
        return [f"{r['policy']}: {r['error']}" for r in agent_rows]
    return []


def _saved_controller(path: Path, args: argparse.Namespace) -> dict[str, Any] | str:
    """``evaluate``'s policy from a saved controller ``.npz``, checked against the env the options
    give (the plant and the control period it was built for); what is wrong otherwise."""
    try:
        ctrl = controllers.load(path)
    except (OSError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as exc:
        return f"cannot load the saved controller {path}: {type(exc).__name__}: {exc}"
    env = gym.make(args.env, **env_kwargs(args.randomize, args.dt, args.episode_seconds))
    plant, saved = controllers.NominalPlant.from_env(env), ctrl.plant
    env.close()
    if (plant.name, plant.dt, plant.obs_names) != (saved.name, saved.dt, saved.obs_names):
        return (
            f"the saved controller {path} was built for {saved.name} at dt = {saved.dt} s, not "
            f"{plant.name} at dt = {plant.dt} s (--env, --dt)"
        )
    return {path.stem: lambda env: ctrl}


def _evaluate_policies(args: argparse.Namespace) -> dict[str, Any] | str:
    """``evaluate``'s policy (a trained agent's folder, a saved controller or a variant name) as
    ``{name: factory}``; what is wrong with it otherwise."""
    path = Path(args.policy)
    try:
        agent = path.is_dir() and ((path / "agent.json").exists() or (path / "config.json").exists())
        saved = path.suffix == ".npz" and path.exists()
    except OSError as exc:  # a name too long
        return f"the policy {args.policy[:80]!r}: {exc.strerror or exc}"
    if agent:
        from nsmooth.agents.rl.trained import load_agent

        return {path.name: lambda env: load_agent(path, env)}
    if saved:
        return _saved_controller(path, args)
    try:
        policies = _policies(args.policy)
    except ValueError:
        return f"the policy {args.policy!r} names no variant"
    except KeyError as exc:
        return (
            f"unknown policy {exc} (not a variant, not a saved .npz); "
            f"available: {', '.join(controllers.available())}"
        )
    if not policies:
        return f"the policy {args.policy!r} names no variant"
    return policies


def _evaluate(args: argparse.Namespace) -> int:
    try:
        nsmooth_envs.plant_of(args.env)
    except ValueError as exc:
        print(f"nsmooth evaluate: {exc}", file=sys.stderr)
        return 2
    problem = _check_run_args(args, [args.env])
    if problem is not None:
        print(f"nsmooth evaluate: {problem}", file=sys.stderr)
        return 2
    policies = _evaluate_policies(args)
    if isinstance(policies, str):
        print(f"nsmooth evaluate: {policies}", file=sys.stderr)
        return 2
    rows, _ = compare_plant(
        args.env,
        policies,
        episodes=args.episodes,
        randomize=args.randomize,
        seed=args.seed,
        dt=args.dt,
        transient=args.transient,
        record=False,
        episode_seconds=args.episode_seconds,
    )
    print(format_table(rows))
    return 1 if any(r["error"] for r in rows) else 0


def _common(p: argparse.ArgumentParser) -> None:
    """The options that compare and evaluate share."""
    p.add_argument("--episodes", type=int, default=1, help="episodes per policy, batched in one vector env")
    p.add_argument(
        "--randomize",
        type=float,
        default=0.0,
        metavar="SPREAD",
        help="plant parameter spread of each episode, e.g. 0.2 for ±20%%",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="reset seed of the first episode (episode k: SEED + k)"
    )
    p.add_argument("--dt", type=float, default=None, help="control period, s (default: the env's, 1 ms)")
    p.add_argument("--transient", type=float, default=2.0, help="the steady state starts after this, s")
    p.add_argument(
        "--episode-seconds", type=float, default=None, help="episode length, s (default: the env's, 10 s)"
    )


def _add_compare_parser(sub: Any) -> None:
    """The ``nsmooth compare`` options."""
    compare = sub.add_parser(
        "compare",
        help="all policies on the paper scenarios: tables, figures",
        description="Every controller (and the trained agents) on each plant's paper "
        "scenario: a table, metrics and figures per plant.",
        formatter_class=HelpFormatter,
    )
    compare.add_argument("--plant", default="all", help="all, pendulum, scorbot (or an env id)")
    excluded = "; ".join(f"{name}: {why}" for name, why in EXCLUDED.items())
    compare.add_argument(
        "--variants",
        default=None,
        metavar="NAMES",
        help="the controllers' rows only: comma-separated names of controllers.available() "
        f"({', '.join(controllers.available())}), or none "
        f"(default: all but {', '.join(EXCLUDED)}; {excluded})",
    )
    compare.add_argument(
        "--agents",
        default=None,
        metavar="DIRS",
        help="the trained agents' rows only: comma-separated folders, each an agent's (its "
        "agent.json) or one holding agents below it, or none (default: every agent "
        "shipped in the package, agents/rl/shipped/; needs the rl extra)",
    )
    compare.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="write exactly into DIR/<plant>/ (refused if it holds an earlier run, unless "
        f"--overwrite) (default: a new numbered folder {COMPARE_ROOT}/run-NNNN, with "
        f"{COMPARE_ROOT}/latest pointing at the last finished one)",
    )
    compare.add_argument(
        "--overwrite",
        action="store_true",
        help="write into an --out that holds an earlier run, removing the files of that run "
        "that this one does not write (e.g. stale figures)",
    )
    compare.add_argument(
        "--no-figures",
        action="store_true",
        help="write the tables and metrics only (default: also the figures)",
    )
    compare.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None,
        help="where the plants run, one task each: this process (serial), spawned processes "
        "(processes), joblib's processes (joblib) or Ray (ray) (default: processes for more "
        "than one plant and CPU, else serial); the tables are the same on every backend",
    )
    compare.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="workers, one plant each (default: one per plant, at most one per CPU)",
    )
    compare.add_argument(
        "--address",
        default=None,
        help="with --backend ray: an existing Ray cluster, host:port (must answer in 5 s; "
        "default: a local one); its nodes write OUT/<plant>/ on their own file system, "
        "so OUT must be shared by them",
    )
    _common(compare)
    compare.set_defaults(run=_compare)


def add_parsers(sub: Any) -> None:
    """The ``compare`` and ``evaluate`` sub-commands, their options and what runs them."""
    _add_compare_parser(sub)
    evaluate = sub.add_parser(
        "evaluate",
        help="one policy, the same metrics",
        description="One policy on one env: the compare table's metrics.",
        formatter_class=HelpFormatter,
    )
    evaluate.add_argument(
        "policy", help="a controller name, a saved controller .npz or a trained agent's folder"
    )
    evaluate.add_argument("--env", required=True, help=f"one of {', '.join(nsmooth_envs.ENV_IDS)} (required)")
    _common(evaluate)
    evaluate.set_defaults(run=_evaluate)
