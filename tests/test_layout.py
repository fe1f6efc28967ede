"""The layout's rules (DESIGN §1), read from the source: imports point one way, a private name
stays in its module, functions fit on a screen, compiled functions take few parameters."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PACKAGES = ("nsmooth_envs", "controllers", "agents")
MAX_LINES = 80
MAX_KERNEL_PARAMETERS = 12
_JIT = {"jit", "jit_inline", "jit_threads", "njit"}


def _modules(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _imports(path: Path) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every import in ``path``, relative ones made absolute."""
    tree = ast.parse(path.read_text())
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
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


@pytest.mark.parametrize("package, forbidden", [
    ("nsmooth_envs", ("controllers", "agents", "torch", "stable_baselines3", "matplotlib")),
    ("controllers", ("agents", "torch", "stable_baselines3")),
])
def test_imports_point_one_way(package, forbidden):
    bad = [(p.relative_to(ROOT), module) for p in _modules(package) for module, _ in _imports(p)
           if module.split(".")[0] in forbidden]
    assert not bad


def test_no_private_name_is_imported_across_modules():
    """A private name stays in its module; a private module (``plants/_base.py``) serves its own
    package only."""
    bad = []
    for package in PACKAGES:
        for path in _modules(package):
            here = ".".join(path.relative_to(ROOT).parts[:-1])
            for module, names in _imports(path):
                if module.split(".")[0] not in PACKAGES:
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
    long = [(str(p.relative_to(ROOT)), f.name, f.end_lineno - f.lineno + 1) for package in PACKAGES
            for p in _modules(package) for f in _functions(p) if f.end_lineno - f.lineno + 1 > MAX_LINES]
    assert not long


def test_compiled_functions_take_few_parameters():
    """More than 12 only where the docstring says why, in a paragraph "Flat parameters: ..."."""
    many = [(str(p.relative_to(ROOT)), f.name, len(f.args.args)) for package in PACKAGES
            for p in _modules(package) for f in _functions(p)
            if _decorators(f) & _JIT and len(f.args.args) > MAX_KERNEL_PARAMETERS
            and "Flat parameters: " not in (ast.get_docstring(f) or "")]
    assert not many
