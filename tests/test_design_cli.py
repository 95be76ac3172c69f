"""`rig design ga-lqg | h2hinf | reduce`: JSON output and one-line user errors."""
from __future__ import annotations

import importlib.util
import json

import pytest

from rig.cli import main


def run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_ga_lqg_json_small(capsys, tmp_path):
    rc, out, err = run(["design", "ga-lqg", "--population", "8", "--generations", "3", "--executor", "thread",
                        "--seed", "4", "--json", "--out", str(tmp_path)], capsys)
    assert rc == 0
    data = json.loads(out)
    t43 = data["table_4_3"]
    assert set(t43) == {"20", "30"}
    assert t43["20"]["chapter_method1"]["tyre_load"] == pytest.approx(168.1779)
    assert data["table_4_2"]["ours"]["before"]["kt"] == 120000.0
    assert (tmp_path / "ga_lqg_convergence.png").stat().st_size > 1000
    assert "ga-lqg:" in err                    # progress on stderr
    _, out2, _ = run(["design", "ga-lqg", "--population", "8", "--generations", "3", "--executor", "serial",
                        "--seed", "4", "--json"], capsys)
    assert json.loads(out2)["table_4_2"]["ours"]["after"] == data["table_4_2"]["ours"]["after"]


@pytest.mark.skipif(importlib.util.find_spec("distributed") is None, reason="dask.distributed not installed")
def test_ga_lqg_on_a_local_dask_cluster_gives_the_serial_tables(capsys, monkeypatch):
    """--executor dask starts a LocalCluster of two worker processes on 127.0.0.1, evaluates the
    individuals there and closes it; the tables equal a serial run of the same seed."""
    from distributed import get_worker

    from rig.commands.design import _studies_common

    workers_seen = []
    original_submit = _studies_common._DaskExecutor.submit

    def spying_submit(self, fn, *args, **kwargs):
        workers_seen.append(self.client.submit(lambda: get_worker().address).result())
        return original_submit(self, fn, *args, **kwargs)

    monkeypatch.setattr(_studies_common._DaskExecutor, "submit", spying_submit)
    small = ["design", "ga-lqg", "--population", "8", "--generations", "2", "--seed", "5", "--json"]
    rc, out, _ = run([*small, "--executor", "dask", "--workers", "2"], capsys)
    assert workers_seen and all(addr.startswith("tcp://127.0.0.1:") for addr in workers_seen)
    assert rc == 0
    rc2, out2, _ = run([*small, "--executor", "serial"], capsys)
    assert rc2 == 0
    dask_run, serial = json.loads(out), json.loads(out2)
    assert dask_run["table_4_2"] == serial["table_4_2"]
    assert dask_run["history"] == serial["history"]


def test_reduce_json_order_8(capsys):
    rc, out, _ = run(["design", "reduce", "--orders", "8", "--json"], capsys)
    assert rc == 0
    data = json.loads(out)
    assert data["full_order"]["order"] == 20
    assert set(data["table_4_11"]) == {"ohnr", "bt", "mt"}
    assert data["ranking"]["8"]["by_hankel_error"][0] == "ohnr"


@pytest.mark.parametrize("argv", [
    ["design", "reduce", "--orders", "5-30"],
    ["design", "reduce", "--orders", "x"],
    ["design", "ga-lqg", "--population", "1"],
    ["design", "ga-lqg", "--cs", "-3"],
    ["design", "h2hinf", "--schemes", "foo"],
    ["design", "h2hinf", "--gamma0", "0"],
])
def test_user_errors_are_one_line(argv, capsys):
    rc, _, err = run(argv, capsys)
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in err


def test_h2hinf_solver_notes_say_what_a_status_means():
    from rig.commands.design.h2hinf import solver_notes

    rows = {"hinf": {"status": "optimal", "lmi_margin_min": 1e-6, "closed_loop_margin_min": 1e-6},
            "scheme1": {"status": "optimal_inaccurate", "lmi_margin_min": 2e-7, "closed_loop_margin_min": 1e-5},
            "scheme2": {"status": "optimal_inaccurate", "lmi_margin_min": -1e-4, "closed_loop_margin_min": 1e-5}}
    notes = solver_notes(rows)
    assert len(notes) == 2
    assert "still certified" in notes[0] and "NOT certified" in notes[1] and "--weights squares" in notes[1]


def test_reduce_mt_note_only_when_the_mt_rows_are_equal():
    from rig.commands.design.reduce import mt_note

    same = {"table_4_10": {"mt": {10: {"lambda": 1349.3, "beta": 2736.1}, 9: {"lambda": 1349.3, "beta": 2736.1}}}}
    differ = {"table_4_10": {"mt": {10: {"lambda": 1349.3, "beta": 2736.1}, 9: {"lambda": 900.0, "beta": 2736.1}}}}
    assert "python-control" in " ".join(mt_note(same)) and mt_note(differ) == []
