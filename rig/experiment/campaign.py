"""`rig experiment`: the chapter's rig comparison (4.4.4, Table 4.9) in one command.

passive, skyhook, controller II and controller I on each plant (quarter, full), under the
rig's bump and the two readings of the chapter's "random 0.1-20 Hz" drive (``random``: flat
displacement PSD, 10 mm peak; ``random-road``: ISO 8608 grade B, n^-2, at 72 km/h, band
0.1-20 Hz), each random drive over several drive seeds. Every run is a real `rig run` (its
own plant process on its own rigvbus channel, CAN frames, lockstep by default).

The runs go to an executor (``process``: a local pool of worker processes, 2 by default, one
per core: a lockstep pair of loop + plant keeps about one core busy; ``dask``: a Dask
cluster, a LocalCluster on 127.0.0.1 or ``--scheduler ADDR``), each worker bringing up its own
virtual rig for each run; then the tables (mean over seeds and driven corners, spread over
seeds, change against passive, the chapter's Table 4.9 beside ours), CSV/JSON and plots.
"""
from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from rig.loop.run import PLANT_CORNERS, RunConfig

CONTROLLERS = ("passive", "skyhook", "II", "I")
DRIVES = ("bump", "random", "random-road")
RANDOM_DRIVES = ("random", "random-road")
PLANTS = ("quarter", "full")
DEFAULT_SEEDS = 3
EXECUTORS = ("process", "serial", "dask")

CHAPTER_TABLE_4_9 = {  # RMS body accel [m/s^2], RMS tyre dynamic load [kN]: (experiment, simulation)
    "I": {"body_accel_rms": (0.46, 0.51), "tyre_load_rms_kN": (0.427, 0.484)},
    "II": {"body_accel_rms": (0.77, 0.83), "tyre_load_rms_kN": (0.512, 0.575)},
    "passive": {"body_accel_rms": (0.89, 1.02), "tyre_load_rms_kN": (0.584, 0.606)},
}
"""Table 4.9 of the chapter (random 0.1-20 Hz, 10 mm; the text gives 0.704 kN for the passive
tyre load, the table 0.584 kN: the changes below use the table)."""
SEED_TABLE_4_9 = {c: (v["body_accel_rms"][0], v["tyre_load_rms_kN"][0]) for c, v in CHAPTER_TABLE_4_9.items()}
"""Table 4.9, experiment columns (kept for older callers)."""


def chapter_change_pct(controller: str, key: str, column: int = 0) -> float | None:
    """Table 4.9's change against passive [%] (column 0 experiment, 1 simulation)."""
    if controller not in CHAPTER_TABLE_4_9:
        return None
    v = CHAPTER_TABLE_4_9[controller][key][column]
    p = CHAPTER_TABLE_4_9["passive"][key][column]
    return round(100.0 * (v / p - 1.0), 1)


HISTORY_KEYS = ("body_accel", "deflection", "tyre_load", "post_disp", "current", "force")


def _run_one(task: dict) -> dict:
    """One run (a worker's job: brings up its own plant process and channel). Top level and
    picklable, for the process pool and for Dask."""
    from rig.loop.run import execute

    keep_history = task.pop("_history", True)
    cfg = RunConfig(**task)
    t0 = time.perf_counter()
    history: dict = {}
    summary = execute(cfg, history_out=history)
    keep = {}
    if keep_history:
        keep["t"] = np.asarray(history.get("t", []), dtype=np.float32)
        for c in PLANT_CORNERS[cfg.plant]:
            for q in HISTORY_KEYS:
                if f"{q}_{c}" in history:
                    keep[f"{q}_{c}"] = np.asarray(history[f"{q}_{c}"], dtype=np.float64)
    return {"plant": cfg.plant, "drive": cfg.profile, "controller": cfg.controller, "seed": cfg.seed,
            "summary": summary, "history": keep, "wall_s": time.perf_counter() - t0, "worker": _worker_name()}


def _worker_name() -> str:
    """The Dask worker's address when run on one, else ``pid:N`` of the process."""
    import os

    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return f"pid:{os.getpid()}"


