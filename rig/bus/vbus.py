"""``rigvbus``: a python-can interface with vcan semantics among the processes of one machine.

How it works (hubless, shared-memory ring + doorbells):

* A channel is a directory ``<base>/<channel>/`` (mode 0700, owner only; ``<base>`` is
  ``$RIGVBUS_DIR``, else ``/dev/shm/rigvbus-<uid>``, else ``/tmp/rigvbus-<uid>``).
* The directory holds ``ring``: a memory-mapped file with a header and ``nslots`` fixed
  96-byte frame slots (default 16384, a few seconds of traffic at the rig's load). Sending
  a frame takes the channel lock (``flock`` on the ring, released by the kernel if the holder
  dies), stamps it (``time.time()``, never earlier than the previous frame unless the
  wall clock was stepped back by more than ``CLOCK_STEP_S``), writes it into
  the next slot and advances the head. The ring order *is* the bus order: every member sees
  the same frames in the same order with the same timestamp, as on a wire.
* Every member binds a Unix datagram socket ``m<id>-<pid>.sock`` as its doorbell. After
  writing, the sender sends a 1-byte datagram to every other member (non-blocking, on a
  socket connected to that member; a full queue means wake-ups are pending already). A
  member reads frames from the ring at its own pace and waits for its doorbell: with one
  blocking ``recv`` bounded by ``SO_RCVTIMEO`` for long waits (one syscall), with
  ``select`` (microsecond timer) for the last 0.1 s; ``fileno()`` is that socket, so
  ``select``/``Notifier`` work.
* A member that falls more than a ring behind loses the oldest frames (counted in
  ``stats["overrun"]``); it never slows anyone down. A member that dies leaves a socket file
  nobody listens on: the next sender gets ECONNREFUSED and removes it. Nothing is reachable
  from the network: the sockets are files in a directory only the owner can enter.

Slot format (little endian, ``SLOT``): seq u64, timestamp f64 [s, epoch], sender id u32,
arbitration id u32, flags u8 (``FLAG_*``: extended, remote, error, fd, brs, esi), dlc u8,
data length u8, 5 pad bytes, then 64 data bytes. A writer fills the slot, then publishes it
by advancing the head; a reader that was overtaken while copying sees the head a full ring
ahead and drops the copy. This relies on x86-64 store/load ordering (TSO).

Native fast path: where the optional C extension ``rig.bus._ring`` is built (``setup.py``,
by ``pip install``), ``send``/``send_many``/``recv`` of the common frames (classic, data,
11-bit) run in C on the same ring with the same lock and doorbells, waiting without the
GIL; anything unusual (FD, remote, error, 29-bit frames, a busy lock, a changed
member list) takes the Python path below. Both paths share one channel unchanged.
``native=False`` (or ``RIGVBUS_NATIVE=0`` in the environment) forces the Python path;
``bus.native`` says which one a bus uses. ``spin_s`` (or ``RIGVBUS_SPIN_S``; off by default,
1 ms for lockstep peers through ``rig.bus.tune_for_lockstep``): the native ``recv`` polls the
ring that long, yielding the CPU, before it sleeps, since an idle vCPU wakes slowly and runs
cold (lockstep 3-4x faster on an idle machine; README "Virtual bus"). Spins that keep ending
empty, or a yield that ran another task for a time slice, switch it off for 200 waits.
"""
from __future__ import annotations

import errno
import fcntl
import mmap
import os
import re
import select
import socket
import stat
import struct
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can
from can import BusABC, CanProtocol, Message
from can.exceptions import CanInitializationError, CanOperationError

from rig.native import native_wanted

if TYPE_CHECKING:
    import types

    from rig.bus._ring import Ring

_native: types.ModuleType | None
try:
    from rig.bus import _ring as _native
except ImportError:  # not built (no compiler at install time): the Python path does it all
    _native = None

