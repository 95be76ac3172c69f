"""RPC III time-history files (rig.profiles.rpc3): round trips, a file from an independent writer, bad
files (one line naming the record), drive files through `rig profile` and `rig run`."""
from __future__ import annotations

import json
import struct
import subprocess
import sys

import numpy as np
import pytest

from rig.profiles.drive import make_profile
from rig.profiles.rpc3 import INT_FULL_SCALE, Rpc3Error, load_drive_rsp, read_rpc3, save_drive_rsp, write_rpc3


def _rng(seed=3):
    return np.random.default_rng(seed)


@pytest.mark.parametrize("n", [1, 1023, 1024, 1025, 5000])
def test_float_round_trip_is_exact_to_float32(tmp_path, n):
    x = _rng().normal(size=(n, 3)) * [1.0, 1e-3, 300.0]
    p = write_rpc3(tmp_path / "a.rsp", x, 0.002, ["A", "B", "C"], ["m/s^2", "m", "N"])
    f = read_rpc3(p)
    assert f.names == ["A", "B", "C"] and f.units == ["m/s^2", "m", "N"]
    assert f.dt == 0.002 and f.n == n
    np.testing.assert_array_equal(f.data, x.astype(np.float32).astype(float))
    assert (p.stat().st_size - 512 * int(f.header["NUM_HEADER_BLOCKS"])) % (1024 * 3 * 4) == 0  # whole frames


def test_short_integer_round_trip_within_half_a_count(tmp_path):
    x = _rng(5).normal(size=(3000, 4)) * [0.01, 0.02, 5.0, 0.0]
    f = read_rpc3(write_rpc3(tmp_path / "s.rsp", x, 1 / 500, list("ABCD"), ["m"] * 4, data_type="SHORT_INTEGER"))
    assert f.header["DATA_TYPE"] == "SHORT_INTEGER"
    for c in range(4):
        scale = float(f.header[f"SCALE.CHAN_{c + 1}"])
        peak = np.abs(x[:, c]).max()
        assert scale == (peak / INT_FULL_SCALE if peak > 0 else 1.0)
        assert np.abs(f.data[:, c] - x[:, c]).max() <= 0.5 * scale * (1 + 1e-9)


def test_drive_round_trip_and_rig_profile_rsp(tmp_path):
    prof = make_profile("random", duration=3.0, seed=4)
    out = tmp_path / "drive.rsp"
    save_drive_rsp(prof, out)
    back = load_drive_rsp(out)
    assert back.rate_hz == prof.rate_hz and back.n == prof.n
    np.testing.assert_allclose(back.x, prof.x, atol=1e-9)
    f = read_rpc3(out)
    assert f.names == ["FL", "FR", "RL", "RR"] and f.units == ["m"] * 4 and f.header["TIME_TYPE"] == "DRIVE"
    # make_profile (what rig run --profile uses) reads it too
    again = make_profile(str(out))
    np.testing.assert_allclose(again.x, prof.x, atol=1e-9)


