"""The layout's rules (docs/design.md#layout), read from the source: imports point one way (the
packages, and the wings of ``agents/``), no module imports itself back through others, a private
name stays in its module, modules and functions fit a reader, compiled functions take few
parameters."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
FOLDERS = {"nsmooth_envs": "nsmooth_envs", "controllers": "nsmooth.controllers", "agents": "nsmooth.agents"}
"""Each folder of the repository and the name it installs as (pyproject.toml's package-dir)."""
PACKAGES = tuple(FOLDERS)
MAX_LINES = 80
MAX_MODULE_LINES = 500
MAX_CLI_LINES = 200
MAX_KERNEL_PARAMETERS = 12
_JIT = {"jit", "jit_inline", "jit_threads", "njit"}
WING_LEVELS = {"cli": 3, "__main__": 4, "compare": 2, "benchmark": 2, "sweep": 2, "rl": 1, "common": 0}
"""The wings of ``agents/`` from the top down: a wing imports only wings below it (the applications
``compare``, ``benchmark``, ``sweep`` none of each other; ``rl`` no application; ``common`` no wing)."""


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _name(path: Path) -> str:
    """The import name of the module in ``path``."""
    folder, *rest = path.relative_to(ROOT).with_suffix("").parts
    return ".".join([FOLDERS[folder], *rest]).removesuffix(".__init__")


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every import in ``path`` (function-level ones too), relative ones made
    absolute, in import names."""
    tree = ast.parse(path.read_text())
    name = _name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([node.module] if node.module else []))
            out.append((base, [alias.name for alias in node.names]))
    return out


def _ours(module: str) -> bool:
    return module == "nsmooth_envs" or module.startswith(("nsmooth_envs.", "nsmooth."))


@pytest.mark.parametrize(
    "package, forbidden",
    [
        ("nsmooth_envs", ("nsmooth", "torch", "stable_baselines3", "matplotlib")),
        ("controllers", ("nsmooth.agents", "torch", "stable_baselines3")),
    ],
)
def test_imports_point_one_way(package, forbidden):
    bad = [
        (p.relative_to(ROOT), module)
        for p in _modules(package)
        for module, _ in _imports(p)
        if any(module == f or module.startswith(f + ".") for f in forbidden)
    ]
    assert not bad


def _wing(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if parts[:2] == ["nsmooth", "agents"] and len(parts) > 2 else None


def test_the_wings_of_agents_import_only_downward():
    """``cli`` → the applications (``compare``, ``benchmark``, ``sweep``) → ``rl`` → ``common``."""
    wings = {p.parent.name for p in (ROOT / "agents").glob("*/__init__.py")}
    assert wings == {w for w, level in WING_LEVELS.items() if level in (0, 1, 2)}  # every wing has a level
    bad = []
    for path in _modules("agents"):
        here = _wing(_name(path))
        for module, names in _imports(path):
            targets = [module] if _wing(module) else [f"{module}.{n}" for n in names]
            for target in targets:
                there = _wing(target)
                if there and there != here and WING_LEVELS[there] >= WING_LEVELS[here]:
                    bad.append((str(path.relative_to(ROOT)), target))
    assert not bad


def test_no_import_circle():
    """No module reaches itself through the imports of the three packages (function-level ones
    included: a circle there still ties the modules together)."""
    graph: dict[str, set[str]] = {}
    names = {_name(p) for package in PACKAGES for p in _modules(package)}
    for package in PACKAGES:
        for path in _modules(package):
            edges = set()
            for module, imported in _imports(path):
                for target in (module, *(f"{module}.{n}" for n in imported)):
                    if target in names and target != _name(path):
                        edges.add(target)
            graph[_name(path)] = edges
    # a package's __init__ importing its own submodules is not a circle of modules: drop parent edges
    graph = {m: {t for t in e if not m.startswith(t + ".")} for m, e in graph.items()}
    circles, state = [], dict.fromkeys(graph, 0)

    def visit(node: str, trail: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph[node]):
            if state[nxt] == 1:
                circles.append(trail[trail.index(nxt) :] + [nxt] if nxt in trail else [node, nxt])
            elif state[nxt] == 0:
                visit(nxt, trail + [nxt])
        state[node] = 2

    for node in sorted(graph):
        if state[node] == 0:
            visit(node, [node])
    assert not circles


def test_modules_fit_a_reader():
    long = [
        (str(p.relative_to(ROOT)), n)
        for package in PACKAGES
        for p in _modules(package)
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    ]
    assert not long
    cli = ROOT / "agents" / "cli.py"
    assert len(cli.read_text().splitlines()) <= MAX_CLI_LINES  # the parser and the dispatch only


def test_no_private_name_is_imported_across_modules():
    """A private name stays in its module; a private module (``plants/_base.py``) serves its own
    package only."""
    bad = []
    for package in PACKAGES:
        for path in _modules(package):
            here = _name(path) if path.name == "__init__.py" else _name(path).rpartition(".")[0]
            for module, names in _imports(path):
                if not _ours(module):
                    continue
                parts = module.split(".")
                private_module = any(p.startswith("_") for p in parts) and ".".join(parts[:-1]) != here
                private_names = [n for n in names if n.startswith("_")]
                if private_module or private_names:
                    bad.append((str(path.relative_to(ROOT)), module, private_names))
    assert not bad


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            yield node


def _decorators(node) -> set[str]:
    names = set()
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        names.add(target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", ""))
    return names


def test_no_function_is_longer_than_a_screen():
    long = [
        (str(p.relative_to(ROOT)), f.name, f.end_lineno - f.lineno + 1)
        for package in PACKAGES
        for p in _modules(package)
        for f in _functions(p)
        if f.end_lineno - f.lineno + 1 > MAX_LINES
    ]
    assert not long


def test_compiled_functions_take_few_parameters():
    """More than 12 only where the docstring says why, in a paragraph "Flat parameters: ..."."""
    many = [
        (str(p.relative_to(ROOT)), f.name, len(f.args.args))
        for package in PACKAGES
        for p in _modules(package)
        for f in _functions(p)
        if _decorators(f) & _JIT
        and len(f.args.args) > MAX_KERNEL_PARAMETERS
        and "Flat parameters: " not in (ast.get_docstring(f) or "")
    ]
    assert not many
