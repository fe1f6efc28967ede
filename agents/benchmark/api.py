"""The benchmark from Python, without the command line: :func:`benchmark` scores one controller
(a factory, ``factory(env) -> policy``) on a suite's scenarios, beside any of the package's
controllers, and returns the cells; the leaderboard files are written only if asked (``out``).

```python
from nsmooth.agents.benchmark import benchmark

result = benchmark(make_policy, plant="pendulum", suite="quick", baselines=["PD"])
result.cells["my PD"]["paper"]["share"]  # the share of episodes that left the funnel
```

The same cells as ``nsmooth benchmark`` (the same scenarios, seeds, vector envs and rollout:
:mod:`nsmooth.agents.benchmark.run`); a factory that raises, or whose policy raises, gets failed
cells with the error, as on the command line (docs/your-controller.md).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import nsmooth_envs
from nsmooth.agents.benchmark.run import BenchmarkResult, run_benchmark, select_scenarios
from nsmooth.agents.common.contenders import (
    Contender,
    PolicyFactory,
    check_label,
    contender_factories,
    parse_contenders,
)
from nsmooth_envs.scenarios import Scenario

__all__ = ["benchmark", "factory_label"]


def factory_label(factory: Callable[..., Any]) -> str:
    """A factory's row label: its ``NAME`` attribute if it has one, else ``module:name`` (as
    ``--contenders module:factory`` reads; ``__main__:make_policy`` in a notebook; the name of
    a callable object's type if it has none; a lambda's ``<lambda>`` as ``lambda``: no markup in a
    leaderboard)."""
    name = getattr(factory, "NAME", None)
    if name is not None:
        return name
    own = (getattr(factory, "__name__", None) or type(factory).__name__).strip("<>")
    return f"{getattr(factory, '__module__', None) or '__main__'}:{own}"


def _plant_name(plant: str) -> str:
    """``plant`` as a plant's name (a plant's name or its env id; ``ValueError`` otherwise)."""
    if plant in nsmooth_envs.ENV_IDS:
        return nsmooth_envs.ENV_IDS[plant]
    nsmooth_envs.env_id_of(plant)  # an unknown plant: the message lists them
    return plant


def _rows(
    policy_factory: PolicyFactory | str, name: str | None, baselines: Sequence[str]
) -> tuple[list[str], dict[str, PolicyFactory]]:
    """The rows' labels (the factory's first) and the factories of those that are not the
    package's controllers."""
    if isinstance(policy_factory, str):
        mine = parse_contenders([policy_factory])[0]
        if name is not None:
            mine = Contender(check_label(name, "name"), mine.spec)
        factories = contender_factories([mine])
    elif callable(policy_factory):
        label = check_label(name if name is not None else factory_label(policy_factory), "the row's label")
        mine, factories = Contender(label, label), {label: policy_factory}
    else:
        raise TypeError(
            "policy_factory must be a factory(env) -> policy or a contender's spec (a controller's "
            f"name, 'module:factory', 'sb3:PATH'), got {type(policy_factory).__name__}"
        )
    others = parse_contenders(list(baselines)) if baselines else []
    labels = [mine.label] + [c.label for c in others]
    if len(set(labels)) != len(labels):
        raise ValueError(f"the rows need distinct labels, got {labels} (give name=...)")
    return labels, {**factories, **contender_factories(others)}


def benchmark(
    policy_factory: PolicyFactory | str,
    *,
    plant: str = "pendulum",
    suite: str | Sequence[Scenario] = "quick",
    scenarios: Sequence[str] | None = None,
    out: str | Path | None = None,
    name: str | None = None,
    baselines: Sequence[str] = (),
    progress: Callable[[str], None] | None = None,
) -> BenchmarkResult:
    """Score ``policy_factory`` on ``plant``'s scenarios of ``suite``, as ``nsmooth benchmark``
    does; every argument is checked before any episode runs.

    :param policy_factory: ``factory(env) -> policy``, called once per scenario with the
        scenario's vector env (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``);
        the policy has ``predict(obs, state, episode_start, deterministic)``. Or a spec as
        ``--contenders`` takes it: a controller's name, ``"module:factory"``, ``"sb3:PATH"``
    :param plant: ``"pendulum"`` or ``"scorbot"`` (or its env id)
    :param suite: ``"quick"``, ``"full"`` (:data:`nsmooth_envs.scenarios.SUITES`) or the
        scenarios themselves
    :param scenarios: only the suite's scenarios of these names (default: all that apply to
        ``plant``)
    :param out: write the leaderboard files (``leaderboard.md``, ``.csv``, ``.json``,
        ``heatmap.png``) to ``out/<plant>/``, replacing an earlier leaderboard there (default:
        write nothing)
    :param name: the row's label (default: the factory's ``NAME`` attribute, else
        ``module:name``)
    :param baselines: rows to run beside it: the package's controllers by name (``["PD",
        "BLF-CESN-WO"]``) or any spec ``--contenders`` takes
    :param progress: ``progress(line)`` after each scenario (e.g. ``print``)
    :return: the :class:`~nsmooth.agents.benchmark.run.BenchmarkResult`: ``result.cells[label]
        [scenario]`` is a cell (:func:`~nsmooth.agents.benchmark.run.summarise`), the rows in
        ``result.contenders``, yours first
    :raises ValueError: an unknown plant, suite or scenario name, no scenario of ``plant``, a
        label that cannot name a row (or two rows of one label), a baseline that does not resolve
    :raises TypeError: ``policy_factory`` neither a callable nor a string
    """
    plant = _plant_name(plant)
    labels, factories = _rows(policy_factory, name, baselines)
    chosen = select_scenarios(suite, plant, None if scenarios is None else list(scenarios))
    if not chosen:
        raise ValueError(f"no scenario of the suite applies to {plant} (scenarios={scenarios!r})")
    suite_name = suite if isinstance(suite, str) else "custom"
    if out is None:
        return run_benchmark(plant, chosen, labels, suite=suite_name, progress=progress, factories=factories)
    from nsmooth.agents.benchmark.plant import benchmark_plant
    from nsmooth_envs.files import ensure_writable_dir

    folder = ensure_writable_dir(Path(out) / plant, what="out")
    command = f"nsmooth.agents.benchmark.benchmark({labels[0]!r}, plant={plant!r}, suite={suite_name!r})"
    result, _ = benchmark_plant(
        plant,
        folder,
        chosen,
        labels,
        suite=suite_name,
        command=command,
        progress=progress,
        factories=factories,
    )
    return result
