"""`rig run --live`: a Foxglove WebSocket client (the `websockets` package speaking the
Foxglove protocol) subscribes during a real run and gets every advertised channel, with the
same bytes and log times as the run's MCAP log; the server listens on 127.0.0.1 only; the
layout in docs/ names only paths the log has."""
from __future__ import annotations

import json
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest
from foxglove_client import SUBPROTOCOL, collect, connect_when_up, free_port, listeners, log_messages
from mcap.reader import make_reader
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parent.parent
RIG = [sys.executable, "-m", "rig.cli"]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    log = tmp / "run.mcap"
    port = free_port()
    proc = subprocess.Popen([*RIG, "run", "--duration", "3", "--log", str(log), "--live",
                             "--live-port", str(port), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    addresses: list[str] = []
    try:
        ws = connect_when_up(port, proc)
        addresses = listeners(port)
        seen = collect(ws)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    return {"log": log, "port": port, "channels": seen["channels"], "got": seen["got"], "addresses": addresses,
            "summary": json.loads(out), "stderr": err, "statuses": seen["statuses"]}


def test_listens_on_127_0_0_1_only(live_run):
    assert live_run["addresses"] == ["127.0.0.1"]
    port = live_run["port"]
    assert live_run["summary"]["live"] == {"url": f"ws://127.0.0.1:{port}", "port": port}


def test_every_advertised_channel_arrives_with_the_log_values(live_run):
    logged = log_messages(live_run["log"])
    advertised = {c["topic"] for c in live_run["channels"].values()}
    assert advertised == set(logged)  # every channel of the log, nothing else
    assert {"/rig/sample", "/rig/command", "/rig/status", "/rig/force", "/rig/event",
            "/rig/counts"} <= advertised and any(t.startswith("/can/") for t in advertised)
    for c in live_run["channels"].values():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        if c["topic"] == "/rig/sample":
            props = json.loads(c["schema"])["properties"]
            assert props["BODY_ACCEL_FL"]["unit"] == "m/s^2" and props["TYRE_LOAD_FL"]["unit"] == "N"
    got = live_run["got"]
    for topic in advertised - {"/rig/run"}:  # the config went out before the client came
        assert got[topic], f"nothing received on {topic}; server status: {live_run['statuses']}"
        for ns, payload in got[topic]:
            assert payload in logged[topic], topic  # the same record, byte for byte ...
            assert logged[topic][payload] == ns      # ... at the same log time
    samples = [json.loads(p) for _ns, p in got["/rig/sample"]]
    assert len(samples) > 100 and all("BODY_ACCEL_FL" in s for s in samples)
    idx = [s["sample"] for s in samples]
    assert idx == sorted(idx)


def test_the_first_channel_exists_before_the_server_listens():
    """rig.logs.live creates the run's raw-frame channel before it listens: a client that
    connects the moment the port opens gets it in its first advertisement, never while it is
    being added."""
    from rig.logs.live import LiveServer

    server = LiveServer(0, (1, "/can/rigvbus/x", "rig.CanFrame", b'{"type": "object"}'))
    try:
        with connect(f"ws://127.0.0.1:{server.port}", subprotocols=[SUBPROTOCOL],
                     open_timeout=5) as ws:
            ops = [json.loads(ws.recv(timeout=10)) for _ in range(2)]
    finally:
        server.stop()
    assert [op["op"] for op in ops] == ["serverInfo", "advertise"]
    assert [c["topic"] for c in ops[1]["channels"]] == ["/can/rigvbus/x"]


def test_layout_paths_exist_in_the_log(live_run):
    sys.path.insert(0, str(ROOT / "scripts"))
    from make_foxglove_layout import layout, paths

    lay = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text())
    assert lay == layout()  # the committed file is the script's
    with open(live_run["log"], "rb") as f:
        records = defaultdict(list)
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.startswith("/rig/") and len(records[ch.topic]) < 400:
                records[ch.topic].append(json.loads(m.data))
    for p in paths(lay):
        topic, _, rest = p.partition("{") if "{" in p else p.partition(".")
        if "{" in p:
            cond, _, field = rest.partition("}.")
            key, _, val = cond.partition("==")
            recs = [r for r in records[topic] if r.get(key) == json.loads(val)]
        else:
            field, recs = rest, records[topic]
        assert recs, p
        if field:
            assert any(field in r for r in recs), p


def test_a_port_in_use_is_refused_in_one_line():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        done = subprocess.run([*RIG, "run", "--duration", "1", "--no-log", "--live", "--live-port",
                               str(port)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1].startswith("rig run: error: cannot serve the live view")
