"""Helpers shared by the `rig design ga-lqg | h2hinf | reduce` studies (not a subcommand)."""
from __future__ import annotations

import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import ConfigError


def progress(study: str):
    """A progress callback for `study: message` lines on stderr; on a terminal also one line
    below them with a spinner, the last message and the time elapsed (rig.progress: the
    solvers give no fraction done, so no ETA), redrawn until the study ends."""
    import atexit

    from rig.progress import Progress

    bar = Progress(study, total=None, tty=sys.stderr.isatty(), what="starting")
    atexit.register(bar.close)

    def say(message: str) -> None:
        bar.note(message)
        bar.update(0, what=message)

    say.close = bar.close  # type: ignore[attr-defined]
    return say


def out_dir(path: str | None) -> Path | None:
    """Create and return --out DIR (None when not given); ConfigError if it is a file."""
    if not path:
        return None
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"--out {path} exists and is not a directory")
    p.mkdir(parents=True, exist_ok=True)
    return p


def positive_int(name: str, value: int, lo: int = 1) -> int:
    if value is None or value < lo:
        raise ConfigError(f"--{name} must be an integer >= {lo}, got {value}")
    return value


class _DaskExecutor:
    """A dask.distributed Client used as the GA's executor (it has submit -> future), with
    the local cluster it may have started; shutdown() closes both."""

    def __init__(self, scheduler: str | None, workers: int):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("--executor dask needs the optional 'distributed' package "
                              "(pip install 'rig[dask]')") from None
        self.cluster = None
        if scheduler:
            self.client = Client(scheduler)
        else:
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address=None)
            self.client = Client(self.cluster)

    def submit(self, fn, *args, **kwargs):
        return self.client.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(kind: str, workers: int, scheduler: str | None = None):
    """--executor process|thread|serial|dask -> an executor (None = serial in this process)."""
    if kind == "dask":
        return _DaskExecutor(scheduler, workers)
    if kind == "serial":
        return None
    if kind == "thread":
        return ThreadPoolExecutor(max_workers=workers)
    if kind == "process":
        return ProcessPoolExecutor(max_workers=workers)
    raise ConfigError(f"--executor must be process, thread, serial or dask, got {kind!r}")


def jsonable(obj: Any) -> Any:
    """Recursively turn numpy values and non-finite floats into JSON-safe values."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def dump_json(obj: Any) -> str:
    return json.dumps(jsonable(obj))


def report(result: dict, name: str, out: Path | None, wrote: Any, say, as_json: bool,
           text: Any) -> int:
    """A study's end: with --out DIR its result as DIR/<name>.json and a `wrote` line for each
    file in ``wrote``; then the result on stdout (rig.output.print_result). Returns 0."""
    from rig.output import print_result

    if out:
        (out / f"{name}.json").write_text(json.dumps(json.loads(dump_json(result)), indent=2))
        for p in wrote:
            say(f"wrote {p}")
    return print_result(result, as_json, text, dumps=dump_json)


def pct(ours: float, chapter: float | None) -> str:
    """Our figure against the chapter's, in per cent ('-' when there is none to compare)."""
    if chapter in (None, 0) or ours is None or not math.isfinite(ours):
        return "-"
    return f"{100.0 * (ours / chapter - 1.0):+.0f}%"
