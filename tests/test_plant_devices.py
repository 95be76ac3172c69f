"""Driver and shaker node logic, and the Plant's frames (no bus)."""
from __future__ import annotations

import pytest

from rig import CORNERS
from rig.plant.devices import (
    ARMED,
    CAUSE_ESTOP,
    DRIVE_TIMEOUT,
    ESTOP,
    FEEDBACK_LIMIT,
    HOLD,
    IDLE,
    INTERLOCK,
    OFF,
    READY,
    RUN,
    RUNNING,
    SAFE,
    SETPOINT_STROKE,
    Driver,
    Shaker,
)
from rig.plant.settings import build_settings
from rig.plant.sim import Plant

DT = 0.002


def driver():
    return Driver(4, watchdog_s=0.05, failsafe_a=0.5, i_min=0.0, i_max=2.0)


def test_driver_clips_and_watchdog_trips_after_timeout_then_recovers():
    d = driver()
    d.on_command(0.0, [3.0, -1.0, 1.0, 0.2])
    assert d.update(0.0) == [2.0, 0.0, 1.0, 0.2]
    assert d.update(0.050) == [2.0, 0.0, 1.0, 0.2] and not d.watchdog  # exactly 50 ms: not yet
    assert d.update(0.052) == [0.5] * 4 and d.watchdog and d.failsafe
    d.on_command(0.06, [1.0] * 4)
    assert d.update(0.06) == [1.0] * 4 and not d.watchdog and not d.failsafe
    assert d.trips == 1


def test_driver_estop_latches_until_a_reset_answers_its_challenge():
    d = driver()
    d.on_heartbeat(0.0, RUN)
    assert d.latch_values() == [0, 0, 0]
    d.on_heartbeat(0.0, ESTOP)
    d.on_command(0.0, [1.0] * 4)
    assert d.update(0.0) == [0.5] * 4 and d.failsafe and not d.watchdog
    latched, cause, challenge = d.latch_values()
    assert latched == 1 and cause == 1 and 1 <= challenge <= 0xFFFF
    for t, mode in ((0.01, RUN), (0.02, IDLE), (0.03, ARMED), (0.04, IDLE)):  # no mode clears it
        d.on_heartbeat(t, mode)
        d.on_command(t, [1.0] * 4)
        assert d.update(t) == [0.5] * 4 and d.latched
    assert not d.on_reset(0.05, challenge ^ 1) and d.latched and d.bad_resets == 1
    assert not d.on_reset(0.05, 0) and d.latched
    d.on_heartbeat(0.05, ESTOP)  # still latched: the challenge stays
    assert d.challenge == challenge
    assert d.on_reset(0.06, challenge) and not d.latched and d.latch_values() == [0, 0, 0]
    d.on_command(0.06, [1.0] * 4)
    assert d.update(0.06) == [1.0] * 4 and not d.failsafe
    assert not d.on_reset(0.07, challenge)  # nothing latched: a reset does nothing


def test_each_latch_draws_a_new_challenge_and_a_stale_answer_does_not_clear():
    d = driver()
    seen = []
    for k in range(20):
        d.on_heartbeat(0.1 * k, ESTOP)
        seen.append(d.challenge)
        if k and seen[-2] != seen[-1]:
            assert not d.on_reset(0.1 * k, seen[-2]) and d.latched  # the previous latch's answer
        assert d.on_reset(0.1 * k, seen[-1])
    assert len(set(seen)) >= 19 and 0 not in seen


def shaker():
    return Shaker(4, stroke=0.1, feedback_limit=0.105, drive_timeout_s=0.05, hold_s=0.2, ramp_rate=0.02, dt=DT)


def test_shaker_runs_then_holds_on_drive_timeout_then_ramps_to_neutral():
    s = shaker()
    assert s.state == OFF
    s.on_heartbeat(0.0, ARMED)
    assert s.state == READY
    s.on_drive(0.0, [0.01, 0.0, 0.0, -0.01])
    assert s.update(0.0, [0.0] * 4) == [0.01, 0.0, 0.0, -0.01] and s.state == RUNNING
    t = 0.0
    while t < 0.052:
        t += DT
        out = s.update(t, [0.0] * 4)
    assert s.state == HOLD and s.cause == DRIVE_TIMEOUT
    assert out == [0.01, 0.0, 0.0, -0.01]  # holds first
    s.on_drive(t, [0.05] * 4)  # ignored while latched
    for _ in range(int(0.2 / DT) + 2):
        t += DT
        out = s.update(t, [0.0] * 4)
    assert 0 < out[0] < 0.01  # ramping down at 20 mm/s
    for _ in range(300):
        t += DT
        out = s.update(t, [0.0] * 4)
    assert out == [0.0] * 4 and s.state == HOLD
    s.on_heartbeat(t, RUN)
    assert s.state == HOLD
    s.on_heartbeat(t, IDLE)  # any IDLE/ARMED heartbeat ends a hold (also the normal end of a run)
    assert s.state == READY


