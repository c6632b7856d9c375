"""Shared fixtures: the real data in ../shared/data is required (CI fails loudly without it)."""

from __future__ import annotations

from pathlib import Path

import pytest

from .support import FLY_SLP, FLY_VIDEO


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The shared data folder; a missing one is an error, never a skip."""
    if not FLY_VIDEO.is_file():
        raise FileNotFoundError(f"the real test data is missing: expected {FLY_VIDEO}")
    return FLY_VIDEO.parents[1]


@pytest.fixture(scope="session")
def fly_labels(shared_data):
    """(3000, 2, 13, 2) fly keypoints from the .slp, read with sleap-io directly."""
    import sleap_io as sio

    return sio.load_slp(str(FLY_SLP)).numpy()
