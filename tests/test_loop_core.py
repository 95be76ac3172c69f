"""Loop core with fakes: sample assembly, the mode sequence, safety trips and the ramp-down,
and the core's API (inputs and the time in; frames, events, the next deadline and done out)."""
from __future__ import annotations

import itertools
from types import SimpleNamespace

import pytest

from rig import CORNERS
from rig.loop.core import COMMAND_FRAMES, CoreConfig, LoopCore
from rig.loop.safety import Mode, SafetyLimits
from rig.loop.sample import DAQ_FRAMES, SampleAssembler
from rig.wire.codec import Codec

PERIOD = 0.002


def frame(name, counter, **values):
    return SimpleNamespace(name=name, counter=counter, values=values)


def daq_frames(counter, body=0.0, defl=0.0, post=0.0):
    vals = {
        "DAQ_POST": {f"POST_DISP_{c}": post for c in CORNERS},
        "DAQ_DEFLECTION": {f"DEFLECTION_{c}": defl for c in CORNERS},
        "DAQ_ACCEL_WHEEL": {f"WHEEL_ACCEL_{c}": 0.0 for c in CORNERS},
        "DAQ_TYRE_LOAD": {f"TYRE_LOAD_{c}": 0.0 for c in CORNERS},
        "DAQ_ACCEL_BODY": {f"BODY_ACCEL_{c}": body for c in CORNERS},
    }
    return [frame(name, counter % 16, **vals[name]) for name in DAQ_FRAMES]


class FakeControl:
    """Current = 1 A + body accel / 10; remembers what the core told it."""

    def __init__(self):
        self.steps = 0
        self.passive_calls = 0

    def step(self, meas):
        self.steps += 1
        return 1.0 + meas["body_accel"] / 10, 100.0 * meas["body_accel"], (meas["deflection"],)

    def passive(self, meas, current):
        self.passive_calls += 1
        return (0.0,)


def make_core(n_profile=20, clock="lockstep", **limits):
    profile = [(0.001 * k,) * 4 for k in range(n_profile)]
    lim = SafetyLimits(arm_periods=3, ramp_periods=5, sensor_timeout=4, status_timeout=30, **limits)
    controls = [FakeControl() for _ in CORNERS]
    core = LoopCore(profile, controls, CoreConfig(rate=500.0, limits=lim, clock=clock, start_timeout=1.0),
                    codec=Codec())
    core.start(0.0)
    return core, controls


def feed(core, n, with_status=True, **kw):
    """The frames of sample n (status frames first every 5th): the output that answered it."""
    if with_status and n % 5 == 0:
        status(core, t=n * PERIOD)
    answer = None
    for f in daq_frames(n, **kw):
        out = core.on_frame(f, n * PERIOD)
        if out.command is not None:
            answer = out
    return answer


def feed_sample(core, n, with_status=True, **kw):
    out = feed(core, n, with_status, **kw)
    return None if out is None else out.command


def missed(core, t=0.0):
    """One deadline with no sample: the missed period's command."""
    out = core.on_deadline(t)
    assert out.sample is None and out.command is not None
    return out.command


def status(core, t=0.0):
    core.on_frame(frame("DRV_STATUS", 0, FAULT=0, WATCHDOG=0), t)
    core.on_frame(frame("SHAKER_STATUS", 0, STATE=1, CAUSE=0), t)


def to_run(core, n_samples=10):
    feed_sample(core, 0)
    status(core)
    for n in range(1, n_samples):
        cmd = feed_sample(core, n)
    assert cmd.mode == Mode.RUN
    return n_samples


def test_assembler_completes_on_body_frame_and_counts_gaps():
    asm = SampleAssembler()
    out = [asm.add(f, 0.0) for f in daq_frames(3, body=1.5)]
    assert out[:4] == [None] * 4 and out[4].complete and out[4].index == 0
    assert out[4].corner("FR")["body_accel"] == 1.5
    # counter 5: sample 4 lost entirely; the tyre-load frame of sample 5 lost too
    frames = [f for f in daq_frames(5, body=2.0) if f.name != "DAQ_TYRE_LOAD"]
    out = [asm.add(f, 0.0) for f in frames]
    s = out[-1]
    assert s.index == 2 and s.skipped == 1 and s.missing == ("DAQ_TYRE_LOAD",)
    assert asm.incomplete == 1 and asm.skipped == 1
    # a partial sample is closed by flush (its body frame never came)
    asm.add(daq_frames(6)[0], 0.0)
    assert asm.pending
    s = asm.flush(0.0)
    assert s.index == 3 and "DAQ_ACCEL_BODY" in s.missing and not asm.pending