MAGIC = 0x52564231  # "RVB1"
VERSION = 2  # 1: an earlier header layout
HEADER_SIZE = 4096
SLOT_SIZE = 96
DATA_OFFSET = 32
DEFAULT_NSLOTS = 16384
# header: magic, version, slot_size, nslots | head, last timestamp (f64), gen, next member id
HEADER = struct.Struct("<IIIIQdQQ")
HEAD_OFF, LAST_TS_OFF, GEN_OFF, NEXT_ID_OFF = 16, 24, 32, 40
HEAD_TS = struct.Struct("<Qd")  # head and last timestamp, written together
U64 = struct.Struct("<Q")
# slot: seq, timestamp, sender id, arbitration id, flags, dlc, length, pad, data
SLOT = struct.Struct("<QdIIBBB5x64s")
SLOT_FIELDS = struct.Struct("<QdIIBBB")

FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD, FLAG_BRS, FLAG_ESI = (1, 2, 4, 8, 16, 32)
# flags byte -> (extended, remote, error, fd, brs, esi)
FLAG_BITS = tuple(tuple(bool(f & (1 << k)) for k in range(6)) for f in range(256))
FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
CHANNEL_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
DEFAULT_LOCK_TIMEOUT_S = 1.0
CLOCK_STEP_S = 1.0  # a wall clock stepped back further than this is followed, not held
LONG_WAIT_S = 0.1  # recv waits at least this long block in one recv(); shorter ones select()
DEFAULT_SPIN_S = 0.0

# hot-path bindings (module globals are one dict lookup each)
_flock = fcntl.flock
_LOCK_EX_NB = fcntl.LOCK_EX | fcntl.LOCK_NB
_LOCK_UN = fcntl.LOCK_UN
_now = time.time
_getpid = os.getpid
_monotonic = time.monotonic
_select = select.select
_u64_at = U64.unpack_from
_head_ts_at = HEAD_TS.unpack_from
_head_ts_into = HEAD_TS.pack_into
_slot_into = SLOT.pack_into
_fields_at = SLOT_FIELDS.unpack_from
_new_object = object.__new__
_MESSAGE_SLOTS = {
    "__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc",
    "error_state_indicator", "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame",
    "is_rx", "timestamp",
}
# Build Messages without __init__ only while python-can's Message has exactly these slots.
_FAST_MESSAGE = set(getattr(Message, "__slots__", ())) == _MESSAGE_SLOTS


def base_dir() -> Path:
    """The directory that holds one sub-directory per channel ($RIGVBUS_DIR overrides)."""
    env = os.environ.get("RIGVBUS_DIR")
    if env:
        return Path(env)
    shm = Path("/dev/shm")
    root = shm if shm.is_dir() and os.access(shm, os.W_OK) else Path("/tmp")
    return root / f"rigvbus-{os.getuid()}"


