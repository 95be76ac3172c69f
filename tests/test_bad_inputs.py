"""Bad input never reaches a traceback (issue 13 point 4): a table of bad inputs, each run
through the real CLI as its own process. Each must end with exit code 1, exactly one line on
stderr (starting ``rig COMMAND: error:``), no traceback, nothing written half-way (the
``--log`` / ``--out`` of the case stays absent), and a peak memory of at most 200 MB (the
largest resident set of the process tree, from getrusage in a wrapper process).
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

RIG = [sys.executable, "-m", "rig.cli"]
PEAK_MB = 200.0
WRAPPER = (
    "import resource, subprocess, sys\n"
    "p = subprocess.run(sys.argv[1:])\n"
    "sys.stdout.write('%d %d\\n' % (p.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss))\n"
)


def _files(tmp: Path) -> dict[str, Path]:
    """The bad files the table refers to, by name."""
    f = {}
    f["dir"] = tmp / "adir"
    f["dir"].mkdir()
    f["binary"] = tmp / "binary.csv"
    f["binary"].write_bytes(bytes(range(256)) * 64)
    f["latin1"] = tmp / "latin1.csv"
    f["latin1"].write_bytes(b"t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n\xe9\n")
    f["binary_toml"] = tmp / "binary.toml"
    f["binary_toml"].write_bytes(b"\x00\x01\x02\xff\xfe" * 100)
    f["bad_toml"] = tmp / "bad.toml"
    f["bad_toml"].write_text("[quarter\nm2 = 3\n")
    f["binary_json"] = tmp / "binary.json"
    f["binary_json"].write_bytes(b"\xff\xfe\x00{" * 50)
    f["not_json"] = tmp / "lag.json"
    f["not_json"].write_text("{not json")
    f["wrong_json"] = tmp / "wrong.json"
    f["wrong_json"].write_text(json.dumps({"kind": "something-else"}))
    f["step"] = tmp / "step.csv"  # a 1e6 s time step: 7.45 GiB once resampled to 500 Hz
    f["step"].write_text("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n1000000,0,0,0,0\n")
    f["fast"] = tmp / "fast.csv"  # a 1 us step: 1 MHz
    f["fast"].write_text("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.000001,0,0,0,0\n0.000002,0,0,0,0\n")
    f["nonuniform"] = tmp / "nonuniform.csv"
    f["nonuniform"].write_text("t_s,FL_m,FR_m,RL_m,RR_m\n0,0,0,0,0\n0.002,0,0,0,0\n0.005,0,0,0,0\n")
    f["huge_sparse"] = tmp / "huge.csv"  # 300 MB (sparse: no disk used), over the size limit
    with open(f["huge_sparse"], "wb") as fh:
        fh.truncate(300 * 1024 * 1024)
    f["regular"] = tmp / "a_file"
    f["regular"].write_text("x")
    f["text"] = tmp / "notes.txt"
    f["text"].write_text("this is not an MCAP file\n" * 20)
    f["empty"] = tmp / "empty.mcap"
    f["empty"].write_bytes(b"")
    from rig.logs.mcaplog import McapLog

    f["idlog"] = tmp / "identify-lag.mcap"
    McapLog(f["idlog"], "rigvbus:x", {"command": "identify-lag"}).close({"kind": "identify-lag"})
    f.update(_rpc3_files(tmp))
    return f


def _rpc3_files(tmp: Path) -> dict[str, Path]:
    """Bad RPC III drive files, made from a good one (rig.profiles.rpc3's writer) by editing
    its header records (128 bytes each: a 32-byte keyword, a 96-byte value) or its data."""
    import numpy as np

    from rig.profiles.rpc3 import write_rpc3

    rate, n = 500.0, 2000
    t = np.arange(n) / rate
    x = 0.01 * np.sin(2 * np.pi * 1.0 * t) * np.sin(np.pi * t / t[-1])  # at rest at both ends
    names = ("FL", "FR", "RL", "RR")
    good = write_rpc3(tmp / "good.rsp", np.column_stack([x] * 4), 1.0 / rate, names, ["m"] * 4,
                      data_type="FLOATING_POINT")
    raw = good.read_bytes()

    def with_value(key: str, value: str) -> bytes:
        at = raw.index(key.encode().ljust(32, b"\0"))
        return raw[:at + 32] + value.encode().ljust(96, b"\0") + raw[at + 128:]

    f = {}
    for name, data in {
        "rsp_binary": bytes(range(256)) * 64,
        "rsp_text": b"this is not an RPC III file\n" * 40,
        "rsp_truncated": raw[: len(raw) // 2],
        "rsp_header_only": raw[:512],
        "rsp_frames_huge": with_value("FRAMES", "2000000000"),
        "rsp_channels_huge": with_value("CHANNELS", "99999"),
        "rsp_dt_huge": with_value("DELTA_T", "1e6"),
        "rsp_dt_zero": with_value("DELTA_T", "0"),
        "rsp_dt_nan": with_value("DELTA_T", "nan"),
        "rsp_units_newton": with_value("UNITS.CHAN_1", "N"),
        "rsp_no_fl": with_value("DESC.CHAN_1", "WHEEL"),
    }.items():
        f[name] = tmp / f"{name}.rsp"
        f[name].write_bytes(data)
    return f


def _big_csv(tmp: Path) -> Path:
    """The issue's 78 MB CSV (once 1.56 GB of peak memory): 1 kHz, about 14 min, valid rows,
    but it does not end at rest, so the run is refused after it is read."""
    import numpy as np

    path = tmp / "big.csv"
    n = 830_000
    t = np.arange(n) / 1000.0
    x = 0.001 * np.sin(2 * np.pi * 0.5 * t)
    with open(path, "w") as fh:
        fh.write("t_s,FL_m,FR_m,RL_m,RR_m\n")
        block = 50_000
        for k in range(0, n, block):
            tt, xx = t[k:k + block], x[k:k + block] + 0.0123456789
            fh.write("".join(f"{a!r},{b!r},{b!r},{b!r},{b!r}\n" for a, b in zip(tt.tolist(), xx.tolist())))
    return path


LOG = "{tmp}/out/never.mcap"
run = ["run", "--log", LOG]
ROWS = [
    # options that size the run
    ("duration-1e7", run + ["--duration", "1e7"], "--duration"),
    ("duration-negative", run + ["--duration", "-1"], "--duration"),
    ("duration-nan", run + ["--duration", "nan"], "--duration"),
    ("duration-inf", run + ["--duration", "inf"], "--duration"),
    ("rate-1e6", run + ["--rate", "1e6"], "--rate"),
    ("rate-0", run + ["--rate", "0"], "--rate"),
    ("rate-negative", run + ["--rate", "-500"], "--rate"),
    ("rate-nan", run + ["--rate", "nan"], "--rate"),
    ("sensor-timeout-0", run + ["--sensor-timeout", "0"], "--sensor-timeout"),
    ("sensor-timeout-negative", run + ["--sensor-timeout", "-1"], "--sensor-timeout"),
    ("sensor-timeout-huge", run + ["--sensor-timeout", "100000000"], "--sensor-timeout"),
    # fault injection specs
    ("inject-silence-negative", run + ["--inject", "silence:-5"], "silence:-5"),
    ("inject-dropout-zero-length", run + ["--inject", "dropout:10:0"], "dropout"),
    ("inject-corrupt-zero", run + ["--inject", "corrupt:0"], "corrupt"),
    ("inject-corrupt-fraction", run + ["--inject", "corrupt:2.5"], "corrupt"),
    ("inject-unknown", run + ["--inject", "melt:1"], "melt"),
    ("inject-not-a-number", run + ["--inject", "silence:abc"], "silence:abc"),
    ("inject-nan", run + ["--inject", "silence:nan"], "silence:nan"),
    # drive files
    ("profile-dev-zero", run + ["--profile", "/dev/zero"], "/dev/zero"),
    ("profile-directory", run + ["--profile", "{f:dir}"], "directory"),
    ("profile-binary-csv", run + ["--profile", "{f:binary}"], "binary"),
    ("profile-latin1-csv", run + ["--profile", "{f:latin1}"], "UTF-8"),
    ("profile-1e6-s-step", run + ["--profile", "{f:step}"], "Hz"),
    ("profile-1-us-step", run + ["--profile", "{f:fast}"], "Hz"),
    ("profile-nonuniform", run + ["--profile", "{f:nonuniform}"], "not uniform (0.002 after 0.0, sample period 0.0025 s)"),
    ("profile-300-MB", run + ["--profile", "{f:huge_sparse}"], "MB limit"),
    ("profile-missing", run + ["--profile", "{tmp}/missing.csv"], "no such file"),
    ("profile-unknown-name", run + ["--profile", "cobblestones"], "unknown profile"),
    # RPC III drive files (rig.profiles.rpc3)
    *[(f"profile-{name.replace('_', '-')}", run + ["--profile", f"{{f:{name}}}"], needle) for name, needle in (
        ("rsp_binary", "RPC III"), ("rsp_text", "RPC III"), ("rsp_truncated", "short data"),
        ("rsp_header_only", "NUM_HEADER_BLOCKS"), ("rsp_frames_huge", "FRAMES"), ("rsp_channels_huge", "CHANNELS"),
        ("rsp_dt_huge", "duration"), ("rsp_dt_zero", "DELTA_T"), ("rsp_dt_nan", "DELTA_T"),
        ("rsp_units_newton", "UNITS"), ("rsp_no_fl", "FL"))],
    # plant config and lag file
    ("plant-config-binary", run + ["--plant-config", "{f:binary_toml}"], "binary"),
    ("plant-config-syntax", run + ["--plant-config", "{f:bad_toml}"], "TOML"),
    ("plant-config-directory", run + ["--plant-config", "{f:dir}"], "directory"),
    ("plant-config-dev-zero", run + ["--plant-config", "/dev/zero"], "not a regular file"),
    ("plant-config-missing", run + ["--plant-config", "{tmp}/nope.toml"], "no such file"),
    ("lag-file-binary", run + ["--lag-file", "{f:binary_json}"], "lag file"),
    ("lag-file-not-json", run + ["--lag-file", "{f:not_json}"], "not JSON"),
    ("lag-file-wrong-kind", run + ["--lag-file", "{f:wrong_json}"], "identify-lag"),
    ("lag-file-dev-zero", run + ["--lag-file", "/dev/zero"], "not a regular file"),
    ("lag-file-directory", run + ["--lag-file", "{f:dir}"], "directory"),
    # log paths
    ("log-directory", ["run", "--log", "{f:dir}"], "directory"),
    ("log-under-a-regular-file", ["run", "--log", "{f:regular}/run.mcap"], "is a file"),
    ("log-dev-full", ["run", "--log", "/dev/full"], "not a regular file"),
    ("log-dev-null", ["run", "--log", "/dev/null"], "not a regular file"),
    ("log-empty-name", ["run", "--log", ""], "not a file name"),
    # rig report
    ("report-directory", ["report", "{f:dir}"], "not a regular file"),
    ("report-text-file", ["report", "{f:text}", "--no-plots"], "not an MCAP"),
    ("report-empty-file", ["report", "{f:empty}", "--no-plots"], "MCAP"),
    ("report-dev-zero", ["report", "/dev/zero", "--no-plots"], "not a regular file"),
    ("report-missing", ["report", "{tmp}/missing.mcap"], "does not exist"),
    ("report-identification-log", ["report", "{f:idlog}", "--no-plots"], "identify-lag"),
    # rig profile
    ("profile-cmd-duration-1e7", ["profile", "random", "--duration", "1e7", "--out", "{tmp}/p.csv"],
     "duration"),
    ("profile-cmd-rate-1e6", ["profile", "random", "--rate", "1e6", "--out", "{tmp}/p.csv"], "rate"),
    # rig plant
    ("plant-config-binary-direct", ["plant", "--config", "{f:binary_toml}"], "binary"),
    # identification commands
    ("identify-lag-rate-1e6", ["identify-lag", "--rate", "1e6", "--out", "{tmp}/out"], "--rate"),
    ("identify-damper-log-under-a-file", ["identify-damper", "--log", "{f:regular}/x.mcap", "--out", "{tmp}/out"],
     "is a file"),
    ("identify-lag-log-directory", ["identify-lag", "--log", "{f:dir}", "--out", "{tmp}/out"], "directory"),
    ("profile-78-MB-csv", run + ["--profile", "{f:big}"], "at rest"),
]


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad")
    f = _files(tmp)
    f["big"] = _big_csv(tmp)
    return tmp, f


def expand(argv: list[str], tmp: Path, f: dict) -> list[str]:
    out = []
    for a in argv:
        a = a.replace("{tmp}", str(tmp))
        a = re.sub(r"\{f:(\w+)\}", lambda m: str(f[m.group(1)]), a)
        out.append(a)
    return out


def run_case(argv: list[str], cwd: Path) -> tuple[int, str, float]:
    """(exit code, stderr, peak RSS of the process tree [MB])."""
    proc = subprocess.run([sys.executable, "-c", WRAPPER, *RIG, *argv], capture_output=True, text=True,
                          timeout=240, cwd=cwd, stdin=subprocess.DEVNULL)
    code, kb = proc.stdout.strip().splitlines()[-1].split()
    return int(code), proc.stderr, int(kb) / 1024.0


PEAK_OVERRIDE_MB: dict[str, float] = {}
"""Per-row memory limits above PEAK_MB (none: the 78 MB CSV peaks at about 120 MB)."""


def check(argv: list[str], needle: str, tmp: Path, peak_limit: float = PEAK_MB) -> None:
    code, err, peak_mb = run_case(argv, tmp)
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert code == 1, err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rig {argv[0]}: error:"), lines[0]
    assert needle in lines[0], lines[0]
    assert peak_mb <= peak_limit, f"{peak_mb:.0f} MB"
    assert not (tmp / "out" / "never.mcap").exists()
    assert not (tmp / "p.csv").exists()


@pytest.mark.parametrize("name,argv,needle", ROWS, ids=[r[0] for r in ROWS])
def test_bad_input(bad_files, name, argv, needle):
    tmp, f = bad_files
    check(expand(argv, tmp, f), needle, tmp, PEAK_OVERRIDE_MB.get(name, PEAK_MB))
