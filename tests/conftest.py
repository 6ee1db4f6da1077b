"""Shared test fixtures. Area-specific fixtures live in each tests/<area>/conftest.py."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
XSENS_DIR = SHARED / "data" / "xsens"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def xsens_files() -> tuple[Path, Path]:
    acc, gyro = XSENS_DIR / "xsens_acc.mat", XSENS_DIR / "xsens_gyro.mat"
    if not acc.exists():
        pytest.skip(f"real recording not found at {XSENS_DIR}")
    return acc, gyro
