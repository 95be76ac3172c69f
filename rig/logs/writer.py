"""Where a run log's records go: an MCAP writer in this process, or a writer process.

:class:`InlineBackend` writes the MCAP (zstd chunks) in the calling thread: for short tools
and tests. :class:`ProcessBackend` hands every encoded record through a pipe to a writer
process (``python -m rig.logs.writer``) that compresses and writes the MCAP and, with a live
port, serves the records to Foxglove (rig.logs.live): the loop's cost per tick is the JSON encoding
and one pipe write per tick; compression (3-5 ms per 256 KiB chunk on a loaded 2-core
machine), file I/O and the WebSocket server run on another core, under another GIL, and a
slow disk or client never holds up the loop (the pipe holds about 1 s of records).

The writer process ends when its pipe closes: on a `close` record it writes the summary and
footer; on EOF without one (the run was killed, even by SIGKILL) it still writes the footer, so
the log stays a complete MCAP; if the writer itself is killed the log is cut at its last
flushed chunk (every ``flush_period`` s of wall time) and ``rig log repair`` completes it.

Pipe protocol (parent -> writer), little-endian records ``kind u8, channel u16, log_time i64,
publish_time i64, length u32, payload``: kind 0 message, 1 channel (payload JSON: topic,
schema_name, schema, metadata), 2 metadata (JSON: name, data), 3 close. The writer answers on
its stdout: ``ready`` once the file is open (``live PORT`` first when serving), ``error:
MESSAGE`` when it fails (then it exits 1), ``done`` after the footer.
"""
from __future__ import annotations

import fcntl
import json
import os
import select
import struct
import subprocess
import sys
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from rig.errors import RigError

HEADER = struct.Struct("<BHqqI")
MESSAGE, CHANNEL, METADATA, CLOSE = 0, 1, 2, 3
PIPE_SIZE = 1 << 20
SEND_AT = 64 * 1024  # bytes buffered before a pipe write outside the loop's commits


class NullFile:
    """The sink of a log that is not kept (``--no-log`` with a live view)."""

    def __init__(self) -> None:
        self._n = 0

    def write(self, b) -> int:
        self._n += len(b)
        return len(b)

    def tell(self) -> int:
        return self._n

    def flush(self) -> None:
        pass

    def close(self) -> None:
        pass


def open_log_file(path: str | Path | None):
    """Open ``path`` for writing (parents created); RigError (one line) when it cannot be."""
    if path is None:
        return NullFile()
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "wb")
    except OSError as exc:
        raise RigError(f"cannot write log {path}: {exc.strerror}") from None


def new_writer(stream, chunk_size: int, compression: str = "zstd") -> Writer:
    comp = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression]
    writer = Writer(stream, chunk_size=chunk_size, compression=comp)
    writer.start(profile="", library="rig")
    return writer


class InlineBackend:
    """The MCAP writer in this process."""

    def __init__(self, path, chunk_size: int, compression: str = "zstd"):
        self._file = open_log_file(path)
        self._writer = new_writer(self._file, chunk_size, compression)

    def channel(self, topic: str, schema_name: str, schema: bytes, metadata: dict) -> int:
        sid = self._writer.register_schema(schema_name, "jsonschema", schema)
        return self._writer.register_channel(topic, "json", sid, metadata=metadata)

    def metadata(self, name: str, data: dict) -> None:
        self._writer.add_metadata(name, data)

    def message(self, channel: int, ns: int, pub: int, data: bytes) -> None:
        self._writer.add_message(channel, log_time=ns, data=data, publish_time=pub, sequence=0)

    def committed(self) -> None:
        pass

    def sync(self) -> None:
        """Close the current chunk and flush the file (survives kill -9)."""
        self._writer.flush()

    def finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        self._file.close()

    def abandon(self) -> None:
        try:
            self._file.close()
        except OSError:
            pass


