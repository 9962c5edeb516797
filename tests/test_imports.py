"""studio's own modules import each other without circles, and none imports another's private name.

The graph is read from the source with ``ast`` (nothing is imported): every import statement counts,
those inside functions and under ``if TYPE_CHECKING`` too, and the relative forms. Importing
``studio.a.b`` runs studio/a/__init__.py first, so it depends on the package ``studio.a`` as well,
unless the importer is inside ``studio.a`` itself (that package is then being imported already).
``from studio.x import y`` depends on ``studio.x.y`` where y is a submodule, else on studio.x's
__init__. The intended direction is commands -> runs (simulate, pretrain, evaluate, ...) -> runtime
-> learners -> model.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

STUDIO = Path(__file__).resolve().parents[1] / "studio"

Graph = dict[str, dict[str, int]]  # module -> {a module it depends on: the first line that does}


class Import(NamedTuple):
    """A studio module named by an import statement, and the names taken from it."""

    target: str
    line: int
    names: tuple[str, ...]  # what `from target import ...` takes that is not a submodule


def module_files(package: Path) -> dict[str, Path]:
    """Every module under ``package``, by its dotted name (a package's __init__.py by the package's)."""
    modules = {}
    for path in sorted(package.rglob("*.py")):
        parts = path.relative_to(package.parent).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def imports(module: str, modules: dict[str, Path]) -> Iterator[Import]:
    """The modules of ``modules`` that ``module``'s import statements name, wherever they stand."""
    tree = ast.parse(modules[module].read_text(), filename=str(modules[module]))
    is_package = modules[module].name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (Import(alias.name, node.lineno, ()) for alias in node.names if alias.name in modules)
        elif isinstance(node, ast.ImportFrom):
            source = node.module or ""
            if node.level:  # relative: from the module's package, one level up per extra dot
                base = module if is_package else module.rpartition(".")[0]
                for _ in range(node.level - 1):
                    base = base.rpartition(".")[0]
                source = f"{base}.{source}" if source else base
            if source not in modules:
                continue
            names = []
            for alias in node.names:
                if f"{source}.{alias.name}" in modules:
                    yield Import(f"{source}.{alias.name}", node.lineno, ())
                else:
                    names.append(alias.name)
            if names:
                yield Import(source, node.lineno, tuple(names))


def dependencies(module: str, modules: dict[str, Path]) -> dict[str, int]:
    """The modules that importing ``module`` runs directly, each with the first line that does: those
    it names (an enclosing package too) and the packages those sit in, up to the first that encloses
    ``module``."""
    found: dict[str, int] = {}
    for item in imports(module, modules):
        if item.target != module:
            found.setdefault(item.target, item.line)
        target = item.target.rpartition(".")[0]
        while target and target != module and not module.startswith(target + "."):
            found.setdefault(target, item.line)
            target = target.rpartition(".")[0]
    return found


def graph_of(package: Path) -> Graph:
    modules = module_files(package)
    return {module: dependencies(module, modules) for module in modules}


