"""The benchmark: every contender on every scenario of a suite, one plant at a time.

:func:`run_benchmark` builds one vector env per scenario (``gymnasium.make_vec(id, episodes,
vectorization_mode="vector_entry_point", **env_kwargs)``), runs each contender's episodes in it
as one batch through :func:`nsmooth_envs.evaluation.rollout` (the episode metrics' one
definition) and summarises each (contender, scenario) cell with :func:`summarise`:

* ``violating`` / ``share`` — episodes with at least one step outside the funnel, and their
  share, with the Wilson 95 % score interval ``share_ci`` (:func:`wilson_interval`); a **failed**
  episode counts as violating;
* ``failed`` — episodes that fell, blew up (non-finite state, joint limit), whose controller
  faulted or raised, or whose controller could not even be built;
* ``rms_ss`` — the median over episodes of the steady-state RMS error over both joints,
  ``sqrt((rms_ss_1² + rms_ss_2²) / 2)``, rad; a failed episode counts as ``inf`` (so a cell where
  half the episodes failed reads ``inf``, never as good); NaN only where no episode has a steady
  state (episodes no longer than the transient);
* ``max_xi`` — the largest ξ over episodes and joints; a failed episode counts as at least 1
  (``inf`` if it has no finite ξ);
* ``peak_u`` — the largest |commanded torque| over episodes and joints, N·m;
* ``status`` — ``"run"``, or ``"not run"`` with its ``reason`` (then every metric is NaN or
  None: a cell not run is neither failed nor good); ``episodes_of`` — the scenario's episodes
  when a contender ran only its first ones; ``median_solve_ms`` — the median wall time of one
  solve of a contender that records them (``policy.solve_times``, s; NaN otherwise), and
  ``median_solve_cpu_ms`` its CPU time (``policy.solve_cpu_times``; on a shared machine the wall
  time also counts the waits for a core).

**Subsets** (:data:`SUBSETS`): a contender too slow for the whole suite (an offline oracle
such as ``NMPC``) runs only the scenarios its :class:`Subset` names, at most ``max_episodes`` of
each (the scenario's first seeds, so they are episodes of the suite); its other cells are "not
run". A contender whose optional dependency is missing (an ``ImportError`` when it is built) is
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
from nsmooth.agents.common.contenders import PolicyFactory, controller_factory
from nsmooth.agents.common.stats import wilson_interval
from nsmooth_envs import env_id_of
from nsmooth_envs.evaluation import Rollout, rms_over_joints, rollout, violating
from nsmooth_envs.scenarios import Scenario, get_suite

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
]


def episode_values(metrics: dict[str, np.ndarray], has_steady: bool = True) -> dict[str, np.ndarray]:
    """Per episode, what the leaderboard's cells reduce: ``failed``, ``violating`` (a failed
    episode is violating), ``rms_ss`` over both joints (``inf`` if failed, NaN without a steady
    state), ``max_xi`` over both joints (at least 1 if failed, ``inf`` if failed with no finite
    ξ) and ``peak_u`` (NaN if nothing was measured)."""
    failed = np.asarray(metrics["failed"], dtype=bool)
    rms = np.where(failed, math.inf if has_steady else math.nan, rms_over_joints(metrics["rms_e_ss"]))
    xi = _nanmax_rows(metrics["max_xi"])
    xi = np.where(failed, np.where(np.isfinite(xi), np.maximum(xi, 1.0), math.inf), xi)
    return {
        "failed": failed,
        "violating": violating(metrics),
        "rms_ss": rms,
        "max_xi": xi,
        "peak_u": _nanmax_rows(metrics["peak_u"]),
    }


def _nanmax_rows(values: Any) -> np.ndarray:
    """Row-wise max ignoring NaN (NaN where a row is all NaN), without numpy's warning."""
    arr = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = np.full(arr.shape[0], np.nan)
    some = ~np.all(np.isnan(arr), axis=1)
    out[some] = np.nanmax(arr[some], axis=1)
    return out


def _finite_max(values: np.ndarray) -> float:
    """Max ignoring NaN; NaN if nothing is left."""
    values = values[~np.isnan(values)]
    return float(values.max()) if values.size else math.nan


def summarise(result: Rollout, has_steady: bool = True) -> dict[str, Any]:
    """One leaderboard cell from a rollout of a scenario's episodes (the module docstring's
    definitions)."""
    v = episode_values(result.metrics, has_steady)
    n, k = len(v["failed"]), int(v["violating"].sum())
    rms = v["rms_ss"][~np.isnan(v["rms_ss"])]
    lo, hi = wilson_interval(k, n)
    return {
        "episodes": n,
        "violating": k,
        "share": k / n if n else math.nan,
        "share_ci": [lo, hi],
        "failed": int(v["failed"].sum()),
        "rms_ss": float(np.median(rms)) if rms.size else math.nan,
        "max_xi": _finite_max(v["max_xi"]),
        "peak_u": _finite_max(v["peak_u"]),
        "error": "; ".join(sorted(set(result.errors.values()))),
    }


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
            ("paper", "robust"),
            10,
            "offline oracle: one NLP solve per 10 ms of every episode, "
            "the env waiting for it (controllers.oracles)",
        )
    }
)
"""The contenders that run a subset of the suite, by name (every other contender runs it all)."""


def not_run_cell(scenario: Scenario, reason: str) -> dict[str, Any]:
    """The cell of a contender that did not run ``scenario``: no metric, and why."""
    nan = math.nan
    return {
        "status": "not run",
        "reason": reason,
        "episodes": 0,
        "episodes_of": scenario.episodes,
        "violating": None,
        "share": nan,
        "share_ci": [nan, nan],
        "failed": None,
        "rms_ss": nan,
        "max_xi": nan,
        "peak_u": nan,
        "median_solve_ms": nan,
        "median_solve_cpu_ms": nan,
        "error": "",
        "wall_s": 0.0,
    }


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


def failed_rollout(n: int, message: str) -> Rollout:
    """A rollout of ``n`` episodes that all failed before a step, with ``message`` as each one's
    error: a contender (or an agent's seed) that could not be built, loaded or run."""
    nan2 = np.full((n, 2), np.nan)
    metrics = {
        "failed": np.ones(n, dtype=bool),
        "violation_steps": np.zeros(n, dtype=np.int64),
        "rms_e_ss": nan2,
        "max_xi": nan2,
        "peak_u": nan2,
    }
    return Rollout(metrics, errors=dict.fromkeys(range(n), message))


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
            chosen = scenario if subset is None else capped(scenario, subset.max_episodes)
            cells[name] = _run_contender(env_id, factory, chosen, scenario)
        seconds = time.perf_counter() - start
        cells[name]["wall_s"] = seconds
        if tick is not None:
            tick(name, seconds)
    return cells


def _run_contender(env_id: str, factory: PolicyFactory, scenario: Scenario, full: Scenario) -> dict[str, Any]:
    """One contender's cell on ``scenario`` (``full``: the suite's scenario, if capped), its policy
    ``factory(venv)``."""
    plant = nsmooth_envs.plant_of(env_id)
    venv = gym.make_vec(
        env_id, scenario.episodes, vectorization_mode="vector_entry_point", **scenario.env_kwargs
    )
    policy = None
    try:
        policy = factory(venv)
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
    cell = {
        **summarise(result, has_steady(scenario)),
        "status": "run",
        "median_solve_ms": _median_ms(policy, "solve_times"),
        "median_solve_cpu_ms": _median_ms(policy, "solve_cpu_times"),
    }
    if scenario.episodes < full.episodes:
        cell["episodes_of"] = full.episodes
    return cell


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