def test_rig_profile_out_rsp_then_rig_run_profile_rsp(tmp_path):
    out = tmp_path / "b.rsp"
    r = subprocess.run([sys.executable, "-m", "rig.cli", "profile", "bump", "--out", str(out), "--json"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    f = read_rpc3(out)
    assert f.names == ["FL", "FR", "RL", "RR"]
    assert abs(np.abs(f.data).max() - 0.05) < 1e-6  # the default 50 mm bump
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--profile", str(out), "--controller", "passive",
                        "--no-log", "--json"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["exit_reason"] == "completed" and s["run_samples"] == f.n


# --- an independent writer, built only from the format description (not from rig.profiles.rpc3) ----

def independent_writer(path, channels, dt, *, kind="SHORT_INTEGER", ppf=256, ppg=512, full_last_group=False,
                       header_order=None):
    """Minimal RPC III writer: 128-byte keyword/value records in 512-byte blocks, FORMAT,
    NUM_HEADER_BLOCKS and NUM_PARAMS first, demultiplexed groups of PTS_PER_GROUP points per
    channel, last group holding only the remaining frames (unless full_last_group)."""
    names = list(channels)
    cols = [np.asarray(channels[k], float) for k in names]
    n = len(cols[0])
    frames = (n + ppf - 1) // ppf
    recs = {"CHANNELS": str(len(cols)), "DELTA_T": f"{dt:.6E}", "FILE_TYPE": "TIME_HISTORY",
            "TIME_TYPE": "RESPONSE", "PTS_PER_FRAME": str(ppf), "PTS_PER_GROUP": str(ppg),
            "FRAMES": str(frames), "DATA_TYPE": kind}
    scales = []
    for i, (nm, c) in enumerate(zip(names, cols), start=1):
        s = (np.abs(c).max() / 32767.0) if kind == "SHORT_INTEGER" else 1.0
        scales.append(s)
        recs[f"DESC.CHAN_{i}"] = nm
        recs[f"UNITS.CHAN_{i}"] = "m/s**2"
        recs[f"SCALE.CHAN_{i}"] = f"{s:.8E}"
    items = list(recs.items())
    if header_order == "reversed":
        items.reverse()
    nparams = 3 + len(items)
    nblocks = (nparams + 3) // 4
    head = [("FORMAT", "BINARY"), ("NUM_HEADER_BLOCKS", str(nblocks)), ("NUM_PARAMS", str(nparams))] + items
    raw = bytearray()
    for k, v in head:
        raw += k.encode().ljust(32, b"\0") + v.encode().ljust(96, b"\0")
    raw += b"\0" * (nblocks * 512 - len(raw))
    total = frames * ppf
    fmt = "<h" if kind == "SHORT_INTEGER" else "<f"
    fpg = ppg // ppf
    g0 = 0
    while g0 < total:
        pts = ppg if (full_last_group or total - g0 >= ppg) else total - g0
        for c, s in zip(cols, scales):
            for k in range(g0, g0 + pts):
                v = c[k] if k < n else 0.0
                raw += struct.pack(fmt, int(round(v / s)) if kind == "SHORT_INTEGER" else v)
        g0 += ppg
    assert fpg >= 1
    with open(path, "wb") as fh:
        fh.write(bytes(raw))


@pytest.mark.parametrize("kind,full,order", [("SHORT_INTEGER", False, None), ("SHORT_INTEGER", True, "reversed"),
                                             ("FLOATING_POINT", False, "reversed")])
def test_reads_a_file_from_an_independent_writer(tmp_path, kind, full, order):
    rng = _rng(9)
    n = 1300  # 5.08 frames of 256, 2.5 groups of 512: a partial last frame and group
    chans = {"WHEEL_ACCEL_FL": rng.normal(size=n) * 3.0, "WHEEL_ACCEL_FR": np.sin(np.arange(n) / 7.0)}
    p = tmp_path / "ind.rsp"
    independent_writer(p, chans, 1 / 500, kind=kind, full_last_group=full, header_order=order)
    f = read_rpc3(p)
    assert f.names == list(chans) and f.units == ["m/s**2"] * 2
    assert abs(f.dt - 0.002) < 1e-12
    assert f.n == 6 * 256  # whole frames, no SAMPLES keyword: padding kept
    for i, c in enumerate(chans.values()):
        tol = np.abs(c).max() / 32767.0 * 0.5 * (1 + 1e-9) if kind == "SHORT_INTEGER" else 1e-6 * np.abs(c).max()
        assert np.abs(f.data[:n, i] - c).max() <= tol
        assert np.all(f.data[n:, i] == 0.0)


# --- bad files: one line naming the record ------------------------------------------------

def _good(tmp_path, **kw):
    p = tmp_path / "g.rsp"
    write_rpc3(p, _rng().normal(size=(2000, 2)), 0.002, ["A", "B"], ["m", "m"], **kw)
    return p


def _set_record(path, key, value):
    raw = bytearray(path.read_bytes())
    for off in range(0, 512 * int(read_rpc3(path).header["NUM_HEADER_BLOCKS"]), 128):
        if raw[off:off + 32].split(b"\0")[0] == key.encode():
            raw[off + 32:off + 128] = value.encode().ljust(96, b"\0")
            path.write_bytes(bytes(raw))
            return
    raise AssertionError(key)


@pytest.mark.parametrize("mutate,expect", [
    (lambda p: p.write_bytes(p.read_bytes()[:-100]), "short data"),
    (lambda p: _set_record(p, "DATA_TYPE", "DOUBLE"), "DATA_TYPE is 'DOUBLE'"),
    (lambda p: _set_record(p, "FRAMES", "999999999"), "short data"),
    (lambda p: _set_record(p, "CHANNELS", "many"), "CHANNELS is 'many', not an integer"),
    (lambda p: _set_record(p, "CHANNELS", "100000"), "CHANNELS is 100000, outside"),
    (lambda p: _set_record(p, "DELTA_T", "-0.002"), "DELTA_T is '-0.002', must be > 0"),
    (lambda p: _set_record(p, "PTS_PER_GROUP", "1000"), "PTS_PER_GROUP 1000 is not a multiple"),
    (lambda p: _set_record(p, "NUM_HEADER_BLOCKS", "100000"), "NUM_HEADER_BLOCKS"),
    (lambda p: _set_record(p, "NUM_PARAMS", "40"), "NUM_PARAMS is 40, outside"),
    (lambda p: _set_record(p, "FORMAT", "ASCII"), "FORMAT is 'ASCII'"),
    (lambda p: p.write_bytes(b"FORMAT" + b"x" * 600), "header record 1"),
    (lambda p: p.write_bytes(b"\0" * 100), "shorter than one 512-byte header block"),
    (lambda p: _set_record(p, "SCALE.CHAN_2", "0"), "SCALE.CHAN_2 is 0"),
])
def test_bad_file_is_one_line_naming_the_record(tmp_path, mutate, expect):
    p = _good(tmp_path, data_type="SHORT_INTEGER")
    mutate(p)
    with pytest.raises(Rpc3Error) as info:
        read_rpc3(p)
    msg = str(info.value)
    assert "\n" not in msg and expect in msg and str(p) in msg


def test_missing_record_is_named(tmp_path):
    p = _good(tmp_path)
    _set_record(p, "DELTA_T", "")
    raw = bytearray(p.read_bytes())
    off = raw.index(b"DELTA_T\0")
    raw[off:off + 32] = b"XELTA_T".ljust(32, b"\0")
    p.write_bytes(bytes(raw))
    with pytest.raises(Rpc3Error, match="no DELTA_T record"):
        read_rpc3(p)


def test_bad_rsp_through_rig_run_is_one_line(tmp_path):
    p = _good(tmp_path, data_type="SHORT_INTEGER")
    _set_record(p, "DATA_TYPE", "BCD")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "run", "--profile", str(p), "--no-log"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "DATA_TYPE is 'BCD'" in lines[0] and "Traceback" not in r.stderr


def test_drive_file_needs_the_four_corners(tmp_path):
    p = _good(tmp_path)
    with pytest.raises(Rpc3Error, match="needs one channel FL"):
        load_drive_rsp(p)
