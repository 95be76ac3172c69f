"""The plant process on a bus: receive commands, run `Plant`, send the DAQ/node frames.

Clocks (docs/contract.md, "Plant protocol"):

- ``realtime``: paced by time.monotonic at the sample rate. At each tick the frames of
  sample n (encoded in advance) go out; commands are received until shortly before the next
  tick (`STEP_MARGIN_S`), the plant steps with the latest valid commands, encodes sample n+1,
  then receives (blocking waits, then a short spin of `[plant] realtime_spin_s`) until the
  tick. A late plant catches up; more than `RESYNC_PERIODS` behind it re-phases its clock
  (counted in `overruns`). Sample counters always stay consecutive.
- ``lockstep``: waits for a RIG_HEARTBEAT, then publishes sample n and waits for a valid
  RIG_DAMPER_CMD with SAMPLE_ECHO == n mod 16 (frames before it, e.g. RIG_DRIVE_CMD, are
  applied as they come); then steps. Without that command within `lockstep_timeout_s` (wall)
  it steps anyway with the previous commands (counted in `lockstep_timeouts`), so the
  watchdogs trip in simulated time.

Timing report (DAQ_TIMING, every 100 ms with that sample's frames): a *late sample* is one
the plant stepped without the RIG_DAMPER_CMD that answers it (real time: the answer missed the
step deadline, so the command acts one or more samples late; lockstep: the lockstep timeout),
counted only while a controller answers (a valid damper command within the driver watchdog);
LATE_SAMPLES and OVERRUNS are cumulative (modulo their field) over the samples up to n - 2
(the frame goes with sample n; n - 1 may still be open after a lockstep early step),
FIRST_LATE_AGE / LAST_LATE_AGE how many samples ago the earliest late sample this frame
counts and the latest late sample were, LATE_MAX the worst lateness of a sample's frames behind its tick
in the last 100 ms (real time). A bench identification uses them to find damaged steps.

Frames with a bad CRC, wrong length, unknown ID, stale age (real time only: in lockstep
time is simulated and the SAMPLE_ECHO says a command is current) or counter fault are
counted by the codec and ignored. Frames that other plant-side nodes send (DAQ, status) are ignored
without decoding. A valid RIG_RESET goes to the nodes (each checks its own latch challenge,
rig.plant.devices) and is answered with SHAKER_STATUS and DRV_LATCH in the next sample
encoded (`Plant.on_reset`). Nothing a frame holds can raise out of the loop.
"""
from __future__ import annotations

import gc
import select
import signal
import sys
import time
from typing import TextIO

import can

from rig.errors import BusError
from rig.plant.sim import STATUS_SIGNALS, Plant
from rig.wire.codec import Codec
from rig.wire.protection import counter_of

STEP_MARGIN_S = 0.0003
DRIVE, ANSWER = 1, 2  # `PlantRunner.handle` results
RESYNC_PERIODS = 5
POLL_S = 0.1  # longest blocking wait, so a stop request is seen quickly
PLANT_SENT = ("DAQ_ACCEL_BODY", "DAQ_ACCEL_WHEEL", "DAQ_DEFLECTION", "DAQ_POST", "DAQ_TYRE_LOAD", "BENCH_FORCE",
              "DRV_STATUS", "SHAKER_STATUS", "DRV_LATCH", "DAQ_TIMING")
TIMING_FRAME = "DAQ_TIMING"
TIMING_SIGNALS = ("LATE_SAMPLES", "OVERRUNS", "LATE_MAX", "FIRST_LATE_AGE", "LAST_LATE_AGE")


