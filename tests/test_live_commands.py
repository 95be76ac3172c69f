"""`--live` on the other commands that touch a bus and log (rig.logs.live.add_live_options):
`rig identify-lag` joined to a `rig plant --model bench` it did not start, over rigvbus,
serves its log's channels (the raw frames and /rig/run) to a Foxglove client on 127.0.0.1
only, with the bytes and log times of its MCAP log; `rig iterate`'s runs (rig.profiles.
iteration.RigSession) serve one after another on one port; a bad --live-port is one line."""
from __future__ import annotations

import json
import subprocess
import sys
import threading

import pytest
from foxglove_client import collect, connect_when_up, free_port, listeners, log_messages
from test_identify_join import SHORT_LAG, BenchPlant

RIG = [sys.executable, "-m", "rig.cli"]


@pytest.fixture
def bench():
    plant = BenchPlant("lockstep", name="live")
    yield plant
    plant.stop()


def test_identify_lag_live_on_a_bench_it_did_not_start(bench, tmp_path):
    port = free_port()
    out = tmp_path / "id"
    proc = subprocess.Popen([*RIG, "identify-lag", "--bus", bench.bus, "--live", "--live-port", str(port),
                             "--json", "--out", str(out), *SHORT_LAG],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ws = connect_when_up(port, proc)
        addresses = listeners(port)
        seen = collect(ws)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, stderr
    result = json.loads(stdout)  # still one JSON object on stdout
    assert f"live view on ws://127.0.0.1:{port}" in stderr
    assert addresses == ["127.0.0.1"]
    assert bench.running(), "identify-lag stopped a plant it did not start"
    logged = log_messages(out / "identify-lag.mcap")
    assert result["log"] == str(out / "identify-lag.mcap")
    raw = f"/can/rigvbus/{bench.channel}"
    advertised = {c["topic"] for c in seen["channels"].values()}
    assert advertised == set(logged) == {raw, "/rig/run"}  # every channel of the log, nothing else
    frames = seen["got"][raw]
    # the test streams 9 s of bench time at 500 Hz, several frames a sample: the client got most
    # of it, each frame the logged record byte for byte at its log time
    assert len(frames) > 1000, f"{len(frames)} frames; server status: {seen['statuses']}"
    for ns, payload in frames:
        assert logged[raw].get(payload) == ns
    directions = {json.loads(p)["direction"] for _ns, p in frames}
    assert directions == {"rx", "tx"}


def test_iterate_runs_serve_one_after_another_on_one_port(tmp_path):
    """Two runs of a RigSession (rig iterate's) with live_port 0: the first finds a free port
    and says where, the second serves on the same one; a client that reconnects after each run
    gets each run's DAQ samples as its log has them."""
    import re
    import time

    from rig.profiles.drive import make_profile, save_drive_file
    from rig.profiles.iteration import RigSession, RigSettings

    drive = make_profile("iso-B", duration=3.0, seed=3)
    path = save_drive_file(drive, tmp_path / "d.rsp")
    settings = RigSettings(plant="quarter", current_a=0.0, live_port=0)
    lines: list[str] = []
    sessions: list[dict] = []
    done = threading.Event()

    def client() -> None:
        while not done.is_set() and not any(ln.startswith("live view") for ln in lines):
            time.sleep(0.01)
        found = [re.search(r":(\d+) ", ln) for ln in lines if ln.startswith("live view")]
        if not found or found[0] is None:
            return
        port = int(found[0].group(1))
        while not done.is_set():
            try:
                ws = connect_when_up(port, alive=lambda: not done.is_set())
            except AssertionError:
                return
            sessions.append(collect(ws, timeout=30))

    t = threading.Thread(target=client)
    t.start()
    try:
        with RigSession(settings, lines.append) as session:
            s1, _ = session.run(path, tmp_path / "one.mcap")
            port = settings.live_port
            s2, _ = session.run(path, tmp_path / "two.mcap")
    finally:
        done.set()
        t.join(120)
    assert port and s1["live"]["port"] == s2["live"]["port"] == port
    assert [ln for ln in lines if ln.startswith("live view")] == [
        f"live view on ws://127.0.0.1:{port} (Foxglove: open connection)"]  # said once
    assert len(sessions) == 2, [sorted(s["got"]) for s in sessions]
    for seen, log in zip(sessions, ("one.mcap", "two.mcap")):
        samples = seen["got"]["/rig/sample"]
        assert samples, seen["statuses"]
        logged = log_messages(tmp_path / log)["/rig/sample"]
        assert all(logged.get(p) == ns for ns, p in samples), log


@pytest.mark.parametrize("command", [["identify-lag"], ["identify-damper"],
                                     ["iterate", "--target", "nosuch.rsp"], ["run"]])
def test_a_bad_live_port_is_one_line(command):
    done = subprocess.run([*RIG, *command, "--live", "--live-port", "70000"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        f"rig {command[0]}: error: --live-port must be 0..65535, got 70000"]
