"""The paper's comparison: every policy on each plant's paper scenario → tables and figures.

:func:`compare_plant` runs each policy through :func:`nsmooth_envs.evaluation.rollout` (one
episode on the paper scenario, or ``episodes`` randomized plants batched in one vector env) and
returns one row of metrics per policy; :func:`write_results` writes ``table.md``, ``table.csv``,
``metrics.json`` and the figures (matplotlib, Agg backend) for one plant.
"""

from __future__ import annotations

import csv
import io
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from nsmooth.agents.common.contenders import PolicyFactory
from nsmooth.agents.common.output import ProgressBar
from nsmooth.agents.common.stats import iqm
from nsmooth.agents.compare.agent_folders import AgentFactory, seed_groups
from nsmooth_envs.evaluation import Rollout, rollout, violating
from nsmooth_envs.files import atomic_write_text, dumps_json

__all__ = [
    "compare_plant",
    "env_kwargs",
    "write_results",
    "format_table",
    "TABLE_COLUMNS",
    "OUTPUT_FILES",
    "seed_summaries",
    "figure_names",
]


TABLE_COLUMNS = (
    "policy",
    "rate_hz",
    "episodes",
    "violating_episodes",
    "violation_steps",
    "violation_fraction",
    "violation_fraction_ss",
    "first_exit_s",
    "max_xi",
    "rms_e",
    "rms_e_ss",
    "max_abs_e_ss",
    "peak_u",
    "tv_u",
    "failed",
    "error",
)


def _row(name: str, result: Rollout, rate_hz: float) -> dict[str, Any]:
    m = result.metrics
    n = len(m["steps"])

    def per_joint(key: str, reduce=np.nanmean) -> list[float]:
        values = np.asarray(m[key], dtype=np.float64)
        if np.all(np.isnan(values)):
            return [math.nan, math.nan]
        return [float(v) for v in reduce(values, axis=0)]

    exits = m["first_exit_s"]
    return {
        "policy": name,
        "rate_hz": rate_hz,
        "episodes": n,
        "violating_episodes": int(np.sum(violating(m))),
        "violation_steps": float(np.mean(m["violation_steps"])),
        "violation_fraction": float(np.mean(m["violation_fraction"])),
        "violation_fraction_ss": float(np.nanmean(m["violation_fraction_ss"]))
        if np.any(~np.isnan(m["violation_fraction_ss"]))
        else math.nan,
        "first_exit_s": float(np.nanmin(exits)) if np.any(~np.isnan(exits)) else math.nan,
        "max_xi": per_joint("max_xi", np.max),
        "rms_e": per_joint("rms_e"),
        "rms_e_ss": per_joint("rms_e_ss"),
        "max_abs_e_ss": per_joint("max_abs_e_ss", np.nanmax),
        "peak_u": per_joint("peak_u", np.max),
        "tv_u": per_joint("tv_u"),
        "failed": int(np.sum(m["failed"])),
        "error": "; ".join(sorted(set(result.errors.values()))),
    }


def env_kwargs(randomize: float = 0.0, dt: float | None = None, episode_seconds: float | None = None) -> dict:
    """The env kwargs of :func:`compare_plant`'s options (``None``: the env's default), what
    ``nsmooth compare`` checks on each plant's env before any work."""
    kwargs: dict[str, Any] = {"param_spread": float(randomize)}
    if dt is not None:
        kwargs["dt"] = float(dt)
    if episode_seconds is not None:
        kwargs["episode_seconds"] = float(episode_seconds)
    return kwargs


def compare_plant(
    env_id: str,
    policies: dict[str, PolicyFactory],
    *,
    episodes: int = 1,
    randomize: float = 0.0,
    seed: int = 0,
    dt: float | None = None,
    transient: float = 2.0,
    record: bool = True,
    progress: bool | None = None,
    episode_seconds: float | None = None,
) -> tuple[list[dict[str, Any]], dict[str, Rollout]]:
    """Run every policy on ``env_id``'s paper scenario.

    :param episodes: episodes per policy, batched through one vector env of that size
    :param randomize: ``param_spread`` of the true plants (0: the nominal plant every episode)
    :param seed: reset seed (episode ``k`` uses ``seed + k``)
    :param dt: control period (default: the env's)
    :param record: keep traces for the figures (only for single-episode runs)
    :param episode_seconds: episode length (default: the env's)
    :return: the table rows and each policy's :class:`~nsmooth_envs.evaluation.Rollout`
    """
    kwargs = env_kwargs(randomize, dt, episode_seconds)
    options = {"transient": transient, "record": record and episodes == 1}
    by_name: dict[str, dict[str, Any]] = {}
    results: dict[str, Rollout] = {}
    run = _Run(env_id, int(episodes), seed, kwargs, options, progress)
    for names in _batches(policies):
        if len(names) > 1:
            ran = _run_group(run, names, policies)
        else:
            ran = _run_one(run, names[0], policies[names[0]])
        for name, (row, result) in ran.items():
            by_name[name], results[name] = row, result
    rows = [by_name[name] for name in policies if name in by_name]
    return rows + seed_summaries(rows), results


