"""constraints.txt pins every package the install resolves, within pyproject's own ranges."""

from __future__ import annotations

import re
import tomllib

from conftest import ROOT
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name


def _lock() -> dict[str, str]:
    pins: dict[str, str] = {}
    for n, line in enumerate((ROOT / "constraints.txt").read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([0-9][A-Za-z0-9_.+\-]*)", line.strip())
        assert m, f"constraints.txt:{n}: not an exact pin: {line!r}"
        name = canonicalize_name(m[1])
        assert name not in pins, f"constraints.txt:{n}: {m[1]} pinned twice"
        pins[name] = m[2]
    return pins


def test_every_direct_requirement_is_pinned_inside_its_range() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    reqs = list(project["project"]["dependencies"]) + list(project["project"]["optional-dependencies"]["test"])
    reqs += project["build-system"]["requires"]
    pins = _lock()
    for text in reqs:
        req = Requirement(text)
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} is required but not pinned in constraints.txt"
        assert req.specifier.contains(pins[name], prereleases=True), f"{req.name}=={pins[name]} is outside {req}"


def test_torch_is_the_cpu_build_the_readme_installs() -> None:
    assert _lock()["torch"] == "2.13.0"
