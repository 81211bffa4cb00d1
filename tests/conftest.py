"""Shared test fixtures. Real data is read from ../shared/data beside the checkout (never copied)."""
from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of ../shared/data; the suite needs it (CI lays a copy of shared/ beside the clone)."""
    assert SHARED_DATA.is_dir(), f"{SHARED_DATA} missing: tests read the real data from ../shared/data"
    return SHARED_DATA


# Property tests draw their examples from a fixed seed, so a CI run is reproducible; run with
# HYPOTHESIS_PROFILE=explore to search new examples.
from hypothesis import settings  # noqa: E402

settings.register_profile("ci", derandomize=True, deadline=None)
settings.register_profile("explore", deadline=None)
settings.load_profile(__import__("os").environ.get("HYPOTHESIS_PROFILE", "ci"))
