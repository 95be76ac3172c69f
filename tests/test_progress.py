"""rig.progress: one redrawn line with an ETA on a terminal, a few plain lines otherwise;
`rig run` through a pseudo-terminal and through a pipe; nothing on --json stdout."""
from __future__ import annotations

import io
import json
import os
import pty
import select
import subprocess
import sys

from rig.progress import Progress

RIG = [sys.executable, "-m", "rig.cli"]


def test_plain_lines_every_tenth_with_eta():
    out = io.StringIO()
    with Progress("job", total=20.0, unit="s", stream=out, tty=False) as bar:
        for k in range(1, 201):
            bar.update(k * 0.1)
    lines = out.getvalue().splitlines()
    assert 9 <= len(lines) <= 12, lines
    assert all(line.startswith("job: ") for line in lines)
    assert "ETA" in lines[0] and lines[-1].startswith("job: 20.0 / 20.0 s (100 %)")


def test_terminal_redraws_one_line():
    out = io.StringIO()
    out.isatty = lambda: True  # type: ignore[method-assign]
    with Progress("job", total=10.0, unit="s", stream=out, tty=True) as bar:
        for k in range(1, 101):
            bar.update(k * 0.1)
    text = out.getvalue()
    assert "ETA" in text and "10.0/10.0 s" in text
    assert text.count("\n") <= 2  # redrawn in place, not a line per update


def test_unknown_total_spins_on_a_terminal_and_prints_notes_otherwise():
    out = io.StringIO()
    with Progress("h2hinf", what="solving scheme I", stream=out, tty=False) as bar:
        bar.note("scheme I solved")
        bar.update(0, what="solving scheme II")
    assert out.getvalue().splitlines() == ["h2hinf: scheme I solved"]
    out = io.StringIO()
    out.isatty = lambda: True  # type: ignore[method-assign]
    with Progress("h2hinf", what="solving scheme I", stream=out, tty=True) as bar:
        bar.note("scheme I solved")
        bar.update(0, what="solving scheme II")
    text = out.getvalue()
    assert "h2hinf: scheme I solved" in text and "h2hinf: solving scheme II" in text
    assert "0:00:0" in text  # time elapsed


def test_rig_run_on_a_terminal_and_through_a_pipe(tmp_path):
    # a pipe: a few plain lines, the JSON object alone on stdout
    done = subprocess.run([*RIG, "run", "--duration", "2", "--log", str(tmp_path / "a.mcap"), "--json"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["exit_reason"] == "completed"
    done = subprocess.run([*RIG, "run", "--duration", "2", "--log", str(tmp_path / "b.mcap")],
                          capture_output=True, text=True, timeout=300)
    progress = [ln for ln in done.stderr.splitlines() if " / 2.0 s (" in ln]
    assert 1 <= len(progress) <= 12 and "100 %" in progress[-1]
    # a terminal: stderr is a pty; the progress line is redrawn with an ETA
    master, slave = pty.openpty()
    proc = subprocess.Popen([*RIG, "run", "--duration", "2", "--log", str(tmp_path / "c.mcap")],
                            stdout=subprocess.DEVNULL, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    text = b""
    try:
        while True:
            ready, _, _ = select.select([master], [], [], 300)
            if not ready:
                break
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the child closed the terminal
                break
            if not chunk:
                break
            text += chunk
    finally:
        proc.wait(300)
        os.close(master)
    assert proc.returncode == 0
    out = text.decode(errors="replace")
    assert "ETA" in out and "rig run" in out
    assert "\r" in out or "\x1b[" in out  # redrawn in place
