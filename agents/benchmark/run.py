"""The benchmark: every contender on every scenario of a suite, one plant at a time.

:func:`run_benchmark` builds one vector env per scenario (``gymnasium.make_vec(id, episodes,
vectorization_mode="vector_entry_point", **env_kwargs)``), runs each contender's episodes in it
as one batch through :func:`nsmooth_envs.evaluation.rollout` (the episode metrics' one
definition) and summarises each (contender, scenario) cell with
:func:`~nsmooth.agents.benchmark.cells.summarise` (:mod:`nsmooth.agents.benchmark.cells` defines
every number of a cell). A cell also holds ``status`` (``"run"``, or ``"not run"`` with its
``reason``: then every metric is NaN or None, neither failed nor good), ``episodes_of`` (the
scenario's episodes when a contender ran only its first ones), ``median_solve_ms`` and
``median_solve_cpu_ms`` (the median wall and CPU time of one solve of a contender that records
them, ``policy.solve_times`` / ``policy.solve_cpu_times``; NaN otherwise) and ``like_for_like``
(below).

A scenario's ``untold`` env kwargs (``latency1-unknown``) are hidden from the contender when it is
built (:func:`told`): it sees the kwarg's default, the plant has the scenario's value.

**Subsets** (:data:`SUBSETS`): a contender too slow for the whole suite (an offline oracle
such as ``NMPC``) runs only the scenarios its :class:`Subset` names, at most ``max_episodes`` of
each (the scenario's first seeds, so they are episodes of the suite); its other cells are "not
run". Every other contender's cell on such a scenario then also holds ``like_for_like``: its cell
on that contender's episodes only (``{contender: cell}``), so that the leaderboard can set them
side by side. A contender whose optional dependency is missing (an ``ImportError`` when it is built) is
"not run" everywhere, with the error as the reason.

**Trained RL agents** (``nsmooth benchmark --agents DIR``): one row per group of the RL recipe,
its seeds' episodes pooled, on the same scenarios, vector envs and rollout
(:mod:`nsmooth.agents.benchmark.agent_rows`).

Contenders are the names :func:`nsmooth.controllers.available` lists at run time (built as
``nsmooth compare`` builds them: the paper variants in safe mode, so that one diverging episode
of a batch is flagged failed and the others go on), or a user's controllers: ``factories``,
``{label: factory(env) -> policy}`` (:mod:`nsmooth.agents.common.contenders`, docs/your-controller.md).
:mod:`nsmooth.agents.benchmark.report` writes the leaderboard.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import gymnasium as gym
import numpy as np

import nsmooth_envs
from nsmooth.agents.benchmark.cells import (
    episode_values,
    failed_rollout,
    first_episodes,
    not_run_cell,
    summarise,
)
from nsmooth.agents.common.contenders import PolicyFactory, controller_factory
from nsmooth_envs import env_id_of
from nsmooth_envs.evaluation import rollout
from nsmooth_envs.scenarios import UNTOLD, Scenario, get_suite

__all__ = [
    "episode_values",
    "summarise",
    "select_scenarios",
    "run_scenario",
    "run_benchmark",
    "BenchmarkResult",
    "Subset",
    "SUBSETS",
    "not_run_cell",
    "capped",
    "failed_rollout",
    "has_steady",
    "told",
]


@dataclass(frozen=True)
class Subset:
    """Where a contender runs when it cannot run the whole suite.

    :param scenarios: the scenario names it runs (the others are "not run")
    :param max_episodes: at most this many episodes of each (the scenario's first seeds)
    :param why: one line for the leaderboard
    """

    scenarios: tuple[str, ...]
    max_episodes: int
    why: str


SUBSETS: Mapping[str, Subset] = MappingProxyType(
    {
        "NMPC": Subset(
            ("paper", "initial-error", "robust"),
            10,
            "offline oracle: one NLP solve per 10 ms of every episode, "
            "the env waiting for it (controllers.oracles)",
        )
    }
)
"""The contenders that run a subset of the suite, by name (every other contender runs it all)."""


def capped(scenario: Scenario, episodes: int) -> Scenario:
    """``scenario`` with its first ``episodes`` episodes only (the same seeds, so the same
    plants, references and initial errors); itself if it has no more."""
    if scenario.episodes <= episodes:
        return scenario
    return dataclasses.replace(
        scenario, episodes=episodes, seeds=scenario.episode_seeds[:episodes], seed_base=None
    )


def _median_ms(policy: Any, attribute: str) -> float:
    """Median of ``policy.<attribute>`` (s) in ms; NaN if it records none."""
    times = getattr(policy, attribute, None)
    return float(np.median(times) * 1e3) if times is not None and len(times) else math.nan


def select_scenarios(
    suite: str | Sequence[Scenario], plant: str, names: Sequence[str] | None = None
) -> list[Scenario]:
    """The scenarios of ``suite`` (a name or the scenarios themselves) that apply to ``plant``,
    or only those called ``names`` (in the suite's order).

    :raises ValueError: an unknown suite or scenario name (the message lists what exists)
    """
    scenarios = list(get_suite(suite) if isinstance(suite, str) else suite)
    if names is not None:
        known = [s.name for s in scenarios]
        unknown = [n for n in names if n not in known]
        if unknown or not names:
            raise ValueError(
                f"unknown scenario(s) {', '.join(unknown) or '(none given)'}; "
                f"the suite has: {', '.join(known)}"
            )
        scenarios = [s for s in scenarios if s.name in names]
    return [s for s in scenarios if plant in s.plants]


def run_scenario(
    env_id: str,
    scenario: Scenario,
    contenders: Sequence[str],
    tick: Callable[[str, float], None] | None = None,
    subsets: Mapping[str, Subset] = SUBSETS,
    factories: Mapping[str, PolicyFactory] | None = None,
) -> dict[str, dict[str, Any]]:
    """Every contender on one scenario, its episodes batched in one vector env (rebuilt per
    contender: a contender cannot leave state behind for the next). A contender that cannot be
    built, or whose rollout raises, has every episode failed with the error in its cell; one
    outside its subset, or whose optional dependency is missing, is "not run".

    :param contenders: the rows' labels: a controller's name, or a key of ``factories``
    :param tick: ``tick(contender, seconds)`` after each contender
    :param subsets: the contenders that run a subset of the suite (:data:`SUBSETS`)
    :param factories: ``{label: factory(env) -> policy}`` of the contenders that are not the
        package's controllers (a user's, :mod:`nsmooth.agents.common.contenders`)
    :return: ``{contender: cell}`` (:func:`summarise`, plus ``wall_s``, ``status``,
        ``median_solve_ms`` and, where capped, ``episodes_of``)
    """
    cells = {}
    for name in contenders:
        start = time.perf_counter()
        subset = subsets.get(name)
        if subset is not None and scenario.name not in subset.scenarios:
            cells[name] = not_run_cell(scenario, f"runs {', '.join(subset.scenarios)} only: {subset.why}")
        else:
            factory = (factories or {}).get(name) or controller_factory(name)
            others = {
                o: s.max_episodes for o, s in subsets.items() if o != name and scenario.name in s.scenarios
            }
            cells[name] = _run_contender(
                env_id,
                factory,
                scenario if subset is None else capped(scenario, subset.max_episodes),
                scenario,
                others if subset is None else {},
            )
        seconds = time.perf_counter() - start
        cells[name]["wall_s"] = seconds
        if tick is not None:
            tick(name, seconds)
    return cells


def _run_contender(
    env_id: str, factory: PolicyFactory, scenario: Scenario, full: Scenario, subsets: Mapping[str, int]
) -> dict[str, Any]:
    """One contender's cell on ``scenario`` (``full``: the suite's scenario, if capped), its policy
    ``factory(venv)``, with its ``like_for_like`` cells on the first episodes of each ``subsets``
    contender's (``{name: k}``)."""
    plant = nsmooth_envs.plant_of(env_id)
    venv = gym.make_vec(
        env_id, scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
    )
    u_max = float(np.max(venv.single_action_space.high))
    policy = None
    try:
        policy = factory(told(venv, scenario))
        result = rollout(
            policy,
            venv,
            seed=list(scenario.episode_seeds),
            options=scenario.options(plant),
            transient=scenario.transient,
        )
    except ImportError as exc:  # an optional dependency (an extra) is missing: nothing ran
        if policy is None:
            return not_run_cell(full, f"{type(exc).__name__}: {exc}")
        result = failed_rollout(scenario.episodes, f"{type(exc).__name__}: {exc}")
    except Exception as exc:  # a contender that cannot be built or run: its cell says why
        result = failed_rollout(scenario.episodes, f"{type(exc).__name__}: {exc}")
    finally:
        venv.close()
    steady = has_steady(scenario)
    cell = {
        **summarise(result, steady, u_max),
        "status": "run",
        "median_solve_ms": _median_ms(policy, "solve_times"),
        "median_solve_cpu_ms": _median_ms(policy, "solve_cpu_times"),
    }
    if scenario.episodes < full.episodes:
        cell["episodes_of"] = full.episodes
    if subsets:
        cell["like_for_like"] = {
            other: summarise(first_episodes(result, k), steady, u_max) for other, k in subsets.items()
        }
    return cell


