"""End to end: `rig run` machinery against a real `rig plant` process over rigvbus (lockstep).

Every frame the plant sent is in the MCAP log; the log replays to the same commands; the
controller comparison on the random drive; corrupted frames; sensor dropout; over-limit profile.
"""
from __future__ import annotations

from dataclasses import replace

import pytest
from mcap.reader import make_reader

from rig.errors import ProfileError
from rig.logs.mcaplog import read_log
from rig.logs.report import build_report
from rig.loop.replay import replay_log
from rig.loop.run import RunConfig, execute


def test_log_holds_every_plant_frame_and_replays_exactly(tmp_path):
    log = tmp_path / "run.mcap"
    s = execute(RunConfig(controller="I", profile="random", duration=2.5, log=str(log)))
    assert s["exit_reason"] == "completed" and s["final_mode"] == "IDLE"
    plant_sent = s["plant_process"]["frames_sent"]
    assert plant_sent and plant_sent > 6000
    data = read_log(log)
    assert data.complete and data.summary["exit_reason"] == "completed"
    rx = [f for f in data.frames if f.direction == "rx"]
    tx = [f for f in data.frames if f.direction == "tx"]
    assert len(rx) == plant_sent                       # 0 missing
    assert len(tx) == s["frames"]["sent"]["total"]
    assert data.raw_topic == "/can/" + s["bus"].replace(":", "/")
    # an external (seeking) reader counts the same frames on the bus topic
    with open(log, "rb") as f:
        reader = make_reader(f)
        n = sum(1 for _ in reader.iter_messages(topics=[data.raw_topic]))
    assert n == len(rx) + len(tx)
    assert data.config["git_revision"] and data.config["controller"] == "I"
    # replay: the received frames through a fresh controller give the sent frames, byte for byte
    result = replay_log(data)
    assert result.identical, result.mismatches[:5]
    assert len(result.logged) == len(tx)
    # ... and a replay notices a changed input
    k = next(i for i, f in enumerate(data.frames)
             if f.direction == "rx" and f.arbitration_id == 512 and i > len(data.frames) // 2)
    frame = data.frames[k]
    changed = bytearray(frame.data)
    changed[0] ^= 0x40  # body acceleration LSBs; then fix the CRC so the codec accepts it
    from rig.wire.protection import protect
    protect(512, changed, 7)
    data.frames[k] = replace(frame, data=bytes(changed))
    assert replay_log(data).mismatches


def test_report_from_a_bump_log(tmp_path):
    log = tmp_path / "bump.mcap"
    s = execute(RunConfig(controller="skyhook", profile="bump", duration=6.0, log=str(log)))
    assert s["exit_reason"] == "completed"
    rep = build_report(log, tmp_path / "plots")
    m = rep["metrics"]["FL"]
    assert rep["corners"] == ["FL"]
    assert m["body_accel_peak"] > 0.5 and m["tyre_load_peak"] > 50
    assert m["body_accel_settling_s"] is not None and 0 < m["body_accel_settling_s"] < 4.0
    assert m["body_accel_rms"] == pytest.approx(s["metrics"]["FL"]["body_accel_rms"], rel=1e-6)
    names = sorted(p.rsplit("/", 1)[-1] for p in rep["plots"])
    assert names == ["psd.png", "response.png", "time_histories.png"]
    for p in rep["plots"]:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"


def test_corrupted_frames_are_counted_and_the_run_goes_on():
    s = execute(RunConfig(controller="II", profile="random", duration=2.0, log=None,
                          inject=("corrupt:37",)))
    assert s["exit_reason"] == "completed"
    dropped = s["frames"]["dropped"]
    assert dropped["bad_crc"] >= s["frames"]["received"]["total"] // 37 - 1
    assert s["frames"]["incomplete_samples"] > 0
    assert s["run_samples"] >= 1000


def test_sensor_dropout_longer_than_the_timeout_goes_safe(tmp_path):
    log = tmp_path / "dropout.mcap"
    s = execute(RunConfig(controller="I", profile="random", duration=4.0, clock="realtime",
                          log=str(log), inject=("dropout:600:100000",), sensor_timeout=10))
    assert s["exit_reason"] == "sensor_timeout" and s["final_mode"] == "SAFE"
    assert "no sensor sample" in s["message"]
    data = read_log(log)
    modes = [r["to"] for _, r in data.topic("event") if r["kind"] == "mode"]
    assert modes[-1] == "SAFE" and "RUN" in modes
    cmds = [r for _, r in data.topic("command")]
    assert cmds[-1]["mode"] == "SAFE" and cmds[-1]["drive_FL"] == 0.0
    assert cmds[-1]["current_FL"] == 0.5  # fail-safe current


def test_over_limit_profile_is_refused_before_the_run_starts():
    with pytest.raises(ProfileError, match="velocity"):
        execute(RunConfig(controller="I", profile="chapter-bump", log=None))


def test_joins_an_existing_bus_and_plant_with_bus_option():
    from rig.plant.process import PlantProcess

    with PlantProcess("full", "lockstep") as plant:
        s = execute(RunConfig(controller="skyhook", profile="random", duration=2.0, plant="full",
                              bus=plant.bus_spec, log=None))
        assert plant.alive() is None  # a joined plant is left running
    assert s["exit_reason"] == "completed" and s["bus"] == plant.bus_spec
    assert "plant_process" not in s
    assert sorted(s["metrics"]) == ["FL", "FR", "RL", "RR"]
    assert all(m["body_accel_rms"] > 0.05 for m in s["metrics"].values())
