"""The package's import graph: no module imports one that imports it back."""

from __future__ import annotations

import ast
import pathlib

import pidjax

PACKAGE = pathlib.Path(pidjax.__file__).parent


def imports_of(path: pathlib.Path, modules: set[str]) -> set[str]:
    """The package's modules that ``path`` imports, at any depth of its code
    (a deferred import inside a function closes a cycle as surely)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                found.add(node.module.split(".")[0])
            else:
                # ``from . import rules``: the submodules named.
                found.update(alias.name for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("pidjax."):
            found.add(node.module.split(".")[1])
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[1] for a in node.names if a.name.startswith("pidjax."))
    return found & modules


def test_no_import_cycles():
    modules = {path.stem for path in PACKAGE.glob("*.py") if path.stem != "__init__"}
    graph = {name: imports_of(PACKAGE / f"{name}.py", modules) for name in modules}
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
