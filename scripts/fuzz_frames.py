#!/usr/bin/env python
"""Fuzz the rig's receivers with hostile frames and count what each does with every one
(issue 13, point 5b; docs/safety.md).

    .venv/bin/python scripts/fuzz_frames.py                 # 10^6 frames, table
    .venv/bin/python scripts/fuzz_frames.py --frames 10000 --json

Two phases, each compared category by category with what was sent:

1. **Bus**: a `rig plant` process (quarter, lockstep) and a closed loop (passive, lockstep,
   this process) on a fresh rigvbus channel, and a fuzzer process beside them sending
   ``--frames`` frames at ``--rate`` frames/s: bad CRC, wrong length, unknown 11-bit ID,
   remote, error, 29-bit (also with a contract ID), enum values outside the DBC (MODE,
   STATE, CAUSE), counter skips and repeats, replays of earlier frames, and valid frames.
   Forged frames never touch the counters of the real streams: the stateful ones go on
   a message no real node sends to that receiver (BENCH_FORCE for the loop on the 4-post
   bus; RIG_RESET with challenges 0, a no-op, for the plant), so the fuzzer knows each
   receiver's counter reference and predicts every outcome exactly. The loop counts frames
   with a rig controller's IDs as a second sender (bus integrity), not decoding them; the
   plant ignores the frames of the other plant-side nodes (DAQ, status) unchecked. The
   loop runs with ``integrity_trip=False`` (counts the bus-integrity faults the flood
   causes, which in `rig run` trip SAFE) so that it keeps receiving to the end.
2. **Codec**: the same mix plus ``stale`` frames into an in-process receiver with frame
   times of its own (a bus stamps its own time on every frame, so a stale frame cannot be
   forged on a bus: it happens when a receiver falls behind).

Prints per receiver and reason the count expected (from what was sent) and counted; exit 0
when every count matches, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from rig.wire import protection as e2e  # noqa: E402
from rig.wire.codec import DROP_REASONS, Codec  # noqa: E402
from rig.wire.protection import COUNTER_MASK, counter_delta, next_counter  # noqa: E402

CATEGORIES = ("valid", "bad_crc", "wrong_length", "unknown_id", "remote_frame", "error_frame", "extended_id",
              "bad_enum", "counter_skip", "counter_repeat", "replay", "stale")
RIG_SENT = ("RIG_HEARTBEAT", "RIG_DRIVE_CMD", "RIG_DAMPER_CMD", "RIG_RESET")
LOOP_STREAM, PLANT_STREAM = "BENCH_FORCE", "RIG_RESET"
ENUM_BAD = {"RIG_HEARTBEAT": {"MODE": (5, 6, 7)}, "SHAKER_STATUS": {"STATE": (5, 6, 7), "CAUSE": tuple(range(5, 16))},
            "DRV_LATCH": {"CAUSE": (3, 4, 5, 6, 7)}}


class Stream:
    """Frames of one message that only the fuzzer sends to a receiver: the fuzzer tracks that
    receiver's counter reference (rig.wire.codec rules) and so knows each frame's outcome."""

    def __init__(self, codec: Codec, name: str, rng: random.Random, values):
        self.codec, self.name, self.rng, self.values = codec, name, rng, values
        self.ref: int | None = None
        self.captured: list[can.Message] = []

    def _frame(self, counter: int) -> can.Message:
        return self.codec.encode(self.name, self.values(), counter)

    def valid(self):
        c = 0 if self.ref is None else next_counter(self.ref)
        self.ref = c
        msg = self._frame(c)
        if len(self.captured) < 64:
            self.captured.append(msg)
        else:
            self.captured[self.rng.randrange(64)] = msg
        return msg, "accepted"

    def repeat(self):
        if self.ref is None:
            return self.valid()
        return self._frame(self.ref), "counter_repeat"

    def skip(self):
        if self.ref is None:
            return self.valid()
        self.ref = (self.ref + self.rng.randint(2, COUNTER_MASK)) & COUNTER_MASK
        return self._frame(self.ref), "counter_skip"

    def stale(self):
        c = 0 if self.ref is None else next_counter(self.ref)
        self.ref = c  # a stale frame still moves the reference (authentic, only late)
        return self._frame(c), "stale"

    def replay(self):
        if not self.captured:
            return self.valid()
        old = self.rng.choice(self.captured)
        msg = can.Message(arbitration_id=old.arbitration_id, data=bytes(old.data), is_extended_id=False)
        c = _counter(self.codec, msg)
        if self.ref is None:
            self.ref = c
            return msg, "accepted"
        delta = counter_delta(self.ref, c)
        if delta == 0:
            return msg, "counter_repeat"
        self.ref = c
        return msg, "accepted" if delta == 1 else "counter_skip"


def _counter(codec: Codec, msg: can.Message) -> int:
    message = codec.message(codec.name_of(msg.arbitration_id))
    return int(message.decode(bytes(msg.data), decode_choices=False, scaling=False)["COUNTER"])


class Fuzzer:
    """Builds the fuzzed frames and, per receiver, the outcome of each. Receivers: ``loop``
    (decodes every message but the rig controller's own, which are second senders),
    ``plant`` (decodes the rig controller's messages, ignores the other plant-side nodes'
    unchecked), ``codec`` (an in-process receiver of everything, the stale phase)."""

    def __init__(self, seed: int, stale: bool = False):
        from rig.plant.node import PLANT_SENT

        self.rng = rng = random.Random(seed)
        self.codec = Codec()
        self.stale = stale
        self.names = self.codec.names
        self.ids = {self.codec.frame_id(n): n for n in self.names}
        self.plant_ignores = frozenset(n for n in PLANT_SENT if n in self.names)
        self.rig_ids = frozenset(self.codec.frame_id(n) for n in RIG_SENT if n in self.names)
        self.streams = {
            "loop": Stream(self.codec, LOOP_STREAM, rng, self._bench_values),
            "plant": Stream(self.codec, PLANT_STREAM, rng, lambda: {"SHAKER_CHALLENGE": 0, "DRV_CHALLENGE": 0}),
        }
        self.categories = [c for c in CATEGORIES if stale or c != "stale"]
        self.free_ids = [i for i in range(0x800) if i not in self.ids]

    def _bench_values(self):
        r = self.rng
        return {"FORCE": r.uniform(-3e4, 3e4), "ROD_DISP": r.uniform(-0.2, 0.2), "ROD_VEL": r.uniform(-0.8, 0.8)}

    # outcome of a frame with a DBC ID that no stream owns (stateless categories)
    def _loop_outcome(self, aid: int, reason: str) -> str:
        # the loop takes a rig controller's ID from the bus for a second sender, undecoded;
        # the in-process receiver of the codec phase decodes it
        return "second_sender" if aid in self.rig_ids and not self.stale else reason

    def _plant_outcome(self, aid: int, reason: str) -> str:
        name = self.ids.get(aid)
        return "ignored" if name in self.plant_ignores else reason

    def _random_payload(self, name: str) -> bytearray:
        message = self.codec.message(name)
        return bytearray(self.rng.getrandbits(8) for _ in range(message.length))

    def one(self) -> tuple[can.Message, str, dict[str, str]]:
        """(frame, category, {receiver: outcome})."""
        r = self.rng
        cat = r.choice(self.categories)
        if cat in ("valid", "counter_skip", "counter_repeat", "replay", "stale"):
            if self.stale:  # codec phase: one receiver, one stream
                who = "loop"
            else:
                who = r.choice(("loop", "plant"))
            stream = self.streams[who]
            kind = {"valid": stream.valid, "counter_skip": stream.skip, "counter_repeat": stream.repeat,
                    "replay": stream.replay, "stale": stream.stale}[cat]
            msg, outcome = kind()
            other = "plant" if who == "loop" else "loop"
            out = {who: outcome}
            out[other] = "ignored" if who == "loop" else "second_sender"
            if cat == "stale":
                msg.timestamp = -1.0  # older than any max age against now = 0
            return msg, cat, out
        if cat == "unknown_id":
            aid = r.choice(self.free_ids)
            msg = can.Message(arbitration_id=aid, data=bytes(r.getrandbits(8) for _ in range(r.randint(0, 8))),
                              is_extended_id=False)
            return msg, cat, {"loop": "unknown_id", "plant": "unknown_id"}
        if cat == "remote_frame":
            aid = r.choice(list(self.ids)) if r.random() < 0.5 else r.randrange(0x800)
            msg = can.Message(arbitration_id=aid, is_remote_frame=True, dlc=r.randint(0, 8), is_extended_id=False)
            return msg, cat, {"loop": "remote_frame", "plant": "remote_frame"}
        if cat == "error_frame":
            msg = can.Message(arbitration_id=r.randrange(0x800), is_error_frame=True, data=b"", is_extended_id=False)
            return msg, cat, {"loop": "error_frame", "plant": "error_frame"}
        if cat == "extended_id":
            name = r.choice(self.names)
            aid = self.codec.frame_id(name) if r.random() < 0.5 else r.randrange(0x800, 0x20000000)
            data = bytes(self.codec.encode(name, {}).data)  # a valid rig payload, in a 29-bit frame
            msg = can.Message(arbitration_id=aid, data=data, is_extended_id=True)
            return msg, cat, {"loop": "extended_id", "plant": "extended_id"}
        if cat == "bad_enum":
            name = r.choice(sorted(ENUM_BAD))
            sig, bad = r.choice(sorted(ENUM_BAD[name].items()))
            message = self.codec.message(name)
            raw = {s.name: 0 for s in message.signals}
            raw[sig] = r.choice(bad)
            raw["COUNTER"] = r.randrange(16)
            data = bytearray(message.encode(raw, scaling=False, strict=False, padding=False))
            crc_index = next(s.start // 8 for s in message.signals if s.name == "CRC")
            e2e.protect(message.frame_id, data, crc_index)
            msg = can.Message(arbitration_id=message.frame_id, data=bytes(data), is_extended_id=False)
            return msg, cat, {"loop": self._loop_outcome(message.frame_id, "bad_enum"),
                              "plant": self._plant_outcome(message.frame_id, "bad_enum")}
        name = r.choice(self.names)
        aid = self.codec.frame_id(name)
        if cat == "bad_crc":
            data = bytearray(self.codec.encode(name, {}, r.randrange(16)).data)
            crc_index = next(s.start // 8 for s in self.codec.message(name).signals if s.name == "CRC")
            for k in range(len(data)):
                if k != crc_index:
                    data[k] = r.getrandbits(8)
            data[crc_index] = e2e.frame_crc(aid, data, crc_index) ^ r.randint(1, 255)
        else:  # wrong_length
            n = self.codec.message(name).length
            data = bytearray(r.getrandbits(8) for _ in range(r.choice([k for k in range(9) if k != n])))
        msg = can.Message(arbitration_id=aid, data=bytes(data), is_extended_id=False)
        return msg, cat, {"loop": self._loop_outcome(aid, cat), "plant": self._plant_outcome(aid, cat)}


# -- the sender process ---------------------------------------------------------------------

def send_main(spec: str, frames: int, seed: int, rate: float) -> int:
    """Child process: send `frames` fuzzed frames on `spec`, print the expected outcomes."""
    from rig.bus import open_bus

    fuzzer = Fuzzer(seed)
    bus = open_bus(spec)
    outcomes: dict = {}
    sent: dict = {}
    try:
        t0 = time.monotonic()
        batch = 200
        for k in range(frames):
            msg, cat, out = fuzzer.one()
            bus.send(msg)
            sent[cat] = sent.get(cat, 0) + 1
            for who, outcome in out.items():
                per = outcomes.setdefault(who, {})
                per[outcome] = per.get(outcome, 0) + 1
            if k % batch == batch - 1:
                ahead = (k + 1) / rate - (time.monotonic() - t0)
                if ahead > 0:
                    time.sleep(ahead)
    finally:
        bus.shutdown()
    print(json.dumps({"sent": sent, "expected": outcomes, "seconds": time.monotonic() - t0}), flush=True)
    return 0


# -- phase 1: plant and loop on a bus -------------------------------------------------------

def _plant_counts(line: str | None) -> dict:
    import re

    out = {}
    if not line:
        return out
    m = re.search(r"dropped: ([^;]*);", line)
    if m:
        for part in m.group(1).split(","):
            reason, _, n = part.strip().rpartition(" ")
            out[reason] = int(n)
    for key, pat in (("ignored", r"ignored (\d+)"), ("accepted", r"resets (\d+)"), ("tx_errors", r"tx errors (\d+)"),
                     ("ring_overruns", r"ring overruns (\d+)")):
        m = re.search(pat, line)
        if m:
            out[key] = int(m.group(1))
    return out


def bus_phase(frames: int, seed: int, rate: float, say) -> dict:
    from rig.bus import open_bus, tune_for_lockstep
    from rig.loop.run import RunConfig, build_core
    from rig.loop.shell import LoopOptions, RigLoop
    from rig.plant.process import PlantProcess

    with PlantProcess("quarter", "lockstep") as plant:
        # a flood on a loaded machine may stall the lockstep plant for seconds: no sensor timeout
        cfg = RunConfig(controller="passive", duration=3600.0, clock="lockstep", bus=plant.bus_spec,
                        sensor_timeout=100000)
        codec = Codec()
        core, _, _ = build_core(cfg, codec)
        bus = open_bus(plant.bus_spec)
        tune_for_lockstep(bus)
        # no wall-time limit: the loop runs until the sender is done (a loaded machine sends slowly)
        loop = RigLoop(bus, core, LoopOptions(keep_history=False, integrity_trip=False), None, plant.alive)
        child: dict = {}
        procs: list[subprocess.Popen] = []

        def fuzz():
            while loop.stats.samples < 20 and not core.finished:
                time.sleep(0.01)
            if core.finished:
                return
            say(f"fuzzing {frames} frames at {rate:g}/s into {plant.bus_spec}")
            proc = subprocess.Popen([sys.executable, __file__, "--send", plant.bus_spec, "--frames", str(frames),
                                     "--seed", str(seed), "--rate", str(rate)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            procs.append(proc)
            out, err = proc.communicate()
            child["rc"], child["stderr"] = proc.returncode, err
            try:
                child.update(json.loads(out.strip().splitlines()[-1]))
            except (ValueError, IndexError):
                pass
            time.sleep(0.5)  # the receivers read what is still queued
            loop.request_stop("fuzz done")

        th = threading.Thread(target=fuzz, daemon=True)
        th.start()
        try:
            result = loop.run()
        finally:
            for proc in procs:  # the loop ended before the sender (a trip): stop sending
                if proc.poll() is None:
                    proc.terminate()
            th.join(30)
            stats = getattr(bus, "stats", {}) or {}
            overrun = stats.get("overrun", 0) if isinstance(stats, dict) else 0
            bus.shutdown()
        plant.stop(cleanup=False)
        plant_counts = _plant_counts(plant.report_line())
    if child.get("rc") != 0 or "expected" not in child:
        raise SystemExit(f"fuzz_frames: the sender failed (exit {child.get('rc')}; the loop ended: {result.reason}, "
                         f"{result.message}): {child.get('stderr', '').strip()[-500:]}")
    loop_counts = {r: n for r, n in codec.drops.items() if n}
    bench = codec.drops_by_message.get(LOOP_STREAM, {})
    # counter faults: the fuzzer makes them on its own stream only; any others are frames of
    # the real streams that did not arrive (a plant that could not send under the flood:
    # its tx errors), reported apart
    legit = {}
    for reason in ("counter_skip", "counter_repeat"):
        legit[reason] = loop_counts.get(reason, 0) - bench.get(reason, 0)
        loop_counts[reason] = bench.get(reason, 0)
    loop_counts["accepted"] = loop.stats.received.get(LOOP_STREAM, 0) - sum(bench.values())
    loop_counts["second_sender"] = sum(n for name, n in loop.stats.integrity.items() if name in RIG_SENT)
    return {"sent": child["sent"], "expected": child["expected"],
            "counted": {"loop": loop_counts, "plant": plant_counts},
            "loop_exit": result.reason, "loop_samples": loop.stats.samples,
            "integrity_faults": {n: c for n, c in loop.stats.integrity.items() if n not in RIG_SENT},
            "loop_overrun": overrun, "send_seconds": round(child.get("seconds", 0.0), 2),
            "real_stream_counter_faults": legit, "plant_tx_errors": plant_counts.pop("tx_errors", None),
            "plant_overrun": plant_counts.pop("ring_overruns", None)}


# -- phase 2: one in-process receiver, stale frames included -----------------------------------

def codec_phase(frames: int, seed: int) -> dict:
    fuzzer = Fuzzer(seed + 1, stale=True)
    rx = Codec()
    expected: dict = {}
    sent: dict = {}
    accepted = 0
    for _ in range(frames):
        msg, cat, out = fuzzer.one()
        if cat != "stale":
            msg.timestamp = 0.0
        sent[cat] = sent.get(cat, 0) + 1
        outcome = out["loop"]
        expected[outcome] = expected.get(outcome, 0) + 1
        if rx.decode(msg, now=0.0) is not None:
            accepted += 1
    counted = {r: n for r, n in rx.drops.items() if n}
    counted["accepted"] = accepted
    return {"sent": sent, "expected": {"codec": expected}, "counted": {"codec": counted}}


def compare(phase: dict) -> tuple[bool, list[str]]:
    ok, lines = True, []
    for who, want in phase["expected"].items():
        got = phase["counted"].get(who, {})
        keys = [k for k in (*DROP_REASONS, "accepted", "ignored", "second_sender") if k in want or got.get(k)]
        for k in keys:
            w, g = want.get(k, 0), got.get(k, 0)
            good = w == g
            ok = ok and good
            lines.append(f"  {who:<6} {k:<15} {w:>9} {g:>9}  {'ok' if good else 'MISMATCH'}")
    return ok, lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=1_000_000, help="fuzzed frames per phase (default 10^6)")
    p.add_argument("--rate", type=float, default=5000.0,
                   help="bus phase send rate [frames/s] (default 5000: a receiver descheduled for 3 s on a "
                        "loaded machine still does not fall a ring of 16384 frames behind)")
    p.add_argument("--seed", type=int, default=1, help="RNG seed of the fuzzer (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--send", metavar="SPEC", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if not 1 <= args.frames <= 10**8:
        p.error("--frames must be in 1..1e8")
    if not 10 <= args.rate <= 10**6:
        p.error("--rate must be in 10..1e6 frames/s")
    if args.send:
        return send_main(args.send, args.frames, args.seed, args.rate)

    def say(m: str) -> None:
        if not args.json:
            print(f"fuzz_frames: {m}", file=sys.stderr, flush=True)

    bus = bus_phase(args.frames, args.seed, args.rate, say)
    say(f"codec phase: {args.frames} frames")
    codec = codec_phase(args.frames, args.seed)
    ok_bus, lines_bus = compare(bus)
    ok_codec, lines_codec = compare(codec)
    ok = ok_bus and ok_codec and bus["loop_overrun"] == 0 and not bus["plant_overrun"]
    if args.json:
        print(json.dumps({"ok": ok, "frames": args.frames, "seed": args.seed, "bus": bus, "codec": codec}))
    else:
        print(f"bus phase: {args.frames} frames sent in {bus['send_seconds']} s, by category: "
              + ", ".join(f"{k} {v}" for k, v in sorted(bus["sent"].items())))
        print(f"  {'receiver':<6} {'outcome':<15} {'expected':>9} {'counted':>9}")
        print("\n".join(lines_bus))
        print(f"  loop: exit {bus['loop_exit']}, {bus['loop_samples']} samples, bus-integrity faults "
              f"{bus['integrity_faults']} (trip SAFE in rig run), ring overruns: loop {bus['loop_overrun']}, "
              f"plant {bus['plant_overrun']} (frames a receiver lost by falling a ring behind)")
        print(f"  real streams (not fuzzed): counter faults at the loop {bus['real_stream_counter_faults']}, "
              f"plant tx errors {bus['plant_tx_errors']} (frames the plant could not send)")
        print("codec phase (in-process receiver, stale included): "
              + ", ".join(f"{k} {v}" for k, v in sorted(codec["sent"].items())))
        print("\n".join(lines_codec))
        print("every frame counted by reason" if ok else "MISMATCH: see above")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
