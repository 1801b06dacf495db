"""The tree is the architecture: every import in apest/ goes where docs/architecture.md allows.

The table of docs/architecture.md ("| part | what it is | may import |") is read as
the rule. Every ``import`` and ``from ... import`` in every module of apest/, at
the top and inside functions alike, is an edge from the importing module's part to
the imported module's part; an edge the table does not allow fails, and so does
any import circle between modules. A package's own ``__init__`` re-exporting its
submodules is not an edge of the package to itself.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SRC = REPO / "apest"
DOC = REPO / "docs" / "architecture.md"


def module_name(path: Path, root: Path = REPO) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def part_of(module: str) -> str:
    """``apest.io.codec`` -> ``io``; ``apest.engine`` -> ``engine``; ``apest`` -> ``apest``."""
    pieces = module.split(".")
    return pieces[1] if len(pieces) > 1 else "apest"


def imported(path: Path, known: dict[str, Path], root: Path = REPO) -> Iterator[tuple[int, str]]:
    """(line, module) for every apest module the file imports, wherever the import is."""
    here = module_name(path, root)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "apest":
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, *([base] if base else [])])
            if base.split(".")[0] != "apest":
                continue
            for alias in node.names:  # `from apest.io import codec` imports a module
                sub = f"{base}.{alias.name}"
                yield node.lineno, sub if sub in known else base


def rules() -> dict[str, set[str]]:
    """part -> the parts it may import, from the table of docs/architecture.md."""
    table: dict[str, set[str]] = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\| `apest/([a-z_]+)(?:/|\.py)` \|.*\| (.*) \|$", line)
        if m:
            table[m.group(1)] = set(re.findall(r"`([a-z_]+)`", m.group(2)))
    return table


def edges() -> list[tuple[str, int, str]]:
    known = modules()
    out = []
    for name, path in known.items():
        for line, target in imported(path, known):
            if target != name and not (
                path.name == "__init__.py" and target.startswith(name + ".")
            ):
                out.append((name, line, target))
    return out


def test_the_table_names_every_part_of_the_tree() -> None:
    table = rules()
    parts = {part_of(m) for m in modules()} - {"apest"}
    assert parts == set(table), "docs/architecture.md and apest/ list different parts"
    for part, allowed in table.items():
        assert allowed <= set(table), f"{part} may import parts that do not exist: {allowed}"


def test_every_import_goes_where_the_table_allows() -> None:
    table = rules()
    wrong = [
        f"{src} (line {line}) imports {dst}"
        for src, line, dst in edges()
        if part_of(src) != "apest"
        and part_of(dst) not in {part_of(src), "apest"}
        and part_of(dst) not in table[part_of(src)]
    ]
    assert not wrong, "imports against docs/architecture.md:\n" + "\n".join(wrong)


def test_the_package_root_imports_nothing_of_apest() -> None:
    assert [e for e in edges() if e[0] == "apest"] == []


def test_no_import_circles() -> None:
    graph: dict[str, set[str]] = {m: set() for m in modules()}
    for src, _line, dst in edges():
        graph[src].add(dst)
    circles = strongly_connected(graph)
    assert not circles, "import circles: " + "; ".join(" -> ".join(c) for c in circles)


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The components of more than one module (Tarjan), or of one that imports itself."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


@pytest.mark.parametrize(
    ("graph", "circles"),
    [
        ({"a": {"b"}, "b": {"c"}, "c": set()}, []),
        ({"a": {"b"}, "b": {"c"}, "c": {"a"}}, [["a", "b", "c"]]),
        ({"a": {"a"}}, [["a"]]),
    ],
)
def test_the_circle_finder_finds_circles(
    graph: dict[str, set[str]], circles: list[list[str]]
) -> None:
    assert strongly_connected(graph) == circles


def test_a_forbidden_import_would_be_caught(tmp_path: Path) -> None:
    """An import inside a function, and a relative one, are both seen, and the table
    forbids the core to import io."""
    leak = tmp_path / "apest" / "core" / "leak.py"
    leak.parent.mkdir(parents=True)
    leak.write_text("from . import params\ndef f():\n    from apest.io.codec import j1939_pgn\n")
    known = {"apest.core.params": leak, "apest.io.codec": leak}
    assert list(imported(leak, known, tmp_path)) == [
        (1, "apest.core.params"),
        (3, "apest.io.codec"),
    ]
    assert "io" not in rules()["core"]