def _batches(policies: dict[str, PolicyFactory]) -> list[list[str]]:
    """The rows' runs: the seeds of one trained agents' group together (:class:`AgentFactory`),
    every other policy alone, in the order of their first row."""
    batches: dict[Any, list[str]] = {}
    for name, factory in policies.items():
        group = getattr(factory, "group", None) if isinstance(factory, AgentFactory) else None
        batches.setdefault(name if group is None else ("group", group), []).append(name)
    return list(batches.values())


class _Run(NamedTuple):
    """What every row of one :func:`compare_plant` call runs on."""

    env_id: str
    episodes: int
    seed: int
    kwargs: dict[str, Any]  # the env's (env_kwargs)
    options: dict[str, Any]  # rollout's
    progress: bool | None


def _run_one(run: _Run, name: str, factory: PolicyFactory) -> dict[str, tuple[dict[str, Any], Rollout]]:
    """One policy's row and rollout (none for a policy whose optional dependency is missing)."""
    env_id, episodes, seed, kwargs, options, progress = run
    env = gym.make(env_id, **kwargs) if episodes == 1 else gym.make_vec(env_id, int(episodes), **kwargs)
    bar = ProgressBar(env.unwrapped.episode_steps, f"{env_id} {name}", progress)
    tick = bar.update
    try:
        policy = factory(env)
        rate = getattr(policy, "control_rate_hz", 1.0 / env.unwrapped.dt)
        result = rollout(policy, env, seed=seed, progress=lambda k, _t, tick=tick: tick(k), **options)
    except ImportError as exc:  # an optional dependency missing: no row, a note
        print(f"({name} not compared: {exc})", file=sys.stderr)
        return {}
    except Exception as exc:  # a policy that cannot even be built: its row says why
        result = Rollout(_empty_metrics(int(episodes)), errors={0: f"{type(exc).__name__}: {exc}"})
        rate = 1.0 / env.unwrapped.dt
    finally:
        bar.close()
        env.close()
    return {name: (_row(name, result, rate), result)}


def _run_group(
    run: _Run, names: list[str], policies: dict[str, PolicyFactory]
) -> dict[str, tuple[dict[str, Any], Rollout]]:
    """The seeds of one agents' group in one stacked rollout
    (:func:`~nsmooth.agents.compare.stacked.rollout_stacked`): each seed's row and rollout as its
    own rollout gives them."""
    from nsmooth.agents.compare.stacked import rollout_stacked

    env_id, episodes, seed, kwargs, options, progress = run

    head = policies[names[0]].group  # type: ignore[attr-defined]
    probe = gym.make(env_id, **kwargs).unwrapped  # the episode's length and period
    steps, dt = probe.episode_steps, float(probe.dt)
    bar = ProgressBar(steps, f"{env_id} {head} ({len(names)} seeds)", progress)
    tick = bar.update
    try:
        ran = rollout_stacked(
            env_id,
            [policies[n] for n in names],
            episodes=int(episodes),
            seed=seed,
            env_kwargs=kwargs,
            progress=lambda k, _t: tick(k),
            **options,
        )
    except ImportError as exc:
        print(f"({head} not compared: {exc})", file=sys.stderr)
        return {}
    finally:
        bar.close()
    out = {}
    for name, (policy, result) in zip(names, ran, strict=True):
        if policy is None:  # its factory raised: its row says why
            error = f"{type(result).__name__}: {result}"
            result = Rollout(_empty_metrics(int(episodes)), errors={0: error})
            rate = 1.0 / dt
        else:
            rate = getattr(policy, "control_rate_hz", 1.0 / dt)
        out[name] = (_row(name, result, rate), result)
    return out


