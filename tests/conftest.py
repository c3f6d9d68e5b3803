"""Shared test fixtures: where the shared real data lives."""
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
SHARED_DATA = os.path.normpath(os.path.join(ROOT, "..", "shared", "data"))


@pytest.fixture(scope="session")
def shared_data():
    """Path of ../shared/data (real public data; read it from there, never copy it in)."""
    if not os.path.isdir(SHARED_DATA):
        pytest.fail(f"the shared data folder {SHARED_DATA} is missing")
    return SHARED_DATA
