"""One RUN-history layout (rig.logs.history.RunHistory) for the loop and the report: a run's
history as the loop kept it is, key for key and value for value, what `rig report` reads back
from its log."""
from __future__ import annotations

import numpy as np
import pytest

from rig import CORNERS
from rig.logs.history import RunHistory, history_keys
from rig.logs.mcaplog import read_log
from rig.logs.report import history_from_log
from rig.loop.run import RunConfig, execute


def test_the_loop_and_the_report_keep_the_same_history(tmp_path):
    log = tmp_path / "run.mcap"
    kept: dict = {}
    s = execute(RunConfig(controller="I", profile="random", duration=1.0, rate=100.0, log=str(log)),
                history_out=kept)
    assert s["exit_reason"] == "completed"
    read = history_from_log(read_log(log))
    assert isinstance(read, RunHistory) and read.samples == 101  # 1 s at 100 Hz: steps 0..100
    assert list(read) == list(kept) == history_keys()
    for key in read:
        assert np.array_equal(read[key], kept[key]), key  # exactly
    assert list(read["t"][:3]) == [0.0, 0.01, 0.02] and read["step"][-1] == 100
    assert any(read["force_FL"]) and any(read["current_FL"]) and any(read["post_disp_FL"])


def test_append_lays_out_one_sample_per_corner():
    h = RunHistory(500.0)
    values = {f"{q}_{c}": float(i) for i, c in enumerate(CORNERS)
              for q in ("POST_DISP", "BODY_ACCEL", "DEFLECTION", "TYRE_LOAD", "WHEEL_ACCEL")}
    h.append(3, values, currents=(0.1, 0.2, 0.3, 0.4), forces=(), drive=(1e-3, 2e-3, 3e-3, 4e-3))
    assert h["t"] == [pytest.approx(0.006)] and h["step"] == [3]
    assert h["tyre_load_RL"] == [2.0] and h["current_RR"] == [0.4] and h["force_FR"] == [0.0]
    assert h["drive_FR"] == [2e-3] and h.samples == 1
    assert len(h) == 2 + 8 * len(CORNERS)
    with pytest.raises(ValueError, match="keys"):
        RunHistory(500.0, {"t": [], "step": []})