def plan_runs(plants: Sequence[str] = PLANTS, drives: Sequence[str] = DRIVES,
              controllers: Sequence[str] = CONTROLLERS, seeds: int | Sequence[int] = DEFAULT_SEEDS,
              duration: float = 20.0, clock: str = "lockstep", out_dir: Path | None = None,
              logs: bool = False, run_options: dict | None = None) -> list[dict]:
    """The run configs (RunConfig keywords): every plant x controller x drive, the random drives
    once per seed (seeds 1..N, or the given list), the bump once (it has no randomness)."""
    seed_list = list(range(1, int(seeds) + 1)) if isinstance(seeds, int) else [int(s) for s in seeds]
    tasks = []
    for plant in plants:
        for drive in drives:
            for seed in (seed_list if drive in RANDOM_DRIVES or drive.startswith("iso") else seed_list[:1]):
                for controller in controllers:
                    log = (str(out_dir / f"{plant}_{drive}_{controller}_s{seed}.mcap")
                           if (logs and out_dir is not None) else None)
                    tasks.append({"controller": controller, "profile": drive, "duration": duration,
                                  "plant": plant, "clock": clock, "log": log, "seed": seed,
                                  "plant_seed": seed, **(run_options or {})})
    return tasks


def make_executor(kind: str, workers: int, scheduler: str | None = None):
    """--executor process|serial|dask -> (executor or None for serial). The Dask one is the GA
    study's (rig.commands.design._studies_common): a LocalCluster of ``workers`` processes on
    127.0.0.1, or the scheduler at ADDR."""
    from rig.errors import ConfigError

    if kind == "serial" or (kind == "process" and workers <= 1):
        return None
    if kind == "process":
        import multiprocessing as mp

        # forkserver, not fork: a process that already runs threads (a Dask client, a test
        # runner) can deadlock a forked child on a lock one of those threads held
        return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("forkserver"))
    if kind == "dask":
        from rig.commands.design._studies_common import make_executor as study_executor

        return study_executor("dask", workers, scheduler)
    raise ConfigError(f"--executor must be one of {', '.join(EXECUTORS)}, got {kind!r}")


