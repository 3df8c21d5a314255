"""Shared fixtures: where the bundled real samples are."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


@pytest.fixture(scope="session")
def samples() -> Path:
    """The repository's bundled real sample files (with their LICENSE files)."""
    return SAMPLES
