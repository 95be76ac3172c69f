"""Bring up the virtual rig for a run: a `rig plant` subprocess on a fresh rigvbus channel.

``PlantProcess`` starts ``python -m rig.cli plant --model M --clock C --bus rigvbus:CHAN``,
waits for its ``ready`` line, reports whether it is still alive (for the loop's lost-plant
check) and always ends it (SIGTERM, then SIGKILL after a grace period) and removes the
channel it created.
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


class PlantProcess:
    """A `rig plant` child process. Use as a context manager; ``bus_spec`` names its bus."""

    def __init__(self, model: str = "quarter", clock: str = "lockstep", channel: str | None = None,
                 rate: float | None = None, config: str | None = None, seed: int | None = None,
                 extra_args: tuple[str, ...] = (), ready_timeout: float = 20.0):
        self.channel = channel or fresh_channel()
        self.bus_spec = f"rigvbus:{self.channel}"
        self.args = [sys.executable, "-m", "rig.virtual_rig", "plant", "--model", model, "--clock", clock,
                     "--bus", self.bus_spec]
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

    def start(self) -> "PlantProcess":
        """Spawn the plant and wait for ``ready``; RigError with its last stderr line if it
        exits or stays silent."""
        self.proc = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        ready = threading.Event()
        self._threads = [threading.Thread(target=self._read_stdout, args=(ready,), daemon=True),
                         threading.Thread(target=self._read_stderr, daemon=True)]
        for th in self._threads:
            th.start()
        if not ready.wait(self.ready_timeout) or self.proc.poll() is not None:
            code = self.proc.poll()
            self.stop()
            detail = self._stderr_tail[-1] if self._stderr_tail else "no output"
            state = f"exited with code {code}" if code is not None else f"not ready after {self.ready_timeout:.0f} s"
            raise RigError(f"virtual plant {state}: {detail}")
        return self

    def _read_stdout(self, ready: threading.Event) -> None:
        for line in self.proc.stdout:
            if line.strip() == "ready":
                ready.set()
        ready.set()  # EOF: let start() see the exit

    def _read_stderr(self) -> None:
        for line in self.proc.stderr:
            line = line.rstrip()
            if line:
                self._stderr_tail = (self._stderr_tail + [line])[-20:]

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
                    stream.close()
                except Exception:
                    pass
        if cleanup:
            remove_channel(self.channel)
        return code

    def __enter__(self) -> "PlantProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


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
    """``python -m rig.virtual_rig plant ARGS``: `rig plant` without importing every other
    subcommand of the CLI (the design studies take seconds to import)."""
    import argparse

    from rig.commands import plant as plant_cmd

    parser = argparse.ArgumentParser(prog="rig")
    sub = parser.add_subparsers(dest="command")
    plant_cmd.register(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except RigError as exc:
        print(f"rig plant: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
