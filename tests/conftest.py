"""Shared fixtures: the real data in ../shared/data is required (CI fails loudly without it);
the fake tracker, a barcode clip and a hang alarm of the reliability tests."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from .reliability_support import alarm_after, install_fakes, write_clip
from .support import FLY_SLP, FLY_VIDEO


def pytest_configure(config: pytest.Config) -> None:
    """Children get SIGINT and SIGHUP as a terminal gives them, however the suite was
    started: a shell starts a background job (``cmd &``) with SIGINT ignored and ``nohup``
    ignores SIGHUP, every child inherits that (steptrack live then keeps ignoring it, on
    purpose), and the tests that stop a child with them waited for nothing. A handler here
    is reset to the default at exec."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if signal.getsignal(signal.SIGHUP) == signal.SIG_IGN:  # nohup: children get it back,
        signal.signal(signal.SIGHUP, lambda signum, frame: None)  # this process ignores it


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


@pytest.fixture()
def fake(monkeypatch, tmp_path):
    """The fake bundles and tracker (tests.reliability_support); runs happen in tmp_path."""
    made = install_fakes(monkeypatch.setattr, tmp_path / ".bundles")
    monkeypatch.chdir(tmp_path)
    return made


@pytest.fixture(scope="module")
def clip(tmp_path_factory) -> Path:
    """30 barcode frames, MJPG in .avi."""
    return write_clip(tmp_path_factory.mktemp("clip") / "clip.avi", 30)


@pytest.fixture()
def alarm():
    """A hang (a blocked FIFO open, a thread that never answers) fails after 300 s."""
    with alarm_after(300):
        yield
