"""One plant's benchmark, resumable: run the controllers' rows
(:func:`~nsmooth.agents.benchmark.run.run_benchmark`) and each trained-agent group's row, write the
leaderboard (:mod:`nsmooth.agents.benchmark.report`) after each, and on ``--resume`` read the
leaderboard back (:func:`read_leaderboard`) and run only the rows it lacks. The caller holds the
folder's lock.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from nsmooth.agents.benchmark.agent_rows import AgentSearch
from nsmooth.agents.benchmark.report import controller_rows, write_leaderboard
from nsmooth.agents.benchmark.run import SUBSETS, BenchmarkResult, Subset, run_benchmark
from nsmooth.agents.common.contenders import PolicyFactory
from nsmooth_envs import env_id_of
from nsmooth_envs.files import FolderLock, dumps_json
from nsmooth_envs.scenarios import Scenario

__all__ = ["benchmark_plant", "read_leaderboard"]


def _plain(value: Any) -> Any:
    """``value`` as it reads back from the leaderboard's JSON (strict: non-finite numbers as
    ``None``)."""
    return json.loads(dumps_json(value))


_NUMBER_FIELDS = (
    "saturated",
    "tv_rate",
    "rms_u",
    "episodes",
    "violating",
    "share",
    "failed",
    "rms_ss",
    "max_xi",
    "peak_u",
    "median_solve_ms",
    "median_solve_cpu_ms",
    "wall_s",
)


def _malformed(cells: Any, contenders: list[Any], names: list[str]) -> str | None:
    """What is wrong with a leaderboard's rows read back (``None``: nothing): every contender
    named once, a row of cells for each, a cell per scenario whose numbers are numbers (or
    ``null``)."""
    if not all(isinstance(c, str) for c in contenders) or len(set(contenders)) != len(contenders):
        return f"contenders must be distinct names, got {contenders!r}"
    if not isinstance(cells, dict):
        return "cells must be an object of rows"
    for c in contenders:
        row = cells.get(c)
        if not isinstance(row, dict) or set(names) - set(row):
            return f"the row of {c!r} lacks cells (scenarios {', '.join(names)})"
        for n in names:
            cell = row[n]
            if not isinstance(cell, dict):
                return f"the cell {c!r} / {n!r} is not an object"
            for field in _NUMBER_FIELDS:
                value = cell.get(field)
                if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
                    return f"the cell {c!r} / {n!r}: {field} is not a number ({value!r})"
    return None


def read_leaderboard(
    out: str | Path, plant: str, scenarios: Sequence[Scenario], suite: str
) -> BenchmarkResult | None:
    """The leaderboard in ``out`` as a :class:`~nsmooth.agents.benchmark.run.BenchmarkResult` to add rows to
    (``--resume``); ``None`` if there is none yet.

    :raises ValueError: it cannot be read, or it is of another plant, suite or scenarios (the
        same names, episodes, seeds and settings: rows of other episodes are not one table)
    """
    path = Path(out) / "leaderboard.json"
    if not path.is_file():
        return None
    redo = "run without --resume to replace it"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        stored, cells, contenders = data["scenarios"], data["cells"], list(data["contenders"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{path}: not a leaderboard to resume ({type(exc).__name__}: {exc}); {redo}"
        ) from None
    problem = _malformed(cells, contenders, [s.name for s in scenarios])
    if problem:
        raise ValueError(f"{path}: not a leaderboard to resume ({problem}); {redo}")
    same = stored == _plain([s.to_dict() for s in scenarios])
    if data.get("plant") != plant or data.get("suite") != suite or not same:
        raise ValueError(
            f"{path} holds the leaderboard of {data.get('plant')}, suite {data.get('suite')!r}, "
            f"scenarios {', '.join(str(s.get('name')) for s in stored)}: not of this run's "
            f"{plant}, suite {suite!r}, scenarios {', '.join(s.name for s in scenarios)} "
            f"(episodes, seeds and settings must match too); {redo}"
        )
    subsets = {
        n: Subset(tuple(v["scenarios"]), int(v["max_episodes"]), v["why"])
        for n, v in data.get("subsets", {}).items()
    }
    agents = dict(data.get("agents", {}))
    commands = data.get("commands") or [data.get("command") or "nsmooth benchmark"]
    return BenchmarkResult(
        plant,
        env_id_of(plant),
        suite,
        list(scenarios),
        contenders,
        cells,
        dict(data.get("scenario_seconds", {})),
        float(data.get("wall_s", 0.0)),
        subsets,
        agents,
        list(data.get("skipped", [])),
        [],
        list(commands),
    )


def _merge(previous: BenchmarkResult | None, new: BenchmarkResult) -> BenchmarkResult:
    """``previous``'s rows (controllers, then agents) with ``new``'s controllers added."""
    if previous is None:
        return new
    merged = previous
    controllers = controller_rows(previous) + [c for c in new.contenders if c not in previous.cells]
    merged.contenders = controllers + list(previous.agents)
    for c in new.contenders:
        merged.cells[c] = new.cells[c]
    merged.subsets = {**previous.subsets, **new.subsets}
    for name, seconds in new.scenario_seconds.items():
        merged.scenario_seconds[name] = merged.scenario_seconds.get(name, 0.0) + seconds
    merged.wall_s += new.wall_s
    return merged


def _order_rows(result: BenchmarkResult, groups: Sequence[Any]) -> None:
    """Put ``result``'s rows in the order a fresh run writes them: the controllers first, then the
    agent groups in the order of ``groups`` (rows of groups not among them first, as they were), so
    a resumed leaderboard does not move a rerun group to the bottom."""
    order = {g.group: i for i, g in enumerate(groups)}
    agents = [c for c in result.contenders if c in result.agents]
    agents.sort(key=lambda label: order.get(result.agents[label].get("group"), -1))  # stable
    result.contenders = [c for c in result.contenders if c not in result.agents] + agents


def benchmark_plant(
    plant: str,
    out: str | Path,
    scenarios: Sequence[Scenario],
    contenders: Sequence[str],
    *,
    suite: str = "custom",
    command: str = "",
    lock: FolderLock | None = None,
    progress: Callable[[str], None] | None = None,
    subsets: Mapping[str, Subset] = SUBSETS,
    agents: AgentSearch | None = None,
    resume: bool = False,
    factories: Mapping[str, PolicyFactory] | None = None,
) -> tuple[BenchmarkResult, list[Path]]:
    """:func:`~nsmooth.agents.benchmark.run.run_benchmark`, then each agent group's row
    (:func:`~nsmooth.agents.benchmark.agent_rows.run_agent_group`), and the leaderboard files in ``out``
    (:func:`write_leaderboard`: after the controllers, and again after each group), all under
    ``FolderLock(out)``: a second writer of ``out`` gets
    :class:`~nsmooth_envs.files.FolderBusyError` before any work.

    :param lock: ``out``'s lock, already taken by the caller (released at the end)
    :param subsets: the contenders that run a subset of the suite
    :param agents: the trained agents' groups to add as rows, and the unfinished runs skipped
        (:func:`~nsmooth.agents.benchmark.agent_rows.find_agent_groups`)
    :param resume: add to the leaderboard in ``out`` (:func:`read_leaderboard`): a contender it
        has is kept, not rerun, and so is an agent group whose row was made from the same trained
        files (the same seeds, the same ``agent.json``); a group whose files changed is rerun and
        its row replaced
    :param factories: the policy factories of the contenders that are not the package's
        controllers, by label (:func:`~nsmooth.agents.benchmark.run.run_scenario`)
    :raises ValueError: with ``resume``, ``out`` holds a leaderboard of other scenarios"""
    from nsmooth.agents.benchmark.agent_rows import check_held_out, run_agent_group

    groups = agents.groups if agents is not None else []
    if groups:
        check_held_out(scenarios)
    with lock or FolderLock(out):
        previous = read_leaderboard(out, plant, scenarios, suite) if resume else None
        todo = [c for c in contenders if previous is None or c not in previous.cells]
        ran = run_benchmark(
            plant, scenarios, todo, suite=suite, progress=progress, subsets=subsets, factories=factories
        )
        result = _merge(previous, ran)
        if agents is not None:  # else: the leaderboard's own list, if resumed
            result.skipped = list(agents.skipped)
        run = []
        for group in groups:
            kept = [
                label
                for label, info in result.agents.items()
                if info.get("group") == group.group and info.get("fingerprint") == group.fingerprint()
            ]
            if kept:
                if progress is not None:
                    progress(f"[{plant}] {kept[0]}: kept (its row is in {out} from the same trained files)")
            else:
                run.append(group)
        result.pending = [g.label for g in run]
        paths = write_leaderboard(out, result, command=command) if run and todo else []
        env_id = env_id_of(plant)
        for group in run:
            start = time.perf_counter()
            row = run_agent_group(env_id, group, scenarios, progress)
            for label in [label for label, info in result.agents.items() if info.get("group") == group.group]:
                result.contenders.remove(label)  # the same group from other files: replaced
                del result.agents[label], result.cells[label]
            result.contenders.append(group.label)
            result.agents[group.label] = group.to_dict()
            result.cells[group.label] = row
            for name, cell in row.items():
                result.scenario_seconds[name] = result.scenario_seconds.get(name, 0.0) + cell["wall_s"]
            result.wall_s += time.perf_counter() - start
            result.pending.remove(group.label)
            _order_rows(result, groups)
            paths = write_leaderboard(out, result, command=command)
        if not paths:
            _order_rows(result, groups)
            paths = write_leaderboard(out, result, command=command)
        return result, paths
