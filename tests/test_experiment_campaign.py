"""`rig experiment` campaigns: tables per plant and drive over seeds, CSV/JSON, and the same
table from a two-process Dask LocalCluster as from the local process pool (each worker
brings up its own virtual rig per run)."""
from __future__ import annotations

import csv
import importlib.util
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from rig.cli import main
from rig.experiment.campaign import make_tables, run_experiment

SMALL = {"plants": ("quarter",), "drives": ("random-road",), "controllers": ("passive", "I"), "seeds": 2,
             "duration": 4.0, "workers": 2, "plots": False}


def _strip(tables):
    return json.loads(json.dumps(tables))


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory):
    return run_experiment(**SMALL, executor="process", out=tmp_path_factory.mktemp("campaign"))


def test_campaign_tables_csv_and_json(local_campaign):
    res = local_campaign
    runs = res["runs"]
    assert len(runs) == 4 and {r["seed"] for r in runs} == {1, 2}
    assert all(r["exit_reason"] == "completed" and r["dropped"] == 0 for r in runs)
    assert all(set(r) >= {"plant", "drive", "controller", "seed", "metrics"} for r in runs)
    (table,) = res["tables"]
    assert (table["plant"], table["drive"], table["seeds"]) == ("quarter", "random-road", [1, 2])
    rows = {r["controller"]: r for r in table["rows"]}
    # the table is the mean and std over seeds of the per-run metrics
    for c in ("passive", "I"):
        vals = [r["metrics"]["FL"]["body_accel_rms"] for r in runs if r["controller"] == c]
        assert rows[c]["body_accel_rms"] == pytest.approx(np.mean(vals))
        assert rows[c]["body_accel_rms_std"] == pytest.approx(np.std(vals, ddof=1))
    assert rows["I"]["body_accel_rms_vs_passive_pct"] == pytest.approx(
        100 * (rows["I"]["body_accel_rms"] / rows["passive"]["body_accel_rms"] - 1), abs=0.051)
    assert rows["passive"]["body_accel_rms_vs_passive_pct"] == 0.0
    assert rows["I"]["chapter_body_accel_rms_vs_passive_pct"] == pytest.approx(-48.3)
    with open(res["csv"]) as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [r["controller"] for r in csv_rows] == ["passive", "I"]
    assert float(csv_rows[1]["body_accel_rms"]) == pytest.approx(rows["I"]["body_accel_rms"])
    on_disk = json.loads(open(res["json"]).read())
    assert on_disk["tables"] == _strip(res["tables"])


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed not installed")
def test_dask_local_cluster_gives_the_local_table(local_campaign):
    local = local_campaign
    dask_run = run_experiment(**SMALL, executor="dask", out=None)
    workers = {r["worker"] for r in dask_run["runs"]}
    assert all(w.startswith("tcp://127.0.0.1:") for w in workers), workers
    assert _strip(dask_run["tables"]) == _strip(local["tables"])  # lockstep: bit for bit


def test_cli_json_keeps_runs_and_adds_tables(tmp_path, capsys):
    rc = main(["experiment", "--plant", "quarter", "--drives", "bump", "--controllers", "passive,II",
               "--duration", "6", "--json", "--out", str(tmp_path), "--no-plots"])
    out, err = capsys.readouterr()
    assert rc == 0
    data = json.loads(out)
    assert [r["controller"] for r in data["runs"]] == ["passive", "II"]
    assert data["tables"][0]["drive"] == "bump" and "rig experiment:" in err
    assert (tmp_path / "experiment_table.csv").exists()


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--drives", "nosuch"], ["--controllers", "X"],
                                  ["--scheduler", "tcp://127.0.0.1:1"], ["--workers", "0"]])
