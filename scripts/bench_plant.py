#!/usr/bin/env python3
"""Plant benchmark: lockstep simulation speed as a multiple of real time (issue 3).

For each model (quarter, full) at the default sample rate:
  - in-process: Plant.step() + sample() + codec encode, no bus (the plant's own cost);
  - lockstep over the bus: a `rig plant --clock lockstep` subprocess answered by a minimal
    controller in this process (decodes every frame, sends heartbeat, drive and damper
    command for each sample), for --seconds of simulated time; with the drive sent one sample
    ahead (the plant's own speed: its step then runs beside the controller's work; the
    target applies to this row), on the sample's first frame, and after the sample as
    `rig run`'s loop sends them (see `lockstep`). Plant and controller are pinned to two CPUs
    (the floor and the in-process run alike) unless --no-pin; each lockstep row is the median
    of --repeat runs, with their range (runs on this VM vary by +-15 %).
Also measures the bus floor: a lockstep-shaped round trip (5 frames out, 3 back) with no
codec and no physics. Bursts go out with rigvbus's `send_many` where the bus has it (the
plant does the same). Prints the figures (targets: >= 50x quarter, >= 10x full). No assertions.

    .venv/bin/python scripts/bench_plant.py [--seconds 30] [--repeat 3] [--bus-interface rigvbus] [--no-pin]
    RIGVBUS_SPIN_S=0 .venv/bin/python scripts/bench_plant.py   # lockstep pair without spin
"""
from __future__ import annotations

import argparse
import contextlib
import math
import os
import secrets
import signal
import statistics
import subprocess
import sys
import time

from rig import CORNERS
from rig.bus import LOCKSTEP_SPIN_S, open_bus, send_burst, tune_for_lockstep
from rig.commands.plant import one_blas_thread
from rig.loop import rt
from rig.plant.node import PlantRunner
from rig.plant.settings import build_settings
from rig.plant.sim import Plant
from rig.wire.codec import Codec


def proc_cpu_s(pid: int) -> float:
    """User + system CPU time of a process [s] from /proc (clock ticks)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _NoBus:
    """Stands in for the bus of `in_process` (nothing is sent or received)."""

    def send(self, msg) -> None:
        pass

    def recv(self, timeout=None):
        return None


def in_process(model: str, samples: int, pin: bool = True) -> tuple[float, float]:
    """(wall, CPU) simulated seconds per second of the plant alone (step + sample + encode, as
    the plant process does them: `PlantRunner.encode_sample`), on the plant's CPU when
    pinning."""
    with pinned(pin, on_plant_cpu=True):
        return _in_process(model, samples)


def _in_process(model: str, samples: int) -> tuple[float, float]:
    settings = build_settings(model=model)
    codec = Codec()
    plant = Plant(settings, drv_period_s=codec.cycle_time("DRV_STATUS"),
                  shaker_period_s=codec.cycle_time("SHAKER_STATUS"))
    runner = PlantRunner(plant, _NoBus(), codec, "lockstep")
    sp = {f"POST_SETPOINT_{c}": 0.0 for c in CORNERS}
    t0, c0 = time.perf_counter(), time.process_time()
    for n in range(samples):
        v = 0.01 * math.sin(2 * math.pi * 1.5 * n * plant.dt)
        for k in sp:
            sp[k] = v
        plant.on_drive_cmd(sp)
        plant.step()
        runner.encode_sample()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return samples * plant.dt / wall, samples * plant.dt / cpu


PATTERNS = ("ahead", "first-frame", "after-sample")


def pinned_cpus(pin: bool) -> tuple[int, int] | None:
    """(plant CPU, controller CPU) when pinning: the first and the last CPU this process may
    use, as `rig run`'s real-time benchmark pins its plant and loop (rig.loop.rt); None on one CPU
    or without ``pin``."""
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[-1]) if pin and len(cpus) > 1 else None


@contextlib.contextmanager
def pinned(pin: bool, plant_pid: int | None = None, on_plant_cpu: bool = False):
    """Within: the plant process `plant_pid` on the plant CPU of `pinned_cpus`, and this
    process on the controller CPU (on the plant CPU with `on_plant_cpu`, when it plays the
    plant itself); nothing without pinning. This process's affinity is restored after."""
    own_cpus = os.sched_getaffinity(0)
    cpus = pinned_cpus(pin)
    try:
        if cpus is not None:
            if plant_pid is not None:
                for notice in rt.setup_process(plant_pid, cpus[0], None).notices:
                    print(f"  notice: {notice}", flush=True)
            os.sched_setaffinity(0, {cpus[0] if on_plant_cpu else cpus[1]})
        yield
    finally:
        os.sched_setaffinity(0, own_cpus)