def test_mode_sequence_profile_and_sample_echo():
    core, controls = make_core(n_profile=20)
    cmd = feed_sample(core, 0, with_status=False)
    assert cmd.mode == Mode.IDLE  # no status frames yet
    status(core)
    modes, steps = [], []
    n = 1
    while not core.finished and n < 100:
        cmd = feed_sample(core, n, body=1.0)
        modes.append(cmd.mode)
        steps.append(cmd.step)
        assert cmd.echo == n % 16
        n += 1
    assert modes[0] == Mode.ARMED
    run = [s for m, s in zip(modes, steps) if m == Mode.RUN]
    assert run == list(range(20))            # every profile point played once, in order
    assert modes.count(Mode.ARMED) == 3
    assert modes[-1] == Mode.IDLE and cmd.drive == (0.0,) * 4
    assert controls[0].steps == 20


def test_run_command_carries_law_output_and_profile_point():
    core, _ = make_core()
    feed_sample(core, 0)
    status(core)
    cmds = [feed_sample(core, n, body=2.0) for n in range(1, 10)]
    run = [c for c in cmds if c.mode == Mode.RUN]
    assert run[0].currents == (pytest.approx(1.2),) * 4
    assert run[0].forces == (pytest.approx(200.0),) * 4
    assert run[1].drive == (pytest.approx(0.001),) * 4


def test_sensor_timeout_trips_safe_and_ramps_down():
    core, _ = make_core(n_profile=100)
    feed_sample(core, 0)
    status(core)
    for n in range(1, 30):
        cmd = feed_sample(core, n)
    assert cmd.mode == Mode.RUN
    drive_before = cmd.drive[0]
    assert drive_before > 0
    cmds = [missed(core) for _ in range(3)]
    assert all(c.mode == Mode.RUN for c in cmds)   # 3 missed < timeout 4
    cmd = missed(core)
    assert cmd.mode == Mode.SAFE and core.safety.trip.reason == "sensor_timeout"
    assert "no sensor sample for 4 periods" in core.safety.trip.message
    assert cmd.currents == (0.5,) * 4               # fail-safe current
    drives = [missed(core).drive[0] for _ in range(6)]
    assert drives == sorted(drives, reverse=True) and drives[-1] == 0.0
    assert drives[0] < drive_before
    assert core.finished


def test_missed_samples_below_timeout_do_not_trip():
    core, _ = make_core(n_profile=100)
    feed_sample(core, 0)
    status(core)
    for n in range(1, 60):
        if n % 4 == 0:
            for _ in range(3):
                missed(core)
        else:
            feed_sample(core, n)
    assert core.safety.mode == Mode.RUN


@pytest.mark.parametrize("kw,reason", [
    ({"body": 49.9}, None), ({"body": 50.1}, "feedback_limit"),
    ({"defl": 0.1499}, None), ({"defl": -0.1501}, "feedback_limit"),
    ({"post": 0.1499}, None), ({"post": 0.1501}, "feedback_limit"),
])
def test_feedback_limits_trip_estop_at_the_boundary(kw, reason):
    core, _ = make_core(n_profile=100)
    feed_sample(core, 0)
    status(core)
    for n in range(1, 10):
        feed_sample(core, n)
    cmd = feed_sample(core, 10, **kw)
    if reason is None:
        assert cmd.mode == Mode.RUN and core.safety.trip is None
    else:
        assert cmd.mode == Mode.ESTOP and core.safety.trip.reason == reason


