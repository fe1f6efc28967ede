"""The trained agents ``nsmooth compare`` shows: their folders (``--agents``), their rows' labels
and groups of seeds, and a factory per agent (:class:`AgentFactory`)."""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nsmooth.agents.common.contenders import PolicyFactory
from nsmooth.agents.rl.config import AGENTS_ROOT

__all__ = ["AgentFactory", "agent_env_id", "agent_factories", "agent_folders", "seed_groups"]


def _agent_label(rel: Path) -> str:
    """A row label from an agent folder's path: ``…/<group>/s<seed>`` (the recipe's layout)
    reads ``<group> s<seed>``; any other path reads as itself."""
    parts = rel.parts
    if len(parts) >= 2 and parts[-1][:1] == "s" and parts[-1][1:].isdigit():
        return f"{parts[-2]} {parts[-1]}"
    return rel.as_posix()


def agent_env_id(meta: Path) -> str | None:
    """The env id an ``agent.json`` names (``None``: unreadable; loading it says why)."""
    try:
        env_id = json.loads(meta.read_text())["config"]["env_id"]
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError):
        return None
    return env_id if isinstance(env_id, str) else None


def agent_folders(spec: str | None) -> list[tuple[Path, str]]:
    """``(folder, label)`` of every agent ``spec`` names: comma-separated folders, each an agent's
    (its ``agent.json`` inside; labelled by its name) or one holding agents anywhere below
    (labelled by their path under it, :func:`_agent_label`); ``None``: :data:`AGENTS_ROOT` if it
    exists; ``""`` or ``"none"``: no agent. ``ValueError`` for a folder that does not exist
    (checked before any work: ``nsmooth compare`` exits 2)."""
    if spec is None:
        spec = str(AGENTS_ROOT) if AGENTS_ROOT.is_dir() else ""
    if spec.strip().lower() in ("", "none"):
        return []
    found = []
    for item in (p.strip() for p in spec.split(",") if p.strip()):
        root = Path(item)
        try:
            is_agent, is_folder = (root / "agent.json").is_file(), root.is_dir()
        except OSError as exc:  # a name too long, a folder that cannot be read
            raise ValueError(f"--agents {item[:80]}: {exc.strerror or exc}") from None
        if is_agent:
            found.append(
                (
                    root,
                    _agent_label(Path(root.resolve().parent.name, root.resolve().name))
                    if root.resolve().name[1:].isdigit()
                    else root.name,
                )
            )
        elif is_folder:
            found += [
                (meta.parent, _agent_label(meta.parent.relative_to(root)))
                for meta in sorted(root.rglob("agent.json"))
            ]
        else:
            raise ValueError(f"--agents {item}: no such folder")
    rows = [(agent_env_id(folder / "agent.json"), label) for folder, label in found]  # rows per env
    twice = sorted({label for env, label in rows if rows.count((env, label)) > 1})
    if twice:  # two rows of one name in one env's table: one would silently replace the other
        raise ValueError(
            f"--agents {spec}: two agents would both be labelled {', '.join(twice)}; "
            "name folders that hold them apart"
        )
    return found


def rl_installed() -> bool:
    """Whether the ``rl`` extra (stable-baselines3 and torch) is importable."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch"))


def needs_torch(folder: Path) -> bool:
    """Whether the agent in ``folder`` needs torch to act: not when it is an actor-only folder
    (``nsmooth-agent/2``, what is shipped) of an architecture the compiled actor runs
    (:func:`nsmooth.agents.rl.actor.supports`); a folder whose ``agent.json`` does not read is
    left to :func:`~nsmooth.agents.rl.trained.load_agent` to refuse (its row says why)."""
    from nsmooth.agents.rl.actor import supports
    from nsmooth.agents.rl.agent_file import ACTOR_FORMAT

    try:
        meta = json.loads((folder / "agent.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    if not isinstance(meta, dict):
        return False
    spec = meta.get("policy")
    return not (meta.get("format") == ACTOR_FORMAT and isinstance(spec, dict) and supports(spec))


def rl_missing_note(spec: str | None, folders: Sequence[tuple[Path, str]]) -> str | None:
    """The one line saying that the agents ``spec`` names that need torch are not compared without
    the ``rl`` extra (``None`` if there are none or the extra is there)."""
    if rl_installed():
        return None
    missing = [label for folder, label in folders if needs_torch(folder)]
    if not missing:
        return None
    where = spec or AGENTS_ROOT
    return (
        f"({len(missing)} trained agent(s) in {where} need the rl extra, pip install -e '.[rl]': "
        f"not compared: {', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''})"
    )


def agent_factories(spec: str | None, env_id: str) -> dict[str, PolicyFactory]:
    """The trained agents ``spec`` names (:func:`agent_folders`) that were trained on ``env_id``,
    loaded by :func:`nsmooth.agents.rl.trained.load_agent` (no pickle; a folder that fails to load gives a
    failed row that says why); one whose ``agent.json`` names no env is skipped with a note on
    stderr, and without the ``rl`` extra only those that need no torch (:func:`needs_torch`;
    :func:`rl_missing_note` names the others)."""
    folders = agent_folders(spec)
    if not rl_installed():  # the command says so once (:func:`rl_missing_note`)
        folders = [(folder, label) for folder, label in folders if not needs_torch(folder)]
    if not folders:
        return {}
    from nsmooth.agents.rl.trained import load_agent

    found: dict[str, PolicyFactory] = {}
    heads = {n: head for head, names in seed_groups([label for _, label in folders]).items() for n in names}
    for folder, label in folders:
        agent_env = agent_env_id(folder / "agent.json")
        if agent_env is None:
            print(
                f"nsmooth compare: skipping the agent in {folder}: its agent.json names no env id",
                file=sys.stderr,
            )
        elif agent_env == env_id:
            found[label] = AgentFactory(folder, heads[label], load_agent)
    return found


class AgentFactory:
    """``factory(env)``: the trained agent in ``folder`` loaded on ``env``; ``group``: the seeds'
    group it belongs to (:func:`seed_groups`), whose seeds
    :func:`~nsmooth.agents.compare.run.compare_plant` runs in one stacked rollout
    (:mod:`nsmooth.agents.compare.stacked`)."""

    def __init__(self, folder: Path, group: str, load: Any) -> None:
        self.folder, self.group, self._load = folder, group, load

    def __call__(self, env: Any) -> Any:
        return self._load(self.folder, env)


def seed_groups(names: Sequence[str]) -> dict[str, list[str]]:
    """``{head: [names]}`` of trained agents' rows: ``<group> s<seed>`` (the recipe's) or
    ``NAME-s<seed>``; any other name is its own head."""
    groups: dict[str, list[str]] = {}
    for n in names:
        head, sep, seed = n.rpartition(" s")
        if not (sep and seed.isdigit()):
            head, sep, seed = n.rpartition("-s")
        groups.setdefault(head if sep and seed.isdigit() else n, []).append(n)
    return groups