def lockstep(model: str, seconds: float, interface: str, config: str | None = None,
             pattern: str = "ahead", pin: bool = True) -> tuple[float, float, float, float]:
    """(speed factor, wall s, plant CPU us/sample, controller CPU us/sample) of a lockstep run
    over the bus with a minimal controller: it decodes every frame (E2E checks included) and
    answers each sample with its RIG_DAMPER_CMD, encoding with the codec's positional
    encoders. The heartbeat and the drive need no sensor data; `pattern` says when they go
    out:

    - ``ahead``: with the damper command, for the next sample (the drive is a profile, known
      ahead, so they are encoded while the controller waits). The plant finds them queued
      when it has sent a sample, takes its early step at once, and the controller's work on
      that sample runs beside the plant's step: the plant's own lockstep speed, with a
      controller that does not hold it up;
    - ``first-frame``: when the sample's first frame (DAQ_POST) arrives, so the plant waits
      for that reply before it steps;
    - ``after-sample``: all three after the sample's last frame, the order of `rig run`'s
      loop (which also runs an estimator and a law there: slower still).

    ``pin``: plant and controller on two CPUs (`pinned_cpus`); the scheduler then cannot
    move either, which costs them their caches.
    """
    if pattern not in PATTERNS:
        raise ValueError(f"pattern must be one of {PATTERNS}")
    channel = f"benchplant-{os.getpid()}-{secrets.token_hex(3)}"
    spec = f"{interface}:{channel}"
    cmd = [sys.executable, "-m", "rig.cli", "plant", "--model", model, "--clock", "lockstep", "--bus", spec]
    if config:
        cmd += ["--config", config]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with pinned(pin, proc.pid):
            return _lockstep_run(proc, spec, model, seconds, pattern)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _lockstep_run(proc, spec: str, model: str, seconds: float, pattern: str) -> tuple[float, float, float, float]:
    """`lockstep` once its plant `proc` is started (and pinned)."""
    line = proc.stdout.readline()
    if line.strip() != "ready":
        raise SystemExit(f"plant did not start: {proc.stderr.read().strip().splitlines()[-1:]}")
    codec = Codec()
    bus = open_bus(spec)
    tune_for_lockstep(bus)  # as rig run's loop does in lockstep
    try:
        rate = build_settings(model=model).sample_rate_hz
        samples = int(seconds * rate)
        last_id = codec.frame_id("DAQ_ACCEL_BODY")
        first_id = codec.frame_id("DAQ_POST")
        # positional encoders (the codec's API for a sender that encodes the same frames
        # every cycle), as a controller loop would hold them
        enc_hb = codec.encoder("RIG_HEARTBEAT", ("MODE",))
        enc_drive = codec.encoder("RIG_DRIVE_CMD", tuple(f"POST_SETPOINT_{c}" for c in CORNERS))
        enc_damper = codec.encoder("RIG_DAMPER_CMD", (*(f"COIL_CURRENT_{c}" for c in CORNERS), "SAMPLE_ECHO"))
        run_mode, coil_a = (2,), 0.5

        def tick_frames(sample: int) -> list:
            """Heartbeat and drive of `sample` (a 1.5 Hz, 10 mm sine on every post)."""
            v = 0.01 * math.sin(2 * math.pi * 1.5 * sample / rate)
            return [enc_hb(run_mode), enc_drive((v, v, v, v))]

        ahead = pattern == "ahead"
        # the plant starts on a heartbeat; ahead, sample 0's drive comes with it, and the
        # next tick's frames are encoded while the controller waits for a sample
        send_burst(bus, tick_frames(0) if ahead else [enc_hb(run_mode)])
        next_tick = tick_frames(1) if ahead else None
        done = 0
        t0 = c0 = p0 = None
        while done < samples:
            msg = bus.recv(timeout=5.0)
            if msg is None:
                raise SystemExit("plant went quiet")
            fr = codec.decode(msg)
            if fr is None:
                continue
            aid = msg.arbitration_id
            if aid == first_id and pattern == "first-frame":
                send_burst(bus, tick_frames(done))
            elif aid == last_id:  # sample complete: answer it
                if t0 is None:
                    t0, c0, p0 = time.perf_counter(), time.process_time(), proc_cpu_s(proc.pid)
                answer = [enc_damper((coil_a, coil_a, coil_a, coil_a, fr.counter))]
                if pattern == "after-sample":
                    answer = tick_frames(done) + answer
                done += 1
                if ahead:
                    send_burst(bus, answer + next_tick)
                    next_tick = tick_frames(done + 1)
                else:
                    send_burst(bus, answer)
        # from the answer to sample 0 to the answer to the last: samples - 1 periods
        wall = time.perf_counter() - t0
        periods = samples - 1
        ctl_cpu = (time.process_time() - c0) / periods * 1e6
        plant_cpu = (proc_cpu_s(proc.pid) - p0) / periods * 1e6
    finally:
        bus.shutdown()
    return periods / rate / wall, wall, plant_cpu, ctl_cpu


def _echo(spec: str) -> None:
    """Child of `bus_floor`: answer each 5-frame burst with 3 frames (no codec, no work)."""
    import can

    bus = open_bus(spec)
    tune_for_lockstep(bus)
    print("ready", flush=True)
    back = [can.Message(arbitration_id=0x100 + i, data=bytes(8), is_extended_id=False) for i in range(3)]
    try:
        while True:
            msg = bus.recv(2.0)
            if msg is None:
                return
            if msg.arbitration_id == 0x204:
                send_burst(bus, back)
    finally:
        bus.shutdown()


