"""The repository speaks to its users, not to its history, and its manual agrees with the code.

- Every file git tracks (code, tests, docs, recipes, help strings; binary files and the data
  files of ``samples/`` are skipped) is free of a path of someone's machine (``/work/``,
  ``/home/``, ``/root/``, a ``/tmp/`` path in prose or a name ``tempfile`` or pytest made), an
  issue-tracker reference ("issue 14", "the issue", "issue's"), a numbered "stop", a commit
  of this project's history and "merged main". A commit of another repository, cited with
  that repository's ``owner/name`` (where bundled data came from), is a citation, not history.
- The README's command table lists exactly the subcommands ``facts --help`` shows.
- Every ``facts SUBCOMMAND --flag`` written in README.md, DEVELOPERS.md and docs/*.md is a
  flag that subcommand's parser accepts.
- Every relative link in those files points to a file that exists (and, for a ``#anchor``
  into a markdown file, to one of its headings).
"""

from __future__ import annotations

import argparse
import re
import subprocess
from pathlib import Path

import pytest
from conftest import ROOT

from facts.cli import build_parser

#: This file is skipped: its examples are the references it looks for.
SELF = "tests/test_docs.py"
DOCS = [ROOT / "README.md", ROOT / "DEVELOPERS.md", *sorted((ROOT / "docs").glob("*.md"))]
#: Data files bundled under samples/ (captures, meshes, audio) are not prose or code.
SAMPLE_DATA = (".csv", ".obj", ".wav", ".npz", ".npy", ".txt")


def _tracked_text_files() -> list[tuple[str, str]]:
    """(path, text) of every file git tracks, skipping binary files and samples/ data."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: no list of tracked files")
    files = []
    for name in out.decode().split("\0"):
        if not name or name == SELF or (name.startswith("samples/") and name.endswith(SAMPLE_DATA)):
            continue
        path = ROOT / name
        if not path.is_file():  # deleted in the working tree, not yet committed
            continue
        data = path.read_bytes()
        if b"\0" in data:
            continue
        try:
            files.append((name, data.decode("utf-8")))
        except UnicodeDecodeError:
            continue
    return files


_TOP_LEVEL = {p.name for p in ROOT.iterdir()}
_HEX = r"(?<![\w/.-])(?=[0-9a-f]*\d)(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}(?![\w-])"
#: A hex run presented as a commit: after a word that introduces one, or alone in brackets.
_COMMIT = re.compile(
    rf"(?i:\b(?:commits?|revision|rev|sha1?|hash|merge[ds]?|cherry-pick(?:ed)?|checkout|git show|at|since|"
    rf"before|after|from|on|in|of|see)\b[\s:`(]*){_HEX}"
    rf"|[(`]{_HEX}[)`]"
)
#: ``owner/name`` of another repository, shortly before a commit it pins.
_OTHER_REPO = re.compile(r"\b([\w.-]+)/[\w.-]+")

RULES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("a path of someone's machine", re.compile(r"(?<![\w.~-])/(?:work|home|root)/")),
    ("a temporary path someone's machine made",
     re.compile(r"(?<![\w.~-])/tmp/(?:tmp[\w-]{6,}|pytest-of-|bash_jobs)")),
    ("an issue-tracker reference", re.compile(r"(?i)\bissues?\s*#?\d|\bissue's\b|\bthe issue\b")),
    ("a numbered stop", re.compile(r"(?i)\bstop\s+\d+(?:'s)?\b")),
    ("'merged main'", re.compile(r"(?i)\bmerged\s+main\b")),
)
#: In prose (markdown, recipes' comments) any /tmp/ path is someone's machine's.
PROSE_TMP = re.compile(r"(?<![\w.~-])/tmp/")


def _is_prose(name: str) -> bool:
    return name.endswith((".md", ".toml", ".txt", ".tsv")) or "/" not in name and "." not in name


def _commit_hits(text: str) -> list[int]:
    """Offsets of this project's commits named in ``text`` (another repository's are citations)."""
    hits = []
    for m in _COMMIT.finditer(text):
        before = text[max(0, m.start() - 200):m.start()]
        owners = [o.group(1) for o in _OTHER_REPO.finditer(before)]
        if any(o not in _TOP_LEVEL and not o.startswith(".") for o in owners):
            continue
        hits.append(m.start())
    return hits


def forbidden(name: str, text: str) -> list[str]:
    """``name:line: what`` for every forbidden reference in one file's ``text``."""
    found = []
    lines = text.splitlines()
    for i, line in enumerate(lines, 1):
        for what, pattern in RULES:
            if pattern.search(line):
                found.append(f"{name}:{i}: {what}: {line.strip()[:100]}")
        if _is_prose(name) and PROSE_TMP.search(line) and not RULES[1][1].search(line):
            found.append(f"{name}:{i}: a temporary path someone's machine made: {line.strip()[:100]}")
    for offset in _commit_hits(text):
        i = text.count("\n", 0, offset) + 1
        found.append(f"{name}:{i}: a commit of this project: {lines[i - 1].strip()[:100]}")
    return found


def test_no_machine_paths_issues_stops_or_commits() -> None:
    hits = [hit for name, text in _tracked_text_files() for hit in forbidden(name, text)]
    assert not hits, "\n".join(hits)


