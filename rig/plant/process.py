"""Bring up the virtual rig for a run: a `rig plant` subprocess on a fresh rigvbus channel.

``PlantProcess`` starts ``python -m rig.plant.process plant --model M --clock C --bus rigvbus:CHAN
--exit-with-stdin``, waits for its ``ready`` line, reports whether it is still alive (for the
loop's lost-plant check) and always ends it (SIGTERM, then SIGKILL after a grace period) and
removes the channel it created.

No orphans: the child's stdin is a pipe whose write end only this process holds. Whatever
ends this process (an exception, SIGTERM, SIGKILL, a crash), the kernel closes that end, the
plant reads EOF and ends itself (leaving the bus removes the channel when it was the last
member). A pipe, not PR_SET_PDEATHSIG: the death signal fires when the parent *thread* that
forked ends (a thread pool or Dask worker), not when the process does.
"""
from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

from rig.errors import RigError


def fresh_channel(prefix: str = "run") -> str:
    """A channel name no other run uses (pid + random)."""
    return f"{prefix}-{os.getpid()}-{secrets.token_hex(3)}"


LIFELINE_WAIT_S = 0.5
"""How long `PlantProcess.stop` waits for the plant to end on its stdin's EOF (it takes
0.03-0.07 s) before it sends SIGTERM: a signal that races the plant's own exit would end it
with -15 instead of its orderly 0."""