def test_shaker_interlock_and_driver_fault_and_lost_driver():
    core, _ = make_core(n_profile=200)
    feed_sample(core, 0)
    status(core)
    for n in range(1, 10):
        feed_sample(core, n)
    core.on_frame(frame("SHAKER_STATUS", 1, STATE=3, CAUSE=1), 0.0)
    assert core.safety.mode == Mode.SAFE and "setpoint beyond stroke" in core.safety.trip.message

    core, _ = make_core(n_profile=200)
    feed_sample(core, 0, with_status=False)
    core.on_frame(frame("DRV_STATUS", 1, FAULT=1), 0.0)
    assert core.safety.mode == Mode.IDLE  # faults count only once armed
    for n in range(1, 8):
        feed_sample(core, n)
    core.on_frame(frame("DRV_STATUS", 1, FAULT=1), 0.0)
    assert core.safety.trip.reason == "driver_fault"

    core, _ = make_core(n_profile=200)
    feed_sample(core, 0)
    status(core)
    n = 1
    while core.safety.mode in (Mode.IDLE, Mode.ARMED, Mode.RUN) and n < 100:
        feed_sample(core, n, with_status=False)
        if n % 10 == 0:  # shaker alive, driver silent
            core.on_frame(frame("SHAKER_STATUS", 0, STATE=2, CAUSE=0), 0.0)
        n += 1
    assert core.safety.trip.reason == "lost_driver" and n == 32


def test_stop_ramps_down_then_finishes():
    core, _ = make_core(n_profile=100)
    feed_sample(core, 0)
    status(core)
    for n in range(1, 30):
        feed_sample(core, n)
    core.on_stop("SIGINT", 0.06)
    cmds = [feed_sample(core, n) for n in range(30, 36)]
    assert all(c.mode == Mode.SAFE for c in cmds)
    assert cmds[-1].drive == (0.0,) * 4 and core.finished
    assert core.safety.trip.reason == "interrupted"


def test_late_frames_of_a_flushed_sample_are_ignored():
    asm = SampleAssembler()
    frames = daq_frames(4, body=1.0)
    for f in frames[:3]:
        asm.add(f, 0.0)
    s = asm.flush(0.0)
    assert s.missing == ("DAQ_TYRE_LOAD", "DAQ_ACCEL_BODY")
    # the rest of sample 4 arrives after the flush: ignored, not a new sample of 16 skipped
    assert asm.add(frames[3], 0.0) is None and asm.add(frames[4], 0.0) is None
    assert asm.late == 2 and not asm.pending
    out = [asm.add(f, 0.0) for f in daq_frames(5)]
    assert out[-1].index == 1 and out[-1].skipped == 0


def test_fault_injection_specs():
    import can

    from rig.bus.faults import FaultyBus, parse_inject
    from rig.errors import RigError

    assert parse_inject("corrupt:10") == ("corrupt", (10.0,))
    assert parse_inject("dropout:5:3") == ("dropout", (5.0, 3.0))
    for bad in ("corrupt", "corrupt:0", "dropout:1", "melt:1", "corrupt:x"):
        with pytest.raises(RigError):
            parse_inject(bad)

    class Feed:
        def __init__(self, msgs):
            self.msgs = list(msgs)

        def recv(self, timeout=None):
            return self.msgs.pop(0) if self.msgs else None

    def sample_frames(n):
        return [can.Message(arbitration_id=fid, data=bytes(8), is_extended_id=False)
                for _ in range(n) for fid in (515, 514, 513, 516, 512)]

    bus = FaultyBus(Feed(sample_frames(10)), ["dropout:3:2"])
    got = []
    while (m := bus.recv(0.0)) is not None:
        got.append(m)
    assert len(got) == 40 and bus.injected["swallowed"] == 10
    bus = FaultyBus(Feed(sample_frames(4)), ["corrupt:7"])
    got = [bus.recv(0.0) for _ in range(20)]
    flipped = [i for i, m in enumerate(got) if m.data[0] == 1]
    assert flipped == [6, 13] and bus.injected["corrupted"] == 2


def test_current_belief_each_change_takes_its_own_dead_time():
    """Rising dead time longer than falling (as a bench may identify): a down step starts
    falling after the fall dead time and is not pulled back up while the rise one runs."""
    from controllers.params import LagParams
    from rig.loop.control import CurrentBelief

    dt = 0.002
    belief = CurrentBelief(LagParams(0.012, 0.008, 0.006, 0.022), dt, i0=1.0)
    trace = []
    for _ in range(30):
        belief.push(0.0)
        trace.append(belief.step())
    assert trace[2] == 1.0 and trace[3] < 1.0  # 3 samples = 6 ms of fall dead time
    assert all(b <= a for a, b in itertools.pairwise(trace))  # monotone, never back up
    belief = CurrentBelief(LagParams(0.012, 0.008, 0.006, 0.022), dt, i0=0.0)
    up = []
    for _ in range(30):
        belief.push(2.0)
        up.append(belief.step())
    assert up[5] == 0.0 and up[6] > 0.0  # 6 samples = 12 ms of rise dead time


