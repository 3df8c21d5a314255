"""Shared fixtures (where the bundled real samples are) and the hypothesis profiles.

Property tests run derandomized by default (profile ``replay``: the same examples on every run,
no example database), so a red run is replayed by running it again. ``pytest
--hypothesis-profile=explore`` draws fresh examples, to look for new failures on purpose.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("replay", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False, max_examples=500, print_blob=True)
settings.load_profile("replay")

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "samples"


@pytest.fixture(scope="session")
def samples() -> Path:
    """The repository's bundled real sample files (with their LICENSE files)."""
    return SAMPLES