class _Told:
    """An env as a contender is told of it: every attribute the env's, but the ``hidden`` ones
    (``{name: value}``), on the env and on its ``unwrapped``."""

    def __init__(self, env: Any, hidden: Mapping[str, Any]) -> None:
        self._env, self._hidden = env, dict(hidden)

    def __getattr__(self, name: str) -> Any:
        hidden = self.__dict__.get("_hidden", {})
        if name in hidden:
            return hidden[name]
        return getattr(self.__dict__["_env"], name)

    @property
    def unwrapped(self) -> Any:
        """The unwrapped env, told the same."""
        inner = self._env.unwrapped
        return self if inner is self._env else _Told(inner, self._hidden)


def told(env: Any, scenario: Scenario) -> Any:
    """``env`` as the contenders are told of it on ``scenario``: the env itself, or, for each of
    the scenario's ``untold`` kwargs (:data:`nsmooth_envs.scenarios.UNTOLD`), a view that reads as
    the kwarg's default (``action_delay``: 0) where the contender looks
    (``nsmooth.controllers.NominalPlant.from_env``)."""
    if not scenario.untold:
        return env
    return _Told(env, {name: UNTOLD[name] for name in scenario.untold})


def has_steady(scenario: Scenario) -> bool:
    """Whether the scenario's episodes reach the steady state (last longer than the transient)."""
    seconds = float(scenario.env_kwargs.get("episode_seconds", 10.0))
    return seconds > scenario.transient


