"""rig.logs.metrics.RunningMetrics: the rms/peak figures of corner_metrics in constant memory, for
runs too long to keep a per-sample history (issue 13 point 6: RSS growth of a long run)."""
from __future__ import annotations

import numpy as np
import pytest

from rig.logs.metrics import QUANTITIES, RunningMetrics, corner_metrics
from rig.loop.run import RunConfig, execute


def test_running_figures_equal_the_history_figures():
    rng = np.random.default_rng(3)
    n = 5003
    hist = {}
    for q in (*QUANTITIES, "post_disp"):
        hist[f"{q}_FL"] = list(0.3 + rng.normal(size=n) * rng.uniform(0.5, 2.0) + np.linspace(0, 1, n))
    run = RunningMetrics(["FL"], n)
    for k in range(n):
        run.add({key: hist[key][k] for key in hist})
    want = corner_metrics(hist, 500.0, corners=["FL"])["FL"]
    got = run.result()["FL"]
    assert set(got) == set(want)
    for key in want:
        assert got[key] == pytest.approx(want[key], rel=1e-5), key


def test_a_run_without_history_reports_running_figures():
    s = execute(RunConfig(controller="passive", profile="random", duration=2.0, log=None, keep_history=False))
    assert s["exit_reason"] == "completed" and s["run_samples"] > 900
    assert s["metrics_from"].startswith("running statistics")
    ref = execute(RunConfig(controller="passive", profile="random", duration=2.0, log=None, keep_history=True))
    for key, v in ref["metrics"]["FL"].items():
        if key.endswith("_rms") or key.endswith("_peak"):
            assert s["metrics"]["FL"][key] == pytest.approx(v, rel=1e-4), key
