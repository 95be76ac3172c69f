"""Where a run's log goes, checked before anything starts, and never replaced by a failed run.

``check_log_path`` refuses (RigError, one line) a ``--log`` path that is neither a regular
file nor a new file (a directory, a device such as /dev/full, a FIFO), one under a regular
file, and one whose directory cannot be created or written. It creates nothing.

``LogTarget`` decides which file the run writes: the path itself when no file is there yet
(a run killed with kill -9 then leaves its log where the user looks for it); when one is
there, a sibling ``NAME.partial.mcap`` that replaces it only when the run completes. A run
that fails (tripped, interrupted, refused, an exception) keeps its log beside the old one as
``NAME.failed.mcap``; the existing log is never overwritten by it.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

from rig.errors import RigError


def check_log_path(path: str | os.PathLike, option: str = "--log") -> Path:
    """The log path as a Path if a run may write it, else RigError naming the cause."""
    p = Path(path)
    if str(path).strip() == "" or p.name in ("", ".", ".."):
        raise RigError(f"{option} {str(path)!r}: not a file name")
    try:
        st = os.stat(p)
    except FileNotFoundError:
        st = None
    except NotADirectoryError:
        st = None  # found below, with the file that is in the way
    except OSError as exc:
        raise RigError(f"{option} {p}: {exc.strerror}") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise RigError(f"{option} {p} is a directory, not a log file")
        if not stat.S_ISREG(st.st_mode):
            raise RigError(f"{option} {p} is not a regular file (a device, FIFO or socket): "
                           "give a new or existing regular file")
        if not os.access(p, os.W_OK):
            raise RigError(f"{option} {p}: permission denied")
    # the nearest existing ancestor must be a directory we may write into
    parent = p.parent if str(p.parent) else Path(".")
    probe = parent
    while True:
        try:
            pst = os.stat(probe)
        except FileNotFoundError:
            probe = probe.parent
            continue
        except NotADirectoryError:
            probe = probe.parent
            continue
        except OSError as exc:
            raise RigError(f"{option} {p}: cannot create it ({exc.strerror})") from None
        break
    if not stat.S_ISDIR(pst.st_mode):
        raise RigError(f"{option} {p}: cannot create it, {probe} is a file, not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise RigError(f"{option} {p}: cannot create it, permission denied in {probe}")
    return p


def sibling(path: Path, tag: str) -> Path:
    """``out/run.mcap`` -> ``out/run.TAG.mcap``."""
    suffix = path.suffix or ".mcap"
    stem = path.name[: -len(path.suffix)] if path.suffix else path.name
    return path.with_name(f"{stem}.{tag}{suffix}")


class LogTarget:
    """The file one run writes (``write_path``) and what becomes of it (``finish``)."""

    def __init__(self, path: str | os.PathLike, option: str = "--log"):
        self.path = check_log_path(path, option)
        self.replaces = self.path.exists()
        self.write_path = sibling(self.path, "partial") if self.replaces else self.path
        self.final_path: Path | None = None

    def prepare(self) -> Path:
        """Create the directory; returns the file to write."""
        try:
            self.write_path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RigError(f"cannot create the log directory {self.write_path.parent}: {exc.strerror}") from None
        return self.write_path

    def finish(self, ok: bool) -> Path:
        """Put the written log in its place: the path itself, unless a failed run would replace
        an existing log (then ``NAME.failed.mcap``). Returns where the log now is."""
        final = self.path
        if self.replaces:
            final = self.path if ok else sibling(self.path, "failed")
            try:
                os.replace(self.write_path, final)
            except OSError:
                final = self.write_path
        self.final_path = final
        return final

    def discard(self) -> None:
        """Nothing worth keeping was written (the run was refused before it started)."""
        try:
            os.unlink(self.write_path)
        except OSError:
            pass
