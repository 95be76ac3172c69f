"""A bus member in its own process, for the multi-process bus tests (and others' tests).

    python tests/bus_peer.py recv SPEC COUNT [TIMEOUT_S]   print received frames as JSON lines
    python tests/bus_peer.py send SPEC COUNT ID            send COUNT frames, data = index
    python tests/bus_peer.py hold SPEC                     join and wait to be killed
    python tests/bus_peer.py echo SPEC                     send back every frame with id + 1

Every mode prints ``ready`` (flushed) once it is on the bus; ``send`` waits for a line on
stdin before sending, so a test can start all peers first.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can

from rig.bus import open_bus


def main(argv: list[str]) -> int:
    mode, spec = argv[0], argv[1]
    bus = open_bus(spec)
    try:
        print("ready", flush=True)
        if mode == "recv":
            count = int(argv[2])
            timeout = float(argv[3]) if len(argv) > 3 else 10.0
            deadline = time.monotonic() + timeout
            got = 0
            while got < count and time.monotonic() < deadline:
                msg = bus.recv(0.2)
                if msg is None:
                    continue
                got += 1
                print(json.dumps({"id": msg.arbitration_id, "data": msg.data.hex(),
                                  "ts": msg.timestamp, "rx": msg.is_rx}), flush=True)
        elif mode == "send":
            count, can_id = int(argv[2]), int(argv[3], 0)
            sys.stdin.readline()
            for i in range(count):
                bus.send(can.Message(arbitration_id=can_id, data=i.to_bytes(4, "little"),
                                     is_extended_id=can_id > 0x7FF))
            print("sent", flush=True)
        elif mode == "hold":
            while True:
                time.sleep(1.0)
        elif mode == "echo":
            while True:
                msg = bus.recv(0.5)
                if msg is not None:
                    msg.arbitration_id += 1
                    bus.send(msg)
        return 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