class PlantRunner:
    """Runs a `Plant` on `bus` with `clock` ('realtime' or 'lockstep') until `stop()`."""

    def __init__(self, plant: Plant, bus: can.BusABC, codec: Codec, clock: str = "realtime",
                 lockstep_timeout_s: float = 0.5, spin_s: float = 0.0001, max_samples: int | None = None,
                 early_steps: bool = True):
        if clock not in ("realtime", "lockstep"):
            raise ValueError(f"unknown clock {clock!r}")
        self.plant = plant
        self.bus = bus
        self.codec = codec
        self.clock = clock
        self.lockstep_timeout_s = lockstep_timeout_s
        self.spin_s = spin_s
        self.max_samples = max_samples
        self.stopping = False
        self.seen_heartbeat = False
        self.lockstep_timeouts = 0
        self.overruns = 0
        self.late_samples = 0
        self._late_new: list[int] = []  # late samples not yet in a DAQ_TIMING frame
        self._reported_late = 0  # late samples in the DAQ_TIMING frames sent
        self._reported_last: int | None = None  # the latest of them
        self.late_max_s = 0.0  # worst lateness of a sample's send in the current timing period
        self._answered = False  # the damper command answering the current sample arrived
        self._last_cmd_n: int | None = None  # plant.n at the latest valid damper command
        self._active_samples = max(1, round(plant.driver.watchdog_s / plant.dt))
        self.tx_errors = 0
        self.decode_errors = 0
        self.sent = 0
        self.received = 0
        self._hb_id = codec.frame_id("RIG_HEARTBEAT")
        self._dmp_id = codec.frame_id("RIG_DAMPER_CMD")
        self._drv_id = codec.frame_id("RIG_DRIVE_CMD")
        self._rst_id = codec.frame_id("RIG_RESET") if "RIG_RESET" in codec.names else None
        self.resets = 0
        self.ignored = 0
        self._ignore = frozenset(codec.frame_id(n) for n in PLANT_SENT if n in codec.names)
        self._decode = codec.decode
        self._frames: list[can.Message] = []
        # the model's frames (DAQ or bench) in one call with the sample counter, from their
        # live signals (the others encode as 0); the status frames each with its own counter
        self._sample_encoder = codec.group_encoder(plant.live_frames)
        self._status_encoders = {name: codec.encoder(name, sigs) for name, sigs in STATUS_SIGNALS.items()}
        if TIMING_FRAME in codec.names:
            self._timing_encoder = codec.encoder(TIMING_FRAME, TIMING_SIGNALS)
            self._timing_every = max(1, round(codec.cycle_time(TIMING_FRAME) / plant.dt))
        else:  # a DBC without the timing frame: no report
            self._timing_encoder, self._timing_every = None, 0  # type: ignore[assignment]  # checked before use
        # Stale-age check on wall time in real time only. In lockstep the plant's time is
        # simulated: a command that answers the current sample is current however late it
        # comes on a loaded machine (the echo, not the age, says it is fresh).
        self.check_age = clock == "realtime"
        try:
            fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            fd = -1
        self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        self._send_many = getattr(bus, "send_many", None)  # rigvbus extension (docs/contract.md)
        self.early_steps = early_steps
        self.early_count = 0
        self._early: int | None = None  # sample counter mod 16 of a step taken early

    # ------------------------------------------------------------------ frames
    def stop(self, *_args) -> None:
        self.stopping = True

    def handle(self, msg: can.Message) -> int:
        """Apply one received frame. Returns ANSWER for a valid RIG_DAMPER_CMD answering the
        current sample (lockstep's go signal), DRIVE for a valid RIG_DRIVE_CMD, else 0."""
        self.received += 1
        aid = msg.arbitration_id
        if aid in self._ignore and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame):
            self.ignored += 1  # another plant-side node's frame (not for the plant to check)
            return 0
        try:
            fr = self._decode(msg, time.time() if self.check_age else None)
        except Exception:  # never let a frame end the plant (the codec should not raise)
            self.decode_errors += 1
            return 0
        if fr is None:
            return 0
        plant = self.plant
        if aid == self._dmp_id:
            plant.on_damper_cmd(fr.values)
            self._last_cmd_n = plant.n if self._early is None else plant.n - 1  # the tick's sample
            want = counter_of(plant.n) if self._early is None else self._early
            if fr.values["SAMPLE_ECHO"] == want:
                self._answered = True
                return ANSWER
            return 0
        if aid == self._drv_id:
            plant.end_tick()  # a second drive after an early step belongs to the next step
            plant.on_drive_cmd(fr.values)
            return DRIVE
        if aid == self._hb_id:
            self.seen_heartbeat = True
            plant.end_tick()
            plant.on_heartbeat(int(fr.values["MODE"]))
        elif aid == self._rst_id:
            self.resets += 1
            plant.on_reset(fr.values)
        return 0

    def encode_sample(self) -> None:
        """Encode the frames of the plant's current sample (sent by `send_sample`). DAQ (and
        bench) frames carry the sample counter, the status frames their own rolling one."""
        plant = self.plant
        frames = self._sample_encoder(plant.sample_live(), counter_of(plant.n))
        for name, values in plant.status_values():
            frames.append(self._status_encoders[name](values))
        n = plant.n
        if self._timing_every and n % self._timing_every == 0:
            # samples up to n - 2: sample n - 1 is still open here after a lockstep early step
            new = [m for m in self._late_new if m <= n - 2]
            self._late_new = [m for m in self._late_new if m > n - 2]
            self._reported_late += len(new)
            if new:
                self._reported_last = new[-1]
            last = self._reported_last
            frames.append(self._timing_encoder((
                self._reported_late % 4096, self.overruns % 256, self.late_max_s,
                min(n - new[0], 1023) if new else 1023, 4095 if last is None else min(n - last, 4095))))
            self.late_max_s = 0.0
        self._frames = frames

    def _account_step(self, n: int, answered: bool) -> None:
        """Sample n is (or was, after an early step) stepped: count it late when a controller
        is answering (a valid damper command within the driver watchdog) and its answer to n
        was not in."""
        late = not answered and self._last_cmd_n is not None and n - self._last_cmd_n <= self._active_samples
        if late:
            self.late_samples += 1
            if len(self._late_new) < 4096:  # bounded (a report every 100 ms empties it)
                self._late_new.append(n)
        self._answered = False

    def send_sample(self) -> None:
        """Send the encoded sample: one burst (one lock, one wake-up of each reader) where the
        bus offers `send_many` (rigvbus), else frame by frame."""
        if self._send_many is not None:
            try:
                self._send_many(self._frames)
                self.sent += len(self._frames)
            except can.CanError:
                self.tx_errors += len(self._frames)
            return
        send = self.bus.send
        for msg in self._frames:
            try:
                send(msg)
                self.sent += 1
            except can.CanError:
                self.tx_errors += 1

    def _recv(self, timeout: float) -> can.Message | None:
        """One frame or None after `timeout` s. Waits in select() on the bus's fileno when it
        has one: microsecond timer precision (a socket receive timeout rounds up to the
        kernel tick, several ms), which the real-time pacing needs."""
        msg = self.bus.recv(0.0)
        if msg is not None or timeout <= 0.0:
            return msg
        if self._fd is None:
            return self.bus.recv(timeout)
        ready, _, _ = select.select((self._fd,), (), (), timeout)
        return self.bus.recv(0.0) if ready else None

    def _receive_until(self, deadline: float) -> None:
        recv, mono, spin = self._recv, time.monotonic, self.spin_s
        while not self.stopping:
            rem = deadline - mono()
            if rem <= 0.0:
                return
            timeout = rem - spin if rem > spin else 0.0
            msg = recv(min(timeout, POLL_S))
            if msg is not None:
                self.handle(msg)

    def _done(self) -> bool:
        return self.stopping or (self.max_samples is not None and self.plant.n >= self.max_samples)

    # ------------------------------------------------------------------ clocks
    def run(self) -> None:
        if self.clock == "lockstep":
            self.run_lockstep()
        else:
            self.run_realtime()

    def run_realtime(self) -> None:
        plant, dt = self.plant, self.plant.dt
        self.encode_sample()
        tick = time.monotonic()
        mono = time.monotonic
        while not self._done():
            late = mono() - tick
            if late > self.late_max_s:
                self.late_max_s = late
            self.send_sample()
            tick += dt
            self._receive_until(tick - STEP_MARGIN_S)
            self._account_step(plant.n, self._answered)
            plant.step()
            self.encode_sample()
            self._receive_until(tick)
            late = time.monotonic() - tick
            if late > RESYNC_PERIODS * dt:
                self.overruns += 1
                tick = time.monotonic()

    def run_lockstep(self) -> None:
        # frames wake a blocking recv at once; only its timeout may round up to the kernel
        # tick, which lockstep's timeouts (0.5 s) do not mind: use the plain recv here
        plant, mono = self.plant, time.monotonic
        recv = self.bus.recv

        while not self.stopping and not self.seen_heartbeat:
            msg = recv(POLL_S)
            if msg is not None:
                self.handle(msg)
        handle = self.handle
        self.encode_sample()
        while not self._done():
            # the whole sample in one burst: one wake-up of the controller per sample
            tick_n = plant.n
            self.send_sample()
            deadline = mono() + self.lockstep_timeout_s
            answered = False
            stepped = False
            while not self.stopping:
                rem = deadline - mono()
                msg = recv(POLL_S if rem > POLL_S else (rem if rem > 0.0 else 0.0))
                if msg is not None:
                    got = handle(msg)
                    if got == ANSWER:
                        answered = True
                        break
                    if got == DRIVE and not stepped and self.early_steps and plant.can_step_early():
                        # the tick's drive is in and its damper command cannot act before
                        # t_{n+1}: step and encode now, while the controller computes
                        self._early = counter_of(plant.n)
                        self.early_count += 1
                        plant.step_early()
                        self.encode_sample()
                        stepped = True
                elif mono() >= deadline:
                    break
            self._early = None
            plant.end_tick()
            if self.stopping:
                break
            if not answered:
                self.lockstep_timeouts += 1
            self._account_step(tick_n, answered)
            if not stepped:
                plant.step()
                self.encode_sample()

    # ------------------------------------------------------------------ report
    def summary(self) -> str:
        drops = ", ".join(f"{k} {v}" for k, v in self.codec.drops.items())
        p = self.plant
        try:
            stats = getattr(self.bus, "stats", None)
            lost = stats.get("overrun", 0) if isinstance(stats, dict) else 0
        except Exception:  # a closed bus may not say
            lost = 0
        return (f"samples {p.n} ({p.n * p.dt:.3f} s simulated), frames sent {self.sent}, received {self.received}, "
                f"ignored {self.ignored}, "
                f"dropped: {drops}; lockstep timeouts {self.lockstep_timeouts}, early steps {self.early_count}, overruns {self.overruns}, "
                f"late samples {self.late_samples}, "
                f"tx errors {self.tx_errors}, decode errors {self.decode_errors}, driver watchdog trips {p.driver.trips}, shaker trips {p.shaker.trips or 0}, "
                f"ring overruns {lost}, resets {self.resets} (cleared: driver {p.driver.resets}, shaker {p.shaker.resets}; wrong challenge: driver {p.driver.bad_resets}, shaker {p.shaker.bad_resets})")


