"""The package's shape, read from its source with ``ast`` (nothing is imported).

- Imports run one way: the import graph of ``formation_verify`` (``proofs/`` mapped to
  ``formation_verify.proofs``), module-level *and* function-level imports together, has no
  cycle. A function-level import must not hide one.
- No function-level import of a ``formation_verify`` module outside ``formation_verify/commands/``
  (the commands keep theirs so that the command line starts fast).
- Outside ``formation_verify/models/`` the model names ``"kinematic"`` / ``"dynamic"`` are not
  string literals of library code (the CLI choices in ``commands/`` and docstrings are allowed):
  model-specific facts come from the model registry.

The walker itself is tested on small synthetic packages with a planted cycle, a hidden
function-level import and a model-name literal, which it must report.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "formation_verify"
#: source folder -> the dotted name it is imported as
SOURCES = {"formation_verify": "formation_verify", "proofs": "formation_verify.proofs"}
#: where function-level imports of the package are allowed (start-up speed of the CLI)
FUNCTION_IMPORTS_ALLOWED = ("formation_verify.commands",)
MODEL_NAMES = ("kinematic", "dynamic")
#: where the model names may be string literals: the registry and the CLI's choices
MODEL_NAMES_ALLOWED = ("formation_verify.models", "formation_verify.commands")



@dataclass(frozen=True)
class Import:
    """One import statement's target inside the package."""

    source: str        # importing module
    target: str        # imported module (the most specific one that exists)
    path: str          # file, relative to the repository
    line: int
    function_level: bool


def modules(root: Path, sources: dict[str, str] = SOURCES) -> dict[str, Path]:
    """{dotted module name: file} of every ``.py`` file under the source folders."""
    out = {}
    for folder, dotted in sources.items():
        base = root / folder
        for path in sorted(base.rglob("*.py")):
            parts = list(path.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([dotted, *parts])] = path
    return out


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def _resolve(node: ast.ImportFrom, name: str, path: Path) -> str:
    """The absolute module of ``from <node.module> import ...`` (relative imports resolved)."""
    if not node.level:
        return node.module or ""
    base = _package_of(name, path).split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _targets(node: ast.Import | ast.ImportFrom, name: str, path: Path, known: set[str]) -> Iterator[str]:
    def most_specific(dotted: str) -> str | None:
        while dotted and dotted not in known:
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    if isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name.split(".")[0] == PACKAGE:
                target = most_specific(alias.name)
                if target:
                    yield target
        return
    module = _resolve(node, name, path)
    if module.split(".")[0] != PACKAGE:
        return
    for alias in node.names:  # `from pkg import submodule` imports the submodule, else the module itself
        target = f"{module}.{alias.name}" if f"{module}.{alias.name}" in known else most_specific(module)
        if target:
            yield target


def imports(root: Path, sources: dict[str, str] = SOURCES) -> list[Import]:
    """Every import of a package module by a package module, with its file:line and level."""
    mods = modules(root, sources)
    known = set(mods)
    out = []
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), filename=str(path))
        rel = str(path.relative_to(root))

        def visit(node: ast.AST, in_function: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.Import, ast.ImportFrom)):
                    for target in dict.fromkeys(_targets(child, name, path, known)):
                        if target != name:
                            out.append(Import(name, target, rel, child.lineno, in_function))
                visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

        visit(tree, False)
    return out