def run_experiment(plants: Sequence[str] | str = PLANTS, drives: Sequence[str] = DRIVES,
                   controllers: Sequence[str] = CONTROLLERS, seeds: int | Sequence[int] = DEFAULT_SEEDS,
                   duration: float = 20.0, clock: str = "lockstep", workers: int = 2,
                   executor: str = "process", scheduler: str | None = None,
                   out: str | Path | None = "out/experiment", logs: bool = False, plots: bool = True,
                   run_options: dict | None = None,
                   progress: Callable[[str], None] | None = None,
                   progress_bar: Callable[[int], Any] | None = None) -> dict:
    """Run the campaign; returns a JSON-able dict: ``runs`` (one record per run), ``tables``
    (one per plant and drive), ``plots``, ``csv``/``json`` paths, wall times.

    ``progress`` gets the campaign's lines; ``progress_bar(n)`` (optional) makes a
    rig.progress.Progress over the n runs: each finished run is a note on it (the run's line,
    instead of a ``progress`` line) and a step of the count, and it is closed at the end."""
    say = progress or (lambda _m: None)
    if isinstance(plants, str):
        plants = (plants,)
    t_start = time.perf_counter()
    out_dir = Path(out) if out is not None else None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    tasks = plan_runs(plants, drives, controllers, seeds, duration, clock, out_dir, logs, run_options)
    seed_list = sorted({t["seed"] for t in tasks})
    plot_seed = seed_list[0]
    for t in tasks:  # keep only what the plots need: every seed for the response estimate
        t["_history"] = bool(plots and out_dir is not None)
    n = len(tasks)
    say(f"{n} runs ({'/'.join(plants)} plant x {', '.join(controllers)} x {', '.join(drives)}; random drives "
        f"over seeds {seed_list}), {duration:g} s each, {clock}, executor {executor}"
        + (f" ({workers} workers)" if executor != "serial" else ""))
    pool = make_executor(executor, workers, scheduler)
    records: list[dict] = []
    bar = progress_bar(n) if progress_bar is not None else None
    try:
        if pool is None:
            results_iter = (_run_one(dict(t)) for t in tasks)
        else:
            futures = [pool.submit(_run_one, dict(t)) for t in tasks]
            results_iter = _as_completed(futures, executor)
        for k, rec in enumerate(results_iter, 1):
            records.append(rec)
            s = rec["summary"]
            m = _mean_over_corners(s["metrics"])
            sat = s.get("saturated") or {}
            line = (f"[{k}/{n}] {rec['plant']:7} {rec['drive']:11} s{rec['seed']} {rec['controller']:7}: "
                    f"{s['exit_reason']}, body accel RMS {_f(m.get('body_accel_rms'), '.3f')} m/s^2, "
                    f"tyre load RMS {_f(m.get('tyre_load_rms'), '.0f')} N ({rec['wall_s']:.1f} s)"
                    + (f"; saturated: {', '.join(f'{sig} {c}' for sig, c in sorted(sat.items()))} frames"
                       if sat else ""))
            if bar is not None:
                bar.note(line)
                bar.update(k)
            else:
                say(line)
    finally:
        if bar is not None:
            bar.close()
        if pool is not None:
            pool.shutdown()
    runs_wall = time.perf_counter() - t_start
    records.sort(key=lambda r: (r["plant"], r["drive"], r["seed"], CONTROLLERS.index(r["controller"])
                                if r["controller"] in CONTROLLERS else 99, r["controller"]))
    tables = make_tables(records, plants, drives, controllers)
    runs = [_run_record(r) for r in records]
    result = {"plants": list(plants), "drives": list(drives), "controllers": list(controllers),
              "seeds": seed_list, "clock": clock, "duration_s": duration, "executor": executor,
              "runs": runs, "tables": tables, "plots": [],
              "runs_wall_time_s": round(runs_wall, 2)}
    if out_dir is not None:
        result["csv"] = str(write_tables_csv(tables, out_dir / "experiment_table.csv"))
        if plots:
            say(f"plots -> {out_dir}")
            from rig.experiment.plots import write_experiment_plots

            result["plots"] = write_experiment_plots(records, plants, drives, controllers, out_dir,
                                                     plot_seed=plot_seed)
    result["wall_time_s"] = round(time.perf_counter() - t_start, 2)
    if out_dir is not None:
        path = out_dir / "experiment.json"
        result["json"] = str(path)
        path.write_text(json.dumps(result, default=_jsonable))
    return result


def _as_completed(futures, kind: str):
    if kind == "dask":
        from distributed import as_completed as dask_as_completed

        for fut in dask_as_completed(futures):
            yield fut.result()
    else:
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            yield fut.result()


def _run_record(r: dict) -> dict:
    s = r["summary"]
    rec = {"plant": r["plant"], "drive": r["drive"], "controller": r["controller"], "seed": r["seed"],
           "exit_reason": s["exit_reason"], "metrics": s["metrics"],
           "deadline_misses": s["deadline_misses"], "dropped": s["frames"]["dropped"]["total"],
           "wall_time_s": s["wall_time_s"], "worker": r.get("worker")}
    if "saturated" in s:  # frames per signal at an end of its DBC range, and their sum
        rec["saturated"] = s["saturated"]
        rec["saturated_frames"] = saturated_count(s)
    return rec


def saturated_count(summary: dict) -> int | None:
    """Frames with a signal at an end of its DBC range in a run summary (``saturated``: counts
    per signal, the bench issue's codec counts), summed; None when the summary has none."""
    sat = summary.get("saturated", summary.get("saturation"))
    if sat is None:
        return None
    if isinstance(sat, dict):
        if "total" in sat and isinstance(sat["total"], (int, float)):
            return int(sat["total"])
        return int(sum(v for v in _leaves(sat)))
    return int(sat)


