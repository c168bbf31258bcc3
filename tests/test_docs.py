"""The documentation's examples run: every ```python block of README.md, and
every ```python block of the docs/ pages whose first line is not the marker
``# not run`` (the pages mark so, with the reason, the blocks that take more
than about 20 s), each in a fresh namespace, in a temporary folder. The API
reference (docs/reference/) documents every name of ``pidjax.__all__``."""

import ast
import inspect
import pathlib
import re
import textwrap

import matplotlib
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOT_RUN = "# not run"
# A fenced block, also one indented in a list item: its closing fence at the
# opening fence's indentation.
FENCE = re.compile(r"^(?P<indent>[ \t]*)```python[ \t]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$", re.M | re.S)


def _blocks(text):
    """The ```python blocks of a Markdown ``text``, in order, dedented."""
    return [textwrap.dedent(match["body"]) for match in FENCE.finditer(text)]


def _runs(block):
    return not block.lstrip("\n").startswith(NOT_RUN)


def _examples():
    """(file, block number, source) of every block to run; the numbers count
    every ```python block of the file, run or not, from 0."""
    examples = [("README.md", number, block) for number, block in enumerate(_blocks((ROOT / "README.md").read_text()))]
    for page in sorted((ROOT / "docs").rglob("*.md")):
        blocks = enumerate(_blocks(page.read_text()))
        examples += [(page.relative_to(ROOT).as_posix(), number, block) for number, block in blocks if _runs(block)]
    return examples


EXAMPLES = _examples()


def _not_run():
    """(file, block number, source) of every docs/ block marked not run."""
    found = []
    for page in sorted((ROOT / "docs").rglob("*.md")):
        blocks = enumerate(_blocks(page.read_text()))
        found += [(page.relative_to(ROOT).as_posix(), number, block) for number, block in blocks if not _runs(block)]
    return found


NOT_RUN_EXAMPLES = _not_run()


def _pidjax_target(node):
    """The object ``pidjax.a.b`` that an expression names, or None."""
    import pidjax

    names = []
    while isinstance(node, ast.Attribute):
        names.append(node.attr)
        node = node.value
    if not (isinstance(node, ast.Name) and node.id == "pidjax"):
        return None
    target = pidjax
    for name in reversed(names):
        target = getattr(target, name)  # an AttributeError names what the docs call that pidjax lacks
    return target


def test_blocks_are_found_and_marked():
    text = "\n".join(
        [
            "```python",
            "x = 1",
            "```",
            "```bash",
            "echo not python",
            "```",
            "- a list item:",
            "",
            "    ```python",
            "    # not run: slow",
            "    y = 2",
            "    ```",
        ]
    )
    blocks = _blocks(text)
    assert blocks == ["x = 1\n", "# not run: slow\ny = 2\n"]
    assert [_runs(block) for block in blocks] == [True, False]
    assert any(path == "README.md" for path, _, _ in EXAMPLES)


@pytest.mark.parametrize(("path", "number", "source"), EXAMPLES, ids=[f"{p}-block{n}" for p, n, _ in EXAMPLES])
def test_example_runs(path, number, source, tmp_path, monkeypatch):
    matplotlib.use("Agg")
    monkeypatch.chdir(tmp_path)  # an example may write files
    exec(compile(source, f"{path} block {number}", "exec"), {"__name__": "__main__"})


@pytest.mark.parametrize(
    ("path", "number", "source"), NOT_RUN_EXAMPLES, ids=[f"{p}-block{n}" for p, n, _ in NOT_RUN_EXAMPLES]
)
def test_example_not_run_matches_the_api(path, number, source):
    """A block too slow to run still compiles, names only what pidjax has,
    and calls each pidjax function with arguments its signature takes."""
    tree = ast.parse(source, f"{path} block {number}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            _pidjax_target(node)
        if not isinstance(node, ast.Call):
            continue
        target = _pidjax_target(node.func)
        if target is None or not callable(target) or any(isinstance(a, ast.Starred) for a in node.args):
            continue
        keywords = {k.arg: None for k in node.keywords if k.arg is not None}
        inspect.signature(target).bind_partial(*([None] * len(node.args)), **keywords)


def test_reference_documents_every_public_name():
    """Every name of ``pidjax.__all__``, and the semi-public namespace."""
    import pidjax

    pages = "\n".join(page.read_text() for page in sorted((ROOT / "docs" / "reference").glob("*.md")))
    documented = re.findall(r"^::: pidjax\.(\w+)[ \t]*$", pages, re.M)
    assert sorted(documented) == sorted([*pidjax.__all__, "internal"])
