"""Session-wide test settings."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest


@pytest.fixture()
def bus_pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """Two python-can virtual buses on a channel of their own: (tx, rx)."""
    chan = f"pair-{time.perf_counter_ns()}"
    tx = can.Bus(interface="virtual", channel=chan)
    rx = can.Bus(interface="virtual", channel=chan)
    yield tx, rx
    tx.shutdown()
    rx.shutdown()


@pytest.fixture(scope="session", autouse=True)
def _rerun_analytics_off(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """Every rerun viewer or CLI a test starts reads a config with analytics disabled."""
    from tests.twin.views._dashboard_data import rerun_analytics_off

    try:
        from twin.views.webviewer import ViewerError, rerun_binary

        exe = rerun_binary()
    except (ImportError, ViewerError):  # no rerun: nothing to switch off
        yield
        return
    try:
        env = rerun_analytics_off(tmp_path_factory.mktemp("rerun-home"), exe)
    except (OSError, subprocess.SubprocessError):  # e.g. inside the minimal vcan VM
        yield
        return
    with pytest.MonkeyPatch.context() as mp:
        for key, value in env.items():
            mp.setenv(key, value)
        yield


@pytest.fixture(scope="session")
def identified(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped recordings' rig identified from its experiment I (tests._identified), once
    per session for the tests that run that rig's twin."""
    # lazy: the identification stack (scipy) is not needed by the VM's CAN tests
    from tests._identified import identified_params

    return identified_params(tmp_path_factory.mktemp("identified"))
