"""mkdocs hooks (mkdocs.yml ``hooks:``): the pages' generated parts and the docstring check.

Generated parts are written in a page as ``<!-- nsmooth: NAME ARGS -->`` and replaced at build
time from the code, so they cannot go stale: the CLI reference from ``nsmooth.agents.cli``'s argparse
parser, the env cards' tables from ``nsmooth_envs.task`` and the plant specs, and their manual
sections from ``TrackingEnv``'s docstring (the env card of docs/design.md#style). A marker this file does
not know, or a source that no longer parses as expected (an observation table whose names are
not ``OBS_PER_JOINT``, an info key the manual does not describe), fails the build.

The tables of results are the other kind of generated part: written into the pages (and the
README) between ``<!-- generated: NAME -->`` and ``<!-- /generated -->`` by ``docs/generate.py``
from the result files, and committed; a page whose block differs from what the files generate
now fails the build (so does ``tests/test_generated.py``).

:func:`undocumented` lists the public functions, classes and methods without a docstring
(read from the sources with ``ast``: nothing imported); the build warns for each (so a strict
build fails) and ``tests/test_docs.py`` asserts the list is empty even where mkdocs is absent.
Nothing here is imported by the packages.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import importlib
import importlib.util
import inspect
import logging
import re
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("nsmooth_envs", "controllers", "agents")
MARKER = re.compile(r"<!--\s*nsmooth:\s*(?P<name>[\w-]+)(?P<args>[^>]*?)\s*-->")
log = logging.getLogger("mkdocs.hooks.nsmooth")

# Public members documented elsewhere than in their own docstring, or pending in a file that
# another change is editing. Each entry says why; remove it once the docstring is written.
PENDING: dict[str, str] = {}


# --- the docstring check ------------------------------------------------------------------------


def _declared_all(tree: ast.Module) -> set[str] | None:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__all__" for t in node.targets):
            return set(ast.literal_eval(node.value))
    return None


def _is_accessor(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """A property's setter or deleter (``@x.setter``): documented by its getter."""
    return any(isinstance(d, ast.Attribute) and d.attr in ("setter", "deleter") for d in node.decorator_list)


def _public_modules(root: Path = ROOT) -> Iterator[tuple[str, Path]]:
    """``(dotted name, file)`` of every public module of the packages (no ``_``-prefixed part)."""
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if any(p.startswith("_") and p not in ("__init__", "__main__") for p in parts):
                continue
            yield ".".join(p for p in parts if p != "__init__"), path


def undocumented(root: Path = ROOT) -> list[str]:
    """Public modules, functions, classes and methods of the packages that have no docstring.

    Public as mkdocstrings and ``from m import *`` read it: a module's ``__all__`` if it has
    one, else every name without a leading underscore; in a public class, every method and
    property without one. :data:`PENDING` entries are left out.
    """
    missing = []
    for module, path in _public_modules(root):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        if ast.get_docstring(tree) is None:
            missing.append(module)
        exported = _declared_all(tree)
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                continue
            if node.name not in exported if exported is not None else node.name.startswith("_"):
                continue
            if ast.get_docstring(node) is None:
                missing.append(f"{module}.{node.name}")
            if isinstance(node, ast.ClassDef):
                missing += [
                    f"{module}.{node.name}.{m.name}"
                    for m in node.body
                    if isinstance(m, ast.FunctionDef | ast.AsyncFunctionDef)
                    and not m.name.startswith("_")
                    and ast.get_docstring(m) is None
                    and not _is_accessor(m)
                ]
    return [name for name in missing if name not in PENDING]


# --- helpers for the generated parts ------------------------------------------------------------


def _markdown(text: str, module: str, cls: type | None = None) -> str:
    """A docstring's reST-isms as Markdown (``docs/griffe_roles.py``, as in the API pages); a
    role's name without a module is looked up in ``cls`` (a method's docstring may name its
    siblings), then in ``module``, as Python would."""
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        from griffe_roles import markdown_docstring
    finally:
        sys.path.pop(0)
    namespace = vars(importlib.import_module(module))

    def resolve(target: str) -> str:
        if "." in target:
            return target
        if cls is not None and hasattr(cls, target):
            return f"{cls.__module__}.{cls.__qualname__}.{target}"
        obj = namespace.get(target)
        if obj is None:
            return f"{module}.{target}"
        if inspect.ismodule(obj):
            return obj.__name__
        return f"{getattr(obj, '__module__', module)}.{getattr(obj, '__qualname__', target)}"

    return markdown_docstring(text, resolve)


