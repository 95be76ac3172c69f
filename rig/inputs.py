"""Bounds on everything the CLI reads, checked before any big allocation.

Every input file (drive CSV, plant TOML, lag/damper JSON, MCAP log) and every option that
sizes work (duration, rate, sensor timeout) goes through here first; a bad one is a
RigError (one line, exit 1), never a traceback, a half-written output or a memory blow-up.

Limits (stated, and why):
- ``MAX_DURATION_S`` 4 h: a run's drive profile is held in memory (4 posts x 8 bytes x 500
  Hz = 58 MB per hour); the longest run the project tests is the 1-hour soak.
- ``MIN_RATE_HZ`` .. ``MAX_RATE_HZ`` 10 .. 1000 Hz: the DBC's frames at 1 kHz already need
  104 % of a 1 Mbit/s bus (`rig busload`); below 10 Hz the 0.1-20 Hz drives alias.
- ``MAX_PROFILE_SAMPLES``: duration x rate at most 4 h at 500 Hz (7.2 million samples).
- text files: at most ``MAX_TEXT_BYTES`` (256 MB for a drive CSV, 1 MB for TOML/JSON
  configs), UTF-8, no NUL byte; a directory, device (/dev/zero) or FIFO is refused.
"""
from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

from rig.errors import ConfigError, RigError

MAX_DURATION_S = 4 * 3600.0
MIN_RATE_HZ = 10.0
MAX_RATE_HZ = 1000.0
MAX_PROFILE_SAMPLES = int(MAX_DURATION_S * 500) + 1
MAX_CSV_BYTES = 256 * 1024 * 1024
MAX_CONFIG_BYTES = 1024 * 1024
MAX_SENSOR_TIMEOUT_S = 60.0


def check_regular_file(path: str | os.PathLike, what: str, max_bytes: int) -> Path:
    """``path`` if it is a regular file of at most ``max_bytes``; ConfigError otherwise."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise ConfigError(f"cannot read {what} {p}: no such file") from None
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {p}: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(f"{what} {p} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(f"{what} {p} is not a regular file (a device, FIFO or socket)")
    if st.st_size > max_bytes:
        raise ConfigError(f"{what} {p} is {st.st_size / 1e6:.1f} MB, over the {max_bytes / 1e6:g} MB limit")
    if not os.access(p, os.R_OK):
        raise ConfigError(f"cannot read {what} {p}: permission denied")
    return p


def read_text(path: str | os.PathLike, what: str, max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The whole text of a small file (config, JSON), checked: regular, bounded, UTF-8, no NUL."""
    p = check_regular_file(path, what, max_bytes)
    try:
        with open(p, "rb") as f:
            raw = f.read(max_bytes + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {p}: {exc.strerror}") from None
    if len(raw) > max_bytes:
        raise ConfigError(f"{what} {p} is over the {max_bytes / 1e6:g} MB limit")
    return decode_text(raw, p, what)


def decode_text(raw: bytes, path: Path, what: str, lineno: int | None = None) -> str:
    """``raw`` as UTF-8 text; ConfigError naming the file (and line) for binary content."""
    where = f"{path}" + (f" line {lineno}" if lineno is not None else "")
    if b"\0" in raw:
        raise ConfigError(f"{what} {where}: binary content (NUL byte), not a text file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} {where}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset {exc.start})") from None


def iter_text_lines(path: str | os.PathLike, what: str, max_bytes: int = MAX_CSV_BYTES):
    """(line number, text) of a bounded text file, read line by line (no whole-file copy)."""
    p = check_regular_file(path, what, max_bytes)
    try:
        f = open(p, "rb")
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {p}: {exc.strerror}") from None
    with f:
        for lineno, raw in enumerate(f, start=1):
            if len(raw) > 1 << 20:
                raise ConfigError(f"{what} {p} line {lineno}: longer than 1 MB")
            yield lineno, decode_text(raw, p, what, lineno)


def check_number(name: str, value, lo: float, hi: float, unit: str = "", integer: bool = False,
                 lo_open: bool = False) -> None:
    """ConfigError unless ``lo <= value <= hi`` (``lo < value`` with ``lo_open``), finite."""
    u = f" {unit}" if unit else ""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    bad = not math.isfinite(v) or v > hi or (v <= lo if lo_open else v < lo)
    if integer and not bad and v != int(v):
        bad = True
    if bad:
        rng = (f"positive and <= {hi:g}{u}" if lo_open and lo == 0
               else f"{'>' if lo_open else '>='} {lo:g}{u} and <= {hi:g}{u}")
        raise ConfigError(f"{name} must be {'a whole number ' if integer else ''}{rng}, got {value:g}{u}"
                          if isinstance(value, (int, float)) else f"{name} must be {rng}, got {value!r}")


def check_run_options(*, duration: float | None, rate: float, sensor_timeout: int | None = None) -> None:
    """The options that size a run: refused at once, before anything is built or started."""
    check_number("--rate", rate, MIN_RATE_HZ, MAX_RATE_HZ, "Hz")
    if duration is not None:
        check_number("--duration", duration, 0.0, MAX_DURATION_S, "s", lo_open=True)
    if sensor_timeout is not None:
        check_number("--sensor-timeout", sensor_timeout, 1, max(1.0, MAX_SENSOR_TIMEOUT_S * rate),
                     "samples", integer=True)


def load_lag_result(path: str | Path) -> dict:
    """Read a `rig identify-lag` result file; RigError with one line when it is not one."""
    try:
        data = json.loads(read_text(path, "lag file"))
    except json.JSONDecodeError as exc:
        raise RigError(f"lag file {path} is not JSON: {exc.msg} at line {exc.lineno}") from None
    if not isinstance(data, dict) or data.get("kind") != "rig.bench.identify-lag":
        raise RigError(f"lag file {path} is not a `rig identify-lag` result")
    tau = data.get("tau_s")
    model = data.get("lag_model")
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or tau < 0 or not isinstance(model, dict):
        raise RigError(f"lag file {path}: missing or bad tau_s / lag_model")
    return data