def _leaves(d):
    for v in d.values():
        if isinstance(v, dict):
            yield from _leaves(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield v


def make_tables(records: Sequence[dict], plants=PLANTS, drives=DRIVES, controllers=CONTROLLERS) -> list[dict]:
    """One table per plant and drive. Per controller: body_accel_rms and tyre_load_rms [N]
    (mean over seeds of the mean over the driven corners), their std over seeds (ddof 1,
    0 with one seed), deflection RMS, peaks and settling (bump), the change against passive
    [%], and for the random drives Table 4.9's change beside it."""
    tables = []
    for plant in plants:
        for drive in drives:
            recs = [r for r in records if r["plant"] == plant and r["drive"] == drive]
            if not recs:
                continue
            rows = []
            for c in controllers:
                rr = [r for r in recs if r["controller"] == c]
                if not rr:
                    continue
                per_seed = [_mean_over_corners(r["summary"]["metrics"]) for r in rr]
                row: dict = {"controller": c, "seeds": [r["seed"] for r in rr], "n_seeds": len(rr)}
                for key in ("body_accel_rms", "tyre_load_rms", "deflection_rms", "body_accel_peak",
                            "tyre_load_peak", "deflection_peak", "body_accel_settling_s"):
                    vals = [v for v in (m.get(key) for m in per_seed) if v is not None]
                    if not vals:
                        continue
                    row[key] = float(np.mean(vals))
                    row[f"{key}_std"] = float(np.std(vals, ddof=1)) if len(vals) > 1 else 0.0
                sats = [saturated_count(r["summary"]) for r in rr]
                counts = [s for s in sats if s is not None]
                row["saturated_frames"] = None if len(counts) < len(sats) else int(sum(counts))
                if row["saturated_frames"] is not None:  # per signal over the seeds, and which seeds
                    per_signal: dict[str, int] = {}
                    for r in rr:
                        for sig, c in (r["summary"].get("saturated") or {}).items():
                            per_signal[sig] = per_signal.get(sig, 0) + int(c)
                    row["saturated"] = dict(sorted(per_signal.items()))
                    row["saturated_seeds"] = [r["seed"] for r, c in zip(rr, sats) if c]
                row["exit_reasons"] = sorted({r["summary"]["exit_reason"] for r in rr})
                rows.append(row)
            base = next((r for r in rows if r["controller"] == "passive"), None)
            for row in rows:
                for key in ("body_accel_rms", "tyre_load_rms", "body_accel_peak", "tyre_load_peak"):
                    if base and row.get(key) is not None and base.get(key):
                        row[f"{key}_vs_passive_pct"] = round(100.0 * (row[key] / base[key] - 1.0), 1)
                        # spread of the change: the per-seed changes (paired seeds)
                        pairs = _paired_changes(recs, row["controller"], key)
                        if len(pairs) > 1:
                            row[f"{key}_vs_passive_pct_std"] = round(float(np.std(pairs, ddof=1)), 1)
                if drive != "bump":
                    row["chapter_body_accel_rms_vs_passive_pct"] = chapter_change_pct(row["controller"], "body_accel_rms")
                    row["chapter_tyre_load_rms_vs_passive_pct"] = chapter_change_pct(row["controller"], "tyre_load_rms_kN")
                    row["chapter_sim_body_accel_rms_vs_passive_pct"] = chapter_change_pct(row["controller"], "body_accel_rms", 1)
                    if row["controller"] in CHAPTER_TABLE_4_9:
                        row["chapter_body_accel_rms"] = CHAPTER_TABLE_4_9[row["controller"]]["body_accel_rms"][0]
                        row["chapter_tyre_load_rms_kN"] = CHAPTER_TABLE_4_9[row["controller"]]["tyre_load_rms_kN"][0]
            ii = next((r for r in rows if r["controller"] == "II"), None)
            i_ = next((r for r in rows if r["controller"] == "I"), None)
            if ii and i_ and ii.get("body_accel_rms"):
                i_["body_accel_rms_vs_II_pct"] = round(100.0 * (i_["body_accel_rms"] / ii["body_accel_rms"] - 1.0), 1)
            tables.append({"plant": plant, "drive": drive, "corners": list(PLANT_CORNERS[plant]),
                           "seeds": sorted({r["seed"] for r in recs}), "rows": rows})
    return tables


def _paired_changes(recs, controller, key) -> list[float]:
    out = []
    by_seed: dict[Any, dict[str, Any]] = {}
    for r in recs:
        by_seed.setdefault(r["seed"], {})[r["controller"]] = _mean_over_corners(r["summary"]["metrics"]).get(key)
    for _s, d in by_seed.items():
        a, p = d.get(controller), d.get("passive")
        if a is not None and p:
            out.append(100.0 * (a / p - 1.0))
    return out


def _mean_over_corners(metrics: dict) -> dict:
    """Mean of each metric over the corners the plant drives (quarter: FL only)."""
    out: dict = {}
    keys = {k for m in metrics.values() for k in m}
    for k in keys:
        vals = [m[k] for m in metrics.values() if m.get(k) is not None]
        out[k] = sum(vals) / len(vals) if vals else None
    return out


def _f(v, fmt):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)


