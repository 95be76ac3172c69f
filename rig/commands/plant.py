"""`rig plant`: the virtual plant process (DAQ + damper driver + shaker + car, or the damper bench).

Runs until SIGTERM or SIGINT, then closes the bus and exits 0. Prints ``ready`` on stdout
once it is on the bus, and its frame and drop counts on stderr when it ends.
"""
from __future__ import annotations

import argparse
import os
import sys

from rig.bus import DEFAULT_BUS
from rig.commands import CommandSpec
from rig.plant.settings import MODELS

HELP = "run the virtual plant (DAQ, damper driver, shaker, car) on a bus"
DESCRIPTION = ("Virtual rig plant: plays the DAQ, the 4-channel MR damper driver and the 4-post shaker "
               "(or the single-damper bench) on the bus, with the car's physics. Runs until SIGTERM/SIGINT. "
               "Config keys: README.md, section 'Plant'.")


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=MODELS, default=None,
                   help="plant model: quarter car (eq. 4.33), 7-DOF full car (eq. 4.54-4.60) on 4 posts, or the "
                        "damper bench (default: the config's plant.model, else quarter)")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                   help="realtime (default): wall-clock paced; lockstep: one sample per controller command")
    p.add_argument("--bus", default=DEFAULT_BUS, metavar="INTERFACE:CHANNEL",
                   help=f"python-can bus (default {DEFAULT_BUS}, the virtual bus; or e.g. socketcan:vcan0)")
    p.add_argument("--config", default=None, metavar="FILE", help="TOML plant configuration")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sample rate (default: the config's plant.sample_rate_hz, else 500)")
    p.add_argument("--seed", type=int, default=None, metavar="N", help="sensor-noise RNG seed (default 0)")
    p.add_argument("--max-samples", type=int, default=None, metavar="N",
                   help="stop after N samples (default: run until SIGTERM/SIGINT)")
    p.add_argument("--exit-with-stdin", action="store_true",
                   help="end (as on SIGTERM) when stdin reaches end of file: a parent that started this plant "
                        "holds the pipe's other end, so the plant never outlives it, even after kill -9")
    p.set_defaults(func=run)


COMMAND = CommandSpec("plant", HELP, _arguments, DESCRIPTION)


def exit_with_stdin() -> None:
    """A daemon thread that reads stdin to its end, then SIGTERMs this process (the orderly
    stop: the runner leaves the bus, and the last member to leave removes the channel)."""
    import signal
    import threading
    import time

    parent = os.getppid()

    def watch() -> None:
        try:
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        # A parent killed (-9) closes its files, the lifeline among them, before its bus socket
        # is gone: leaving the bus now would see the parent as a live member and keep the
        # channel. Wait (at most 1 s) until an exiting parent has exited.
        deadline = time.monotonic() + 1.0
        while os.getppid() == parent and _exiting(parent) and time.monotonic() < deadline:
            time.sleep(0.002)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="stdin-lifeline", daemon=True).start()


def _exiting(pid: int) -> bool:
    """Whether process ``pid`` is exiting (the kernel's PF_EXITING flag in /proc/PID/stat)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        return bool(int(stat[stat.rfind(")") + 2:].split()[6]) & 0x4)
    except (OSError, ValueError, IndexError):
        return False


def one_blas_thread() -> None:
    """One OpenBLAS thread in this process, unless OPENBLAS_NUM_THREADS says otherwise. The
    plant's matrices are tiny (<= 30 x 34): BLAS worker threads only spin beside the one that
    works (measured: 10 % of the plant's CPU in lockstep), taking a CPU from the controller on
    a small machine. Before numpy loads the environment variable does it; after (the CLI loads
    it for other commands), the loaded OpenBLAS libraries' own set_num_threads, as
    threadpoolctl does. Anything unexpected leaves the threads as they are."""
    if "OPENBLAS_NUM_THREADS" in os.environ:
        return
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    if "numpy" not in sys.modules:
        return
    import ctypes

    try:
        with open("/proc/self/maps") as maps:
            paths = {line.split()[-1] for line in maps if "openblas" in line and "/" in line}
    except OSError:
        return
    for path in sorted(paths):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for symbol in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                       "openblas_set_num_threads64_", "openblas_set_num_threads"):
            setter = getattr(lib, symbol, None)
            if setter is not None:
                setter(1)
                break


def run(args: argparse.Namespace) -> int:
    one_blas_thread()
    if getattr(args, "exit_with_stdin", False):
        exit_with_stdin()
    from rig.plant.node import serve
    from rig.plant.settings import load_settings
    from rig.plant.sim import Plant
    from rig.wire.codec import Codec

    settings = load_settings(args.config, model=args.model, rate=args.rate, seed=args.seed)
    codec = Codec()
    plant = Plant(settings, drv_period_s=codec.cycle_time("DRV_STATUS"),
                  shaker_period_s=codec.cycle_time("SHAKER_STATUS"))
    return serve(plant, args.bus, args.clock, lockstep_timeout_s=settings.lockstep_timeout_s,
                 spin_s=settings.section("plant")["realtime_spin_s"], max_samples=args.max_samples, codec=codec,
                 early_steps=settings.section("plant")["lockstep_early_step"])
