"""The package's layers import only downwards (``facts.LAYERS``) and its modules import no cycle.

Every module is parsed; its imports are every ``import`` and ``from ... import`` (lazy ones
inside functions included, relative ones without a module name such as ``from .. import
train`` too) and every ``importlib.import_module`` / ``__import__`` of a string (a constant,
or an f-string whose constant start names a facts package). A cycle between modules of one
package fails even when lazy imports keep it from failing at import time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import facts

ROOT = Path(facts.__file__).resolve().parent


def _module_name(path: Path) -> str:
    """``facts.train.checkpoint`` for ``train/checkpoint.py``, ``facts.train`` for its ``__init__.py``."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["facts", *parts])


def _dynamic_target(node: ast.Call) -> str | None:
    """The module an ``importlib.import_module(...)`` or ``__import__(...)`` call names, if it is one."""
    func = node.func
    name = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
    if name not in ("import_module", "__import__") or not node.args:
        return None
    arg = node.args[0]
    if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
        return arg.value
    if isinstance(arg, ast.JoinedStr) and arg.values and isinstance(arg.values[0], ast.Constant):
        # f"facts.commands.{name}": at least the package whose name ends before the first placeholder
        start = str(arg.values[0].value)
        return start[:-1] if start.endswith(".") else start.rpartition(".")[0]
    return "<dynamic>"


def _imported_names(path: Path, text: str | None = None) -> set[str]:
    """Dotted names the module at ``path`` (or ``text`` placed there) imports: modules, or
    ``module.attribute`` for ``from module import attribute``."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8") if text is None else text)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                base = ".".join(p for p in (base, node.module) if p)
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Call):
            target = _dynamic_target(node)
            if target is not None:
                found.add(target)
    return found


def _imported_packages(path: Path, text: str | None = None) -> set[str]:
    """Top-level ``facts`` subpackages (or top-level names) that the module at ``path`` imports."""
    return {n.split(".")[1] for n in _imported_names(path, text) if n.startswith("facts.")}


def _modules() -> list[Path]:
    return sorted(p for layer in facts.LAYERS for p in (ROOT / layer).rglob("*.py"))


def _graph(sources: dict[str, tuple[Path, str]]) -> dict[str, set[str]]:
    """Module -> the modules of its own package it imports (``facts.train.x`` -> ``facts.train.y``),
    from each module's ``(path, text)``."""
    graph: dict[str, set[str]] = {}
    for name, (path, text) in sources.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for imported in _imported_names(path, text):
            # the longest prefix that is a module: ``facts.train.checkpoint.build_model`` -> the module
            while imported and imported not in sources:
                imported = imported.rpartition(".")[0]
            if imported and imported != name and imported.rpartition(".")[0] == package:
                targets.add(imported)
        graph[name] = targets
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle per strongly connected group of modules (Tarjan), each as a closed path."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_closed_path(graph, g) for g in groups]


def _closed_path(graph: dict[str, set[str]], group: list[str]) -> list[str]:
    """A path inside ``group`` from its first module back to itself."""
    start, members = group[0], set(group)
    paths = {start: [start]}
    frontier = [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & members):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    return group


def test_every_package_is_a_layer() -> None:
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists()}
    assert packages == set(facts.LAYERS)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_imports_only_go_down(path: Path) -> None:
    own = facts.LAYERS.index(path.relative_to(ROOT).parts[0])
    for target in _imported_packages(path):
        if target in facts.LAYERS:
            assert facts.LAYERS.index(target) <= own, f"{path.relative_to(ROOT)} imports facts.{target}"
        elif target == "cli":  # the demo pipeline runs each stage as a user types it
            assert facts.LAYERS[own] == "commands", f"{path.relative_to(ROOT)} imports facts.cli"
        else:
            assert target in ("__version__", "LAYERS"), f"{path.relative_to(ROOT)} imports facts.{target}"
    assert "<dynamic>" not in _imported_names(path), f"{path.relative_to(ROOT)} imports a module it names at run time"


def test_no_import_cycle_between_modules_of_a_package() -> None:
    sources = {_module_name(p): (p, p.read_text(encoding="utf-8")) for p in [*_modules(), *sorted(ROOT.glob("*.py"))]}
    cycles = _cycles(_graph(sources))
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_checker_sees_backward_imports() -> None:
    text = "import facts.train.checkpoint\nfrom ..phonemes import visemes\nfrom . import clip\n"
    assert _imported_packages(ROOT / "toolkit" / "probe.py", text) == {"train", "phonemes", "toolkit"}
    inner = "def f():\n    from facts.evaluation import metrics\n"
    assert _imported_packages(ROOT / "toolkit" / "probe.py", inner) == {"evaluation"}
    # a relative import without a module name, and a module named in a string
    assert _imported_packages(ROOT / "toolkit" / "probe.py", "def f():\n    from .. import train\n") == {"train"}
    for call in ('importlib.import_module("facts.export.onnx_export")', '__import__("facts.export")',
                 'import_module(f"facts.export.{name}")'):
        assert _imported_packages(ROOT / "toolkit" / "probe.py", f"def f(name):\n    {call}\n") == {"export"}, call
    assert "<dynamic>" in _imported_names(ROOT / "toolkit" / "probe.py", "importlib.import_module(name)\n")


def test_checker_finds_a_cycle_hidden_by_lazy_imports() -> None:
    package = {"a": "from .b import f\n", "b": "def f():\n    from .c import g\n",
               "c": "def g():\n    from . import a\n", "d": "from .a import f\n",
               "e": "def h():\n    import importlib\n    importlib.import_module('facts.toolkit.d')\n"}
    sources = {f"facts.toolkit.{n}": (ROOT / "toolkit" / f"{n}.py", text) for n, text in package.items()}
    assert _cycles(_graph(sources)) == [["facts.toolkit.a", "facts.toolkit.b", "facts.toolkit.c", "facts.toolkit.a"]]
    sources["facts.toolkit.a"] = (ROOT / "toolkit" / "a.py", "from .b import f\nfrom .e import h\n")
    sources["facts.toolkit.c"] = (ROOT / "toolkit" / "c.py", "")
    assert _cycles(_graph(sources)) == [["facts.toolkit.a", "facts.toolkit.e", "facts.toolkit.d", "facts.toolkit.a"]]