def bus_floor(interface: str, rounds: int = 3000, pin: bool = True) -> float:
    """Wall us per lockstep-shaped round trip with no work: 5 frames out, 3 back (the floor
    any plant + controller pair on this bus pays per sample), both ends spinning as lockstep
    peers do."""
    spec = f"{interface}:benchfloor-{os.getpid()}-{secrets.token_hex(3)}"
    child = subprocess.Popen([sys.executable, __file__, "--echo", spec], stdout=subprocess.PIPE, text=True)
    try:
        with pinned(pin, child.pid):  # as the lockstep pair: echo where the plant runs
            return _floor_rounds(child, spec, rounds)
    finally:
        child.wait(10)


def _floor_rounds(child, spec: str, rounds: int) -> float:
    """`bus_floor` once its echo `child` is started (and pinned)."""
    import can

    child.stdout.readline()
    bus = open_bus(spec)
    tune_for_lockstep(bus)  # both ends as in lockstep
    try:
        out = [can.Message(arbitration_id=0x200 + i, data=bytes(8), is_extended_id=False) for i in range(5)]
        t0 = time.perf_counter()
        for _ in range(rounds):
            send_burst(bus, out)
            got = 0
            while got < 3:
                msg = bus.recv(2.0)
                if msg is None:
                    raise SystemExit("echo child went quiet")
                if 0x100 <= msg.arbitration_id < 0x103:
                    got += 1
        return (time.perf_counter() - t0) / rounds * 1e6
    finally:
        bus.shutdown()


def main() -> int:
    one_blas_thread()  # as rig plant: idle OpenBLAS workers would spin beside the controller
    if len(sys.argv) == 3 and sys.argv[1] == "--echo":
        _echo(sys.argv[2])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[1])
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds per lockstep run (default 30)")
    ap.add_argument("--bus-interface", default="rigvbus", help="python-can interface for the lockstep run")
    ap.add_argument("--config", default=None, help="plant TOML config for the lockstep runs")
    ap.add_argument("--repeat", type=int, default=3, help="lockstep runs per row; the median is printed (default 3)")
    ap.add_argument("--no-pin", dest="pin", action="store_false",
                    help="leave the plant and the controller to the scheduler (default: pinned to two CPUs)")
    args = ap.parse_args()
    if args.repeat < 1 or args.seconds <= 0:
        ap.error("--repeat must be >= 1 and --seconds > 0")
    targets = {"quarter": 50.0, "full": 10.0}
    print(f"plant benchmark, default rate {build_settings().sample_rate_hz:g} Hz")
    print(f"  machine load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (figures fall with load)")
    print(f"  rigvbus spin before sleep in both lockstep processes: "
          f"{os.environ.get('RIGVBUS_SPIN_S', LOCKSTEP_SPIN_S)} s (RIGVBUS_SPIN_S=0 turns it off)")
    cpus = pinned_cpus(args.pin)
    print(f"  {f'plant on CPU {cpus[0]}, controller on CPU {cpus[1]} (--no-pin: not pinned)' if cpus else 'not pinned'}")
    floor = bus_floor(args.bus_interface, pin=args.pin)
    dt_us = 1e6 / build_settings().sample_rate_hz
    print(f"  bus floor ({args.bus_interface}, 5 frames out + 3 back, no work): {floor:.0f} us per round "
          f"-> at most {dt_us / floor:.0f}x real time for any lockstep pair", flush=True)
    spinning = float(os.environ.get("RIGVBUS_SPIN_S", LOCKSTEP_SPIN_S)) > 0
    how = {"ahead": "drive ahead (plant's own speed)", "first-frame": "drive on the first frame",
           "after-sample": "all after the sample (rig run's order)"}
    for model, target in targets.items():
        speed, speed_cpu = in_process(model, 5000, pin=args.pin)
        print(f"  {model:8s} in-process step+sample+encode: {speed:8.1f}x real time "
              f"(CPU-time basis {speed_cpu:.1f}x)", flush=True)
        for pattern in PATTERNS:
            runs = [lockstep(model, args.seconds, args.bus_interface, args.config, pattern=pattern, pin=args.pin)
                    for _ in range(args.repeat)]
            factors = sorted(r[0] for r in runs)
            factor = statistics.median(factors)
            plant_cpu = statistics.median(r[2] for r in runs)
            ctl_cpu = statistics.median(r[3] for r in runs)
            verdict = f"target >= {target:g}x: {'meets' if factor >= target else 'MISSES'}; " if pattern == "ahead" else ""
            spread = f" (runs {factors[0]:.1f}-{factors[-1]:.1f})" if len(runs) > 1 else ""
            print(f"  {model:8s} lockstep, {how[pattern]:38s}: {factor:6.1f}x real time{spread}, median of "
                  f"{len(runs)} x {args.seconds:g} s simulated; {verdict}CPU per sample: plant "
                  f"{plant_cpu:.0f} us, controller {ctl_cpu:.0f} us{' (spinning counts)' if spinning else ''}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
