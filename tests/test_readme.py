"""The README's two set-up commands stay true: CI runs the test command exactly as written."""

from __future__ import annotations

from conftest import ROOT


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("```", 2)[1]
    return [line.strip() for line in block.splitlines()[1:] if line.strip() and not line.startswith("#")]


def test_readme_opens_with_two_commands() -> None:
    cmds = _readme_commands()
    assert len(cmds) == 2
    prefix = "python3 -m venv .venv && PIP_CONSTRAINT=constraints.txt .venv/bin/pip install -q torch==2.13.0 "
    assert all(c.startswith(prefix) for c in cmds)
    assert cmds[0].endswith(".venv/bin/facts demo")


def test_ci_runs_the_readme_test_command() -> None:
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert _readme_commands()[1] in ci_lines