# -- the core's API: frames, events, the next deadline, done -----------------------------------

def decoded(out):
    """The output's frames decoded by a fresh codec: [(name, values)]."""
    codec = Codec()
    return [(f.name, f.values) for f in (codec.decode(m) for m in out.frames)]


def kinds(out):
    return [ev.kind for ev in out.events]


def test_a_run_sample_is_answered_with_the_command_frames_from_the_dbc():
    core, _ = make_core()
    n = to_run(core)
    out = feed(core, n, body=2.0)
    assert out.sample.index == n and not out.flushed and out.mode == Mode.RUN
    frames = decoded(out)
    assert [name for name, _ in frames] == list(COMMAND_FRAMES)
    (_, hb), (_, drive), (_, damper) = frames
    assert hb["MODE"] == int(Mode.RUN)
    assert drive["POST_SETPOINT_FL"] == pytest.approx(out.command.drive[0], abs=1e-5)
    assert damper["COIL_CURRENT_RR"] == pytest.approx(1.2, abs=1e-3)
    assert damper["SAMPLE_ECHO"] == n % 16 == out.command.echo


def test_the_next_deadline_rule_lockstep_and_realtime():
    # lockstep: the next sample may take the lockstep timeout; a partial sample waits as long
    core, _ = make_core(clock="lockstep")
    assert core.start(1.0).deadline == 1.0  # a heartbeat at once
    out = core.on_deadline(1.0)
    assert kinds(out) == ["idle_tick"] and decoded(out)[0][0] == "RIG_HEARTBEAT" and len(out.frames) == 1
    assert out.deadline == pytest.approx(1.0 + PERIOD) and out.command is None
    out = feed(core, 0)
    assert out.deadline == pytest.approx(0.0 + 0.25)
    # real time: 1.5 periods after a sample, half a period for the rest of a started one, one after a miss
    core, _ = make_core(clock="realtime")
    out = feed(core, 0)
    assert out.deadline == pytest.approx(1.5 * PERIOD)
    first = core.on_frame(daq_frames(1)[0], 0.0005)
    assert first.assembling and first.deadline == pytest.approx(0.0005 + 0.5 * PERIOD)  # pulled in
    later = core.on_frame(daq_frames(1)[1], 0.0006)
    assert later.deadline == first.deadline  # never pushed out
    out = core.on_deadline(0.0031)  # the rest never came: the sample is closed as it is
    assert out.flushed and "DAQ_ACCEL_BODY" in out.sample.missing and not out.assembling
    assert out.command.echo == 1 and out.deadline == pytest.approx(0.0031 + 1.5 * PERIOD)
    out = core.on_deadline(0.0061)
    assert out.sample is None and out.command is not None and out.deadline == pytest.approx(0.0061 + PERIOD)


def test_a_dropped_body_frame_closes_its_sample_at_once():
    core, _ = make_core()
    feed(core, 0)
    for f in daq_frames(1)[:4]:
        core.on_frame(f, 0.002)
    assert core.on_drop("DAQ_POST", 0.002).command is None  # not the last frame: wait on
    assert core.on_drop(None, 0.002).command is None
    out = core.on_drop("DAQ_ACCEL_BODY", 0.002)
    assert out.flushed and out.sample.index == 1 and out.sample.missing == ("DAQ_ACCEL_BODY",)
    assert [name for name, _ in decoded(out)] == list(COMMAND_FRAMES)
    assert core.on_drop("DAQ_ACCEL_BODY", 0.003).command is None  # nothing open any more
    assert core.counts.incomplete_samples == 1


def test_a_missed_sample_holds_the_outputs_and_counts_towards_the_timeout():
    core, _ = make_core(n_profile=100)
    n = to_run(core)
    last = feed(core, n).command
    out = core.on_deadline(0.1)
    assert out.command.mode == Mode.RUN and out.command.drive == last.drive and out.command.echo == last.echo
    assert out.command.currents == (0.5,) * 4 and out.command.step == -1 and out.events == ()
    for _ in range(2):
        core.on_deadline(0.1)
    out = core.on_deadline(0.1)  # the 4th in a row: sensor timeout
    assert kinds(out) == ["mode", "trip"] and out.mode == Mode.SAFE
    mode, trip = out.events
    assert mode.fields["from"] == "RUN" and mode.fields["to"] == "SAFE" and mode.fields["reason"] == "sensor_timeout"
    assert trip.fields["source"] == "missed" and trip.fields["mode"] == "SAFE"


