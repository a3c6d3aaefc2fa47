"""Fixtures for the control tests."""

from __future__ import annotations

import pytest

from exotraj.timing import Timing


@pytest.fixture(scope="session")
def timing() -> Timing:
    return Timing()