@dataclass
class BenchmarkResult:
    """What :func:`run_benchmark` returns: ``cells[contender][scenario]`` and how long each took."""

    plant: str
    env_id: str
    suite: str
    scenarios: list[Scenario]
    contenders: list[str]
    cells: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)
    scenario_seconds: dict[str, float] = field(default_factory=dict)
    wall_s: float = 0.0
    subsets: dict[str, Subset] = field(default_factory=dict)
    """The subsets of the contenders that ran one (:data:`SUBSETS`)."""
    agents: dict[str, dict[str, Any]] = field(default_factory=dict)
    """The trained RL agents' rows (also in ``contenders``, after the controllers), by label:
    their group, seeds and files (``AgentGroup.to_dict()`` of the module
    ``nsmooth.agents.benchmark.agent_rows``)."""
    skipped: list[dict[str, Any]] = field(default_factory=list)
    """The unfinished recipe runs found and skipped (``find_agent_groups`` of
    ``nsmooth.agents.benchmark.agent_rows``)."""
    pending: list[str] = field(default_factory=list)
    """Agent rows found but not run yet: a leaderboard written while the agents run (or left by
    an interrupted run: ``nsmooth benchmark --resume`` runs them)."""
    commands: list[str] = field(default_factory=list)
    """The earlier runs merged into this leaderboard (``--resume``), oldest first."""


COMPILED_SUITES = ("full",)
"""The suites whose NMPC runs its solver on compiled code (``NMPCConfig(compiled=True)``,
:mod:`nsmooth.controllers.nmpc.compiled`): the same plans, bitwise, its cells unchanged but for the
wall and solve times; the build
(~25 s per plant, once per machine) pays over the full suite's ~50 000 solves per plant, not over
a quick run's few thousand."""


def compiled_oracles(
    suite: str, contenders: Sequence[str], factories: Mapping[str, PolicyFactory] | None
) -> Mapping[str, PolicyFactory] | None:
    """``factories`` with the NMPC's compiled on a suite of :data:`COMPILED_SUITES` (a factory
    given for it is kept)."""
    if suite not in COMPILED_SUITES or "NMPC" not in contenders or "NMPC" in (factories or {}):
        return factories
    from nsmooth import controllers

    return {**(factories or {}), "NMPC": lambda env: controllers.make("NMPC", env, compiled=True)}


def run_benchmark(
    plant: str,
    scenarios: Sequence[Scenario],
    contenders: Sequence[str],
    *,
    suite: str = "custom",
    progress: Callable[[str], None] | None = None,
    subsets: Mapping[str, Subset] = SUBSETS,
    factories: Mapping[str, PolicyFactory] | None = None,
) -> BenchmarkResult:
    """Every contender on every scenario on ``plant`` (each scenario checked first: a bad value
    raises ``ValueError`` before any rollout). No contender: the scenarios are checked, nothing
    runs (the trained agents' rows run apart, :mod:`nsmooth.agents.benchmark.agent_rows`).

    :param progress: ``progress(line)`` after each scenario (e.g. ``print``)
    :param subsets: the contenders that run a subset of the suite (:data:`SUBSETS`)
    :param factories: the policy factories of the contenders that are not the package's
        controllers, by label (:func:`run_scenario`)
    """
    env_id = env_id_of(plant)
    for s in scenarios:
        s.check(plant)
    result = BenchmarkResult(
        plant,
        env_id,
        suite,
        list(scenarios),
        list(contenders),
        {name: {} for name in contenders},
        subsets={n: subsets[n] for n in contenders if n in subsets},
    )
    start = time.perf_counter()
    factories = compiled_oracles(suite, contenders, factories)
    for i, scenario in enumerate(scenarios):
        t0 = time.perf_counter()
        times: dict[str, float] = {}
        cells = run_scenario(env_id, scenario, contenders, times.__setitem__, subsets, factories)
        for name, cell in cells.items():
            result.cells[name][scenario.name] = cell
        result.scenario_seconds[scenario.name] = time.perf_counter() - t0
        if progress is not None and times:
            slowest = max(times, key=times.get)
            progress(
                f"[{plant} {i + 1}/{len(scenarios)}] {scenario.name}: {scenario.episodes} episode(s) × "
                f"{len(contenders)} contenders in {result.scenario_seconds[scenario.name]:.1f} s "
                f"(slowest {slowest} {times[slowest]:.1f} s)"
            )
    result.wall_s = time.perf_counter() - start
    return result