def components(graph: Graph) -> list[set[str]]:
    """The strongly connected components (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[set[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph[node]:
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component, member = set(), None
            while member != node:
                member = stack.pop()
                component.add(member)
            found.append(component)

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def cycles(graph: Graph) -> list[list[str]]:
    """One cycle for each group of modules that depend on each other: the shortest from the group's
    first module back to it, as a list that starts and ends with that module."""
    found = []
    for component in components(graph):
        start = min(component)
        if component == {start} and start not in graph[start]:
            continue
        paths = {start: [start]}
        frontier = [start]
        while frontier:
            closing = [node for node in frontier if start in graph[node]]
            if closing:
                found.append(paths[closing[0]] + [start])
                break
            reached = []
            for node in frontier:
                for nxt in sorted(graph[node]):
                    if nxt in component and nxt not in paths:
                        paths[nxt] = paths[node] + [nxt]
                        reached.append(nxt)
            frontier = reached
    return sorted(found)


def describe(cycle: list[str], graph: Graph, *, members: int) -> str:
    steps = [f"{a} (line {graph[a][b]})" for a, b in zip(cycle, cycle[1:])]
    return " -> ".join(steps + [cycle[-1]]) + (f"   [{members} modules in this group]" if members > len(cycle) - 1 else "")


def test_the_module_graph_has_no_cycles():
    graph = graph_of(STUDIO)
    sizes = {min(c): len(c) for c in components(graph)}
    found = cycles(graph)
    assert not found, "import cycles among studio's modules:\n" + "\n".join(describe(c, graph, members=sizes[c[0]]) for c in found)


def private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))  # __version__ is public


def test_no_module_imports_another_modules_private_names():
    modules = module_files(STUDIO)
    found = [
        f"{modules[module].relative_to(STUDIO.parent)}:{item.line} imports {name} from {item.target}"
        for module in modules
        for item in imports(module, modules)
        for name in (*item.names, *item.target.split("."))
        if private(name)
    ]
    assert not found, "private names imported from other studio modules:\n" + "\n".join(found)


def test_the_reader_sees_every_form_of_import_and_the_cycles_they_make(tmp_path):
    package = tmp_path / "pkg"
    files = {
        "__init__.py": "",
        "a/__init__.py": "from pkg.a.one import ONE as ONE\n",
        "a/one.py": "import os\n\ndef late():\n    from ..b import two\n    return two\n\nONE = 1\n",
        "a/three.py": "from . import one\nfrom .one import ONE\nimport pkg.a\n",
        "b/__init__.py": "",
        "b/two.py": "from pkg.c.four import four, _hidden\n",
        "c/__init__.py": "import typing\nif typing.TYPE_CHECKING:\n    from pkg.a.three import X\n",
        "c/four.py": "from pkg import b\n",
    }
    for name, text in files.items():
        (package / name).parent.mkdir(parents=True, exist_ok=True)
        (package / name).write_text(text)
    graph = graph_of(package)
    assert graph["pkg.a.one"] == {"pkg.b.two": 4, "pkg.b": 4}  # inside a function, relative, a submodule
    assert graph["pkg.a.three"] == {"pkg.a.one": 1, "pkg.a": 3}  # `import pkg.a` is its own package's __init__
    assert graph["pkg.b.two"] == {"pkg.c.four": 1, "pkg.c": 1}  # and the package it lives in
    assert graph["pkg.c.four"] == {"pkg.b": 1}
    assert graph["pkg.c"] == {"pkg.a.three": 3, "pkg.a": 3}  # under TYPE_CHECKING; a.three runs a's __init__
    assert cycles(graph) == [["pkg.a", "pkg.a.one", "pkg.b.two", "pkg.c", "pkg.a"]]
    modules = module_files(package)
    assert [item.names for item in imports("pkg.b.two", modules)] == [("four", "_hidden")]
    assert cycles({"x": {"y": 1}, "y": {}}) == []


# The layers, lowest first: a package may import its own layer and those below. ui and api share a
# layer (the page reads the API's helpers). results (curves, the normalisation, the paper's figures) is
# torch-free reading that runs and the runtime use.
LAYERS = (
    ("core",),
    ("envs", "model", "sessions", "results"),
    ("learners",),
    ("teachers",),
    ("runtime",),
    ("api", "study", "ui"),
    ("runs",),
    ("sweep",),
    ("commands",),
    ("cli",),
)
UPWARD = {  # the imports that go up a layer, each for a reason
    ("studio.core.config", "studio.learners.schedule"),  # the configs hold the learner's cost table (no torch)
    ("studio.core.config", "studio.learners"),
}


def layer(module: str) -> int | None:
    package = module.split(".")[1] if "." in module else None
    return next((rank for rank, names in enumerate(LAYERS) if package in names), None)


def upward_imports(graph: Graph) -> list[str]:
    return [
        f"{module} (line {line}) imports {target}, a layer above it"
        for module, deps in graph.items()
        for target, line in deps.items()
        if layer(module) is not None and layer(target) is not None and layer(target) > layer(module) and (module, target) not in UPWARD
    ]


def test_every_package_has_a_layer_and_imports_only_downward():
    graph = graph_of(STUDIO)
    packages = {module.split(".")[1] for module in graph if "." in module}
    assert packages - {name for names in LAYERS for name in names} == set(), "a package without a layer"
    found = upward_imports(graph)
    assert not found, "imports against the layers (commands -> runs -> runtime -> learners -> model):\n" + "\n".join(found)
    assert upward_imports({"studio.model.network": {"studio.runtime.session": 3}}) == [
        "studio.model.network (line 3) imports studio.runtime.session, a layer above it"
    ]