def test_a_feedback_trip_ramps_down_and_then_the_run_is_done():
    core, _ = make_core(n_profile=100)
    n = to_run(core)
    out = feed(core, n, body=60.0)
    assert out.mode == Mode.ESTOP and kinds(out) == ["mode", "trip"]
    assert out.events[1].fields["reason"] == "feedback_limit" and out.events[1].fields["source"] == "sample"
    assert decoded(out)[0][1]["MODE"] == int(Mode.ESTOP)
    done = [feed(core, k).done for k in range(n + 1, n + 6)]
    assert done == [False] * 4 + [True]  # ramp_periods 5
    assert core.outcome()[0] == "feedback_limit" and core.outcome()[2] == Mode.ESTOP


def test_the_profile_played_is_done_with_the_drive_at_neutral():
    core, _ = make_core(n_profile=5)
    feed(core, 0)
    status(core)
    outs = [feed(core, n) for n in range(1, 10)]
    k = next(i for i, o in enumerate(outs) if o.done)
    last = outs[k]
    assert [o.command.step for o in outs[:k] if o.mode == Mode.RUN] == [0, 1, 2, 3, 4]
    assert last.mode == Mode.IDLE and last.command.drive == (0.0,) * 4
    assert [ev.fields for ev in last.events if ev.kind == "mode"] == [{"from": "RUN", "to": "IDLE"}]
    assert core.outcome() == ("completed", "profile played", Mode.IDLE)
    # done: a late sample or deadline gets nothing (the core does not arm again)
    assert outs[k + 1] is None and core.on_deadline(1.0).frames == ()
    assert core.outcome()[2] == Mode.IDLE


def test_no_sample_within_the_start_timeout_ends_the_run():
    core, _ = make_core()  # start_timeout 1 s, started at 0
    assert not core.on_deadline(0.9).done
    out = core.on_deadline(1.01)
    assert out.done and out.frames == () and kinds(out) == ["fail", "mode", "trip"]
    assert out.events[0].fields == {"reason": "no_plant"} and core.outcome()[0] == "no_plant"


def test_a_latch_found_before_the_run_ends_it_at_the_next_deadline():
    core, _ = make_core()
    out = core.on_frame(frame("DRV_LATCH", 0, LATCHED=1, CAUSE=1), 0.01)
    assert out.mode == Mode.SAFE and not out.done
    assert [ev.fields.get("source") for ev in out.events if ev.kind == "trip"] == ["DRV_LATCH"]
    out = core.on_deadline(0.02)
    assert out.done and out.frames == () and core.outcome()[0] == "latched"


def test_a_plant_that_is_gone_trips_at_the_deadline():
    core, _ = make_core(n_profile=100)
    to_run(core)
    out = core.on_deadline(0.1, plant_gone="plant process exited with code -9")
    assert kinds(out)[0] == "fail" and out.events[0].fields["reason"] == "lost_plant"
    assert out.mode == Mode.SAFE and out.command.mode == Mode.SAFE and out.sample is None
    assert core.on_deadline(0.2, plant_gone="again").events == ()  # once


def test_a_stop_before_anything_ran_is_done_at_once_and_faults_trip_once():
    core, _ = make_core()
    out = core.on_stop("SIGTERM", 0.0)
    assert out.done and core.outcome()[0] == "interrupted" and "SIGTERM" in core.outcome()[1]
    core, _ = make_core(n_profile=100)
    to_run(core)
    out = core.on_fault("timeout", "run exceeded its wall-time limit", 0.1)
    assert out.mode == Mode.SAFE and not out.done and out.events[-1].fields["source"] == "loop"
    assert core.on_fault("log_error", "x", 0.1).events == ()  # already tripped


def test_a_send_error_trips_and_the_answer_is_due_sooner():
    core, _ = make_core(n_profile=100)  # lockstep
    n = to_run(core)
    out = feed(core, n)
    assert out.deadline == pytest.approx(n * PERIOD + 0.25)
    fault = core.on_send_error("bus send error: cannot send RIG_HEARTBEAT", n * PERIOD)
    assert fault.mode == Mode.SAFE and fault.events[-1].fields["reason"] == "bus_error"
    assert fault.deadline == pytest.approx(n * PERIOD + 1.5 * PERIOD)  # tripped: the ramp-down at loop pace
