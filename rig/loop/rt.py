"""Real-time measures for the loop process: CPU affinity, SCHED_FIFO where permitted, no
garbage-collector pauses inside the loop, and the one monotonic clock the loop owns.

Nothing here prints: :func:`setup_realtime` returns notices for the caller to show.
"""
from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

monotonic: Callable[[], float] = time.monotonic
"""The loop's clock [s]. Only rig.loop.shell calls it; everything below the loop gets times passed in."""


@dataclass
class RtReport:
    """What :func:`setup_realtime` did: ``cpu`` pinned to (or None), ``fifo`` priority (or
    None), and one-line ``notices`` for what was not permitted."""

    cpu: int | None = None
    fifo: int | None = None
    notices: list[str] = field(default_factory=list)
    previous_cpus: set[int] | None = None

    def as_dict(self) -> dict:
        return {"cpu": self.cpu, "sched_fifo_priority": self.fifo, "notices": list(self.notices)}


def setup_realtime(cpu: int | None = None, fifo_priority: int | None = 50) -> RtReport:
    """Pin this process to ``cpu`` (None: leave affinity) and ask for SCHED_FIFO at
    ``fifo_priority`` (None: don't). Failures become notices, never errors."""
    report = RtReport()
    if cpu is not None:
        try:
            report.previous_cpus = set(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {cpu})
            report.cpu = cpu
        except (OSError, ValueError, AttributeError) as exc:
            report.notices.append(f"CPU affinity to CPU {cpu} not set ({exc}); running unpinned")
    if fifo_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            report.fifo = fifo_priority
        except (PermissionError, OSError, AttributeError) as exc:
            reason = "not permitted (needs CAP_SYS_NICE or an rtprio limit)" \
                if isinstance(exc, PermissionError) else str(exc)
            report.notices.append(f"SCHED_FIFO {reason}; running under the normal scheduler")
    return report


def restore_scheduler(report: RtReport | None = None) -> None:
    """Back to SCHED_OTHER and the affinity before :func:`setup_realtime` (best effort; used
    after the loop so cleanup can't starve others)."""
    if report is not None and report.previous_cpus:
        try:
            os.sched_setaffinity(0, report.previous_cpus)
        except OSError:
            pass
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


@contextmanager
def no_gc() -> Iterator[None]:
    """Collect and freeze what exists, disable the cyclic collector for the loop, restore
    afterwards (the loop allocates no reference cycles; reference counting frees the rest)."""
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()


def default_cpu() -> int | None:
    """The CPU to pin a real-time loop to: the last one this process may run on (the plant
    and the rest of the machine keep the others), or None on a single-CPU machine."""
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return cpus[-1] if len(cpus) > 1 else None


def setup_process(pid: int, cpu: int | None, fifo_priority: int | None) -> RtReport:
    """Same as :func:`setup_realtime` for another process we started (e.g. the virtual plant
    in a real-time benchmark, so that it does not hold the bus lock while preempted)."""
    report = RtReport()
    if cpu is not None:
        try:
            os.sched_setaffinity(pid, {cpu})
            report.cpu = cpu
        except (OSError, ValueError) as exc:
            report.notices.append(f"plant CPU affinity not set ({exc})")
    if fifo_priority is not None:
        try:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(fifo_priority))
            report.fifo = fifo_priority
        except (PermissionError, OSError) as exc:
            report.notices.append(f"plant SCHED_FIFO not set ({exc}); plant runs under the normal scheduler")
    return report
