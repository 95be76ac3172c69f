"""Errors and defaults as a user meets them at the command line (issue 12 point 8): each
case checks the one-line message and the exit code, through the real CLI process."""
from __future__ import annotations

import subprocess
import sys

RIG = [sys.executable, "-m", "rig.cli"]


def rig(*args, timeout=120, **kw):
    return subprocess.run(RIG + list(args), capture_output=True, text=True, timeout=timeout, **kw)


def one_error_line(proc, prefix: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert "Traceback" not in proc.stderr
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(prefix), lines[0]
    return lines[0]


def test_version():
    proc = rig("--version")
    assert proc.returncode == 0 and proc.stdout.strip().startswith("rig ") and proc.stdout.strip() != "rig unknown"


def test_busload_over_the_limit_exits_1_with_one_line():
    proc = rig("busload", "--rate", "1000")
    assert proc.returncode == 1
    line = one_error_line(proc, "rig busload: error: ")
    assert "4-post" in line and "60 %" in line
    assert "OVER" in proc.stdout


def test_busload_at_the_default_rate_exits_0_though_the_all_frames_sum_is_reported():
    proc = rig("busload")
    assert proc.returncode == 0 and proc.stderr == ""
    assert "all" in proc.stdout


def test_busload_help_shows_60_percent():
    proc = rig("busload", "--help")
    assert proc.returncode == 0 and "60 %" in proc.stdout and "60 %%" not in proc.stdout


def test_busload_into_a_closed_pipe_has_no_traceback():
    proc = subprocess.run(" ".join(RIG) + " busload --json | true", shell=True,
                          capture_output=True, text=True, timeout=120)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr


def _defaults(command: str) -> dict:
    from rig.cli import build_parser

    parser = build_parser()
    args = parser.parse_args([command] + (["random"] if command == "profile" else []))
    return vars(args)


def test_one_drive_seed_default_across_commands():
    """The previewed profile (`rig profile`) is the one played (`rig run`, `rig experiment`)."""
    from rig.profiles.drive import DRIVE_SEED

    assert _defaults("profile")["seed"] == _defaults("run")["seed"] == _defaults("experiment")["first_seed"] == DRIVE_SEED


def test_damper_defaults_that_differ_say_why():
    run_help = " ".join(rig("run", "--help").stdout.split())
    assert "default automotive" in run_help and "Table 4.5" in run_help
    for study in ("delay-margin", "chapter-tables"):
        text = " ".join(rig("design", study, "--help").stdout.split())
        assert "reproduces the chapter" in text and "rig run` defaults to automotive" in text


def test_smc_is_a_controller_of_rig_run(tmp_path):
    proc = rig("run", "--controller", "smc", "--duration", "1", "--no-log", "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    import json

    s = json.loads(proc.stdout)
    assert s["controller"] == "smc" and s["exit_reason"] == "completed"
