"""Compiling the kernels once, in two processes at once: the warm-up of ``nsmooth compare`` and
``nsmooth benchmark`` on a parallel backend (docs/performance.md#fused-loop).

On a cold numba cache most of a first run is compiling, and two plant processes started at once
compile the same kernels side by side. :func:`warm_kernels` splits that work instead, in two rounds
of two tasks, so that each kernel compiles in one process and every later process loads it from
the cache:

1. ``("env", env_id, names)``: the env's kernels and the compiled loops' shared step (a two-step
   zero-torque fused rollout, which also compiles the classical laws' loop), beside
   ``("laws", env_id, names)``: each controller's law (one ``predict`` each on a resting
   observation: the DSC's rows, the classical laws, the estimator);
2. ``("loops-0", ...)`` and ``("loops-1", ...)``: the controllers' other compiled loops (the
   DSC's, the estimated one) and the trained agents' (:mod:`nsmooth.agents.rl.loop`: plain, over a
   classical law, over the DSC; one agent folder of each kind), every second one each, once
   round 1 has cached what they call.

A task that fails is left for the run to report (the controller's row says why).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from nsmooth.agents.common.contenders import controller_factory
from nsmooth_envs import obs_index
from nsmooth_envs.evaluation import rollout

__all__ = ["warm_kernels", "warm_task", "agent_kinds", "resting_observation"]


def resting_observation(env: Any) -> np.ndarray:
    """An observation of the plant at rest on its reference at ``t = 0`` inside a funnel of
    ±1 rad, shaped as ``env``'s: what a controller's first ``predict`` compiles on, without a
    reset (which would compile the env's kernels: the other process's work)."""
    obs = np.zeros(env.observation_space.shape)
    for joint in range(2):
        obs[..., obs_index(env, f"upper_{joint}")], obs[..., obs_index(env, f"lower_{joint}")] = 1.0, -1.0
    return obs


def _env_and_step(env: Any) -> None:
    rollout(controller_factory("zero")(env), env, seed=0, max_steps=2, record=True)


def _laws(env: Any, names: Sequence[str]) -> None:
    obs = resting_observation(env)
    for name in names:
        try:
            controller_factory(name)(env).predict(obs)
        except Exception:  # noqa: BLE001  (the run reports it in the policy's row)
            pass


def _loops(env: Any, names: Sequence[str], part: int, agents: Sequence[str] = (), load: Any = None) -> None:
    loops: dict[str, Any] = {}
    makers = [controller_factory(name) for name in names]
    if agents and load is not None:
        makers += [lambda env, folder=folder: load(folder, env) for folder in agents]
    for make in makers:
        try:
            fused = make(env).closed_loop(1)
        except Exception:  # noqa: BLE001  (no compiled loop, or a contender that cannot be built)
            continue
        if fused is not None and fused.loop.__name__ != "classical_loop":
            loops.setdefault(fused.loop.__name__, make)
    for make in [loops[k] for k in sorted(loops)][part::2]:
        try:
            rollout(make(env), env, seed=0, max_steps=2, record=True)
        except Exception:  # noqa: BLE001
            pass


def warm_task(task: tuple) -> None:
    """One warm-up task (the module docstring): ``(what, env_id, controller names[, agent
    folders, load_agent])``."""
    what, env_id, names = task[:3]
    env = gym.make(env_id)
    try:
        if what == "env":
            _env_and_step(env)
        elif what == "laws":
            _laws(env, names)
        else:
            _loops(env, names, int(what.removeprefix("loops-")), *task[3:5])
    finally:
        env.close()


def agent_kinds(folders: Sequence[Any]) -> dict[str, tuple[str, ...]]:
    """Per env id, one agent folder of each kind of compiled loop among ``folders`` (plain, and one
    per residual base): what the warm-up compiles the agents' loops on."""
    import json
    from pathlib import Path

    kinds: dict[tuple[str, Any], str] = {}
    for folder in folders:
        try:
            config = json.loads((Path(folder) / "agent.json").read_text())["config"]
            kinds.setdefault((config["env_id"], config.get("residual")), str(folder))
        except (OSError, ValueError, KeyError, TypeError):
            continue  # the run reports a folder that does not load
    out: dict[str, tuple[str, ...]] = {}
    for (env_id, _), folder in sorted(kinds.items(), key=str):
        out[env_id] = (*out.get(env_id, ()), folder)
    return out


def warm_kernels(
    backend: Any,
    env_ids: Sequence[str],
    names: Sequence[str],
    agents: Sequence[Any] = (),
    load_agent: Any = None,
) -> None:
    """The two rounds of the module docstring on ``backend`` (parallel, two workers at least),
    for the controllers ``names`` (the package's; the oracles left out: their solver is not
    numba's, and building one costs seconds) and the trained agents in ``agents`` (folders, read
    by ``load_agent(folder, env)``: the caller's, this wing being below the agents') on the envs
    ``env_ids`` (the first two)."""
    from nsmooth.controllers.oracles import ORACLES

    first, second = env_ids[0], env_ids[1 % len(env_ids)]
    names = tuple(n for n in names if n not in ORACLES)
    kinds = agent_kinds(agents)
    on_first = [f for env_id, fs in kinds.items() if env_id == first for f in fs]
    agents_part = (tuple(on_first), load_agent) if on_first and load_agent is not None else ()
    rounds = (
        [("env", first, names), ("laws", second, names)],
        # the agents' loops on the first env's agents (the loops are the same kernels on either plant)
        [
            ("loops-0", first, names, *agents_part),
            ("loops-1", first if agents_part else second, names, *agents_part),
        ],
    )
    for tasks in rounds:  # the loops compile once the env kernels and the laws are cached
        for _outcome in backend.imap(warm_task, tasks):
            pass
