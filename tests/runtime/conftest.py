"""Fixtures of the run-time tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from exotraj.runtime.fakes import synthetic_gait_trial

SHARED = Path(__file__).resolve().parents[2].parent / "shared"
KANG_FILE = SHARED / "datasets" / "hipexo-kang" / "data" / "AB01" / "CCW_ZI_1.npy.gz"


@pytest.fixture
def kang_file() -> Path:
    if not KANG_FILE.exists():
        pytest.skip(f"shared recording not found at {KANG_FILE} (CI provides ../shared beside the clone)")
    return KANG_FILE


@pytest.fixture(scope="session")
def gait_trial():
    return synthetic_gait_trial(duration_s=6.0)