DRIVE_TEXT = {
    "random": "random 0.1-20 Hz, flat displacement PSD, 10 mm peak",
    "random-road": "random 0.1-20 Hz, road PSD (ISO 8608 grade B, n^-2, 72 km/h)",
    "bump": "bump 50 mm x 0.5 m at 5 km/h",
}


TABLE_NOTE = ("\n(vs pass.: change of the mean against passive, +- std of the per-seed changes; Table 4.9: the "
              "chapter's experiment column as a change against its passive (0.89 m/s^2, 0.584 kN); "
              "sat.: frames with a signal at an end of its DBC range, summed over signals and runs; - where the "
              "run summaries carry no counts)")
"""The footnote under the campaign's tables."""


def format_tables(tables: Sequence[dict]) -> str:
    """Plain text: one block per plant and drive, ours beside the chapter's Table 4.9."""
    out = []
    for t in tables:
        seeds = t["seeds"]
        bump = t["drive"] == "bump"
        out.append(f"\n{t['plant']} plant, {DRIVE_TEXT.get(t['drive'], t['drive'])}"
                   + ("" if bump else f", mean +- std over seeds {seeds[0]}..{seeds[-1]} ({len(seeds)})")
                   + f", corners {' '.join(t['corners'])}:")
        if bump:
            head = (f"  {'controller':10} {'body acc peak':>14} {'vs pass.':>9} {'settle':>7} "
                    f"{'tyre load peak':>15} {'vs pass.':>9} {'body acc RMS':>13} {'sat.':>5}")
            out += [head, "  " + "-" * (len(head) - 2)]
            for r in t["rows"]:
                out.append(f"  {r['controller']:10} {_f(r.get('body_accel_peak'), '.2f'):>9} m/s2"
                           f" {_f(r.get('body_accel_peak_vs_passive_pct'), '+.1f'):>8}%"
                           f" {_f(r.get('body_accel_settling_s'), '.2f'):>6}s"
                           f" {_f(_k(r.get('tyre_load_peak')), '.2f'):>12} kN"
                           f" {_f(r.get('tyre_load_peak_vs_passive_pct'), '+.1f'):>8}%"
                           f" {_f(r.get('body_accel_rms'), '.3f'):>8} m/s2 {_f(r.get('saturated_frames'), 'd'):>5}")
            out += _saturation_block(t)
            continue
        head = (f"  {'controller':10} {'body acc RMS [m/s2]':>20} {'vs pass.':>14} {'Table 4.9':>9} |"
                f" {'tyre load RMS [kN]':>19} {'vs pass.':>9} {'Table 4.9':>9} | {'I vs II':>7} {'sat.':>5}")
        out += [head, "  " + "-" * (len(head) - 2)]
        for r in t["rows"]:
            chg = r.get("body_accel_rms_vs_passive_pct")
            chg_sd = r.get("body_accel_rms_vs_passive_pct_std")
            chg_txt = "-" if chg is None else (f"{chg:+.1f}" + (f" +-{chg_sd:.1f}" if chg_sd is not None else "")) + "%"
            out.append(f"  {r['controller']:10} {_f(r.get('body_accel_rms'), '.3f'):>11} +-{_f(r.get('body_accel_rms_std'), '.3f'):<6}"
                       f" {chg_txt:>14} {_pct(r.get('chapter_body_accel_rms_vs_passive_pct')):>9} |"
                       f" {_f(_k(r.get('tyre_load_rms')), '.3f'):>10} +-{_f(_k(r.get('tyre_load_rms_std')), '.3f'):<5}"
                       f" {_pct(r.get('tyre_load_rms_vs_passive_pct')):>9} {_pct(r.get('chapter_tyre_load_rms_vs_passive_pct')):>9} |"
                       f" {_pct(r.get('body_accel_rms_vs_II_pct')):>7} {_f(r.get('saturated_frames'), 'd'):>5}")
        out += _saturation_block(t)
    out.append(TABLE_NOTE)
    return "\n".join(out)