class ProcessBackend:
    """The parent's end of a writer process (see the module doc)."""

    def __init__(self, path, chunk_size: int, flush_period: float, live_port: int | None = None,
                 compression: str = "zstd", ready_timeout: float = 30.0,
                 first_channel: tuple[str, str, bytes] | None = None):
        if path is not None:  # refuse a path that cannot be written before anything starts
            open_log_file(path).close()
        cmd = [sys.executable, "-m", "rig.logs.writer", "" if path is None else str(path),
               str(chunk_size), repr(flush_period), compression,
               "" if live_port is None else str(live_port)]
        if first_channel is not None:  # channel 1, created before the live view listens
            topic, schema_name, schema = first_channel
            cmd.append(json.dumps({"topic": topic, "schema_name": schema_name,
                                   "schema": schema.decode()}))
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     close_fds=True)
        self._fd = self.proc.stdin.fileno()  # type: ignore[union-attr]
        try:
            fcntl.fcntl(self._fd, 1031, PIPE_SIZE)  # F_SETPIPE_SZ
        except OSError:
            pass
        self._buf = bytearray()
        self._lines = b""
        self._next_channel = 1
        self.live_port: int | None = None
        self._failed: str | None = None
        line = self._answer(ready_timeout)
        if line.startswith("live "):
            self.live_port = int(line.split()[1])
            line = self._answer(ready_timeout)
        if line != "ready":
            self.proc.wait(5)
            raise RigError(self._why(line))

    def _answer(self, timeout: float) -> str:
        """The writer's next line on its stdout ('' at EOF); RigError after ``timeout`` s."""
        fd = self.proc.stdout.fileno()  # type: ignore[union-attr]
        deadline = time.monotonic() + timeout
        while b"\n" not in self._lines:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([fd], [], [], max(0.0, left))
            if not ready:
                self.proc.kill()
                self.proc.wait()
                raise RigError("log writer process did not answer")
            chunk = os.read(fd, 4096)
            if not chunk:
                line, self._lines = self._lines, b""
                return line.decode(errors="replace").strip()
            self._lines += chunk
        line, _, self._lines = self._lines.partition(b"\n")
        return line.decode(errors="replace").strip()

    def _why(self, line: str) -> str:
        if line.startswith("error: "):
            return line[7:]
        return f"log writer process failed: {line or 'it exited'}"

    def _send(self) -> None:
        if not self._buf:
            return
        error = None
        total, done = len(self._buf), 0
        with memoryview(self._buf) as view:
            try:
                while done < total:
                    with view[done:] as rest:
                        done += os.write(self._fd, rest)
            except OSError as exc:  # the writer died (its read end closed)
                error = exc
        self._buf.clear()
        if error is not None:  # say why, as the writer said it
            try:
                self._failed = self._why(self._answer(5.0))
            except RigError as why:
                self._failed = str(why)
            raise OSError(error.errno, self._failed) from None

    def _put(self, kind: int, channel: int, ns: int, pub: int, payload: bytes) -> None:
        self._buf += HEADER.pack(kind, channel, ns, pub, len(payload))
        self._buf += payload

    def channel(self, topic: str, schema_name: str, schema: bytes, metadata: dict) -> int:
        cid = self._next_channel
        self._next_channel += 1
        self._put(CHANNEL, cid, 0, 0, json.dumps({"topic": topic, "schema_name": schema_name,
                                                  "schema": schema.decode(),
                                                  "metadata": metadata}).encode())
        return cid

    def metadata(self, name: str, data: dict) -> None:
        self._put(METADATA, 0, 0, 0, json.dumps({"name": name, "data": data}).encode())

    def message(self, channel: int, ns: int, pub: int, data: bytes) -> None:
        buf = self._buf
        buf += HEADER.pack(MESSAGE, channel, ns, pub, len(data))
        buf += data
        if len(buf) >= SEND_AT:
            self._send()

    def committed(self) -> None:
        """End of a loop tick's records: one pipe write."""
        self._send()

    def sync(self) -> None:
        self._send()

    def finish(self, timeout: float = 60.0) -> None:
        """Send the rest and `close`, wait for the footer; OSError when the writer failed."""
        if self._failed is not None:
            self._stop()
            raise OSError(0, self._failed)
        try:
            self._put(CLOSE, 0, 0, 0, b"")
            self._send()
            self.proc.stdin.close()  # type: ignore[union-attr]
        except OSError:
            self._stop()
            raise
        try:
            line = ""
            deadline = time.monotonic() + timeout
            while line not in ("done",) and not line.startswith("error: "):
                if time.monotonic() > deadline:
                    raise OSError(0, "log writer process did not finish the log")
                line = self._answer(max(0.1, deadline - time.monotonic()))
                if line == "" and self.proc.poll() is not None:
                    break
            if line != "done":
                raise OSError(0, self._why(line))
        finally:
            self._stop()

    def abandon(self) -> None:
        """After a write error: send nothing more, let the writer end (it finishes what it
        has, if it still can)."""
        self._buf.clear()
        self._stop()

    def _stop(self) -> None:
        try:
            self.proc.stdin.close()  # type: ignore[union-attr]
        except OSError:
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if not self.proc.stdout.closed:  # type: ignore[union-attr]
            self.proc.stdout.close()  # type: ignore[union-attr]


