"""Shared test fixtures: paths to the shared recordings (skipped when absent) and synthetic data."""

from __future__ import annotations

from pathlib import Path

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
KANG = SHARED / "datasets" / "hipexo-kang"
TRQ = SHARED / "datasets" / "trq-estimation"


@pytest.fixture(scope="session")
def kang_root() -> Path:
    if not (KANG / "data").is_dir():
        pytest.skip(f"shared recordings not found at {KANG} (CI provides ../shared beside the clone)")
    return KANG


@pytest.fixture(scope="session")
def synthetic_trials():
    from exotraj.data.readers import load_dataset

    return load_dataset("synthetic")