def serve(plant: Plant, bus_spec: str | None, clock: str, *, lockstep_timeout_s: float, spin_s: float,
          out: TextIO = sys.stdout, err: TextIO = sys.stderr, max_samples: int | None = None,
          codec: Codec | None = None, early_steps: bool = True) -> int:
    """Open the bus, print ``ready``, run until SIGTERM/SIGINT (or max_samples), close the bus,
    print the counts on `err`. Returns the exit code (0)."""
    from rig.bus import open_bus, tune_for_lockstep

    codec = codec or Codec()
    bus = open_bus(bus_spec)
    if clock == "lockstep":
        tune_for_lockstep(bus)
    runner = PlantRunner(plant, bus, codec, clock, lockstep_timeout_s=lockstep_timeout_s, spin_s=spin_s,
                         max_samples=max_samples, early_steps=early_steps)
    old = {s: signal.signal(s, runner.stop) for s in (signal.SIGTERM, signal.SIGINT)}
    # The heap of the imports out of the cyclic collector's sight: its first full collection
    # (some 26 s into a real-time run at 500 Hz) scanned it all and stalled the plant for over
    # 20 ms, so the loop tripped on its sensor timeout. What the run allocates is still collected.
    gc.collect()
    gc.freeze()
    try:
        print("ready", file=out, flush=True)
        runner.run()
    except can.CanError as exc:
        raise BusError(f"bus {bus_spec}: {' '.join(str(exc).split())}") from None
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
        print(f"rig plant: {runner.summary()}", file=err, flush=True)
    return 0