def cycles(edges: list[Import]) -> list[list[str]]:
    """One cycle (a list of modules, first == last) per strongly connected component of the graph."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.source, set()).add(e.target)
        graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def strongconnect(v: str) -> None:  # Tarjan
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strongconnect(w)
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
            if len(comp) > 1:
                components.append(set(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)

    out = []
    for comp in components:  # a concrete cycle inside the component, by breadth-first search
        start = min(comp)
        prev: dict[str, str] = {}
        frontier = [start]
        found = None
        while frontier and found is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w == start:
                        found = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if found is not None:
                    break
            frontier = nxt
        path = [start]
        v = found
        while v != start:
            path.append(v)
            v = prev[v]
        out.append([start, *reversed(path[1:]), start])
    return sorted(out)


def _describe(cycle: list[str], edges: list[Import]) -> str:
    where = {(e.source, e.target): f"{e.path}:{e.line}{' (in a function)' if e.function_level else ''}"
             for e in edges}
    return " -> ".join(cycle) + "\n      " + "\n      ".join(
        f"{a} -> {b}: {where[a, b]}" for a, b in zip(cycle, cycle[1:]))


def hidden_imports(edges: list[Import], allowed: tuple[str, ...] = FUNCTION_IMPORTS_ALLOWED) -> list[Import]:
    """Function-level imports of the package outside the allowed packages."""
    return [e for e in edges if e.function_level
            and not any(e.source == a or e.source.startswith(a + ".") for a in allowed)]


def _docstrings(tree: ast.AST) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                ids.add(id(first.value))
    return ids


def model_name_literals(root: Path, sources: dict[str, str] = SOURCES,
                        allowed: tuple[str, ...] = MODEL_NAMES_ALLOWED) -> list[str]:
    """``file:line: 'kinematic'`` for every model name used as a string literal outside ``allowed``."""
    out = []
    for name, path in modules(root, sources).items():
        if any(name == a or name.startswith(a + ".") for a in allowed):
            continue
        tree = ast.parse(path.read_text(), filename=str(path))
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and node.value in MODEL_NAMES and id(node) not in docs):
                out.append(f"{path.relative_to(root)}:{node.lineno}: {node.value!r}")
    return sorted(out, key=lambda s: (s.split(":")[0], int(s.split(":")[1])))


# --------------------------------------------------------------------------- the package

@pytest.fixture(scope="module")
def edges() -> list[Import]:
    return imports(ROOT)


def test_the_walker_sees_the_package(edges):
    """Sanity: the graph has the edges everyone knows are there (a walker that sees nothing passes)."""
    mods = modules(ROOT)
    assert {"formation_verify", "formation_verify.cli", "formation_verify.proofs"} <= set(mods)
    assert any(m.startswith("formation_verify.proofs.") for m in mods)
    pairs = {(e.source, e.target) for e in edges}
    assert ("formation_verify.commands.prove", "formation_verify.commands._common") in pairs
    assert ("formation_verify.report.text", "formation_verify.claims") in pairs
    assert any(e.function_level for e in edges if e.source.startswith("formation_verify.commands."))


def test_no_import_cycles(edges):
    found = cycles(edges)
    assert not found, "import cycles:\n  " + "\n  ".join(_describe(c, edges) for c in found)


def test_no_function_level_package_imports_outside_commands(edges):
    hidden = hidden_imports(edges)
    assert not hidden, (f"{len(hidden)} function-level imports of the package outside commands/:\n  "
                        + "\n  ".join(f"{e.path}:{e.line}: {e.source} imports {e.target}" for e in hidden))


def test_model_names_are_not_literals_of_library_code():
    found = model_name_literals(ROOT)
    assert not found, (f"{len(found)} model-name literals outside models/ and commands/:\n  "
                       + "\n  ".join(found))


# --------------------------------------------------------------------------- the walker, on planted faults

def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_walker_reports_a_cycle_hidden_by_a_function_level_import(tmp_path):
    root = _package(tmp_path, {
        "formation_verify/__init__.py": "",
        "formation_verify/a.py": "from formation_verify.b import f\n",
        "formation_verify/b.py": "def f():\n    from formation_verify import a\n    return a\n",
        "formation_verify/c.py": "import formation_verify.a\n",
        "formation_verify/commands/__init__.py": "",
        "formation_verify/commands/run.py": "def run():\n    from formation_verify.c import x\n",
    })
    edges = imports(root)
    assert cycles(edges) == [["formation_verify.a", "formation_verify.b", "formation_verify.a"]]
    assert "formation_verify/b.py:2 (in a function)" in _describe(cycles(edges)[0], edges)
    hidden = hidden_imports(edges)
    assert [(e.path, e.line, e.target) for e in hidden] == [("formation_verify/b.py", 2, "formation_verify.a")]


def test_walker_resolves_relative_imports_and_maps_proofs(tmp_path):
    root = _package(tmp_path, {
        "formation_verify/__init__.py": "",
        "formation_verify/proof.py": "def run():\n    from formation_verify.proofs import thm\n",
        "formation_verify/sub/__init__.py": "from .leaf import g\n",
        "formation_verify/sub/leaf.py": "from ..proof import run\n",
        "proofs/__init__.py": "from . import thm\n",
        "proofs/thm.py": "from ._shared import h\n",
        "proofs/_shared.py": "from formation_verify.proof import run\n",
    })
    edges = imports(root)
    pairs = {(e.source, e.target) for e in edges}
    assert ("formation_verify.sub", "formation_verify.sub.leaf") in pairs
    assert ("formation_verify.sub.leaf", "formation_verify.proof") in pairs
    assert ("formation_verify.proofs", "formation_verify.proofs.thm") in pairs
    assert ("formation_verify.proofs.thm", "formation_verify.proofs._shared") in pairs
    # proof -> proofs.thm (in a function) -> proofs._shared -> proof: the proof <-> proofs cycle
    assert cycles(edges) == [["formation_verify.proof", "formation_verify.proofs.thm",
                              "formation_verify.proofs._shared", "formation_verify.proof"]]


def test_walker_accepts_a_clean_package(tmp_path):
    root = _package(tmp_path, {
        "formation_verify/__init__.py": "",
        "formation_verify/leaf.py": "import math\n",
        "formation_verify/top.py": "from formation_verify import leaf\nfrom formation_verify.leaf import math\n",
        "formation_verify/commands/__init__.py": "",
        "formation_verify/commands/go.py": "def run():\n    from formation_verify.top import leaf\n",
    })
    edges = imports(root)
    assert {(e.source, e.target) for e in edges} == {("formation_verify.top", "formation_verify.leaf"),
                                                     ("formation_verify.commands.go", "formation_verify.top")}
    assert cycles(edges) == [] and hidden_imports(edges) == []


def test_model_name_literals_found_outside_the_registry_and_cli(tmp_path):
    root = _package(tmp_path, {
        "formation_verify/__init__.py": '"""kinematic"""\n',
        "formation_verify/sim.py": ('def f(model):\n    """dynamic"""\n    if model == "dynamic":\n'
                                    '        return "the kinematic model"\n'),
        "formation_verify/models/__init__.py": 'NAMES = ("kinematic", "dynamic")\n',
        "formation_verify/commands/run.py": 'CHOICES = ["kinematic"]\n',
    })
    assert model_name_literals(root) == ["formation_verify/sim.py:3: 'dynamic'"]