def _private_dir(path: Path) -> None:
    """Create path with mode 0700, or check that an existing one is ours and private."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise CanInitializationError(f"rigvbus: {path} exists and is not a directory")
    if st.st_uid != os.getuid():
        raise CanInitializationError(f"rigvbus: {path} belongs to uid {st.st_uid}, not to us")
    if st.st_mode & 0o077:
        os.chmod(path, 0o700)


def _alive(sock_path: Path) -> bool:
    """Whether a member still listens on this doorbell socket."""
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        probe.connect(str(sock_path))
        return True
    except (ConnectionRefusedError, FileNotFoundError):
        return False
    except OSError:
        return True  # cannot tell: treat as alive
    finally:
        probe.close()


def sweep_dead_channels(base: Path, keep: str = "", min_age_s: float = 10.0) -> list[str]:
    """Remove channel directories whose members all died (killed without shutdown).

    A channel is removed only if it is older than ``min_age_s``, nobody holds its lock and
    no doorbell socket answers; a member joining meanwhile notices and starts afresh.
    Returns the names removed.
    """
    removed: list[str] = []
    now = time.time()
    try:
        entries = list(os.scandir(base))
    except OSError:
        return removed
    for entry in entries[:200]:
        if entry.name == keep or not entry.is_dir(follow_symlinks=False):
            continue
        path = Path(entry.path)
        try:
            if now - entry.stat(follow_symlinks=False).st_mtime < min_age_s:
                continue
            if any(_alive(path / n) for n in os.listdir(path) if n.endswith(".sock")):
                continue  # decided without touching a live channel's lock
            fd = os.open(path / "ring", os.O_RDWR)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            names = os.listdir(path)
            if any(_alive(path / n) for n in names if n.endswith(".sock")):
                continue
            for n in names:
                if n.endswith((".sock", ".fifo")) or n == "ring":
                    os.unlink(path / n)
            os.rmdir(path)
            removed.append(entry.name)
        except OSError:
            pass
        finally:
            os.close(fd)
    return removed


def _spin_value(spin_s: float | str) -> float:
    """``spin_s`` as seconds in 0..0.1 (python-can passes config values as strings);
    ValueError naming it otherwise."""
    try:
        spin = float(spin_s)
    except (TypeError, ValueError):
        spin = -1.0
    if not 0.0 <= spin <= 0.1:  # NaN too
        raise ValueError(f"spin_s {spin_s} out of range 0..0.1 s")
    return spin


def channel_dir(channel: str) -> Path:
    """The directory of one channel (not created)."""
    return base_dir() / channel


class VirtualRigBus(BusABC):
    """A python-can bus on a shared-memory ring among processes (see the module docstring).

    Parameters: ``channel`` (name, ``[A-Za-z0-9_.-]``, default ``rig0``),
    ``receive_own_messages`` (get the frames this instance sends), ``fd`` (reported protocol
    only: every member sees classic and FD frames), ``nslots`` (ring size of a new channel),
    ``lock_timeout`` (s, the longest ``send`` waits for the channel lock), ``native`` (use the
    C fast path where built; default: unless ``RIGVBUS_NATIVE=0``), ``spin_s`` (native path
    only: ``recv`` polls the ring this long before it sleeps on its doorbell; default
    ``$RIGVBUS_SPIN_S``, else ``DEFAULT_SPIN_S``; 0 turns it off). Other python-can keyword
    arguments (``bitrate``, ``single_handle``, ...) are accepted and ignored.
    """

    def __init__(
        self,
        channel: Any = "rig0",
        can_filters: can.typechecking.CanFilters | None = None,
        receive_own_messages: bool = False,
        fd: bool = False,
        nslots: int = DEFAULT_NSLOTS,
        lock_timeout: float = DEFAULT_LOCK_TIMEOUT_S,
        native: bool | str | None = None,
        spin_s: float | str | None = None,
        **kwargs: Any,
    ) -> None:
        name = "rig0" if channel is None else str(channel)
        if not CHANNEL_RE.match(name):
            raise CanInitializationError(
                f"rigvbus: bad channel name {name!r} (letters, digits, _ . -, at most 64)"
            )
        try:
            if spin_s is None:
                spin_s = os.environ.get("RIGVBUS_SPIN_S", DEFAULT_SPIN_S)
            spin = _spin_value(spin_s)
        except ValueError as exc:
            raise CanInitializationError(f"rigvbus: {exc}") from None
        if not 16 <= int(nslots) <= 1 << 22:
            raise CanInitializationError(f"rigvbus: nslots {nslots} out of range 16..4194304")
        self.channel = name
        self.channel_info = f"rigvbus channel {name}"
        self.receive_own_messages = bool(receive_own_messages)
        self._can_protocol = CanProtocol.CAN_FD if fd else CanProtocol.CAN_20
        self._lock_timeout = float(lock_timeout)
        self._send_lock = threading.Lock()
        self._stats = {"overrun": 0, "bell_full": 0, "stale_removed": 0, "lock_waits": 0}
        self._bells: dict[str, socket.socket] = {}  # member socket name -> connected socket
        self._bell_names: tuple[str, ...] = ()  # the same, as tuples for the native path
        self._bell_fds: tuple[int, ...] = ()
        self._ring: Ring | None = None  # the native fast path, if used
        self._rx: socket.socket | None = None
        self._own_bell: socket.socket | None = None
        self._rcvtimeo: float | None = -1.0  # SO_RCVTIMEO now set on self._rx (None: forever)
        self._closed = True
        self._pid = os.getpid()
        self._id_filters: list[tuple[int, int, bool | None]] | None = None
        try:
            self._open(int(nslots))
            if native_wanted(native, "RIGVBUS_NATIVE", _native):
                assert _native is not None and self._mm is not None and self._rx is not None  # joined
                self._ring = _native.Ring(
                    self._mm, self._fd, self._rx.fileno(), self._nslots, self._id, self._next,
                    name, self.receive_own_messages, Message, _FAST_MESSAGE,
                )
                self._ring.spin_s = spin
        except OSError as exc:
            self._close_fds()
            raise CanInitializationError(f"rigvbus: cannot join channel {name}: {exc}") from exc
        self._closed = False
        super().__init__(channel=name, can_filters=can_filters, **kwargs)

    # ---------------------------------------------------------------- joining / leaving
    def _open(self, nslots: int) -> None:
        self._fd = -1
        self._mm: mmap.mmap | None = None
        base = base_dir()
        for _attempt in range(50):
            _private_dir(base)
            self._dir = base / self.channel
            _private_dir(self._dir)
            ring = self._dir / "ring"
            try:
                fd = os.open(ring, os.O_RDWR | os.O_CREAT, 0o600)
            except FileNotFoundError:  # the last member removed the directory meanwhile
                continue
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                if os.fstat(fd).st_ino != os.stat(ring).st_ino:
                    raise FileNotFoundError
            except FileNotFoundError:  # unlinked by the last leaver before we locked it
                os.close(fd)
                continue
            self._fd = fd
            try:
                self._join_locked(nslots)
            finally:
                fcntl.flock(fd, fcntl.LOCK_UN)
            sweep_dead_channels(base, keep=self.channel)
            return
        raise OSError(errno.EAGAIN, "channel directory keeps disappearing")

    def _join_locked(self, nslots: int) -> None:
        fd = self._fd
        size = os.fstat(fd).st_size
        if size and os.pread(fd, 8, 0) != struct.pack("<II", MAGIC, VERSION) and not any(
            _alive(self._dir / n) for n in os.listdir(self._dir) if n.endswith(".sock")
        ):
            size = 0  # a ring of another layout, left by dead members: start afresh
            os.ftruncate(fd, 0)
        if size == 0:
            os.ftruncate(fd, HEADER_SIZE + nslots * SLOT_SIZE)
            os.pwrite(fd, HEADER.pack(MAGIC, VERSION, SLOT_SIZE, nslots, 0, 0.0, 0, 1), 0)
        magic, version, slot_size, ring_slots = struct.unpack("<IIII", os.pread(fd, 16, 0))
        if (magic, version, slot_size) != (MAGIC, VERSION, SLOT_SIZE) or size not in (
            0,
            HEADER_SIZE + ring_slots * SLOT_SIZE,
        ):
            raise OSError(errno.EPROTO, f"{self._dir / 'ring'} is not a rigvbus v{VERSION} ring")
        self._nslots = ring_slots
        # MAP_POPULATE: fault every page in now (and allocate a new ring's), not one page per
        # 42 frames in the first pass round the ring, in both sender and receiver
        mm = mmap.mmap(fd, HEADER_SIZE + ring_slots * SLOT_SIZE,
                       flags=mmap.MAP_SHARED | getattr(mmap, "MAP_POPULATE", 0))
        self._mm = mm
        self._id = U64.unpack_from(mm, NEXT_ID_OFF)[0]
        U64.pack_into(mm, NEXT_ID_OFF, self._id + 1)
        self._sock_name = f"m{self._id}-{os.getpid()}.sock"
        path = str(self._dir / self._sock_name)
        if len(path.encode()) > 107:
            raise OSError(errno.ENAMETOOLONG, f"socket path {path} longer than 107 bytes")
        self._rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._rx.bind(path)
        os.chmod(path, 0o600)
        self._own_bell = self._connect(path)
        self._next = U64.unpack_from(mm, HEAD_OFF)[0]
        U64.pack_into(mm, GEN_OFF, U64.unpack_from(mm, GEN_OFF)[0] + 1)
        self._rescan_locked()

    def _rescan_locked(self, fresh: bool = False) -> None:
        """Open a doorbell to every live member, drop those that left (lock held).

        ``fresh`` reopens every doorbell, which finds members that died since we opened theirs.
        """
        if fresh:
            for sock in self._bells.values():
                sock.close()
            self._bells.clear()
        mm = self._mm
        assert mm is not None  # joined
        self._gen = U64.unpack_from(mm, GEN_OFF)[0]
        names = {n for n in os.listdir(self._dir) if n.endswith(".sock")}
        names.discard(self._sock_name)
        for gone in set(self._bells) - names:
            self._bells.pop(gone).close()
        for name in names - set(self._bells):
            try:
                self._bells[name] = self._connect(str(self._dir / name))
            except ConnectionRefusedError:  # nobody bound: its member died
                self._remove_stale(name)
            except FileNotFoundError:  # left meanwhile
                pass
        self._bells_changed()

    def _bells_changed(self) -> None:
        self._bell_names = tuple(self._bells)
        self._bell_fds = tuple(sock.fileno() for sock in self._bells.values())

    @staticmethod
    def _connect(path: str) -> socket.socket:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.connect(path)
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        return sock

    def _remove_stale(self, name: str) -> None:
        self._stats["stale_removed"] += 1
        try:
            os.unlink(self._dir / name)
        except FileNotFoundError:
            pass

    def shutdown(self) -> None:
        """Leave the channel; the last live member removes the channel directory."""
        if not self._closed:
            self._closed = True
            try:
                with self._send_lock:
                    self._leave()
            finally:
                self._close_fds()
        super().shutdown()

    def _leave(self) -> None:
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        try:
            mm = self._mm
            assert mm is not None  # joined
            os.unlink(self._dir / self._sock_name)
            U64.pack_into(mm, GEN_OFF, U64.unpack_from(mm, GEN_OFF)[0] + 1)
            self._rescan_locked(fresh=True)  # finds members that died
            if not self._bells:
                os.unlink(self._dir / "ring")
                try:
                    os.rmdir(self._dir)
                except OSError:
                    pass
        except OSError:
            pass
        finally:
            fcntl.flock(self._fd, fcntl.LOCK_UN)

    def _close_fds(self) -> None:
        if self._ring is not None:
            self._ring.close()  # releases the mapping (later, if a recv is waiting in C)
        if self._own_bell is not None:  # wake a recv waiting in another thread
            try:
                self._own_bell.send(b"\x00")
            except OSError:
                pass
        for sock in self._bells.values():
            sock.close()
        self._bells.clear()
        self._bells_changed()
        for own in (self._rx, self._own_bell):
            if own is not None:
                own.close()
        self._rx = self._own_bell = None
        if self._mm is not None:
            try:
                self._mm.close()
            except BufferError:  # another thread is inside recv(): the GC unmaps it later
                pass
            self._mm = None
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
            self._fd = -1

    # ---------------------------------------------------------------------- sending
    def _usable(self) -> None:
        if self._closed or _getpid() != self._pid:
            raise CanOperationError(
                "rigvbus: bus is shut down" if self._closed
                else "rigvbus: bus was opened before fork(); open it in this process"
            )

    def _fields(self, msg: Message) -> tuple:
        """(arbitration id, flags, dlc, length, data) of a frame for its ring slot."""
        arb = msg.arbitration_id
        data: bytes | bytearray = msg.data
        length = dlc = len(data)
        if msg.is_fd or msg.is_remote_frame or msg.is_error_frame or length > 8 or arb > 0x7FF:
            flags = (
                msg.is_extended_id
                | msg.is_remote_frame << 1
                | msg.is_error_frame << 2
                | msg.is_fd << 3
                | msg.bitrate_switch << 4
                | msg.error_state_indicator << 5
            )
            if self._check(msg, flags, length):  # remote frame: dlc only
                length, data, dlc = 0, b"", msg.dlc
        else:  # the rig's frames: classic, data, 11-bit
            flags = FLAG_EXTENDED if msg.is_extended_id else 0
        return arb, flags, dlc, length, data

    def _publish(self, fields: list[tuple], timeout: float | None) -> None:
        """Write the frames into consecutive ring slots under the channel lock, with one
        timestamp, then ring every other member's doorbell once."""
        mm = self._mm
        assert mm is not None  # _usable() passed
        fd = self._fd
        with self._send_lock:
            try:
                _flock(fd, _LOCK_EX_NB)
            except BlockingIOError:
                self._lock_slow(self._lock_timeout if timeout is None else timeout)
            try:
                if _u64_at(mm, GEN_OFF)[0] != self._gen:
                    self._rescan_locked()
                seq, last = _head_ts_at(mm, HEAD_OFF)
                ts = _now()
                if last - CLOCK_STEP_S < ts < last:  # wall clock stepped back a little: hold
                    ts = last
                for arb, flags, dlc, length, data in fields:
                    _slot_into(mm, HEADER_SIZE + (seq % self._nslots) * SLOT_SIZE,
                               seq, ts, self._id, arb, flags, dlc, length, data)
                    seq += 1
                _head_ts_into(mm, HEAD_OFF, seq, ts)  # publish (x86-64 keeps store order)
            finally:
                _flock(fd, _LOCK_UN)
            self._ring_bells()

    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Put one frame on the bus; never blocks longer than the lock timeout.

        Raises ``ValueError`` for a frame that cannot exist (length, id range) and
        ``CanOperationError`` when the bus is closed or the channel lock stays taken.
        """
        self._send_frames((msg,), timeout)

    def send_many(self, msgs: list[Message], timeout: float | None = None) -> None:
        """Put several frames on the bus back to back (rigvbus extension, not python-can API).

        Same result as ``send`` for each in turn, but one lock and one doorbell per member
        for all of them, no other member's frame in between, and one timestamp for all.
        """
        self._send_frames(msgs, timeout)

    def _send_frames(self, msgs, timeout: float | None) -> None:
        """``send``/``send_many``: the native path where it takes the frames, else Python."""
        ring = self._ring
        if ring is not None and not self._closed and _getpid() == self._pid:
            own_bell = self._own_bell
            own_fd = own_bell.fileno() if self.receive_own_messages and own_bell is not None else -1
            with self._send_lock:
                done = ring.publish(msgs, self._bell_fds, self._gen, own_fd)
            if done is None or self._published(done):
                return
        self._usable()
        fields = [self._fields(msg) for msg in msgs]
        if fields:
            self._publish(fields, timeout)

    def _published(self, done: int | tuple[int, list[int]]) -> bool:
        """Book a native publish: True if the frames went out, False if the Python path
        must send them (an unusual frame, a busy lock or a changed member list: nothing
        was written)."""
        if isinstance(done, int):
            return False
        bell_full, stale = done
        self._stats["bell_full"] += bell_full
        if stale:
            with self._send_lock:
                self._drop_dead([self._bell_names[k] for k in stale])
        return True

    @staticmethod
    def _check(msg: Message, flags: int, length: int) -> bool:
        """Validate an unusual frame (slow path); True if it is a remote frame."""
        if flags & FLAG_EXTENDED:
            if msg.arbitration_id > 0x1FFFFFFF:
                raise ValueError(f"extended id 0x{msg.arbitration_id:X} > 29 bits")
        elif msg.arbitration_id > 0x7FF:
            raise ValueError(f"standard id 0x{msg.arbitration_id:X} > 11 bits")
        if flags & FLAG_FD:
            if length not in FD_LENGTHS:
                raise ValueError(f"CAN FD frame of {length} bytes is not a valid FD length")
        elif length > 8:
            raise ValueError(f"classic CAN frame of {length} bytes (max 8)")
        return bool(flags & FLAG_REMOTE)

    def _lock_slow(self, timeout: float) -> None:
        """Wait for the channel lock without blocking forever (its holder may be stopped)."""
        self._stats["lock_waits"] += 1
        deadline = time.monotonic() + max(timeout, 0.0)
        spins = 0
        while True:
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                return
            except BlockingIOError:
                if time.monotonic() >= deadline:
                    raise CanOperationError(
                        f"rigvbus: channel {self.channel} lock held for more than {timeout} s"
                    ) from None
                spins += 1
                if spins < 200:
                    os.sched_yield()
                else:
                    time.sleep(5e-5)

    def _ring_bells(self) -> None:
        """One datagram to every other member (and to ourselves for own messages)."""
        stale = None
        for name, sock in self._bells.items():
            try:
                sock.send(b"\x01")
            except BlockingIOError:  # its queue is full: wake-ups are pending already
                self._stats["bell_full"] += 1
            except OSError:  # ECONNREFUSED: the member died (or left and closed)
                stale = stale or []
                stale.append(name)
        own_bell = self._own_bell
        if self.receive_own_messages and own_bell is not None:
            try:
                own_bell.send(b"\x01")
            except BlockingIOError:
                pass
        if stale:
            self._drop_dead(stale)

    def _drop_dead(self, names: list[str]) -> None:
        """Forget members whose doorbell refused a ring (died or left); send lock held."""
        for name in names:
            sock = self._bells.pop(name, None)
            if sock is not None:
                sock.close()
                self._remove_stale(name)
        self._bells_changed()

    # -------------------------------------------------------------------- receiving
    def _read_ring(self) -> Message | None:
        """Next frame for this member from the ring, or None when caught up.

        Slot r is intact if, after copying it, the head is still less than a ring ahead
        (the writer starts overwriting slot r only when the head reaches r + nslots).
        """
        mm = self._mm
        assert mm is not None  # _recv_internal checked _closed
        nslots = self._nslots
        while True:
            r = self._next
            head = _u64_at(mm, HEAD_OFF)[0]
            if r >= head:
                return None
            if head - r >= nslots:  # overtaken: skip to half a ring behind the head
                newr = head - nslots // 2
                self._stats["overrun"] += newr - r
                self._next = newr
                continue
            off = HEADER_SIZE + (r % nslots) * SLOT_SIZE
            _seq, ts, sender, arb, flags, dlc, length = _fields_at(mm, off)
            data = bytearray(mm[off + DATA_OFFSET : off + DATA_OFFSET + length])
            self._next = r + 1
            if _u64_at(mm, HEAD_OFF)[0] - r >= nslots:
                self._stats["overrun"] += 1  # overwritten while we copied it
                continue
            own = sender == self._id
            if own and not self.receive_own_messages:
                continue
            if self._id_filters is not None and not self._accepts(arb, flags):
                continue
            ext, rtr, err, fd, brs, esi = FLAG_BITS[flags]
            if _FAST_MESSAGE:  # Message.__init__ is the costliest step on a cold CPU
                msg = _new_object(Message)
                msg.timestamp = ts
                msg.arbitration_id = arb
                msg.is_extended_id = ext
                msg.is_remote_frame = rtr
                msg.is_error_frame = err
                msg.channel = self.channel
                msg.dlc = dlc
                msg.data = data
                msg.is_fd = fd
                msg.is_rx = not own
                msg.bitrate_switch = brs
                msg.error_state_indicator = esi
                return msg
            return Message(ts, arb, ext, rtr, err, self.channel, dlc, data, fd, not own, brs, esi)

    def _apply_filters(self, filters: can.typechecking.CanFilters | None) -> None:
        """python-can hook: filter in the ring reader, before a Message is built."""
        if not filters:
            self._id_filters = None
        else:
            self._id_filters = [
                (f["can_id"], f["can_mask"], f.get("extended")) for f in filters
            ]
        if self._ring is not None:
            self._ring.set_filters(self._id_filters)

    def _accepts(self, arb: int, flags: int) -> bool:
        ext = bool(flags & FLAG_EXTENDED)
        filters = self._id_filters
        assert filters is not None  # called only when filtering
        for can_id, mask, want_ext in filters:
            if want_ext is not None and want_ext != ext:
                continue
            if not (arb ^ can_id) & mask:
                return True
        return False

    def recv(self, timeout: float | None = None) -> Message | None:
        """Next frame (filtered in the reader), or None after ``timeout`` s (None: wait)."""
        if self._ring is not None:
            if self._closed:
                raise CanOperationError("rigvbus: bus is shut down")
            try:
                return self._ring.recv(timeout)
            except ValueError:
                if self._closed:  # shut down by another thread while we waited
                    raise CanOperationError("rigvbus: bus is shut down") from None
                raise
        return self._recv_internal(timeout)[0]

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._closed:
            raise CanOperationError("rigvbus: bus is shut down")
        if self._ring is not None:
            msg = self.recv(timeout)
            return msg, msg is not None
        msg = self._read_ring()
        if msg is not None:
            return msg, True
        rx = self._rx
        assert rx is not None  # not closed
        if timeout is not None and timeout <= 0:
            while True:  # no waiting: drain the doorbells and look once more
                try:
                    rx.recv(16, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    msg = self._read_ring()
                    return msg, msg is not None
        deadline = None if timeout is None else _monotonic() + timeout
        while True:
            remaining = None if deadline is None else deadline - _monotonic()
            if remaining is None or remaining >= LONG_WAIT_S:
                # Long or endless wait: one blocking recv. SO_RCVTIMEO runs on the kernel's
                # timer wheel, late by up to 1/8 of the timeout plus a tick (measured here:
                # 0.49 s -> 0.52 s), so it is set to 85 % less 10 ms, in steady 10 ms steps,
                # and the rest of the wait is done with select() below.
                bound = None if remaining is None else int(remaining * 85 - 1) / 100
                if bound != self._rcvtimeo:
                    self._set_rcvtimeo(bound)
                try:
                    rx.recv(16)
                except BlockingIOError:
                    continue
            else:
                # Short wait: select() has microsecond timers.
                if remaining <= 0 or not _select((rx,), (), (), remaining)[0]:
                    return None, False
                try:
                    rx.recv(16, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    pass
            if self._closed:  # shut down by another thread while we waited
                raise CanOperationError("rigvbus: bus is shut down")
            msg = self._read_ring()
            if msg is not None:
                return msg, True

    def _set_rcvtimeo(self, timeout: float | None) -> None:
        """Bound the blocking doorbell recv to ``timeout`` s (None: no bound)."""
        t = 0.0 if timeout is None else max(timeout, 1e-3)
        sec = int(t)
        usec = int(round((t - sec) * 1e6))
        assert self._rx is not None  # not closed
        self._rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, struct.pack("@ll", sec, usec))
        self._rcvtimeo = timeout

    def fileno(self) -> int:
        """The doorbell socket: readable when frames may be waiting (for select/Notifier)."""
        if self._rx is None:
            raise CanOperationError("rigvbus: bus is shut down")
        return self._rx.fileno()

    @property
    def spin_s(self) -> float:
        """How long the native ``recv`` polls before it sleeps [s] (0: never; the Python
        path never spins)."""
        return self._ring.spin_s if self._ring is not None else 0.0

    @spin_s.setter
    def spin_s(self, seconds: float) -> None:
        spin = _spin_value(seconds)
        if self._ring is not None:
            self._ring.spin_s = spin

    @property
    def native(self) -> bool:
        """Whether this bus uses the C fast path (``rig.bus._ring``)."""
        return self._ring is not None

    @property
    def stats(self) -> dict[str, int]:
        """Counters: ``overrun`` (frames lost to being overtaken), ``bell_full`` (doorbells
        not sent: wake-ups were pending), ``stale_removed`` (dead members' sockets removed),
        ``lock_waits`` (sends that found the channel lock taken)."""
        stats = dict(self._stats)
        if self._ring is not None:
            stats["overrun"] += self._ring.overrun
        return stats

    @property
    def members(self) -> int:
        """Live members of this channel as last seen by this one, itself included."""
        return len(self._bells) + 1

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        """Channels that exist now on this machine, plus the default ``rig0``."""
        names = {"rig0"}
        try:
            names |= {p.name for p in base_dir().iterdir() if (p / "ring").exists()}
        except OSError:
            pass
        return [{"interface": "rigvbus", "channel": n} for n in sorted(names)]
