"""Shared fixtures. Data in ../shared/data is optional: tests that need it skip."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FACEDISK_SHARED_DATA", ROOT.parent / "shared" / "data"))
SAMPLE_DIR = ROOT / "sample_videos"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (real faces); skips the test when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real face data not found at {SHARED_DATA} (set FACEDISK_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    """The shipped sample actor folder; skips when the sample has not been generated."""
    if not (SAMPLE_DIR / "sample_actor.mp4").is_file():
        pytest.skip(f"sample actor not found in {SAMPLE_DIR}")
    return SAMPLE_DIR