WORST_OF_A_FAILED_SEED = {
    "violation_fraction": 1.0,
    "violation_fraction_ss": 1.0,
    "max_xi": math.inf,
    "rms_e": math.inf,
    "rms_e_ss": math.inf,
    "max_abs_e_ss": math.inf,
    "violation_steps": math.inf,
    "first_exit_s": 0.0,
}
"""What the cells of a seed whose episode failed (fell, blew up, or whose policy could not be
built or raised) count as in its group's IQM, whatever the seed measured over the steps it lived:
a fall must never read better than a working seed (a seed that fell after 0.4 s has few violating
steps and a low violation fraction because it lived few steps)."""
COUNT_COLUMNS = ("episodes", "violating_episodes", "failed")
"""Cells a group row adds up over its seeds (the others are the IQM over seeds)."""
EFFORT_COLUMNS = ("peak_u", "tv_u")
"""Cells of a failed seed left out of its group's IQM (an effort is neither better nor worse)."""


def seed_summaries(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For trained agents with two or more seeds
    (:func:`~nsmooth.agents.compare.agent_folders.seed_groups`): one row ``<group> IQM (k seeds)``
    per group: the episode counts added up, every other numeric cell the IQM over the
    seeds (:func:`iqm`), a failed seed's cells (and any seed's missing one) counting as the worst
    value (:data:`WORST_OF_A_FAILED_SEED`; its efforts left out, :data:`EFFORT_COLUMNS`), the rate
    the group's. Every seed keeps its own row; there is no "best seed" row (the
    reporting bias rliable's guidance warns against)."""
    by_name = {r["policy"]: r for r in rows}
    out = []
    for head, names in seed_groups(list(by_name)).items():
        if len(names) < 2:
            continue
        members = [by_name[n] for n in names]
        failed = np.array([m["failed"] > 0 for m in members])
        rates = [m["rate_hz"] for m, f in zip(members, failed, strict=True) if not f]
        rates = rates or [members[0]["rate_hz"]]
        row: dict[str, Any] = {
            "policy": f"{head} IQM ({len(members)} seeds)",
            "error": "",
            "rate_hz": max(set(rates), key=rates.count),
        }  # the group's rate, not an IQM
        for c in TABLE_COLUMNS:
            if c in ("policy", "error", "rate_hz"):
                continue
            if c in COUNT_COLUMNS:
                row[c] = sum(m[c] for m in members)
                continue
            values = np.array([m[c] for m in members], dtype=np.float64)
            rows_failed = failed.reshape((-1,) + (1,) * (values.ndim - 1))
            if c in WORST_OF_A_FAILED_SEED:
                values = np.where(rows_failed, WORST_OF_A_FAILED_SEED[c], values)
                if c != "first_exit_s":
                    values = np.where(np.isnan(values), WORST_OF_A_FAILED_SEED[c], values)
            if c == "first_exit_s":  # never left the funnel: later than any exit
                values = np.where(np.isnan(values), math.inf, values)
            if c in EFFORT_COLUMNS and not failed.all():
                values = values[~failed]
            cell = np.array([iqm(col) for col in values.T]) if values.ndim == 2 else np.array(iqm(values))
            if c == "first_exit_s":
                cell = np.where(np.isinf(cell), math.nan, cell)
            row[c] = cell.tolist()
        out.append({c: row[c] for c in TABLE_COLUMNS})
    return out


def _empty_metrics(n: int) -> dict[str, np.ndarray]:
    nan2 = np.full((n, 2), np.nan)
    return {
        "rms_e": nan2,
        "rms_e_ss": nan2,
        "max_abs_e_ss": nan2,
        "max_xi": nan2,
        "violation_steps": np.zeros(n, int),
        "violation_fraction": np.full(n, np.nan),
        "violation_fraction_ss": np.full(n, np.nan),
        "first_exit_s": np.full(n, np.nan),
        "failed": np.ones(n, bool),
        "rms_u": nan2,
        "tv_u": nan2,
        "peak_u": nan2,
        "steps": np.zeros(n, int),
        "seconds": np.zeros(n),
        "termination_reason": np.full(n, "policy error", dtype=object),
    }


def _cell(value: Any) -> str:
    if isinstance(value, list):
        return " ".join(_cell(v) for v in value)
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        if value == 0 or 1e-3 <= abs(value) < 1e4:
            return f"{value:.4g}"
        return f"{value:.2e}"
    return str(value)


