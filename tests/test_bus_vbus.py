"""The virtual bus: vcan semantics among processes, python-can tools on it, robustness.

Integration tests run over every available bus (``bus_params``); tests of rigvbus internals
(ring, doorbells, directory) run on rigvbus only.
"""
from __future__ import annotations

import fcntl
import json
import os
import select
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest
from bus_params import fresh_spec
from can.exceptions import CanInitializationError, CanOperationError

from rig.bus import open_bus, parse_spec, vbus
from rig.errors import BusError

PEER = Path(__file__).with_name("bus_peer.py")


@pytest.fixture(autouse=True, params=["native", "python"])
def ring_path(request, monkeypatch):
    """Every test runs twice: rigvbus's C fast path, then its pure-Python path (child
    processes inherit the choice through RIGVBUS_NATIVE)."""
    if request.param == "native" and vbus._native is None:
        pytest.skip("rig.bus._ring is not built (test_native_extension_is_built fails)")
    monkeypatch.setenv("RIGVBUS_NATIVE", "1" if request.param == "native" else "0")
    return request.param


class Peer:
    """A bus member in a child process (tests/bus_peer.py); always reaped by ``close``."""

    def __init__(self, mode: str, spec: str, *args: object):
        self.proc = subprocess.Popen(
            [sys.executable, str(PEER), mode, spec, *map(str, args)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        line = self.proc.stdout.readline()
        if line.strip() != "ready":
            self.close()
            raise AssertionError(f"peer {mode} did not start: {self.proc.stderr.read()}")

    def go(self) -> None:
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()

    def output(self, timeout: float = 30.0) -> list[str]:
        out, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, err
        return out.splitlines()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.communicate()


@pytest.fixture
def peers():
    started: list[Peer] = []

    def start(mode: str, spec: str, *args: object) -> Peer:
        peer = Peer(mode, spec, *args)
        started.append(peer)
        return peer

    yield start
    for peer in started:
        peer.close()


@pytest.fixture
def buses():
    """Open buses through this and they are shut down at the end of the test."""
    opened: list[can.BusABC] = []

    def open_(spec: str, **kwargs) -> can.BusABC:
        bus = open_bus(spec, **kwargs)
        opened.append(bus)
        return bus

    yield open_
    for bus in opened:
        bus.shutdown()


def frame(can_id: int, data: bytes = b"", **kwargs) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=can_id > 0x7FF, **kwargs)


def drain(bus: can.BusABC, timeout: float = 0.2) -> list[can.Message]:
    got = []
    while (msg := bus.recv(timeout)) is not None:
        got.append(msg)
    return got


# ------------------------------------------------------------------ integration suite
def test_two_senders_every_receiver_sees_all_frames_in_one_order(bus_spec, peers):
    n = 1000
    receivers = [peers("recv", bus_spec, 2 * n, 30) for _ in range(2)]
    senders = [peers("send", bus_spec, n, 0x100), peers("send", bus_spec, n, 0x200)]
    for s in senders:
        s.go()
    seen = [[json.loads(line) for line in r.output()] for r in receivers]
    for s in senders:
        assert s.output() == ["sent"]
    for frames in seen:
        assert len(frames) == 2 * n
        for can_id in (0x100, 0x200):
            indices = [int.from_bytes(bytes.fromhex(f["data"]), "little")
                       for f in frames if f["id"] == can_id]
            assert indices == list(range(n))  # complete and in send order
        stamps = [f["ts"] for f in frames]
        assert stamps == sorted(stamps)  # timestamps never go backwards
        assert all(f["rx"] for f in frames)
    order = [[(f["id"], f["data"]) for f in frames] for frames in seen]
    assert order[0] == order[1]  # one bus order, as on a wire
    if bus_spec.startswith("rigvbus"):
        assert [f["ts"] for f in seen[0]] == [f["ts"] for f in seen[1]]


def test_receive_own_messages(bus_spec, buses):
    own = buses(bus_spec, receive_own_messages=True)
    other = buses(bus_spec)
    own.send(frame(0x321, b"\x01\x02"))
    echo = own.recv(1.0)
    assert (echo.arbitration_id, bytes(echo.data), echo.is_rx) == (0x321, b"\x01\x02", False)
    rx = other.recv(1.0)
    assert (rx.arbitration_id, rx.is_rx) == (0x321, True)
    other.send(frame(0x322))
    assert other.recv(0.1) is None  # no own frames unless asked for
    assert own.recv(1.0).arbitration_id == 0x322


def test_members_join_and_leave_at_any_time(bus_spec, buses):
    a, b = buses(bus_spec), buses(bus_spec)
    a.send(frame(0x10))
    late = buses(bus_spec)
    a.send(frame(0x11))
    assert [m.arbitration_id for m in drain(late)] == [0x11]  # only what came after joining
    b.shutdown()
    a.send(frame(0x12))
    assert [m.arbitration_id for m in drain(late)] == [0x12]
    a.shutdown()
    newcomer = buses(bus_spec)
    late.send(frame(0x13))
    assert [m.arbitration_id for m in drain(newcomer)] == [0x13]


def test_killed_member_disturbs_no_one(bus_spec, buses, peers):
    a, b = buses(bus_spec), buses(bus_spec)
    victim = peers("hold", bus_spec)
    a.send(frame(0x20, b"\x00"))  # the victim is a member now
    victim.proc.send_signal(signal.SIGKILL)
    victim.proc.wait()
    for i in range(200):
        a.send(frame(0x21, bytes([i])))
    got = drain(b)
    assert [m.data[0] for m in got if m.arbitration_id == 0x21] == list(range(200))
    if bus_spec.startswith("rigvbus"):
        assert a.stats["stale_removed"] >= 1
        assert not [n for n in os.listdir(a._dir) if n.endswith(f"-{victim.proc.pid}.sock")]


def test_filters(bus_spec, buses):
    tx = buses(bus_spec)
    rx = buses(bus_spec, can_filters=[{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}])
    for can_id in (0x100, 0x10F, 0x110, 0x200):
        tx.send(frame(can_id))
    tx.send(can.Message(arbitration_id=0x100, is_extended_id=True))
    assert [m.arbitration_id for m in drain(rx)] == [0x100, 0x10F]
    rx.set_filters(None)
    tx.send(frame(0x200))
    assert [m.arbitration_id for m in drain(rx)] == [0x200]


def test_frame_kinds_and_fd_flags_survive(bus_spec, buses):
    tx, rx = buses(bus_spec, fd=True), buses(bus_spec, fd=True)
    sent = [
        frame(0x7FF, bytes(range(8))),
        frame(0x1ABCDEF0, b"\xaa"),
        can.Message(arbitration_id=0x55, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(arbitration_id=0x66, is_extended_id=False, data=bytes(range(64)),
                    is_fd=True, bitrate_switch=True),
        can.Message(arbitration_id=0x67, is_extended_id=False, data=bytes(12), is_fd=True,
                    error_state_indicator=True),
    ]
    for msg in sent:
        tx.send(msg)
    got = drain(rx)
    assert len(got) == len(sent)
    for s, g in zip(sent, got):
        assert g.equals(s, timestamp_delta=None, check_channel=False, check_direction=False)


def test_python_can_logger_records_frames_from_another_process(bus_spec, tmp_path):
    interface, channel = parse_spec(bus_spec)
    log = tmp_path / "bus.log"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", interface, "-c", channel, "-f", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert logger.stdout.readline().startswith("Connected to")  # it is on the bus
        sender = subprocess.run(
            [sys.executable, "-c",
             ("import sys, can; from rig.bus import open_bus\n"
              "bus = open_bus(sys.argv[1])\n"
              "for i in range(20): bus.send(can.Message(arbitration_id=0x300 + i, "
              "data=bytes([i] * 8), is_extended_id=False))\n"
              "bus.shutdown()"), bus_spec],
            capture_output=True, text=True, timeout=30,
        )
        assert sender.returncode == 0, sender.stderr
        time.sleep(1.0)  # grace for the logger's Notifier thread to read them before SIGINT
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=10)
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.communicate()
    frames = [m for m in can.LogReader(str(log)) if 0x300 <= m.arbitration_id < 0x314]
    assert [m.arbitration_id for m in frames] == [0x300 + i for i in range(20)]
    assert [bytes(m.data) for m in frames] == [bytes([i] * 8) for i in range(20)]
    stamps = [m.timestamp for m in frames]
    assert stamps == sorted(stamps) and stamps[0] > 1e9  # real epoch timestamps


def test_fileno_is_readable_exactly_when_a_frame_waits(bus_spec, buses):
    tx, rx = buses(bus_spec), buses(bus_spec)
    drain(rx, 0.05)
    assert select.select([rx], [], [], 0.05)[0] == []
    tx.send(frame(0x42))
    assert select.select([rx], [], [], 2.0)[0] == [rx]
    assert rx.recv(0).arbitration_id == 0x42


def test_asyncio_notifier_reads_through_fileno(bus_spec, buses):
    import asyncio

    tx, rx = buses(bus_spec), buses(bus_spec)

    async def main() -> list[int]:
        reader = can.AsyncBufferedReader()
        notifier = can.Notifier(rx, [reader], loop=asyncio.get_running_loop())
        assert [type(r) for r in notifier._readers] == [int]  # the event loop, not a thread
        try:
            for i in range(5):
                tx.send(frame(0x500 + i))
            return [(await asyncio.wait_for(reader.get_message(), 5.0)).arbitration_id
                    for _ in range(5)]
        finally:
            notifier.stop()

    assert asyncio.run(main()) == [0x500 + i for i in range(5)]


# ------------------------------------------------------------------ rigvbus internals
@pytest.fixture
def spec() -> str:
    return fresh_spec("rigvbus")


def test_directories_and_files_are_private(spec, buses):
    bus = buses(spec)
    for path in (bus._dir.parent, bus._dir):
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o700
    for name in os.listdir(bus._dir):
        assert stat.S_IMODE(os.stat(bus._dir / name).st_mode) == 0o600


def test_loose_base_dir_is_tightened_and_foreign_one_refused(tmp_path, monkeypatch, buses):
    base = tmp_path / "base"
    base.mkdir(mode=0o777)
    os.chmod(base, 0o777)
    monkeypatch.setenv("RIGVBUS_DIR", str(base))
    buses("rigvbus:x1")
    assert stat.S_IMODE(os.stat(base).st_mode) == 0o700
    if os.getuid() != 0:
        pytest.skip("needs root to hand the directory to another user")
    foreign = tmp_path / "foreign"
    foreign.mkdir(mode=0o700)
    os.chown(foreign, 4242, 4242)
    monkeypatch.setenv("RIGVBUS_DIR", str(foreign))
    with pytest.raises(CanInitializationError, match="belongs to uid 4242"):
        vbus.VirtualRigBus("x2")


def test_bad_channel_names_are_refused():
    for name in ("", "../x", "a/b", ".hidden", "x" * 65):
        with pytest.raises(CanInitializationError, match="bad channel name"):
            vbus.VirtualRigBus(name)


def test_last_member_removes_channel_and_killed_ones_are_swept(spec, buses, peers):
    victim = peers("hold", spec)
    bus = buses(spec)
    directory = bus._dir
    victim.proc.send_signal(signal.SIGKILL)
    victim.proc.wait()
    bus.shutdown()  # last live member: sweeps the dead one's doorbell, removes the channel
    assert not directory.exists()


def test_stopped_member_never_blocks_senders(spec, buses, peers):
    tx = buses(spec)
    rx = buses(spec)
    sleeper = peers("hold", spec)
    sleeper.proc.send_signal(signal.SIGSTOP)
    try:
        n = 20000  # more frames than the ring holds
        for i in range(n):
            tx.send(frame(0x77, i.to_bytes(4, "little")))
    finally:
        sleeper.proc.send_signal(signal.SIGCONT)
    assert tx.stats["bell_full"] > 0
    got = [int.from_bytes(m.data, "little") for m in drain(rx, 0.05)]
    assert got[-1] == n - 1 and got == list(range(got[0], n))  # the newest, in order
    assert rx.stats["overrun"] == got[0] > 0  # lost frames are counted, not hidden


def test_small_ring_overrun_keeps_order_and_counts_losses(spec, buses):
    tx = buses(spec, nslots=16)
    rx = buses(spec)
    for i in range(100):
        tx.send(frame(0x1, bytes([i])))
    got = [m.data[0] for m in drain(rx, 0.05)]
    assert got == list(range(100 - len(got), 100)) and 0 < len(got) < 16
    assert rx.stats["overrun"] == 100 - len(got)


def test_send_gives_up_when_channel_lock_is_stuck(spec, buses):
    bus = buses(spec)
    fd = os.open(bus._dir / "ring", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # as if a member were stopped inside send()
        with pytest.raises(CanOperationError, match="lock held"):
            bus.send(frame(0x1), timeout=0.05)
    finally:
        os.close(fd)
    bus.send(frame(0x2))  # free again


def test_invalid_frames_are_refused(spec, buses):
    bus = buses(spec)
    with pytest.raises(ValueError, match="max 8"):
        bus.send(frame(0x1, bytes(9)))
    with pytest.raises(ValueError, match="FD length"):
        bus.send(can.Message(arbitration_id=1, data=bytes(9), is_fd=True, is_extended_id=False))
    with pytest.raises(ValueError, match="11 bits"):
        bus.send(can.Message(arbitration_id=0x800, is_extended_id=False))


def test_threads_share_one_bus(spec, buses):
    tx, rx = buses(spec), buses(spec)

    def burst(can_id: int) -> None:
        for i in range(2000):
            tx.send(frame(can_id, i.to_bytes(2, "little")))

    threads = [threading.Thread(target=burst, args=(cid,)) for cid in (0x1, 0x2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    got = drain(rx, 0.05)
    for cid in (0x1, 0x2):
        assert [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == cid] == list(
            range(2000)
        )


def test_plugin_is_registered_and_detects_open_channels(spec, buses):
    channel = parse_spec(spec)[1]
    bus = can.Bus(interface="rigvbus", channel=channel, bitrate=500000, single_handle=True)
    try:
        assert isinstance(bus, vbus.VirtualRigBus)
        configs = can.detect_available_configs(interfaces=["rigvbus"])
        assert {"interface": "rigvbus", "channel": channel} in configs
    finally:
        bus.shutdown()
    with pytest.raises(CanOperationError):
        bus.send(frame(0x1))
    bus.shutdown()  # twice is fine


def test_channels_whose_members_all_died_are_swept(tmp_path, monkeypatch, buses, peers):
    monkeypatch.setenv("RIGVBUS_DIR", str(tmp_path / "base"))
    dead, live = "dead-ch", "live-ch"
    victim = peers("hold", f"rigvbus:{dead}")
    buses(f"rigvbus:{live}")
    victim.proc.send_signal(signal.SIGKILL)
    victim.proc.wait()
    base = vbus.base_dir()
    assert vbus.sweep_dead_channels(base) == []  # too young to judge
    for name in (dead, live):
        os.utime(base / name, (1e9, 1e9))
    assert vbus.sweep_dead_channels(base) == [dead]
    assert sorted(os.listdir(base)) == [live]


def test_bus_inherited_through_fork_refuses_to_send(spec, buses):
    bus = buses(spec)
    pid = os.fork()
    if pid == 0:  # child: the inherited bus must not write the parent's ring
        try:
            bus.send(frame(0x1))
            code = 1
        except CanOperationError:
            code = 0
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0


def test_python_can_logger_records_a_running_rig(tmp_path):
    """`python -m can.logger -i rigvbus -c CHANNEL` beside a real-time `rig plant`: every DAQ
    frame it records decodes with a good CRC and consecutive counters."""
    from rig.plant.process import PlantProcess
    from rig.wire.codec import Codec

    log = tmp_path / "rig.log"
    with PlantProcess(model="quarter", clock="realtime") as plant:
        channel = parse_spec(plant.bus_spec)[1]
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "rigvbus", "-c", channel, "-f", str(log)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        try:
            assert logger.stdout.readline().startswith("Connected to")
            time.sleep(1.0)  # let it record about 500 samples
            logger.send_signal(signal.SIGINT)
            logger.communicate(timeout=10)
        finally:
            if logger.poll() is None:
                logger.kill()
                logger.communicate()
    codec = Codec()
    body = codec.frame_id("DAQ_ACCEL_BODY")
    frames = list(can.LogReader(str(log)))
    decoded = [codec.decode(m) for m in frames if m.arbitration_id == body]
    assert len(decoded) >= 20 and all(f is not None for f in decoded)
    assert sum(codec.drops.values()) == 0, codec.drops
    stamps = [m.timestamp for m in frames]
    assert stamps == sorted(stamps)


def test_ring_of_another_layout_is_replaced_when_nobody_uses_it(spec, buses):
    channel = parse_spec(spec)[1]
    directory = vbus.channel_dir(channel)
    directory.mkdir(mode=0o700, parents=True)
    (directory / "ring").write_bytes(b"\x01\x02\x03\x04" * 1024)  # garbage, no members
    tx, rx = buses(spec), buses(spec)
    tx.send(frame(0x9, b"\x09"))
    assert [bytes(m.data) for m in drain(rx)] == [b"\x09"]


def test_send_many_puts_frames_back_to_back(spec, buses):
    tx, rx = buses(spec), buses(spec)
    tx.send_many([frame(0x10 + i, bytes([i])) for i in range(5)])
    got = drain(rx)
    assert [(m.arbitration_id, m.data[0]) for m in got] == [(0x10 + i, i) for i in range(5)]
    with pytest.raises(ValueError):
        tx.send_many([frame(0x1), frame(0x2, bytes(9))])  # checked before any is sent
    assert drain(rx, 0.05) == []


# ------------------------------------------------------------------ native fast path
def test_native_extension_is_built(ring_path):
    """setup.py builds rig.bus._ring on install; the machines have gcc and Python headers."""
    assert vbus._native is not None
    with open_bus(fresh_spec()) as bus:
        assert bus.native == (ring_path == "native")


def test_native_and_python_members_share_a_channel(spec, buses):
    """One channel, one member per path: each sees the other's frames of every kind, in
    order, with the same timestamps as a third member; counters and flags survive."""
    if vbus._native is None:
        pytest.skip("rig.bus._ring is not built")
    fast, slow = buses(spec, native=True), buses(spec, native=False)
    watch = buses(spec, native=True)
    assert fast.native and not slow.native
    kinds = [
        frame(0x10, b"\x01\x02"),
        frame(0x12345, b"\x03"),  # 29-bit: the native bus hands it to the Python path
        can.Message(arbitration_id=0x20, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                    is_extended_id=False),
        can.Message(arbitration_id=0x21, is_remote_frame=True, dlc=3, is_extended_id=False),
        frame(0x11, bytes(8)),
    ]
    for k, msg in enumerate(kinds):
        (fast if k % 2 == 0 else slow).send(msg)
    fast.send_many([frame(0x30 + i, bytes([i])) for i in range(3)])
    slow.send_many([frame(0x40 + i, bytes([i])) for i in range(3)])
    seen = drain(watch)
    assert [m.arbitration_id for m in seen] == [0x10, 0x12345, 0x20, 0x21, 0x11,
                                                0x30, 0x31, 0x32, 0x40, 0x41, 0x42]
    by_slow = {m.arbitration_id: m for m in drain(slow)}
    by_fast = {m.arbitration_id: m for m in drain(fast)}
    assert sorted(by_slow) == sorted([0x10, 0x20, 0x11, 0x30, 0x31, 0x32])
    assert sorted(by_fast) == sorted([0x12345, 0x21, 0x40, 0x41, 0x42])
    attrs = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
             "channel", "dlc", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")
    for m in seen:  # the native reader's Messages (built slot by slot) against the Python one's
        other = by_slow.get(m.arbitration_id) or by_fast[m.arbitration_id]
        assert [getattr(other, a) for a in attrs] == [getattr(m, a) for a in attrs]
        assert type(m.data) is type(other.data) is bytearray and m.data == other.data
        assert repr(m) == repr(other)
    assert by_slow[0x20].is_fd and by_slow[0x20].bitrate_switch and len(by_slow[0x20].data) == 12
    assert by_fast[0x21].is_remote_frame and by_fast[0x21].dlc == 3
    assert by_fast[0x12345].is_extended_id and not by_slow[0x10].is_extended_id


def test_shutdown_wakes_a_thread_waiting_in_recv(spec, buses):
    """A recv blocked in another thread ends promptly with CanOperationError (not after its
    timeout, and without touching the unmapped ring)."""
    bus = buses(spec)
    outcome = []

    def wait() -> None:
        try:
            outcome.append(bus.recv(30.0))
        except CanOperationError as exc:
            outcome.append(exc)

    t = threading.Thread(target=wait)
    t.start()
    time.sleep(0.2)
    bus.shutdown()
    t.join(10.0)
    assert not t.is_alive() and len(outcome) == 1
    assert isinstance(outcome[0], CanOperationError) or outcome[0] is None


def test_spin_before_sleep_still_delivers_and_times_out(spec, buses, ring_path):
    """With spin_s the native recv polls the ring before it sleeps: a frame sent during the
    spin or after it arrives, a recv shorter than the spin still returns None, bad values
    are refused at open."""
    rx = buses(spec, spin_s=0.02)
    tx = buses(spec)
    if ring_path == "native":
        assert rx._ring.spin_s == 0.02
    assert rx.recv(0.005) is None  # the timeout bounds the spin
    for delay in (0.002, 0.05):  # during the spin, then after it (on the doorbell)
        timer = threading.Timer(delay, tx.send, args=(frame(0x7, b"\x07"),))
        timer.start()
        msg = rx.recv(5.0)
        timer.join()
        assert msg is not None and bytes(msg.data) == b"\x07"
    for bad in (-1, 1.0, "fast", float("nan")):
        with pytest.raises(BusError, match=r"spin_s .* out of range"):
            open_bus(spec, spin_s=bad)


def test_spin_default_comes_from_the_environment(spec, buses, monkeypatch):
    if vbus._native is None:
        pytest.skip("rig.bus._ring is not built")
    monkeypatch.delenv("RIGVBUS_SPIN_S", raising=False)
    assert buses(spec, native=True)._ring.spin_s == vbus.DEFAULT_SPIN_S
    monkeypatch.setenv("RIGVBUS_SPIN_S", "0.0003")
    assert buses(spec, native=True)._ring.spin_s == 0.0003
    monkeypatch.setenv("RIGVBUS_SPIN_S", "soon")
    with pytest.raises(BusError, match="spin_s soon out of range"):
        open_bus(spec)


def test_spins_that_keep_ending_empty_switch_spinning_off(spec, buses):
    if vbus._native is None:
        pytest.skip("rig.bus._ring is not built")
    rx = buses(spec, native=True, spin_s=0.002)
    tx = buses(spec)
    for _ in range(4):  # nobody sends: every spin ends empty
        assert rx.recv(0.005) is None
    assert rx._ring.spin_skip > 0
    skip = rx._ring.spin_skip
    tx.send(frame(0x5, b"\x05"))
    assert bytes(rx.recv(1.0).data) == b"\x05"  # still delivered, from the ring at once
    assert rx.recv(0.003) is None and rx._ring.spin_skip == skip - 1  # counts down unspun


def test_spin_stops_at_once_when_another_task_wants_the_cpu(spec, buses):
    """A busy loop on the receiver's CPU: the spin's sched_yield runs it for a time slice,
    so one empty spin switches spinning off (idle, it would take SPIN_FAILS_MAX = 4)."""
    if vbus._native is None:
        pytest.skip("rig.bus._ring is not built")
    cpu = min(os.sched_getaffinity(0))
    mask = os.sched_getaffinity(0)
    burner = subprocess.Popen([sys.executable, "-c", "while True: pass"],
                              preexec_fn=lambda: os.sched_setaffinity(0, {cpu}))
    try:
        os.sched_setaffinity(0, {cpu})
        time.sleep(0.05)
        rx = buses(spec, native=True, spin_s=0.02)
        assert rx.recv(0.05) is None
        assert rx._ring.spin_skip > 0
    finally:
        os.sched_setaffinity(0, mask)
        burner.kill()
        burner.wait()


def test_tune_for_lockstep_sets_spin_on_rigvbus_only(spec, buses, monkeypatch):
    from rig.bus import LOCKSTEP_SPIN_S, tune_for_lockstep

    monkeypatch.delenv("RIGVBUS_SPIN_S", raising=False)
    bus = buses(spec)
    tune_for_lockstep(bus)
    assert bus.spin_s == (LOCKSTEP_SPIN_S if bus.native else 0.0)
    monkeypatch.setenv("RIGVBUS_SPIN_S", "0")
    other = buses(spec)
    tune_for_lockstep(other)  # an explicit setting wins
    assert other.spin_s == 0.0
    with pytest.raises(ValueError, match="spin_s"):
        other.spin_s = 0.5
    plain = can.Bus(interface="virtual", channel=f"plain-{os.getpid()}")
    try:
        tune_for_lockstep(plain)  # not rigvbus: left alone
        assert not hasattr(plain, "spin_s")
    finally:
        plain.shutdown()