def _sections(doc: str) -> dict[str, str]:
    """A manual-style docstring's ``## Heading`` sections, by heading."""
    parts = re.split(r"^## (.+)$", inspect.cleandoc(doc), flags=re.MULTILINE)
    return {title.strip(): body.strip() for title, body in zip(parts[1::2], parts[2::2], strict=True)}


def _field_docs(cls: type) -> dict[str, str]:
    """The ``:param name: text`` lines of a class docstring, by name (continuations joined)."""
    fields: dict[str, str] = {}
    name = None
    for line in inspect.cleandoc(cls.__doc__ or "").splitlines():
        m = re.match(r":param (\w+):\s*(.*)", line)
        if m:
            name = m[1]
            fields[name] = m[2]
        elif name and line.startswith(" "):
            fields[name] += " " + line.strip()
        else:
            name = None
    return fields


def _table(header: list[str], rows: list[list[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, tuple):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    return str(value)


def _env(env_id: str) -> tuple[Any, Any]:
    """``(registration spec, PlantSpec)`` of a registered env id (no env is built: no kernel is
    compiled for the docs)."""
    import gymnasium as gym

    import nsmooth_envs
    from nsmooth_envs.plants import get_plant

    return gym.spec(env_id), get_plant(nsmooth_envs.plant_of(env_id))


# --- the generated parts ------------------------------------------------------------------------


def env_facts(env_id: str) -> str:
    """The env card's summary table: registration, spaces, timing, funnel, scenario."""
    from nsmooth_envs.env import TrackingEnv
    from nsmooth_envs.task import OBS

    spec, plant = _env(env_id)
    params = plant.params_cls()
    defaults = inspect.signature(TrackingEnv.__init__).parameters
    seconds = defaults["episode_seconds"].default
    funnel = plant.funnel
    rows = [
        ["id", f"`{env_id}` (`gymnasium.make`, `gymnasium.make_vec`)"],
        ["plant", f"`{plant.name}` (`nsmooth_envs.plants.get_plant({plant.name!r})`)"],
        ["entry points", f"`{spec.entry_point}`, vector `{spec.vector_entry_point}`"],
        ["action space", f"`Box(-{params.torque_limit:g}, {params.torque_limit:g}, (2,), float64)`, N·m"],
        ["observation space", f"`Box(-inf, inf, ({OBS.size},), float64)`"],
        ["control period `dt`", f"{plant.dt * 1e3:g} ms, {plant.substeps} RK4 substeps"],
        ["episode", f"{seconds:g} s = {round(seconds / plant.dt)} steps (truncation)"],
        ["termination", f"non-finite state, or a joint past {params.joint_limit:.4g} rad"],
        ["funnel ψ0, ψss (rad)", f"{_fmt(funnel.psi0)}, {_fmt(funnel.psi_ss)}"],
        ["funnel M, a", f"{funnel.M:g}, {funnel.a:g} 1/s"],
        ["initial state", f"q(0) = {_fmt(plant.q0)} rad, q̇(0) = 0"],
        ["paper reference", f"`{plant.reference!r}`"],
        ["randomized by `param_spread`", ", ".join(f"`{f}`" for f in plant.randomized)],
    ]
    return _table(["", ""], rows)


def _flatten_params(obj: Any, prefix: str = "") -> Iterator[tuple[str, Any, str]]:
    docs = _field_docs(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value):
            yield from _flatten_params(value, f"{prefix}{f.name}.")
        else:
            yield f"{prefix}{f.name}", value, docs.get(f.name, "")


def plant_params(env_id: str) -> str:
    """The nominal plant's parameters: field, default (the paper's value or the adopted reading)
    and the field's documentation from its dataclass."""
    _, plant = _env(env_id)
    rows = [
        [f"`{name}`", _fmt(value), _markdown(doc, plant.params_cls.__module__)]
        for name, value, doc in _flatten_params(plant.params_cls())
    ]
    return (
        f"`{plant.params_cls.__module__}.{plant.params_cls.__name__}` (frozen dataclass; "
        "pass a modified copy as `params=`):\n\n" + _table(["field", "default", "meaning"], rows)
    )


def _obs_doc_rows() -> list[tuple[str, str, str]]:
    """``(field, unit, meaning)`` per per-joint field from ``TrackingEnv``'s ``## Observation
    Space`` table, checked against ``OBS_PER_JOINT``."""
    from nsmooth_envs.env import TrackingEnv
    from nsmooth_envs.task import OBS_PER_JOINT

    text = _sections(TrackingEnv.__doc__)["Observation Space"]
    rows = []
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].isdigit():
            rows.append((cells[1].removesuffix("_i"), cells[2], cells[3]))
    names = tuple(r[0] for r in rows)
    if names != OBS_PER_JOINT:
        raise ValueError(
            f"TrackingEnv's Observation Space table names {names}, the code "
            f"(nsmooth_envs.task.OBS_PER_JOINT) {OBS_PER_JOINT}: update the docstring"
        )
    return rows


def obs_table(env_id: str) -> str:
    """Every observation index of ``env_id`` with its name (``nsmooth_envs.task.OBS_NAMES``, what
    ``env.unwrapped.obs_names`` returns), unit and meaning."""
    from nsmooth_envs.task import OBS, OBS_NAMES

    _env(env_id)
    docs = _obs_doc_rows()
    rows = []
    for index, name in enumerate(OBS_NAMES):
        if index == OBS.t:
            rows.append([index, "`t`", "s", "time since reset"])
            continue
        joint, k = divmod(index, OBS.per_joint)
        _, unit, meaning = docs[k]
        meaning = _markdown(meaning, "nsmooth_envs.env")
        rows.append([index, f"`{name}`", unit, f"{meaning} (joint {joint + 1})"])
    return _table(["index", "name", "unit", "meaning"], rows)


def info_table(env_id: str) -> str:
    """The per-step ``info`` keys (``nsmooth_envs.task.INFO_FIELDS``, less the step's own reward
    and status) with their shape and dtype; each must be described in the manual's ``## Info``."""
    from nsmooth_envs.env import TrackingEnv
    from nsmooth_envs.outcome import INFO_ARRAY_KEYS
    from nsmooth_envs.task import INFO_FIELDS, TERMINATION_REASONS

    _env(env_id)
    described = _sections(TrackingEnv.__doc__)["Info"]
    rows = []
    for name, width, writer in INFO_FIELDS:
        if writer != "observe":
            continue  # reward and status leave the block as step()'s return values
        if f"``{name}``" not in described:
            raise ValueError(f"info key {name!r} is not described in TrackingEnv's ## Info section")
        kind = "float64" if name in INFO_ARRAY_KEYS else "bool" if name == "violation" else "float64"
        rows.append([f"`{name}`", "`(2,)`" if width == 2 else "`()`", kind, "reset and every step"])
    reasons = ", ".join(f'`"{r}"`' for r in TERMINATION_REASONS if r)
    rows.append(["`termination_reason`", "`()`", "str", f"steps that terminate: {reasons}"])
    return _table(["key", "shape", "dtype", "present"], rows)


def env_section(title: str) -> str:
    """One ``## title`` section of ``TrackingEnv``'s manual (its docstring), as Markdown."""
    from nsmooth_envs.env import TrackingEnv

    return _markdown(_sections(TrackingEnv.__doc__)[title], "nsmooth_envs.env", TrackingEnv)


def docstring(target: str) -> str:
    """The docstring of ``module:name`` (or a module's, ``module``), as Markdown."""
    module, _, name = target.partition(":")
    if not name:
        return _markdown(inspect.getdoc(importlib.import_module(module)) or "", module)
    obj = getattr(importlib.import_module(module), name)
    return _markdown(inspect.getdoc(obj) or "", module, obj if inspect.isclass(obj) else None)


def controller_table() -> str:
    """Every name ``nsmooth.controllers.available()`` lists, as a table: the paper's variants with their
    configuration (``controllers.VARIANTS``), then the baselines (``controllers.BASELINES``)."""
    from nsmooth import controllers

    rows = []
    for name in controllers.available():
        if name in controllers.VARIANTS:
            lyapunov, approximator, friction, deadzone = controllers.VARIANTS[name]
            rows.append(
                [
                    f"`{name}`",
                    "paper variant",
                    f"`DSC`: {lyapunov}, {approximator}, friction comp. "
                    f"{'yes' if friction else 'no'}, deadzone comp. {'yes' if deadzone else 'no'}",
                ]
            )
        elif name in controllers.TUNED:
            variant = controllers.TUNED[name][0]
            rows.append(
                [
                    f"`{name}`",
                    "paper variant, tuned",
                    f"`{variant}` with its free gains searched on the benchmark's tuning scenario "
                    "([how](benchmark/index.md#tuning))",
                ]
            )
        else:
            from nsmooth.controllers.oracles import ORACLES

            if name in ORACLES:  # built from the env, not a baseline class: its description
                link = "[`nsmooth.controllers.nmpc`][nsmooth.controllers.nmpc]"
                rows.append([f"`{name}`", "oracle", f"{ORACLES[name]} ({link})"])
                continue
            cls = controllers.BASELINES.get(name) or controllers.OURS[name]
            kind = "baseline" if name in controllers.BASELINES else "ours"
            summary = (inspect.getdoc(cls) or "").split("\n\n")[0].replace("\n", " ")
            rows.append(
                [
                    f"`{name}`",
                    kind,
                    f"[`{cls.__name__}`][{cls.__module__}.{cls.__qualname__}]: "
                    + _markdown(summary, cls.__module__),
                ]
            )
    return _table(["name", "kind", "what"], rows)


def contender_list() -> str:
    """Every contender of the benchmark, by kind: the names ``nsmooth.controllers.available()``
    lists and those behind the state estimator
    (:func:`nsmooth.agents.common.contenders.benchmark_names`), then the trained RL agents'
    groups shipped in ``agents/rl/shipped/<plant>/`` (read from the folders: no agent is loaded)."""
    from nsmooth import controllers
    from nsmooth.agents.common.contenders import KF, benchmark_names, how_tuned
    from nsmooth.controllers.oracles import ORACLES

    def kind(name: str) -> str:
        if name.endswith(KF):
            return "behind the state estimator ([estimation](controllers.md#estimation))"
        if name in controllers.VARIANTS:
            return "the paper's variants"
        if name in controllers.TUNED:
            return "the paper's variant with its free gains tuned"
        if name in ORACLES:
            return "oracle (offline, not real time)"
        if name in controllers.OURS:
            return "this project's contender ([why and how](controllers.md#funnel-ct-kf))"
        return "naive references" if how_tuned(name).startswith("naive") else "fielded baselines, tuned"

    groups: dict[str, list[str]] = {}
    for name in benchmark_names():
        groups.setdefault(kind(name), []).append(f"`{name}`")
    lines = [f"* **{title}**: {', '.join(names)}" for title, names in groups.items()]
    shipped = ROOT / "agents" / "rl" / "shipped"
    for plant in sorted(p for p in shipped.iterdir() if p.is_dir()) if shipped.is_dir() else []:
        names = sorted(g.name for g in plant.iterdir() if g.is_dir())
        if names:
            lines.append(
                f"* **trained RL agents, {plant.name}** ([RL baselines](rl.md)): "
                + ", ".join(f"`{n}`" for n in names)
            )
    return "\n".join(lines)


def _capture_parser() -> argparse.ArgumentParser:
    """The ``nsmooth`` parser, as ``nsmooth.agents.cli.main`` builds it (caught at ``parse_args``)."""
    from nsmooth.agents import cli

    class Caught(Exception):
        pass

    original = argparse.ArgumentParser.parse_args

    def catch(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> Any:
        raise Caught(self)

    argparse.ArgumentParser.parse_args = catch  # type: ignore[method-assign]
    try:
        cli.main([])
    except Caught as caught:
        return caught.args[0]
    finally:
        argparse.ArgumentParser.parse_args = original  # type: ignore[method-assign]
    raise RuntimeError("nsmooth.agents.cli.main did not build a parser")


def _option_rows(parser: argparse.ArgumentParser) -> list[list[str]]:
    formatter = parser._get_formatter()
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
            continue
        names = ", ".join(action.option_strings) or action.dest
        if action.option_strings and action.nargs != 0:
            names += " " + (action.metavar or action.dest.upper())
        unset = action.default is None or action.default is False or action.default == argparse.SUPPRESS
        default = "" if unset or not action.option_strings else f"`{action.default}`"
        help_text = formatter._expand_help(action) if action.help else ""
        if action.choices:
            help_text += f" (one of {', '.join(map(str, action.choices))})"
        if action.required and action.option_strings:
            help_text += " **required**"
        rows.append([f"`{names}`", default, help_text])
    return rows


def cli_reference() -> str:
    """``nsmooth`` and each sub-command: usage and every option, from the argparse parser."""
    import os

    os.environ["COLUMNS"] = "100"  # argparse wraps usage lines to the terminal
    parser = _capture_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {choice.dest: choice.help for choice in subs._choices_actions}
    parts = [
        "```text\n" + parser.format_usage().strip() + "\n```",
        _table(["option", "default", "meaning"], _option_rows(parser)),
    ]
    for name, sub in subs.choices.items():
        parts += [
            f"## `nsmooth {name}`",
            (helps.get(name) or "").capitalize() + ".",
            "```text\n" + sub.format_usage().strip() + "\n```",
            _table(["argument", "default", "meaning"], _option_rows(sub)),
        ]
    return "\n\n".join(parts)


GENERATORS: dict[str, Callable[..., str]] = {
    "cli": cli_reference,
    "env-facts": env_facts,
    "plant-params": plant_params,
    "obs-table": obs_table,
    "info-table": info_table,
    "env-section": env_section,
    "docstring": docstring,
    "controllers": controller_table,
    "contender-list": contender_list,
}


def expand(markdown: str) -> str:
    """Every ``<!-- nsmooth: NAME ARGS -->`` marker of a page replaced by its generated part
    (``ValueError`` for a marker no generator knows)."""

    def replace(match: re.Match) -> str:
        name, args = match["name"], match["args"].split(" ", 1)[-1].strip() if match["args"].strip() else ""
        if name not in GENERATORS:
            raise ValueError(f"unknown marker {match[0]!r}; known: {', '.join(GENERATORS)}")
        return GENERATORS[name](args) if args else GENERATORS[name]()

    return MARKER.sub(replace, markdown)


# --- mkdocs events ------------------------------------------------------------------------------

# Files outside docs/ that pages show: (source in the repository, path in the site).
EXTRA_FILES = (
    ("results/compare/pendulum/headline.png", "compare-pendulum-tracking.png"),
    ("results/benchmark/pendulum/heatmap.png", "benchmark/pendulum-heatmap.png"),
    ("results/benchmark/scorbot/heatmap.png", "benchmark/scorbot-heatmap.png"),
    ("examples/quickstart.ipynb", "quickstart.ipynb"),
    ("results/rl/curves-pendulum.png", "rl-curves-pendulum.png"),
    ("results/rl/profiles-pendulum.png", "rl-profiles-pendulum.png"),
    ("results/rl/curves-scorbot.png", "rl-curves-scorbot.png"),
)


_STAGE: list[tempfile.TemporaryDirectory] = []


def import_root(root: Path = ROOT) -> Path:
    """A folder from which this checkout's packages import under their installed names:
    ``nsmooth_envs``, and ``nsmooth/controllers`` / ``nsmooth/agents`` (links to the checkout's
    ``controllers/`` and ``agents/``, which install as ``nsmooth.controllers`` and
    ``nsmooth.agents``). Made once per build in the temp folder, removed when the build ends."""
    if not _STAGE:
        _STAGE.append(tempfile.TemporaryDirectory(prefix="nsmooth-docs-"))
        stage = Path(_STAGE[0].name)
        (stage / "nsmooth").mkdir()
        (stage / "nsmooth_envs").symlink_to(root / "nsmooth_envs", target_is_directory=True)
        for folder in ("controllers", "agents"):
            (stage / "nsmooth" / folder).symlink_to(root / folder, target_is_directory=True)
    return Path(_STAGE[0].name)


def on_config(config: Any) -> Any:
    """Read and import the packages from this checkout (not an installed copy) while building:
    griffe reads them from :func:`import_root` (mkdocstrings' ``paths``), and so does Python."""
    stage = str(import_root())
    if stage not in sys.path:
        sys.path.insert(0, stage)
    handler = config["plugins"]["mkdocstrings"].config["handlers"].setdefault("python", {})
    handler["paths"] = [stage, *handler.get("paths", [])]
    return config


def on_pre_build(config: Any) -> None:
    """Warn (strict: fail) for every public member without a docstring."""
    for name in undocumented():
        log.warning("no docstring: %s (every public function, class and method needs one)", name)


def on_files(files: Any, config: Any) -> Any:
    """Add :data:`EXTRA_FILES` to the site (a missing one fails the build)."""
    from mkdocs.structure.files import File

    for source, dest in EXTRA_FILES:
        path = ROOT / source
        if not path.is_file():
            raise FileNotFoundError(f"{source} (shown by the docs) does not exist")
        files.append(File.generated(config, dest, abs_src_path=str(path)))
    return files


def _generate() -> Any:
    """``docs/generate.py`` (the tables of results, from the result files) as a module, loaded
    from its file once (under a name no installed package has)."""
    name = "nsmooth_docs_generate"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "docs" / "generate.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """Expand the page's markers; warn (strict: fail) where a block of ``docs/generate.py``
    differs from what the result files generate now."""
    generate = _generate()
    where = page.file.src_uri
    if generate.has_generated(markdown) and generate.expand(markdown, ROOT, where) != markdown:
        log.warning("%s: a generated table differs from the result files: run python docs/generate.py", where)
    with contextlib.redirect_stdout(sys.stderr):  # nsmooth.agents.cli may print while building a parser
        return expand(markdown)