def format_table(rows: Sequence[dict[str, Any]], markdown: bool = False) -> str:
    """Aligned plain text (or Markdown) table of the rows; per-joint cells read ``joint1 joint2``."""
    columns = [c for c in TABLE_COLUMNS if c != "error" or any(r["error"] for r in rows)]
    cells = [[_cell(r[c]) for c in columns] for r in rows]
    widths = [max([len(c), *(len(row[k]) for row in cells)]) for k, c in enumerate(columns)]
    if markdown:
        lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in cells]
        return "\n".join(lines)
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True))]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join(lines)


OUTPUT_FILES = (
    "table.md",
    "table.csv",
    "metrics.json",
    "tracking.png",
    "torque.png",
    "headline.png",
    "montecarlo.png",
)
"""Every file :func:`write_results` can write into a plant's folder."""


def write_results(
    out: Path,
    env_id: str,
    rows: list[dict[str, Any]],
    results: dict[str, Rollout],
    meta: dict[str, Any],
    figures: bool = True,
) -> list[Path]:
    """Write the table (Markdown, CSV), the metrics (JSON) and (``figures``) the figures, each
    atomically; remove what an earlier run left there that this one does not write (e.g. a
    ``montecarlo.png`` beside a single-episode table). Return the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "table.md", out / "table.csv", out / "metrics.json"]
    header = (
        f"# {env_id}: {meta['scenario']}\n\nPer-joint cells read `joint 1  joint 2`; "
        "`max_xi` ≥ 1 means the error left the funnel; `rms_e_ss`, `max_abs_e_ss` are after "
        f"t = {meta['transient']} s. Produced by `{meta['command']}`.\n\n"
    )
    atomic_write_text(written[0], header + format_table(rows, markdown=True) + "\n")
    buf = io.StringIO()
    writer = csv.writer(buf)
    flat_cols = []
    for c in TABLE_COLUMNS:
        flat_cols += [f"{c}_1", f"{c}_2"] if isinstance(rows[0][c], list) else [c]
    writer.writerow(flat_cols)
    for r in rows:
        writer.writerow([x for c in TABLE_COLUMNS for x in (r[c] if isinstance(r[c], list) else [r[c]])])
    atomic_write_text(written[1], buf.getvalue())
    per_episode = {
        name: {k: np.asarray(v).tolist() for k, v in res.metrics.items()} for name, res in results.items()
    }
    atomic_write_text(
        written[2], dumps_json({"env": env_id, **meta, "rows": rows, "episodes": per_episode}, indent=1)
    )
    if figures:
        written += _write_figures(out, env_id, rows, results, meta)
    for name in OUTPUT_FILES:
        if out / name not in written:
            (out / name).unlink(missing_ok=True)  # stale: an earlier run's
    return written


def figure_names(rows: list[dict[str, Any]], results: dict[str, Rollout]) -> list[str]:
    """The policies the figures draw: every controller and, of trained agents with several seeds,
    each group's median seed (ranked by failed episodes, then the steady-state violating share,
    then the steady-state RMS; of an even count the worse of the middle two): a representative, never the
    best (the table has every seed and the group's IQM)."""
    by_name = {r["policy"]: r for r in rows}

    def rank(name: str) -> tuple[float, float, float]:
        r = by_name[name]
        frac = r["violation_fraction_ss"]
        rms = float(np.sum(r["rms_e_ss"]))
        return (float(r["failed"]), 1.0 if math.isnan(frac) else frac, math.inf if math.isnan(rms) else rms)

    chosen = []
    for members in seed_groups(list(results)).values():
        if len(members) == 1:
            chosen += members
        else:
            ranked = (
                sorted(members, key=lambda n: (rank(n), n))
                if all(n in by_name for n in members)
                else sorted(members)
            )
            chosen.append(ranked[len(ranked) // 2])
    return chosen


def _write_figures(
    out: Path, env_id: str, rows: list[dict[str, Any]], results: dict[str, Rollout], meta: dict[str, Any]
) -> list[Path]:
    from nsmooth.agents.compare import figures

    written = []
    if any(res.traces for res in results.values()):
        written += figures.paper_figures(out, env_id, results, figure_names(rows, results), rows, meta)
    if meta.get("episodes", 1) > 1:
        from nsmooth.agents.compare.montecarlo import montecarlo_figure

        written.append(montecarlo_figure(out, env_id, results, meta))
    return written