# -- the writer process ------------------------------------------------------------------------
def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def serve(path: str | None, chunk_size: int, flush_period: float, compression: str,
          live_port: int | None, fd: int = 0, first_channel: dict | None = None) -> int:
    """Read records from ``fd`` until `close` or EOF, write the MCAP; see the module doc."""
    live = None
    try:
        stream = open_log_file(path or None)
    except RigError as exc:
        _say(f"error: {exc}")
        return 1
    if live_port is not None:
        from rig.logs.live import LiveServer

        try:
            first = None if first_channel is None else (
                1, first_channel["topic"], first_channel["schema_name"],
                first_channel["schema"].encode())
            live = LiveServer(live_port, first)
        except RigError as exc:
            _say(f"error: {exc}")
            return 1
        _say(f"live {live.port}")
    writer = new_writer(stream, chunk_size, compression)
    _say("ready")
    ids: dict[int, int] = {}
    buf = bytearray()
    pending = False
    last_flush = time.monotonic()
    seq = 0
    closed = False
    hsize = HEADER.size
    try:
        while not closed:
            wait = max(0.0, flush_period - (time.monotonic() - last_flush)) if pending else None
            ready, _, _ = select.select([fd], [], [], wait)
            if ready:
                chunk = os.read(fd, 1 << 20)
                if not chunk:
                    break  # EOF: the run ended without close (killed): still finish the file
                buf += chunk
                pos = 0
                n = len(buf)
                while n - pos >= hsize:
                    kind, channel, ns, pub, length = HEADER.unpack_from(buf, pos)
                    if n - pos - hsize < length:
                        break
                    start = pos + hsize
                    payload = bytes(buf[start:start + length])
                    pos = start + length
                    if kind == MESSAGE:
                        seq += 1
                        writer.add_message(ids[channel], log_time=ns, data=payload,
                                           publish_time=pub, sequence=seq)
                        if live is not None:
                            live.message(channel, ns, payload)
                        pending = True
                    elif kind == CHANNEL:
                        spec = json.loads(payload)
                        schema = spec["schema"].encode()
                        sid = writer.register_schema(spec["schema_name"], "jsonschema", schema)
                        ids[channel] = writer.register_channel(spec["topic"], "json", sid,
                                                               metadata=spec.get("metadata") or {})
                        if live is not None:
                            live.channel(channel, spec["topic"], spec["schema_name"], schema)
                    elif kind == METADATA:
                        spec = json.loads(payload)
                        writer.add_metadata(spec["name"], spec["data"])
                    elif kind == CLOSE:
                        closed = True
                        break
                del buf[:pos]
            if pending and time.monotonic() - last_flush >= flush_period:
                writer.flush()  # close the chunk: on disk if the writer is killed
                pending = False
                last_flush = time.monotonic()
        writer.finish()
        stream.flush()
        stream.close()
    except OSError as exc:  # the parent's OSError carries this reason (rig.loop.shell trips on it)
        _say(f"error: {exc.strerror or exc}")
        return 1
    finally:
        if live is not None:
            live.stop()
    _say("done")
    return 0


def main(argv: list[str] | None = None) -> int:
    import signal

    # the run's Ctrl-C reaches the whole process group: the writer ends on its pipe, not on SIGINT
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    args = sys.argv[1:] if argv is None else argv
    path, chunk, period, compression, live = args[:5]
    first = json.loads(args[5]) if len(args) > 5 else None
    try:
        return serve(path or None, int(chunk), float(period), compression,
                     int(live) if live else None, first_channel=first)
    except Exception as exc:  # one line for the parent, which raises it as the log's error
        _say(f"error: log writer: {type(exc).__name__}: {' '.join(str(exc).split())}")
        return 1


if __name__ == "__main__":
    sys.exit(main())