def test_bad_input_is_one_line(argv, capsys):
    rc = main(["experiment", "--out", "", *argv])
    _, err = capsys.readouterr()
    assert rc != 0 and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_make_tables_spread_from_records():
    def rec(c, seed, v):
        return {"plant": "quarter", "drive": "random", "controller": c, "seed": seed,
                "summary": {"exit_reason": "completed", "metrics": {"FL": {"body_accel_rms": v, "tyre_load_rms": 100.0}}}}

    recs = [rec("passive", 1, 1.0), rec("passive", 2, 2.0), rec("II", 1, 0.8), rec("II", 2, 1.8),
            rec("I", 1, 0.5), rec("I", 2, 1.0)]
    (t,) = make_tables(recs, plants=("quarter",), drives=("random",))
    rows = {r["controller"]: r for r in t["rows"]}
    assert rows["I"]["body_accel_rms"] == 0.75 and rows["I"]["body_accel_rms_vs_passive_pct"] == -50.0
    assert rows["I"]["body_accel_rms_vs_passive_pct_std"] == 0.0  # -50 % on both seeds
    assert rows["I"]["body_accel_rms_vs_II_pct"] == pytest.approx(-42.3, abs=0.05)
    assert rows["I"]["saturated_frames"] is None  # the summaries carry no saturation counts
    for r in recs:
        r["summary"]["saturated"] = {"TYRE_LOAD_FL": 2} if r["controller"] == "I" else {}
    (t,) = make_tables(recs, plants=("quarter",), drives=("random",))
    rows = {r["controller"]: r for r in t["rows"]}
    assert rows["I"]["saturated_frames"] == 4 and rows["passive"]["saturated_frames"] == 0
    assert rows["I"]["saturated"] == {"TYRE_LOAD_FL": 4} and rows["I"]["saturated_seeds"] == [1, 2]
    assert rows["passive"]["saturated"] == {} and rows["passive"]["saturated_seeds"] == []



def test_cli_progress_counts_runs_and_saturation_is_counted_and_warned(tmp_path):
    """A drive that saturates (ISO grade D: the wheel accelerometer and the tyre load reach the
    ends of their DBC ranges on the quarter plant) beside one that does not (the road-like
    grade B drive): per run and per table row the counts per signal, a warning line per
    saturated signal on stderr and none for the other drive; the progress count on stderr
    goes up to the number of runs; stdout is one JSON object."""
    done = subprocess.run([sys.executable, "-m", "rig.cli", "experiment", "--plant", "quarter", "--drives",
                           "iso-D,random-road", "--controllers", "passive", "--seeds", "1", "--duration", "4",
                           "--json", "--no-plots", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)  # one object: json.loads refuses anything after it
    err = done.stderr.splitlines()
    counts = [int(m.group(1)) for m in (re.match(r"rig experiment: (\d+) / 2 runs \(\d+ %\)", ln) for ln in err) if m]
    assert counts == sorted(counts) and counts[-1] == 2, err
    runs = {r["drive"]: r for r in data["runs"]}
    hot, calm = runs["iso-D"], runs["random-road"]
    assert hot["saturated"] and all(v > 0 for v in hot["saturated"].values())
    assert hot["saturated_frames"] == sum(hot["saturated"].values())
    assert calm["saturated"] == {} and calm["saturated_frames"] == 0
    rows = {t["drive"]: t["rows"][0] for t in data["tables"]}
    assert rows["iso-D"]["saturated"] == hot["saturated"] and rows["iso-D"]["saturated_seeds"] == [hot["seed"]]
    assert rows["iso-D"]["saturated_frames"] == hot["saturated_frames"]
    assert rows["random-road"]["saturated"] == {} and rows["random-road"]["saturated_frames"] == 0
    warnings = [ln for ln in err if ln.startswith("rig experiment: warning: ")]
    assert len(warnings) == len(hot["saturated"])
    for sig in hot["saturated"]:
        assert any(f"quarter plant, iso-D, passive: {sig} sat at an end of its DBC range" in w for w in warnings)
    assert not any("random-road" in w for w in warnings)
    with open(tmp_path / "experiment_table.csv") as fh:
        csv_rows = {r["drive"]: r for r in csv.DictReader(fh)}
    assert csv_rows["iso-D"]["saturated_signals"] == ";".join(f"{k}:{v}" for k, v in sorted(hot["saturated"].items()))
    assert csv_rows["random-road"]["saturated_signals"] == "" and csv_rows["random-road"]["saturated_frames"] == "0"
