"""`rig experiment`: the seed's rig comparison (4.4.4, Table 4.9) in one command.

passive, skyhook, controller II and controller I, each under the rig's bump and the
band-limited random 0.1-20 Hz drive: 8 closed-loop runs, each a real `rig run` (its own
plant process on its own rigvbus channel, lockstep by default). The runs go to a pool of
worker processes (2 by default, one per core: a lockstep pair of loop + plant is a
ping-pong that keeps about one core busy), then the table and the plots are made.
"""
from __future__ import annotations

import multiprocessing as mp
import time
from pathlib import Path
from typing import Callable

from rig.runner import PLANT_CORNERS, RunConfig

CONTROLLERS = ("passive", "skyhook", "II", "I")
DRIVES = ("bump", "random")
SEED_TABLE_4_9 = {  # experiment results: body accel RMS [m/s^2], tyre dynamic load RMS [kN]
    "I": (0.46, 0.427), "II": (0.77, 0.512), "passive": (0.89, 0.584)}
"""Table 4.9, experiment columns (the text gives 0.704 kN for the passive tyre load)."""
HISTORY_KEYS = ("body_accel", "deflection", "tyre_load", "post_disp", "current")


def _run_one(task: dict) -> tuple[str, str, dict, dict, float]:
    from rig.runner import execute

    cfg = RunConfig(**task)
    t0 = time.perf_counter()
    history: dict = {}
    summary = execute(cfg, history_out=history)
    corners = PLANT_CORNERS[cfg.plant]
    keep = {"t": history.get("t", [])}
    for c in corners:
        for q in HISTORY_KEYS:
            keep[f"{q}_{c}"] = history.get(f"{q}_{c}", [])
    return cfg.controller, cfg.profile, summary, keep, time.perf_counter() - t0


def run_experiment(plant: str = "quarter", duration: float = 20.0, clock: str = "lockstep",
                   workers: int = 2, out: str | Path | None = "out/experiment", logs: bool = False,
                   controllers=CONTROLLERS, drives=DRIVES, seed: int = 1,
                   progress: Callable[[str], None] | None = None) -> dict:
    """Run the comparison; returns a JSON-able dict with ``runs``, ``table``, ``plots``,
    ``wall_time_s`` (whole experiment) and ``runs_wall_time_s`` (the 8 runs)."""
    say = progress or (lambda _m: None)
    t_start = time.perf_counter()
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    tasks = []
    for drive in drives:
        for controller in controllers:
            log = str(out_dir / f"{plant}_{drive}_{controller}.mcap") if (logs and out_dir) else None
            tasks.append({"controller": controller, "profile": drive, "duration": duration,
                          "plant": plant, "clock": clock, "log": log, "seed": seed})
    results: dict[tuple[str, str], tuple[dict, dict]] = {}
    n = len(tasks)
    say(f"{n} runs ({', '.join(controllers)} x {', '.join(drives)}), {duration:g} s each, "
        f"{plant} plant, {clock}, {workers} worker(s)")
    if workers <= 1:
        iterator = map(_run_one, tasks)
        pool = None
    else:
        pool = mp.get_context("fork").Pool(workers)
        iterator = pool.imap_unordered(_run_one, tasks)
    try:
        for k, (controller, drive, summary, history, wall) in enumerate(iterator, 1):
            results[(controller, drive)] = (summary, history)
            m = next(iter(summary["metrics"].values()), {})
            say(f"[{k}/{n}] {controller:7} {drive:6}: {summary['exit_reason']}, body accel RMS "
                f"{m.get('body_accel_rms', float('nan')):.3f} m/s^2, peak {m.get('body_accel_peak', float('nan')):.2f}, "
                f"tyre load RMS {m.get('tyre_load_rms', float('nan')):.0f} N ({wall:.1f} s)")
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    runs_wall = time.perf_counter() - t_start
    table = make_table(results, controllers, drives)
    plots: list[str] = []
    if out_dir is not None:
        say(f"plots -> {out_dir}")
        plots = write_experiment_plots(results, plant, controllers, drives, out_dir)
    runs = [{"controller": c, "drive": d, "exit_reason": s["exit_reason"], "metrics": s["metrics"],
             "deadline_misses": s["deadline_misses"], "dropped": s["frames"]["dropped"]["total"],
             "wall_time_s": s["wall_time_s"]}
            for (c, d), (s, _h) in sorted(results.items())]
    return {"plant": plant, "clock": clock, "duration_s": duration, "runs": runs, "table": table,
            "plots": plots, "runs_wall_time_s": round(runs_wall, 2),
            "wall_time_s": round(time.perf_counter() - t_start, 2)}


