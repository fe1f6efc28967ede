"""``nsmooth benchmark``: its options, the plan (scenarios, contenders, agent groups) and the
folders checked and locked before any work, and the plants run.

Where it writes: ``--out DIR`` (each plant in ``DIR/<plant>/``), else a new numbered run folder
under :data:`BENCHMARK_ROOT` (``runs/benchmark/run-NNNN/<plant>/``, ``runs/benchmark/latest``
pointing at the last finished run), so that a run never overwrites the leaderboards the
repository ships in :data:`SHIPPED`: those are rewritten only by naming them, ``--out
results/benchmark`` (docs/benchmark/index.md#regenerating-the-shipped-leaderboards). ``--resume``
without ``--out`` resumes the newest run folder.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth.agents.common.backends import BACKENDS, Backend, backend_for, check_ray_address
from nsmooth.agents.common.contenders import (
    ESTIMATED,
    SB3_PREFIX,
    Contender,
    benchmark_names,
    contender_factories,
)
from nsmooth.agents.common.options import HelpFormatter, name_list
from nsmooth.agents.common.output import stage
from nsmooth_envs.files import FolderBusyError, FolderLock, ensure_writable_dir

BENCHMARK_ROOT = Path("runs/benchmark")
"""Where ``nsmooth benchmark`` writes its numbered run folders unless ``--out`` says otherwise."""
SHIPPED = Path("results/benchmark")
"""The leaderboards the repository ships (``--out results/benchmark`` rewrites them)."""


def _benchmark_plan(args: argparse.Namespace) -> tuple[dict[str, list[Any]], list[Contender], dict[str, Any]]:
    """The scenarios per plant, the contenders the options name (``--contenders none``: none; a
    user's ``module:factory`` imported and ``sb3:PATH`` found:
    :func:`~nsmooth.agents.common.contenders.parse_contenders`) and the agent groups per plant
    (``--agents``), every scenario checked on its plant (``ValueError`` with a clear message
    otherwise)."""
    from nsmooth.agents.benchmark.run import select_scenarios
    from nsmooth.agents.common.contenders import parse_contenders
    from nsmooth_envs.scenarios import get_suite

    suite = get_suite(args.suite)
    plants = list(nsmooth_envs.ENV_IDS.values()) if args.plant == "all" else [args.plant]
    if args.plant != "all" and args.plant not in nsmooth_envs.ENV_IDS.values():
        raise ValueError(
            f"unknown --plant {args.plant!r}; available: all, {', '.join(nsmooth_envs.ENV_IDS.values())}"
        )
    if args.contenders is not None and args.contenders.strip().lower() == "none":
        contenders = []
    else:
        contenders = parse_contenders(None if args.contenders is None else name_list(args.contenders))
    names = None if args.scenarios is None else list(name_list(args.scenarios))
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


def _benchmark_agents(
    args: argparse.Namespace, plan: dict[str, list[Any]], contenders: Sequence[str]
) -> dict[str, Any]:
    """``--agents``: the agent groups per plant
    (:func:`nsmooth.agents.benchmark.agent_rows.find_agent_groups`),
    the scenarios checked held out; ``ValueError`` for a missing folder, a missing rl extra, or
    nothing to run at all."""
    from nsmooth.agents.benchmark.agent_rows import check_held_out, find_agent_groups

    found: dict[str, Any] = {}
    if args.agents is not None:
        if importlib.util.find_spec("stable_baselines3") is None:
            raise ValueError("--agents: trained agents need the rl extra (pip install -e '.[rl]')")
        for plant, scenarios in plan.items():
            found[plant] = find_agent_groups(args.agents, plant)
            if found[plant].groups:
                check_held_out(scenarios)
    if not contenders and not any(f.groups for f in found.values()):
        raise ValueError(
            "--contenders none and no trained agent to run (--agents DIR: the RL recipe's "
            "output, e.g. results/rl): nothing to do"
        )
    return found


def _benchmark_backend(args: argparse.Namespace, plants: int) -> Backend:
    """Where the plants run (``--backend``, ``--jobs``, ``--address``; one task per plant):
    :func:`~nsmooth.agents.common.backends.backend_for`."""
    return backend_for(args.backend, args.jobs, args.address, plants)


def _benchmark_out(args: argparse.Namespace) -> tuple[Path, bool]:
    """The run's folder (each plant in ``OUT/<plant>/``) and whether it was made here (removed
    again if the run is refused): ``--out`` as given; else, with ``--resume``, the newest run
    folder under :data:`BENCHMARK_ROOT` (``ValueError`` if there is none); else a new numbered
    one there."""
    from nsmooth.agents.common.output import new_run_dir, newest_run_dir

    if args.out is not None:
        if not args.out.strip():  # Path("") is the current folder
            raise ValueError("--out must name a folder, got an empty string")
        return Path(args.out), False
    if args.resume:
        run = newest_run_dir(BENCHMARK_ROOT)
        if run is None:
            raise ValueError(
                f"--resume: no run under {BENCHMARK_ROOT} to resume "
                "(--out DIR resumes the leaderboards in DIR)"
            )
        return run, False
    return new_run_dir(ensure_writable_dir(BENCHMARK_ROOT, what="the runs folder")), True


def _command_line(args: argparse.Namespace) -> str:
    """The command that made the leaderboard, as its files record it."""
    return (
        f"nsmooth benchmark --suite {args.suite} --plant {args.plant}"
        + "".join(
            f" --{k} {v}"
            for k, v in (
                ("contenders", args.contenders),
                ("scenarios", args.scenarios),
                ("agents", args.agents),
                ("out", args.out),
            )
            if v is not None
        )
        + (" --resume" if args.resume else "")
    )


def _benchmark(args: argparse.Namespace) -> int:
    """``nsmooth benchmark``: every option and every output folder (writable, not being written)
    is checked, and the backend connected, before any work."""
    from nsmooth.agents.benchmark.plant import read_leaderboard

    locks: dict[str, FolderLock] = {}
    connected = contextlib.ExitStack()
    out, made = None, False
    try:
        if args.jobs is not None and args.jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {args.jobs}")
        plan, contenders, found = _benchmark_plan(args)
        if not contenders:  # only agents: a plant with none keeps its leaderboard as it is
            for plant in [p for p in plan if not (found.get(p) is not None and found[p].groups)]:
                print(
                    f"nsmooth benchmark: {plant}: no contender and no agent group; its leaderboard "
                    "is left as it is",
                    file=sys.stderr,
                )
                del plan[plant]
        backend = _benchmark_backend(args, len(plan))
        if backend.address:  # a Ray address that does not answer: refused before a folder is made
            check_ray_address(backend.address, backend.connect_timeout)
        out, made = _benchmark_out(args)
        if args.resume:  # a leaderboard of other scenarios, or unreadable: refused before a lock file
            for plant, scenarios in plan.items():
                read_leaderboard(out / plant, plant, scenarios, args.suite)
        for plant in plan:
            locks[plant] = FolderLock(ensure_writable_dir(out / plant)).acquire()
        connected.enter_context(backend)  # a Ray cluster whose nodes cannot run the project: refused
    except (ValueError, OSError, FolderBusyError) as exc:  # OSError: also ConnectionError, RayNodeError
        for lock in locks.values():
            lock.release()
        if made:  # the new run folder this run made: nothing in it yet
            shutil.rmtree(out, ignore_errors=True)
        print(f"nsmooth benchmark: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    command = _command_line(args)
    work = [
        (
            plant,
            out / plant,
            scenarios,
            contenders,
            args.suite,
            command,
            found.get(plant),
            args.resume,
            str(args.agents),
        )
        for plant, scenarios in plan.items()
    ]
    try:  # this process holds every folder's lock until all plants are done: a plant runs with none
        with connected:
            builtin = [c.spec for c in contenders if c.builtin]
            if backend.parallel and len(plan) > 1 and builtin:  # each kernel compiled in one process
                from nsmooth.agents.common.warmup import warm_kernels

                stage("compiling the env and controller kernels in two processes (numba caches them)")
                warm_kernels(backend, [nsmooth_envs.env_id_of(p) for p in plan], builtin)
                stage("kernels ready", start)
            for _index, _result, _error in backend.imap(_benchmark_item, work, catch=False):
                pass
    finally:
        for lock in locks.values():
            lock.release()
    print(f"nsmooth benchmark --suite {args.suite}: {time.perf_counter() - start:.1f} s in all")
    if args.out is None:
        from nsmooth.agents.common.output import point_latest

        print(f"(results in {out}; {point_latest(BENCHMARK_ROOT, out)} points at it)")
    return 0


def _benchmark_item(item: tuple) -> None:
    """:func:`_benchmark_one` of one item of the work list, wherever the backend runs it, with a
    no-op lock: the driver holds the plant folder's lock for the whole run (a module-level function
    of one argument: what a backend pickles)."""
    _benchmark_one(*item, lock=contextlib.nullcontext())


def _benchmark_one(
    plant: str,
    out: Path,
    scenarios: Sequence[Any],
    contenders: Sequence[Contender],
    suite: str,
    command: str,
    agents: Any,
    resume: bool,
    agents_dir: str,
    *,
    lock: Any,
) -> None:
    """One plant of ``nsmooth benchmark`` (here, or in a worker process; ``lock`` is a no-op when
    the driver holds the folder's lock). A user's contender arrives as its spec and is built
    here (:func:`~nsmooth.agents.common.contenders.contender_factories`)."""
    from nsmooth.agents.benchmark.plant import benchmark_plant

    labels = [c.label for c in contenders]
    print(
        f"{plant}: {len(scenarios)} scenarios × {len(contenders)} contenders ({', '.join(labels) or 'none'})",
        flush=True,
    )
    if agents is not None:
        print(
            f"{plant}: {len(agents.groups)} RL agent group(s) under {agents_dir} "
            f"({', '.join(g.label for g in agents.groups) or 'none'}); "
            f"{len(agents.skipped)} unfinished run(s) skipped",
            flush=True,
        )
        for s in agents.skipped:
            print(f"  skipped {s['group']} s{s['seed']}: {s['why']}", flush=True)
    result, written = benchmark_plant(
        plant,
        out,
        scenarios,
        labels,
        suite=suite,
        command=command,
        lock=lock,
        progress=lambda line: print(line, flush=True),
        agents=agents,
        resume=resume,
        factories=contender_factories(contenders),
    )
    print(f"{plant}: {result.wall_s:.1f} s; wrote {', '.join(str(p) for p in written)}", flush=True)


def add_parser(sub: Any) -> None:
    """The ``benchmark`` sub-command, its options and what runs it."""
    bench = sub.add_parser(
        "benchmark",
        help="every controller on every scenario of a suite: leaderboards",
        description="Every controller (the package's, yours: --contenders MODULE:FACTORY, or a "
        "stable-baselines3 model: sb3:PATH) on every scenario of a suite, each scenario's "
        "episodes batched: a leaderboard and heatmap per plant, in a new run folder (or --out).",
        formatter_class=HelpFormatter,
    )
    bench.add_argument(
        "--suite", default="full", help="scenario suite, full or quick (nsmooth_envs/scenarios.py)"
    )
    bench.add_argument("--plant", default="all", help="pendulum, scorbot or all")
    bench.add_argument(
        "--contenders",
        default=None,
        help="comma-separated rows, or none; each a controller's name, a user's MODULE:FACTORY "
        "(factory(env) -> policy with predict(obs, state, episode_start, deterministic), "
        "imported from the current folder or an installed module; its row: the factory's NAME "
        f"attribute, else MODULE:FACTORY) or {SB3_PREFIX}PATH (a stable-baselines3 model zip or a "
        "folder holding one; loading unpickles it: trust it), mixed freely, e.g. "
        "LQR,mymod:make_policy (docs/your-controller.md) (default: every name "
        f"nsmooth.controllers.available() lists, then {len(ESTIMATED)} of them behind the Kalman "
        f"estimator: {', '.join(benchmark_names())})",
    )
    bench.add_argument(
        "--scenarios",
        default=None,
        help="comma-separated subset of the suite's scenarios (default: all of them)",
    )
    bench.add_argument(
        "--out",
        default=None,
        help="output folder: each plant's leaderboard goes to OUT/<plant>/, replacing an "
        "earlier one (unless --resume); one run at a time per folder; --out "
        f"{SHIPPED} rewrites the leaderboards the repository ships (default: a new numbered "
        f"run folder {BENCHMARK_ROOT}/run-NNNN/, {BENCHMARK_ROOT}/latest pointing at the last "
        "finished one; with --resume the newest of them)",
    )
    bench.add_argument(
        "--agents",
        default=None,
        metavar="DIR",
        help="also the trained RL agents of the RL recipe's output DIR (DIR/<plant>/<group>/"
        "s<seed>/, e.g. results/rl): one row per group, labelled GROUP (RL, n seeds), "
        "the episodes of every finished seed pooled; unfinished runs are skipped and "
        "listed; needs the rl extra (default: no agents)",
    )
    bench.add_argument(
        "--resume",
        action="store_true",
        help="add to the leaderboard in OUT/<plant>/ (same suite and scenarios; without "
        f"--out: the newest run folder under {BENCHMARK_ROOT}, finished or not) instead of "
        "replacing it: run only the contenders it lacks (by row label: a controller of yours "
        "that changed needs a run without --resume) and the agent groups whose row "
        "it lacks or whose trained files changed (e.g. the agents' rows apart: "
        "--contenders none --agents results/rl --resume); the files are rewritten after "
        "each group, so an interrupted run resumes where it stopped",
    )
    _add_backend_options(bench)
    bench.set_defaults(run=_benchmark)


def _add_backend_options(bench: argparse.ArgumentParser) -> None:
    """Where the plants run: ``--backend``, ``--jobs``, ``--address``."""
    bench.add_argument(
        "--backend",
        choices=BACKENDS,
        default=None,
        help="where the plants run, one task each: this process (serial), spawned processes "
        "(processes), joblib's processes (joblib) or Ray (ray; a worker's progress lines "
        "stay in Ray's logs) (default: processes for more than one plant and CPU, else "
        "serial); the leaderboards are the same on every backend",
    )
    bench.add_argument(
        "--jobs",
        type=int,
        default=None,
        help="workers, one plant each (default: one per plant, at most one per CPU)",
    )
    bench.add_argument(
        "--address",
        default=None,
        help="with --backend ray: an existing Ray cluster, host:port (must answer in 5 s; "
        "default: a local one); its nodes write OUT/<plant>/ on their own file system, "
        "so OUT must be shared by them, and a MODULE:FACTORY contender importable on each "
        "(its cells read not run otherwise)",
    )
