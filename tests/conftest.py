"""Suite-wide fixtures: `bus_spec` (one run per available bus), and fail any test that leaves a child
process or a python-can bus behind."""
from __future__ import annotations

import os
import time
from pathlib import Path

import can
import pytest
from bus_params import BUS_SPECS, fresh_spec
from procs import descendants


def _is_resource_tracker(pid: int) -> bool:
    """multiprocessing's resource tracker: one per interpreter, started by the first spawned
    process (e.g. a dask LocalCluster's workers) and ended by Python itself at exit."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False
    return b"multiprocessing.resource_tracker" in cmdline


def _leaked_since(before: set[int]) -> set[int]:
    return {pid for pid in set(descendants(os.getpid())) - before if not _is_resource_tracker(pid)}


@pytest.fixture(params=BUS_SPECS)
def bus_spec(request) -> str:
    """A bus spec per available bus kind (bus_params.BUS_SPECS), with a fresh channel for rigvbus."""
    return fresh_spec(request.param)


@pytest.fixture(autouse=True)
def no_leaked_processes():
    """A test must end every process it starts (the guide: tests clean up what they start)."""
    before = set(descendants(os.getpid()))
    yield
    deadline = time.monotonic() + 2.0
    leaked = _leaked_since(before)
    while leaked and time.monotonic() < deadline:
        time.sleep(0.05)
        leaked = _leaked_since(before)
    if leaked:
        for pid in leaked:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        pytest.fail(f"test left processes running: {sorted(leaked)}")


@pytest.fixture(autouse=True)
def no_leaked_buses(monkeypatch):
    """Fail a test that opens a python-can bus and does not shut it down."""
    opened: list[can.BusABC] = []
    original_init = can.BusABC.__init__

    def tracking_init(self, *args, **kwargs):
        opened.append(self)
        original_init(self, *args, **kwargs)

    monkeypatch.setattr(can.BusABC, "__init__", tracking_init)
    yield
    still_open = [bus for bus in opened if not getattr(bus, "_is_shutdown", True)]
    for bus in still_open:
        bus.shutdown()
    if still_open:
        pytest.fail(f"test left {len(still_open)} bus(es) open: {still_open}")
