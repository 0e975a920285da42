"""Shared fixtures. The real lab recordings are read from ../shared/data (never copied)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = Path(os.environ.get("IMUNAV_DATA", REPO.parent / "shared" / "data"))
ARTIFACTS = REPO / "test-artifacts"


def real_path(*parts: str) -> Path:
    """A path inside the real data folder, or skip the test with the reason."""
    p = DATA_DIR.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"real recording {p} is absent (set IMUNAV_DATA to the shared/data folder)")
    return p


@pytest.fixture
def artifacts_dir() -> Path:
    """Where tests keep artifacts for humans (screenshots, reports): test-artifacts/."""
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def pytest_collection_modifyitems(session, config, items):
    """The batch tests run last. A Dask client leaves process-wide threads behind (its
    offload executor, its IO loop), and a process running other threads does not fork
    (:func:`imunav._parallel.can_fork`: a child would inherit their locks held): run
    before the others, they turned the forked renderer, ``fork_map`` and the compile-ahead
    helper off for the rest of the session, and the tests that check them failed."""
    items.sort(key=lambda item: "tests/batch/" in item.nodeid.replace("\\", "/")
               or item.nodeid.startswith("batch/"))
