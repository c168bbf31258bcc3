"""The package's import graph: the layers import one way, down, and no
module imports one that imports it back."""

from __future__ import annotations

import ast
import pathlib

import pidjax

PACKAGE = pathlib.Path(pidjax.__file__).parent
# Each layer may import those below it and its own modules; the leaf
# argument checks are shared by all.
LAYERS = (
    ("_checks", "cache"),
    ("models",),
    ("sim",),
    ("analysis", "rules", "benchmarks", "identification"),
    ("optim",),
    ("tuning", "paper"),
    ("scale",),
    ("studies",),
    ("_cli", "internal"),
)
RANK = {unit: rank for rank, units in enumerate(LAYERS) for unit in units}


def modules() -> dict[str, pathlib.Path]:
    """Every module of the package by dotted name below ``pidjax``, the
    package's own ``__init__`` aside."""
    found = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        if parts == ("__init__",):
            continue
        found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imports_of(path: pathlib.Path, known: set[str]) -> set[str]:
    """The package's modules that ``path`` imports, at any depth of its code
    (a deferred import inside a function closes a cycle as surely)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        names = []
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.name}: relative import; the package imports by absolute names"
            module = node.module or ""
            names = [module] + [f"{module}.{alias.name}" for alias in node.names]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        for name in names:
            if name.startswith("pidjax."):
                dotted = name[len("pidjax.") :]
                if dotted in known:
                    found.add(dotted)
        if isinstance(node, ast.ImportFrom) and node.module == "pidjax":
            found.update(alias.name for alias in node.names if alias.name in known)
    return found


def _unit(module: str) -> str:
    return module.split(".")[0]


def test_every_module_has_a_layer():
    assert {_unit(m) for m in modules()} <= set(RANK)


def test_layers_import_only_downwards():
    known = set(modules())
    upward = []
    for name, path in sorted(modules().items()):
        for imported in sorted(imports_of(path, known)):
            if RANK[_unit(imported)] > RANK[_unit(name)]:
                upward.append(f"{name} -> {imported}")
    assert not upward, "upward imports: " + ", ".join(upward)


def test_no_import_cycles():
    known = set(modules())
    graph = {name: imports_of(path, known) for name, path in modules().items()}
    done, active = set(), []

    def visit(name):
        if name in active:
            cycle = active[active.index(name) :] + [name]
            raise AssertionError("import cycle: " + " -> ".join(cycle))
        if name in done:
            return
        active.append(name)
        for imported in sorted(graph[name]):
            visit(imported)
        active.pop()
        done.add(name)

    for name in sorted(graph):
        visit(name)
