"""Shared fixtures. Real data lives in ../shared/data beside the checkout; tests that need it skip
with a reason naming the path when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def need(path: Path, what: str = "") -> Path:
    """``path`` if it exists, else skip the test naming it (and ``what`` it is)."""
    if not Path(path).exists():
        pytest.skip(f"needs {path}{f' ({what})' if what else ''}")
    return path


def shared_path(*parts: str) -> Path:
    """A path under ../shared/data, or skip the test naming it."""
    return need(SHARED_DATA.joinpath(*parts), "the project's shared real data")


@pytest.fixture
def shared_data():
    return shared_path
