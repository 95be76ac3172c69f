"""Progress of long jobs on stderr: one updating line with an ETA on a terminal (rich), a few
plain lines otherwise, nothing on stdout (``--json`` keeps stdout to its one object).

    with Progress("rig run", total=20.0, unit="s") as bar:
        bar.update(5.0)                  # done so far, in `unit`
        bar.note("switched to SAFE")     # a line above the bar (plain: a line)

    with Progress("h2hinf", total=None, what="solving scheme I") as bar:   # no ETA known
        ...

On a terminal the line is redrawn at most 10 times a second and is left in place when the job
ends. Not on a terminal (a pipe, a log file, CI), a plain line is printed when another 10 % is
done or 10 s have passed, each with the ETA, and one at the end; a job without a total prints
only its notes there. ``quiet=True`` prints nothing (``--json`` with stderr not a terminal).
"""
from __future__ import annotations

import sys
import time
from typing import IO, Any


def _fmt_time(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


class Progress:
    """One job's progress (see the module doc). ``total`` None: no ETA (elapsed time only)."""

    PLAIN_STEP = 0.10  # fraction between plain lines
    PLAIN_EVERY = 10.0  # s between plain lines at the latest

    def __init__(self, label: str, total: float | None = None, unit: str = "",
                 what: str = "", quiet: bool = False, stream: IO[str] | None = None,
                 tty: bool | None = None, digits: int = 1):
        self.label = label
        self.digits = digits  # decimals of the amounts shown (0 for counts: runs, items)
        self.total = total
        self.unit = unit
        self.what = what
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)()) if tty is None else tty
        self.quiet = quiet
        self.done = 0.0
        self._start = time.monotonic()
        self._last_line = self._start
        self._last_frac = 0.0
        self._printed = False
        self._rich: Any = None
        self._task: Any = None
        self._closed = False
        if not quiet and self.tty:
            self._start_rich()

    # -- terminal --------------------------------------------------------------------------
    def _start_rich(self) -> None:
        from rich.console import Console
        from rich.progress import BarColumn, SpinnerColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as RichProgress

        console = Console(file=self.stream, force_terminal=True)
        if self.total is None:
            columns = [SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn()]
        else:
            columns = [TextColumn("{task.description}"), BarColumn(),
                       TextColumn(f"{{task.completed:.{self.digits}f}}/{{task.total:.{self.digits}f}} "
                                  + self.unit),
                       TextColumn("ETA"), TimeRemainingColumn(), TextColumn("elapsed"),
                       TimeElapsedColumn()]
        self._rich = RichProgress(*columns, console=console, refresh_per_second=10, transient=False)
        self._rich.start()
        self._task = self._rich.add_task(self._description(), total=self.total)

    def _description(self) -> str:
        return f"{self.label}: {self.what}" if self.what else self.label

    # -- plain -----------------------------------------------------------------------------
    def _line(self, text: str) -> None:
        print(f"{self.label}: {text}", file=self.stream, flush=True)

    def _eta(self) -> str:
        elapsed = time.monotonic() - self._start
        if not self.total or self.done <= 0:
            return f"elapsed {_fmt_time(elapsed)}"
        left = elapsed * (self.total - self.done) / self.done
        return f"ETA {_fmt_time(left)}"

    def _plain_update(self, force: bool = False) -> None:
        now = time.monotonic()
        frac = self.done / (self.total or 1.0)
        if force and frac == self._last_frac and self._printed:
            return  # the end line is the last line already
        if not force and frac - self._last_frac < self.PLAIN_STEP and now - self._last_line < self.PLAIN_EVERY:
            return
        self._last_line, self._last_frac, self._printed = now, frac, True
        d = self.digits
        self._line(f"{self.done:.{d}f} / {self.total:.{d}f} {self.unit} ({100 * frac:.0f} %), {self._eta()}")

    # -- API -------------------------------------------------------------------------------
    def update(self, done: float, what: str | None = None) -> None:
        """Set the amount done (in ``unit``) and, optionally, what is being done."""
        self.done = float(done)
        if what is not None:
            self.what = what
        if self.quiet or self._closed:
            return
        if self._rich is not None:
            self._rich.update(self._task, completed=self.done, description=self._description())
        elif self.total:
            self._plain_update()

    def note(self, text: str) -> None:
        """A message line (above the bar on a terminal)."""
        if self.quiet:
            return
        if self._rich is not None:
            self._rich.console.print(f"{self.label}: {text}", highlight=False, markup=False)
        else:
            self._line(text)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.quiet:
            return
        if self._rich is not None:
            if self.total is not None:
                self._rich.update(self._task, completed=self.done)
            self._rich.stop()
        elif self.total and self.done > 0:
            self._plain_update(force=True)

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def job(label: str, total: float | None = None, unit: str = "", what: str = "",
        json_mode: bool = False, digits: int = 1) -> Progress:
    """The progress of a CLI job: with ``--json`` only on a terminal stderr (stdout stays the
    one JSON object either way)."""
    quiet = json_mode and not sys.stderr.isatty()
    return Progress(label, total=total, unit=unit, what=what, quiet=quiet, digits=digits)
