"""`rig plant`: the virtual plant process (DAQ + damper driver + shaker + car, or the damper bench).

Runs until SIGTERM or SIGINT, then closes the bus and exits 0. Prints ``ready`` on stdout
once it is on the bus, and its frame and drop counts on stderr when it ends.
"""
from __future__ import annotations

import argparse

from rig.bus import DEFAULT_BUS
from rig.plant.settings import MODELS


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "plant",
        help="run the virtual plant (DAQ, damper driver, shaker, car) on a bus",
        description="Virtual rig plant: plays the DAQ, the 4-channel MR damper driver and the 4-post shaker "
                    "(or the single-damper bench) on the bus, with the car's physics. Runs until SIGTERM/SIGINT. "
                    "Config keys: README.md, section 'Plant'.",
    )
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rig.plant.runner import serve
    from rig.plant.settings import load_settings
    from rig.plant.sim import Plant

    from rig.codec import Codec

    settings = load_settings(args.config, model=args.model, rate=args.rate, seed=args.seed)
    codec = Codec()
    plant = Plant(settings, drv_period_s=codec.cycle_time("DRV_STATUS"),
                  shaker_period_s=codec.cycle_time("SHAKER_STATUS"))
    return serve(plant, args.bus, args.clock, lockstep_timeout_s=settings.lockstep_timeout_s,
                 spin_s=settings.section("plant")["realtime_spin_s"], max_samples=args.max_samples, codec=codec,
                 early_steps=settings.section("plant")["lockstep_early_step"])