class PlantProcess:
    """A `rig plant` child process. Use as a context manager; ``bus_spec`` names its bus."""

    def __init__(self, model: str = "quarter", clock: str = "lockstep", channel: str | None = None,
                 rate: float | None = None, config: str | None = None, seed: int | None = None,
                 extra_args: tuple[str, ...] = (), ready_timeout: float = 20.0):
        self.named = channel is not None
        self.channel = channel or fresh_channel()
        self.bus_spec = f"rigvbus:{self.channel}"
        self.args = [sys.executable, "-m", "rig.plant.process", "plant", "--model", model, "--clock", clock,
                     "--bus", self.bus_spec, "--exit-with-stdin"]
        if rate is not None:
            self.args += ["--rate", f"{rate:g}"]
        if config is not None:
            self.args += ["--config", str(config)]
        if seed is not None:
            self.args += ["--seed", str(seed)]
        self.args += list(extra_args)
        self.ready_timeout = ready_timeout
        self.proc: subprocess.Popen | None = None
        self._stopped = False
        self._stderr_tail: list[str] = []

    def start(self) -> PlantProcess:
        """Spawn the plant and wait for ``ready``; RigError with its last stderr line if it
        exits or stays silent."""
        # stdin: the lifeline pipe (see the module doc); close_fds keeps its write end out of
        # every other child, so only this process's death closes it
        self.proc = subprocess.Popen(self.args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True,
                                     close_fds=True)
        ready = threading.Event()
        self._ready_seen = False
        self._threads = [threading.Thread(target=self._read_stdout, args=(ready,), daemon=True),
                         threading.Thread(target=self._read_stderr, daemon=True)]
        for th in self._threads:
            th.start()
        came = ready.wait(self.ready_timeout)
        if not (came and self._ready_seen) or self.proc.poll() is not None:
            # stdout ended without "ready" (a refused config): wait for the exit and for
            # its stderr to be read, so the plant's own one-line error is what we report
            try:
                self.proc.wait(2.0 if came else 0.0)
            except subprocess.TimeoutExpired:
                pass
            if len(self._threads) > 1:
                self._threads[1].join(2.0)
            code = self.proc.poll()
            self.stop()
            detail = self.error_line() or "no output"
            state = f"exited with code {code}" if code is not None else f"not ready after {self.ready_timeout:.0f} s"
            raise RigError(f"virtual plant {state}: {detail}")
        return self

    def error_line(self) -> str | None:
        """The plant's last ``error:`` stderr line (else its last line), without the prefix."""
        for line in reversed(self._stderr_tail):
            if "error:" in line:
                return line.split("error:", 1)[1].strip()
        return self._stderr_tail[-1] if self._stderr_tail else None

    def _read_stdout(self, ready: threading.Event) -> None:
        proc = self.proc
        assert proc is not None and proc.stdout is not None  # started, with a pipe
        for line in proc.stdout:
            if line.strip() == "ready":
                self._ready_seen = True
                ready.set()
        ready.set()  # EOF: let start() see the exit

    def _read_stderr(self) -> None:
        proc = self.proc
        assert proc is not None and proc.stderr is not None  # started, with a pipe
        for line in proc.stderr:
            line = line.rstrip()
            if line:
                self._stderr_tail = [*self._stderr_tail, line][-20:]

    def alive(self) -> str | None:
        """None while the plant runs, else a one-line reason (for the loop)."""
        if self.proc is None:
            return "plant not started"
        code = self.proc.poll()
        if code is None:
            return None
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
        return f"lost plant: the plant process {how}"

    def report_line(self) -> str | None:
        """The plant's last ``rig plant: ...`` stderr line (its frame counts), if any."""
        for line in reversed(self._stderr_tail):
            if line.startswith("rig plant:"):
                return line
        return None

    def frames_sent(self) -> int | None:
        """Frames the plant reports it sent (from its exit line), or None."""
        import re

        line = self.report_line()
        m = re.search(r"frames sent (\d+)", line or "")
        return int(m.group(1)) if m else None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def stop(self, grace: float = 3.0, cleanup: bool = True) -> int | None:
        """End the plant (SIGTERM, then SIGKILL) and, with ``cleanup``, remove its channel
        (do that after every member has left). Returns its exit code."""
        proc = self.proc
        code = None
        if proc is not None:
            try:  # close the lifeline: the plant ends on its own even if a signal is lost
                if proc.stdin is not None:
                    proc.stdin.close()
            except OSError:
                pass
            try:  # it ends on EOF within ~0.1 s: a signal then would only race its exit
                proc.wait(LIFELINE_WAIT_S)
            except subprocess.TimeoutExpired:
                pass
            if proc.poll() is None:
                try:
                    proc.send_signal(signal.SIGTERM)
                    proc.wait(grace)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                except ProcessLookupError:
                    pass
            code = proc.returncode
            for th in getattr(self, "_threads", ()):
                th.join(1.0)
            for stream in (proc.stdout, proc.stderr):
                try:
                    if stream is not None:
                        stream.close()
                except Exception:
                    pass
        if cleanup and not (self.named and channel_in_use(self.channel)):
            remove_channel(self.channel)  # a named channel others still use (a logger) stays
        return code

    def __enter__(self) -> PlantProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def channel_in_use(channel: str) -> bool:
    """Whether a live member (a logger, a viewer) is still on a rigvbus channel."""
    try:
        from rig.bus.vbus import _alive, channel_dir
        path = Path(channel_dir(channel))
        return any(_alive(path / n) for n in os.listdir(path) if n.endswith(".sock"))
    except (ImportError, OSError):
        return False


def remove_channel(channel: str) -> None:
    """Delete a rigvbus channel's directory (its ring file is ~1.5 MB of /dev/shm)."""
    try:
        from rig.bus.vbus import channel_dir
    except ImportError:
        return
    try:
        path = Path(channel_dir(channel))
    except Exception:
        return
    shutil.rmtree(path, ignore_errors=True)


def _main(argv: list[str]) -> int:
    """``python -m rig.plant.process plant ARGS``: `rig plant` without importing every other
    subcommand of the CLI (the design studies take seconds to import)."""
    from rig import cli

    return cli._main(argv, only=("plant",))


if __name__ == "__main__":
    code = _main(sys.argv[1:])
    # the plant has left the bus and printed its counts: skip the interpreter's teardown
    # (half a second of freeing numpy/scipy modules), so a stopped plant is gone at once
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
