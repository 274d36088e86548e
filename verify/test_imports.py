"""The repository's import graph, read from the source (ast; nothing is imported): no cycle between its
modules, and common/ never imports papers/ (each chapter plugs into common/ through entry points).

Every import statement counts, at module level or inside a function (a lazy import that closes a circle
still ties the two modules together), except those under ``if TYPE_CHECKING:``, which never run. Importing
``a.b.c`` runs ``a`` and ``a.b`` first, so an import is an edge to each package on the way too, except to the
module's own packages (they are always set up before it: a package that imports its modules, which import
each other through it, is not a cycle)."""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("common", "papers")


def module_files(repo: Path, roots: Iterable[str]) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` file under ``repo/<root>`` (``pkg/__init__.py`` is ``pkg``)."""
    out = {}
    for root in roots:
        for path in sorted((repo / root).rglob("*.py")):
            parts = path.relative_to(repo).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _import_nodes(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import statement of ``tree``, at any depth, but not the body of an ``if TYPE_CHECKING:``."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _with_parents(name: str) -> list[str]:
    parts = name.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts) + 1)]


def imported_names(module: str, path: Path) -> Iterator[tuple[str, int]]:
    """(dotted name, line) of everything ``module`` (the file ``path``) may import: each imported module, the
    packages above it, and for ``from X import y`` also ``X.y`` (which is a module when y is a submodule)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in _import_nodes(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                for name in _with_parents(alias.name):
                    yield name, node.lineno
            continue
        if node.level:  # relative: from . import x, from ..a import b
            base = package.split(".")[: len(package.split(".")) - (node.level - 1)] if package else []
            target = ".".join([*base, *([node.module] if node.module else [])])
        else:
            target = node.module or ""
        for name in _with_parents(target) if target else []:
            yield name, node.lineno
        for alias in node.names:
            if alias.name != "*" and target:
                yield f"{target}.{alias.name}", node.lineno


def import_graph(repo: Path = REPO, roots: Iterable[str] = ROOTS) -> dict[str, dict[str, int]]:
    """module -> {module of this repository it imports: the line of the first such import}."""
    files = module_files(repo, roots)
    graph: dict[str, dict[str, int]] = {m: {} for m in files}
    for module, path in files.items():
        own = set(_with_parents(module))  # itself and the packages it is in
        for name, line in imported_names(module, path):
            if name in files and name not in own:
                graph[module].setdefault(name, line)
    return graph


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each as one circle through it
    (``[a, b, ..., a]``), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    comps: list[list[str]] = []

    def visit(v: str) -> None:  # iterative: a deep import chain must not hit the recursion limit
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        while work:
            node, children = work[-1]
            for w in children:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(_circle(graph, comp) for comp in comps)


def _circle(graph: dict[str, dict[str, int]], comp: list[str]) -> list[str]:
    """A shortest circle from the first module of ``comp`` back to itself, within ``comp`` (breadth first)."""
    start, members = comp[0], set(comp)
    prev: dict[str, str] = {}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w not in members:
                    continue
                if w == start:
                    path = [v]
                    while path[-1] != start:
                        path.append(prev[path[-1]])
                    return [start, *reversed(path[:-1]), start]
                if w not in prev:
                    prev[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no circle in the component {comp}")


def _describe(graph: dict[str, dict[str, int]], circle: list[str]) -> str:
    return " -> ".join(f"{a} (line {graph[a][b]})" for a, b in zip(circle, circle[1:], strict=False)) + f" -> {circle[-1]}"


def test_the_walker_sees_the_repository():
    graph = import_graph()
    assert set(ROOTS) <= set(graph) and len(graph) > 20
    assert sum(map(len, graph.values())) > len(graph)  # modules import each other: the edges are found


def test_no_import_cycle_between_modules_of_the_repository():
    graph = import_graph()
    found = cycles(graph)
    assert not found, "import cycles (break each by moving what both sides need into the module it belongs to):\n" + \
        "\n".join(_describe(graph, c) for c in found)


def test_common_never_imports_papers():
    graph = import_graph()
    bad = [f"{m} (line {line}) imports {target}" for m, targets in sorted(graph.items()) if m.split(".")[0] == "common"
           for target, line in sorted(targets.items()) if target.split(".")[0] == "papers"]
    assert not bad, "common/ must not import papers/ (a chapter registers itself through entry points):\n" + "\n".join(bad)


@pytest.fixture
def toy_repo(tmp_path):
    """``pkg``: ``a`` imports ``b`` at the top, ``b`` imports ``a`` inside a function (a circle), ``c`` imports
    ``a`` relatively, ``d`` only under TYPE_CHECKING imports ``c``, and ``c`` imports ``d``."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": "import os\nfrom pkg import b\n",
        "b.py": "def f():\n    from pkg.a import thing\n    return thing\n",
        "c.py": "from . import a\nfrom .sub import e\nimport pkg.d\n",
        "d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import c\nelse:\n    import json\n",
        "sub/__init__.py": "",
        "sub/e.py": "from .. import d\nfrom ..a import x\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    return tmp_path


def test_the_walker_reads_lazy_relative_and_type_checking_imports(toy_repo):
    graph = import_graph(toy_repo, ("pkg",))
    assert set(graph["pkg.a"]) == {"pkg.b"}
    assert set(graph["pkg.b"]) == {"pkg.a"}  # the import inside f counts
    assert set(graph["pkg.c"]) == {"pkg.a", "pkg.sub", "pkg.sub.e", "pkg.d"}  # pkg.sub: not a package of pkg.c
    assert set(graph["pkg.d"]) == set()  # only under TYPE_CHECKING
    assert set(graph["pkg.sub.e"]) == {"pkg.d", "pkg.a"}
    assert cycles(graph) == [["pkg.a", "pkg.b", "pkg.a"]]
    assert "pkg.a (line 2) -> pkg.b (line 2) -> pkg.a" == _describe(graph, cycles(graph)[0])


def test_a_package_importing_its_modules_is_no_cycle_but_one_through_its_code_is(toy_repo):
    (toy_repo / "pkg" / "__init__.py").write_text("from pkg import c\n")  # c imports through pkg: set up first
    (toy_repo / "pkg" / "b.py").write_text("")
    assert cycles(import_graph(toy_repo, ("pkg",))) == []
    (toy_repo / "pkg" / "d.py").write_text("import pkg.sub.e\n")  # pkg.sub.e -> pkg.d -> pkg.sub.e
    assert cycles(import_graph(toy_repo, ("pkg",))) == [["pkg.d", "pkg.sub.e", "pkg.d"]]