def test_shaker_interlock_clears_only_on_a_reset_with_its_challenge():
    s = shaker()
    s.on_heartbeat(0.0, IDLE)
    assert s.status_values() == [READY, 0, 0]
    s.on_drive(0.0, [0.2, 0.0, 0.0, 0.0])
    state, cause, challenge = s.status_values()
    assert state == INTERLOCK and cause == SETPOINT_STROKE and challenge != 0
    for t, mode in ((0.002, IDLE), (0.004, ARMED), (0.006, RUN), (0.008, IDLE), (0.010, ARMED)):
        s.on_heartbeat(t, mode)  # no mode change re-arms it (a forged IDLE/ARMED pair neither)
        s.on_drive(t, [0.05] * 4)  # drives are ignored while latched
        assert s.state == INTERLOCK and s.update(t, [0.0] * 4) == [0.0] * 4
    assert not s.on_reset(0.012, challenge + 1 if challenge < 0xFFFF else 1) and s.state == INTERLOCK
    assert s.bad_resets == 1
    assert s.on_reset(0.014, challenge) and s.state == READY and s.status_values() == [READY, 0, 0]
    s.on_drive(0.016, [0.01] * 4)
    assert s.state == RUNNING


@pytest.mark.parametrize("sp,ok", [(0.1, True), (0.1001, False), (-0.1001, False), (-0.0999, True)])
def test_shaker_setpoint_stroke_boundary(sp, ok):
    s = shaker()
    s.on_heartbeat(0.0, RUN)
    s.on_drive(0.0, [0.0, 0.0, sp, 0.0])
    if ok:
        assert s.state == RUNNING
    else:
        assert s.state == INTERLOCK and s.cause == SETPOINT_STROKE


def test_shaker_feedback_limit_and_estop():
    s = shaker()
    s.on_heartbeat(0.0, RUN)
    s.on_drive(0.0, [0.05] * 4)
    s.update(0.0, [0.0, 0.106, 0.0, 0.0])
    assert s.state == INTERLOCK and s.cause == FEEDBACK_LIMIT
    s.on_heartbeat(0.01, SAFE)
    assert s.state == INTERLOCK
    s.on_heartbeat(0.02, ARMED)
    assert s.state == INTERLOCK
    first = s.challenge
    assert s.on_reset(0.02, first) and s.state == READY
    s.on_heartbeat(0.03, ESTOP)
    assert s.state == INTERLOCK and s.cause == CAUSE_ESTOP and s.challenge != 0
    out = s.update(0.03, [0.0] * 4)
    assert all(abs(o) < 0.05 for o in out)  # ramping toward neutral


def test_plant_sample_frames_order_and_status_cadence():
    p = Plant(build_settings({}))
    names = []
    for _ in range(11):
        names.append([name for name, _ in p.sample()])
        p.step()
    daq = ["DAQ_POST", "DAQ_DEFLECTION", "DAQ_ACCEL_WHEEL", "DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY"]
    assert names[0] == [*daq, "DRV_STATUS", "SHAKER_STATUS", "DRV_LATCH"]
    assert names[1] == daq
    assert names[5] == [*daq, "DRV_STATUS"]
    assert names[10] == [*daq, "DRV_STATUS", "SHAKER_STATUS", "DRV_LATCH"]


def test_plant_quarter_reports_fl_only_and_bench_frames():
    p = Plant(build_settings({}))
    for _ in range(5):
        p.on_drive_cmd({f"POST_SETPOINT_{c}": 0.01 for c in CORNERS})
        p.step()
    frames = dict(p.sample())
    assert frames["DAQ_POST"]["POST_DISP_FL"] != 0.0
    assert all(frames[name][f"{prefix}_{c}"] == 0.0 for name, prefix in
               (("DAQ_POST", "POST_DISP"), ("DAQ_ACCEL_BODY", "BODY_ACCEL")) for c in CORNERS[1:])
    b = Plant(build_settings({"plant": {"model": "bench"}}))
    assert next(n for n, _ in b.sample()) == "BENCH_FORCE"


def test_plant_watchdog_in_simulated_time_sets_flags():
    p = Plant(build_settings({}))
    p.on_heartbeat(RUN)
    for _ in range(10):
        p.on_damper_cmd({f"COIL_CURRENT_{c}": 1.0 for c in CORNERS})
        p.step()
    assert not p.driver.watchdog
    for _ in range(26):  # 52 ms without commands
        p.step()
    status = p.drv_status()
    assert status["WATCHDOG"] == 1 and status["FAILSAFE"] == 1
    assert p.currents_cmd == [0.5] * 4
