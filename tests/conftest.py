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