@pytest.mark.parametrize(("text", "what"), [
    ("see /work/shared/reference/README.md", "path"),
    ("/home/alice/runs/g", "path"),
    ("cp out /root/x", "path"),
    ("made in /tmp/tmpa1b2c3d4/run", "temporary"),
    ("the fault sweep (issue 14)", "issue"),
    ("Against the issue's targets", "issue"),
    ("the independent classifier the issue will judge with", "issue"),
    ("issues 2-8, 9 in progress", "issue"),
    ("`loss.lambda_cls=5` (stop 20's)", "stop"),
    ("as in stop 3", "stop"),
    ("before `net.source_pool` (commit fc96d65)", "commit"),
    ("fixed in 1a2b3c4d5e", "commit"),
    ("(5fdd7c4)", "commit"),
    ("Measured on merged main on a quiet machine", "merged main"),
])
def test_each_kind_of_reference_is_found(text: str, what: str) -> None:
    assert forbidden("x.py", text + "\n"), (text, what)


@pytest.mark.parametrize("text", [
    "bytes.fromhex(\"000000001000800000aa00389b71\")",
    "stale = tmp_path / f\".o.npz.tmp-{gone}-0123abcd.npz\"",
    "seed stride 1000003, 1757712 samples",
    "Training stops with an error naming the step; stops 3 frames early",
    "with tempfile.TemporaryDirectory() as d:",
    "LOG=${OUT:-/tmp/facts-gpu-check}",
    "the issues a user meets; issue a warning",
    "alexdjulin/LiveLinkFace-CSV-Retarget-For-Motionbuilder (map/pose.T3D at\n6492a4a1, MIT)",
    "- Source (repository, commit): yunik1004/SAiD (bb7b1801, data/x.zip)",
    "SHA-256: 573e98f8af5c7d05794af3e2d72c6cd8fee394ffdfce2319bc6368e8087f9414",
    "the accede, defaced and faded words",
])
def test_legitimate_text_passes(text: str) -> None:
    assert not forbidden("x.py", text + "\n"), text


def test_commit_of_this_repository_named_with_a_path_is_still_found() -> None:
    assert forbidden("x.md", "see bench/bench_recipe.py at commit fc96d65\n")


def test_a_tmp_path_in_prose_is_found() -> None:
    assert forbidden("docs/x.md", "results in /tmp/facts-run\n")
    assert not forbidden("bench/x.sh", "LOG=${OUT:-/tmp/facts-gpu-check}\n")


# -- the manual against the command line ---------------------------------------------------------

def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(action.choices)


def _readme_table_commands() -> list[str]:
    """The subcommands in the first cell of each row of the README's command table."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    table = text.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if line.startswith("| `facts ")]
    return [re.match(r"\| `facts ([a-z][a-z-]*)", row).group(1) for row in rows]


def test_readme_command_table_lists_every_subcommand_once() -> None:
    listed = _readme_table_commands()
    assert len(listed) == len(set(listed)), f"listed twice: {sorted({c for c in listed if listed.count(c) > 1})}"
    shown = set(_subparsers())
    assert set(listed) == shown, f"missing: {sorted(shown - set(listed))}, not a command: {sorted(set(listed) - shown)}"


_INVOCATION = re.compile(r"(?:^|(?<=[\s/`(]))facts ([a-z][a-z-]*)")


def _command_lines(text: str) -> list[tuple[int, str]]:
    """(line number, text) of every ``facts ...`` written in code: fenced blocks and inline spans."""
    out: list[tuple[int, str]] = []
    fenced = False
    pending: tuple[int, str] | None = None
    for i, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
            continue
        if fenced:
            code = re.sub(r"\s#.*$", "", line)
            if pending is not None:
                pending = (pending[0], pending[1] + " " + code)
            else:
                pending = (i, code)
            if code.rstrip().endswith("\\"):
                continue
            out.append(pending)
            pending = None
        elif re.match(r"\| `facts [a-z]", line):
            out.append((i, line))
        else:
            out.extend((i, span) for span in re.findall(r"`([^`]*)`", line))
    return out


def _written_flags() -> list[tuple[str, str, str]]:
    """(where, subcommand, flag) for every flag written after ``facts SUBCOMMAND`` in the manual.

    In a command table's row (its first cell a ``facts SUBCOMMAND`` span) every flag of the
    row is that subcommand's.
    """
    found = []
    for path in DOCS:
        for line_no, code in _command_lines(path.read_text(encoding="utf-8")):
            where = f"{path.relative_to(ROOT)}:{line_no}"
            row = code.startswith("|")
            matches = list(_INVOCATION.finditer(code))
            for k, m in enumerate(matches):
                if row and k:
                    break
                end = len(code) if row or k + 1 == len(matches) else matches[k + 1].start()
                rest = code[m.end():end] if row else re.split(r"[|;]|&&", code[m.end():end])[0]
                found.append((where, m.group(1), ""))
                for flag in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*|-[a-zA-Z])(?![\w-])", rest):
                    found.append((where, m.group(1), flag))
    return found


def test_manual_writes_facts_commands() -> None:
    assert len(_written_flags()) > 50


def test_every_flag_in_the_manual_is_accepted() -> None:
    parsers = _subparsers()
    bad = []
    for where, sub, flag in _written_flags():
        if sub not in parsers:
            bad.append(f"{where}: facts {sub}: no such subcommand")
        elif flag and flag not in parsers[sub]._option_string_actions:
            bad.append(f"{where}: facts {sub} {flag}: not an option of facts {sub}")
    assert not bad, "\n".join(bad)


# -- links ------------------------------------------------------------------------------------------

def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)
    return {_anchor(m.group(1)) for m in re.finditer(r"^#+ (.+)$", text, re.M)}


def test_relative_links_resolve() -> None:
    bad = []
    for path in DOCS:
        text = re.sub(r"```.*?```", "", path.read_text(encoding="utf-8"), flags=re.S)
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            if not dest.exists():
                bad.append(f"{path.relative_to(ROOT)}: {target}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{path.relative_to(ROOT)}: {target}: no such heading")
    assert not bad, "\n".join(bad)
