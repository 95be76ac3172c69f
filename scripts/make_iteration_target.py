#!/usr/bin/env python
"""Make a drive-file iteration target no one tuned on: the full-car plant driven over a road
(an ISO 8608 grade, a bump under both tracks and a pothole under the left track) with the MR
dampers at a fixed current, through the rig's real path (virtual plant process, bus, loop);
the four wheel accelerations are written as an RPC III target, the road as an RPC III drive.

    .venv/bin/python scripts/make_iteration_target.py [--grade B] [--speed 72] [--duration 30]
        [--current 0] [--seed 7] [--out out/target]

Writes OUT/target.rsp (WHEEL_ACCEL_FL FR RL RR [m/s^2], sample k = the response k samples
after the road's first sample), OUT/road.rsp (posts FL FR RL RR [m]) and OUT/target.png, and
prints the road's peaks and any target channel that sits at its DBC signal range (clipped).
Then: rig iterate --target OUT/target.rsp --current 0 --reference-drive OUT/road.rsp
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from controllers import road as road_model
from rig import CORNERS
from rig.profiles.drive import CHAPTER_WHEELBASE_M, DriveProfile, check_limits, make_profile, save_drive_file
from rig.profiles.iteration import RigSession, RigSettings, load_target, responses, save_responses_rsp

CHANNELS = [f"WHEEL_ACCEL_{c}" for c in CORNERS]


def make_road(grade: str, speed_mps: float, duration: float, rate: float, seed: int) -> DriveProfile:
    """ISO grade (independent tracks, rear a wheelbase later) + a 15 mm x 3 m bump under both
    tracks at 35 % of the run + a 10 mm x 1.5 m pothole under the left track at 65 %."""
    base = make_profile(f"iso-{grade}", duration=duration, rate=rate, seed=seed, speed_mps=speed_mps)
    t = base.t
    delay = CHAPTER_WHEELBASE_M / speed_mps
    x = base.x.copy()
    t_bump, t_hole = 0.35 * duration, 0.65 * duration
    bump_f = road_model.bump(t - t_bump, 0.015, 3.0, speed_mps)
    bump_r = road_model.bump(t - t_bump - delay, 0.015, 3.0, speed_mps)
    hole_f = -road_model.bump(t - t_hole, 0.010, 1.5, speed_mps)
    hole_r = -road_model.bump(t - t_hole - delay, 0.010, 1.5, speed_mps)
    x[:, 0] += bump_f + hole_f   # FL
    x[:, 1] += bump_f            # FR
    x[:, 2] += bump_r + hole_r   # RL
    x[:, 3] += bump_r            # RR
    meta = dict(base.metadata, name=f"road-iso-{grade}+bump+pothole", bump={"height_m": 0.015, "length_m": 3.0,
                "t_s": t_bump}, pothole={"depth_m": 0.010, "length_m": 1.5, "t_s": t_hole, "track": "left"})
    prof = DriveProfile(rate, x, meta)
    check_limits(prof)
    return prof


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grade", default="B", help="ISO 8608 grade A..H (default B)")
    ap.add_argument("--speed", type=float, default=72.0, help="speed [km/h] (default 72)")
    ap.add_argument("--duration", type=float, default=30.0, help="[s] (default 30)")
    ap.add_argument("--current", type=float, default=0.0, help="fixed MR coil current [A] (default 0)")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--seed", type=int, default=7, help="RNG seed of the road (default 7)")
    ap.add_argument("--plant-seed", type=int, default=None, help="sensor-noise seed of the plant")
    ap.add_argument("--out", default="out/target")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        road = make_road(args.grade, args.speed / 3.6, args.duration, args.rate, args.seed)
    except Exception as exc:  # ProfileError: the road breaks a post limit
        print(f"make_iteration_target: error: {exc}", file=sys.stderr)
        return 1
    road_path = save_drive_file(road, out / "road.rsp")
    settings = RigSettings(plant="full", controller="passive", current_a=args.current, rate=args.rate,
                           plant_seed=args.plant_seed)
    say = lambda m: print(f"make_iteration_target: {m}", file=sys.stderr, flush=True)  # noqa: E731
    with RigSession(settings, say) as session:
        summary, history = session.run(road_path, None)
    y = responses(history, CHANNELS, road.n)
    target_path = save_responses_rsp(out / "target.rsp", args.rate, y, CHANNELS)
    tgt = load_target(target_path, args.rate)
    for note in tgt.notes:
        say(note)
    res = {"target": str(target_path), "road": str(road_path), "road_name": road.metadata["name"],
           "duration_s": road.duration_s, "current_a": args.current, "peaks_road": road.peaks(),
           "wheel_accel_rms": {c: round(float(np.sqrt(np.mean(y[:, i] ** 2))), 3) for i, c in enumerate(CHANNELS)},
           "wheel_accel_peak": {c: round(float(np.abs(y[:, i]).max()), 3) for i, c in enumerate(CHANNELS)},
           "clipped": tgt.clipped, "run_wall_s": summary["wall_time_s"]}
    _plot(road, y, out / "target.png")
    if args.json:
        print(json.dumps(res))
    else:
        print(road.summary())
        for c in CHANNELS:
            print(f"{c}: RMS {res['wheel_accel_rms'][c]:.2f} m/s^2, peak {res['wheel_accel_peak'][c]:.2f} m/s^2")
        print(f"clipped channels: {', '.join(tgt.clipped) or 'none'}")
        print(f"wrote {target_path} and {road_path}")
    return 0


def _plot(road: DriveProfile, y: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    for i, c in enumerate(CORNERS):
        a.plot(road.t, road.x[:, i] * 1e3, lw=0.7, label=c)
        b.plot(road.t, y[:, i], lw=0.6, label=CHANNELS[i])
    a.set_ylabel("road / post [mm]")
    b.set_ylabel("wheel acceleration [m/s^2]")
    b.set_xlabel("t [s]")
    a.legend(fontsize=7, ncol=4)
    b.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