def _saturation_block(t: dict) -> list[str]:
    """Under a table: the saturated signals per controller (frames summed over the seeds)."""
    return [f"  saturated, {r['controller']}: " + ", ".join(f"{k} {v}" for k, v in r["saturated"].items())
            + f" frames (seed{'s' if len(r.get('saturated_seeds') or []) > 1 else ''} "
              f"{', '.join(str(x) for x in r.get('saturated_seeds') or [])})"
            for r in t["rows"] if r.get("saturated")]


def _k(v):
    return None if v is None else v * 1e-3


def _pct(v):
    return "-" if v is None else f"{v:+.1f}%"


TABLE_COLUMNS = ("plant", "drive", "controller", "n_seeds", "body_accel_rms", "body_accel_rms_std",
                 "body_accel_rms_vs_passive_pct", "body_accel_rms_vs_passive_pct_std",
                 "chapter_body_accel_rms_vs_passive_pct", "tyre_load_rms", "tyre_load_rms_std",
                 "tyre_load_rms_vs_passive_pct", "chapter_tyre_load_rms_vs_passive_pct",
                 "body_accel_rms_vs_II_pct", "deflection_rms", "body_accel_peak",
                 "body_accel_peak_vs_passive_pct", "tyre_load_peak", "body_accel_settling_s",
                 "saturated_frames", "saturated_signals")


def saturation_warnings(tables: Sequence[dict]) -> list[str]:
    """One line per plant, drive, controller and saturated signal (rig.wire.codec's wording:
    the signal, its DBC range, the frames at its ends), with the seeds it happened on, so a
    clipped figure in the tables is never silent."""
    from rig.wire.codec import Codec

    codec = Codec()
    lines = []
    for t in tables:
        for r in t["rows"]:
            if not r.get("saturated"):
                continue
            seeds = r.get("saturated_seeds") or []
            what = (f"frames over {len(seeds)} of {r['n_seeds']} run(s) (seed{'s' if len(seeds) > 1 else ''} "
                    f"{', '.join(str(x) for x in seeds)})")
            for line in codec.saturation_lines(r["saturated"], what):
                lines.append(f"{t['plant']} plant, {t['drive']}, {r['controller']}: {line}")
    return lines


def write_tables_csv(tables: Sequence[dict], path: Path) -> Path:
    """The tables as one CSV, one row per plant, drive and controller (SI: m/s^2, N, m, s, %)."""
    path = Path(path)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TABLE_COLUMNS)
        for t in tables:
            for r in t["rows"]:
                row = {**r, "plant": t["plant"], "drive": t["drive"]}
                if r.get("saturated") is not None:  # SIGNAL:frames;... summed over the seeds
                    row["saturated_signals"] = ";".join(f"{k}:{v}" for k, v in r["saturated"].items())
                w.writerow(["" if row.get(k) is None else row.get(k) for k in TABLE_COLUMNS])
    return path


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)