def make_table(results, controllers=CONTROLLERS, drives=DRIVES) -> list[dict]:
    """One row per controller (mean over the driven corners): random-drive RMS values, bump
    peaks and settling time, and the change against passive in %."""
    rows = []
    base = {}
    for c in controllers:
        row: dict = {"controller": c}
        for d in drives:
            if (c, d) not in results:
                continue
            m = _mean_over_corners(results[(c, d)][0]["metrics"])
            if d == "random":
                row["random_body_accel_rms"] = m.get("body_accel_rms")
                row["random_deflection_rms_mm"] = _scale(m.get("deflection_rms"), 1e3)
                row["random_tyre_load_rms_kN"] = _scale(m.get("tyre_load_rms"), 1e-3)
            else:
                row[f"{d}_body_accel_peak"] = m.get("body_accel_peak")
                row[f"{d}_deflection_peak_mm"] = _scale(m.get("deflection_peak"), 1e3)
                row[f"{d}_tyre_load_peak_kN"] = _scale(m.get("tyre_load_peak"), 1e-3)
                row[f"{d}_body_accel_settling_s"] = m.get("body_accel_settling_s")
        if c in SEED_TABLE_4_9:
            row["seed_exp_body_accel_rms"], row["seed_exp_tyre_load_rms_kN"] = SEED_TABLE_4_9[c]
        if c == "passive":
            base = dict(row)
        rows.append(row)
    for row in rows:
        for key in ("random_body_accel_rms", "random_tyre_load_rms_kN", "bump_body_accel_peak"):
            if row.get(key) is not None and base.get(key):
                row[f"{key}_vs_passive_pct"] = round(100.0 * (row[key] / base[key] - 1.0), 1)
    return rows


def _mean_over_corners(metrics: dict) -> dict:
    """Mean of each metric over the corners the plant drives (quarter: FL only)."""
    out: dict = {}
    keys = {k for m in metrics.values() for k in m}
    for k in keys:
        vals = [m[k] for m in metrics.values() if m.get(k) is not None]
        out[k] = sum(vals) / len(vals) if vals else None
    return out


def _scale(v, k):
    return None if v is None else round(v * k, 5)


def format_table(table: list[dict]) -> str:
    """Plain-text table in the manner of Table 4.9 (plus the bump columns)."""
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    head = (f"{'controller':10} | {'random: body acc RMS':>20} {'vs pass.':>8} {'tyre load RMS':>14} {'vs pass.':>8}"
            f" {'defl RMS':>9} | {'bump: body acc peak':>19} {'settle':>7} {'tyre pk':>8} | {'seed Table 4.9 exp.':>19}")
    lines = [head, "-" * len(head)]
    for r in table:
        seed = (f"{r['seed_exp_body_accel_rms']:.2f} / {r['seed_exp_tyre_load_rms_kN']:.3f}"
                if "seed_exp_body_accel_rms" in r else "-")
        lines.append(
            f"{r['controller']:10} | {f(r.get('random_body_accel_rms'), '.3f'):>15} m/s2"
            f" {f(r.get('random_body_accel_rms_vs_passive_pct'), '+.1f'):>7}%"
            f" {f(r.get('random_tyre_load_rms_kN'), '.3f'):>11} kN {f(r.get('random_tyre_load_rms_kN_vs_passive_pct'), '+.1f'):>7}%"
            f" {f(r.get('random_deflection_rms_mm'), '.2f'):>6} mm"
            f" | {f(r.get('bump_body_accel_peak'), '.2f'):>14} m/s2 {f(r.get('bump_body_accel_settling_s'), '.2f'):>6}s"
            f" {f(r.get('bump_tyre_load_peak_kN'), '.2f'):>5} kN | {seed:>19}")
    lines.append("(random 0.1-20 Hz, 10 mm; bump: the rig's default; seed column: body accel m/s^2 / tyre load kN)")
    return "\n".join(lines)


def write_experiment_plots(results, plant: str, controllers, drives, out_dir: Path) -> list[str]:
    """Per drive: time histories, PSDs and post -> body accel response, controllers overlaid."""
    from rig.report import write_plots

    paths = []
    corners = PLANT_CORNERS[plant]
    for d in drives:
        hs = {c: results[(c, d)][1] for c in controllers if (c, d) in results}
        if not hs:
            continue
        rate = next(iter(results.values()))[0]["rate_hz"]
        paths += [str(p) for p in write_plots(hs, rate, corners, out_dir, f"{d} drive, {plant} plant",
                                              prefix=f"{plant}_{d}_")]
    return paths
