"""Live view: the run log's channels served to Foxglove over its WebSocket protocol.

`rig run --live [--live-port PORT]` starts the log writer process (rig.logs.writer) with a
Foxglove SDK (``foxglove-sdk``) WebSocket server on 127.0.0.1 only. Every channel of the MCAP
log is advertised with the same topic, JSON schema (units in each field's description and
``unit``) and message bytes, at the log time of the log (simulated time in lockstep), so the
live view and the log show the same values, and the layout in ``docs/foxglove_layout.json``
works on both: ``/rig/sample`` (DAQ: body and wheel acceleration, deflection, post
displacement, tyre load per corner), ``/rig/command`` (mode, coil current commanded, post
setpoint), ``/rig/status`` (coil current measured), ``/rig/force`` (wanted force),
``/rig/event`` (mode changes and trips), ``/rig/counts`` (drops and saturation), the raw
frames on ``/can/<interface>/<channel>``.

The server runs in the writer process, on its own threads (the SDK's Rust runtime): the loop
never waits for it. A client that does not keep up loses the oldest messages (the SDK's
per-client backlog, ``BACKLOG`` messages), the run goes on.

Every command that touches a bus and logs takes the same two options through
:func:`add_live_options` and :func:`live_port`: ``rig run``, ``rig identify-lag``, ``rig
identify-damper`` (their raw-frame log: the frames and the ``/rig/run`` records) and ``rig
iterate`` (each run's log in turn, on one port: a Foxglove client reconnects between runs).
"""
from __future__ import annotations

from typing import Any

from rig.errors import RigError

HOST = "127.0.0.1"
BACKLOG = 16384  # messages queued per client before the oldest are dropped (about 2 s)
DEFAULT_PORT = 8765


def add_live_options(parser, what: str = "the run") -> None:
    """``--live`` and ``--live-port PORT`` on a command's parser (one text for every command)."""
    parser.add_argument("--live", action="store_true",
                        help=f"serve {what} to Foxglove while it goes on: a WebSocket on 127.0.0.1 with "
                             "the channels of its MCAP log (docs/logs.md; layout docs/foxglove_layout.json)")
    parser.add_argument("--live-port", type=int, default=DEFAULT_PORT, metavar="PORT",
                        help=f"port of the live view (default {DEFAULT_PORT}; 0: any free port)")


def live_port(args) -> int | None:
    """The port to serve on (None without ``--live``); RigError (one line) for a bad port."""
    if not getattr(args, "live", False):
        return None
    port = args.live_port
    if not 0 <= port <= 65535:
        raise RigError(f"--live-port must be 0..65535, got {port}")
    return int(port)


def live_url(port: int) -> str:
    return f"ws://{HOST}:{port}"


def announcement(port: int) -> str:
    """The stderr line that says where the live view is."""
    return f"live view on {live_url(port)} (Foxglove: open connection)"


class LiveServer:
    """A Foxglove WebSocket server on 127.0.0.1:``port`` (0: a free port).

    ``first_channel`` (id, topic, schema name, JSON schema) is created before the server
    listens: a client that connects at once (a Foxglove app reconnecting to the rig) is never
    handshaking while the run's first channel is added. A client whose handshake overlapped the
    raw-frame channel's creation was once seen (in CI) to get it advertised but none of its
    messages; channels created later are added when no client is usually connecting.
    """

    def __init__(self, port: int = 8765,
                 first_channel: tuple[int, str, str, bytes] | None = None):
        try:
            import foxglove
        except ImportError as exc:  # pragma: no cover - a declared dependency
            raise RigError(f"--live needs the foxglove-sdk package: {exc}") from None
        self._foxglove = foxglove
        self._context = foxglove.Context()
        self._channels: dict[int, Any] = {}
        if first_channel is not None:
            self.channel(*first_channel)
        try:
            self._server = foxglove.start_server(name="rig", host=HOST, port=port,
                                                 context=self._context,
                                                 message_backlog_size=BACKLOG)
        except Exception as exc:  # the SDK raises its own error for a port in use
            raise RigError(f"cannot serve the live view on {HOST}:{port}: "
                           f"{' '.join(str(exc).split())}") from None
        self.port = self._server.port
        if callable(self.port):
            self.port = self.port()

    def channel(self, channel_id: int, topic: str, schema_name: str, schema: bytes) -> None:
        if channel_id in self._channels:
            return
        fg = self._foxglove
        self._channels[channel_id] = fg.Channel(
            topic, schema=fg.Schema(name=schema_name, encoding="jsonschema", data=schema),
            message_encoding="json", context=self._context)

    def message(self, channel_id: int, log_time_ns: int, data: bytes) -> None:
        ch = self._channels.get(channel_id)
        if ch is not None:
            ch.base.log(data, log_time_ns)

    def stop(self) -> None:
        try:
            self._server.stop()
        except Exception:
            pass
