"""The package's layers import only downwards (``facts.LAYERS``), checked by parsing every module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import facts

ROOT = Path(facts.__file__).resolve().parent


def _imported_packages(path: Path, text: str | None = None) -> set[str]:
    """Top-level ``facts`` subpackages that the module at ``path`` (or ``text`` placed there) imports."""
    package = path.relative_to(ROOT).parts
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8") if text is None else text)):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[: len(package) - node.level])
                names = [".".join(["facts", *base, *([node.module] if node.module else [])])]
            else:
                names = [node.module or ""]
                if node.module == "facts":
                    names = [f"facts.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "facts" and len(parts) > 1:
                found.add(parts[1])
    return found


def _modules() -> list[Path]:
    return sorted(p for layer in facts.LAYERS for p in (ROOT / layer).rglob("*.py"))


def test_every_package_is_a_layer() -> None:
    packages = {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists() and p.name not in ("tests", "bench")}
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


def test_checker_sees_backward_imports() -> None:
    text = "import facts.train.checkpoint\nfrom ..phonemes import visemes\nfrom . import clip\n"
    assert _imported_packages(ROOT / "toolkit" / "probe.py", text) == {"train", "phonemes", "toolkit"}
    inner = "def f():\n    from facts.evaluation import metrics\n"
    assert _imported_packages(ROOT / "toolkit" / "probe.py", inner) == {"evaluation"}
