"""The versioned names ``facts export-onnx`` writes: ``-o happy.onnx`` gives ``happy.v<N>.onnx``.

Offers :func:`parse_version` (a name's stem and version), :func:`versions_of` (the versions of
a name already in its folder, oldest first) and :func:`check_model_file`, which refuses a model
path that is not a file and, where the path is an unversioned name whose versions exist, says
which one to give. Raises :class:`~facts.toolkit.errors.FormatError`.
"""

from __future__ import annotations

import re
from pathlib import Path

from facts.toolkit.errors import FormatError
from facts.toolkit.input_files import check_input

_VERSIONED = re.compile(r"^(?P<stem>.+)\.v(?P<n>\d+)$")


def parse_version(path: Path) -> tuple[str, int] | None:
    """``(stem, N)`` for ``stem.vN.onnx``; None for a name without a version."""
    m = _VERSIONED.match(path.stem)
    return (m.group("stem"), int(m.group("n"))) if m else None


def versions_of(out: Path) -> list[tuple[int, Path]]:
    """The exports of the unversioned name ``out`` in its folder: ``(N, path)``, oldest first."""
    found = []
    for p in out.parent.glob(f"{out.stem}.v*.onnx"):
        v = parse_version(p)
        if v and v[0] == out.stem:
            found.append((v[1], p))
    return sorted(found)


def check_model_file(path: Path) -> None:
    """Refuse ``path`` unless it is a readable model file, pointing at its newest version when
    ``path`` is the unversioned name an export was asked for."""
    if not path.exists() and path.suffix.lower() == ".onnx" and parse_version(path) is None:
        found = versions_of(path)
        if found:
            raise FormatError(path, f"no such model file; facts export-onnx writes versioned names: the newest "
                              f"here is {found[-1][1]}")
    check_input(path, "model file")
