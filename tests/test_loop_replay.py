"""Replay of the golden run logs (tests/golden/, scripts/make_golden_log.py): the received
frames, fed back through a fresh controller built from the logged config, reproduce the logged
commands byte for byte. replay_faults.mcap (recorded by the loop before its core was made
pure, issue 14) has incomplete samples and missed periods: the replay finds the deadlines
the loop had from the log alone."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from rig.logs.mcaplog import read_log
from rig.loop.control import fingerprint
from rig.loop.replay import replay_log
from rig.loop.run import RunConfig, _jsonable, build_core

GOLDEN = Path(__file__).parent / "golden" / "replay_I_random.mcap"
FAULTS = GOLDEN.with_name("replay_faults.mcap")


def _same(a, b) -> bool:
    """Equal, with floats to 1e-9 relative."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, float) and isinstance(b, float):
        return a == pytest.approx(b, rel=1e-9, abs=1e-300)
    return a == b


def _load(path: Path):
    data = read_log(path)
    cfg = dict(data.config["config"])
    cfg["inject"] = tuple(cfg.get("inject", ()))
    _core, _profile, controls = build_core(RunConfig(**cfg))
    # floats compared to 1e-9 relative: the estimator gain's last digits move with the BLAS and
    # scipy build (1e-12 here), which no command frame can see
    if not _same(_jsonable(fingerprint(controls)), data.config.get("fingerprint")):
        pytest.skip("a law, the damper, the lag or the estimator changed since the golden log was "
                    "recorded: re-record it with scripts/make_golden_log.py")
    return data


@pytest.fixture(scope="module")
def golden():
    return _load(GOLDEN)


def test_a_log_with_lost_frames_and_missed_periods_replays_to_its_commands():
    data = _load(FAULTS)
    events = [r["kind"] for _, r in data.topic("event")]
    missed = [r for _, r in data.topic("command") if r["kind"] == "missed"]
    assert events.count("flush") >= 3 and len(missed) >= 3  # the deadlines the replay must find
    result = replay_log(data)
    assert len(result.logged) == data.summary["frames"]["sent"]["total"]
    assert result.identical, result.mismatches[:5]


def test_a_fresh_run_with_faults_replays_to_its_commands(tmp_path):
    """The loop as it is now: a realtime run with corrupted frames and a dropout."""
    from rig.loop.run import execute

    log = tmp_path / "faults.mcap"
    s = execute(RunConfig(controller="II", profile="random", duration=1.0, rate=200.0, clock="realtime",
                          log=str(log), inject=("corrupt:29", "dropout:100:4")))
    assert s["missed_periods"] >= 1 and s["frames"]["incomplete_samples"] >= 1
    result = replay_log(log)
    assert result.identical, result.mismatches[:5]


def test_golden_log_replays_to_the_logged_commands(golden):
    assert golden.complete and golden.summary["exit_reason"] == "completed"
    result = replay_log(golden)
    assert len(result.logged) == golden.summary["frames"]["sent"]["total"]
    assert result.identical, result.mismatches[:5]
    # the run went through every mode and played the whole profile
    modes = [r["to"] for _, r in golden.topic("event") if r["kind"] == "mode"]
    assert modes == ["ARMED", "RUN", "IDLE"]


def test_replay_detects_a_dropped_input_frame(golden):
    k = next(i for i, (kind, idx) in enumerate(golden.order)
             if kind == "frame" and golden.frames[idx].arbitration_id == 514 and i > len(golden.order) // 2)
    broken = replace(golden, order=golden.order[:k] + golden.order[k + 1:])
    assert replay_log(broken).mismatches
