"""Codec.encoder (positional values, generated per message and signal order) is Codec.encode."""
from __future__ import annotations

import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rig.wire.codec
from rig.errors import CodecError
from rig.wire.codec import COUNTER_SIGNAL, CRC_SIGNAL, Codec

CODEC = Codec()
NAMES = CODEC.names
PROPS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
MESSAGE_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                  "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


@st.composite
def subset_values(draw):
    """(name, signals in a random order, possibly a subset and with COUNTER/CRC, values, counter)."""
    name = draw(st.sampled_from(NAMES))
    sigs = list(CODEC.message(name).signals)
    chosen = draw(st.permutations(sigs))
    chosen = chosen[:draw(st.integers(0, len(chosen)))]
    values = []
    for s in chosen:
        if s.name in (COUNTER_SIGNAL, CRC_SIGNAL):
            values.append(draw(st.integers(0, 15)))
        elif s.unit:
            lo, hi = CODEC.signal_range(name, s.name)
            span = hi - lo
            values.append(draw(st.floats(lo - span, hi + span, allow_nan=False) | st.sampled_from([math.inf, -math.inf])))
        else:
            lo, hi = CODEC.signal_range(name, s.name)
            values.append(draw(st.integers(int(lo), int(hi))))
    counter = draw(st.none() | st.integers(0, 40))
    return name, tuple(s.name for s in chosen), values, counter


@PROPS
@given(subset_values())
def test_encoder_is_encode_of_the_dict(case):
    name, sigs, values, counter = case
    a, b = Codec(), Codec()
    for _ in range(2):  # also the rolling counter after a frame
        got = a.encoder(name, sigs)(values, counter)
        want = b.encode(name, dict(zip(sigs, values)), counter)
        assert bytes(got.data) == bytes(want.data)
        assert got.arbitration_id == want.arbitration_id and got.dlc == want.dlc


def test_encoder_is_cached_and_takes_choice_names():
    codec = Codec()
    enc = codec.encoder("RIG_HEARTBEAT", ("MODE",))
    assert codec.encoder("RIG_HEARTBEAT", ["MODE"]) is enc
    by_name = enc(["RUN"])
    assert Codec().decode(by_name).values["MODE"] == codec.choice_value("RIG_HEARTBEAT", "MODE", "RUN")


@pytest.mark.parametrize("name, sigs, values, match", [
    ("NO_SUCH", ("X",), [0.0], "no message"),
    ("DAQ_POST", ("POST_DISP_FL", "NOPE"), [0.0, 0.0], "no signal 'NOPE'"),
    ("DAQ_POST", ("POST_DISP_FL", "POST_DISP_FL"), [0.0, 0.0], "named twice"),
    ("DAQ_POST", ("POST_DISP_FL", "POST_DISP_FR"), [0.0], "1 values for 2 signals"),
    ("DAQ_POST", ("POST_DISP_FL",), [math.nan], "NaN"),
    ("DAQ_POST", ("POST_DISP_FL",), [None], "not a number"),
    ("DAQ_POST", ("POST_DISP_FL",), ["x"], "no choice"),
    ("RIG_HEARTBEAT", ("MODE",), ["FLYING"], "no choice 'FLYING'"),
])
def test_encoder_errors_name_the_problem(name, sigs, values, match):
    with pytest.raises(CodecError, match=match):
        Codec().encoder(name, sigs)(values)


@pytest.mark.parametrize("name", NAMES)
def test_message_without_init_equals_the_constructed_one(name, monkeypatch):
    assert rig.wire.codec._FAST_MESSAGE, "python-can's Message slots changed: the fast path is off"
    values = {s.name: 1 for s in CODEC.message(name).signals if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL)}
    fast = Codec().encode(name, values, 3)
    monkeypatch.setattr(rig.wire.codec, "_FAST_MESSAGE", False)
    slow = Codec().encode(name, values, 3)
    assert type(fast) is can.Message and fast.equals(slow)
    for field in MESSAGE_FIELDS:
        assert getattr(fast, field) == getattr(slow, field), field
    assert type(fast.data) is type(slow.data)


# ------------------------------------------------------------------ group encoder
@st.composite
def groups(draw):
    """2-4 distinct messages, each with a signal subset as in `subset_values`, values
    concatenated; one counter for the group (or None: each frame's rolling counter)."""
    names = draw(st.lists(st.sampled_from(NAMES), min_size=2, max_size=4, unique=True))
    frames, flat = [], []
    for name in names:
        sigs, values = _draw_for(draw, name)
        frames.append((name, sigs))
        flat += values
    return frames, flat, draw(st.none() | st.integers(0, 40))


def _draw_for(draw, name):
    """A random subset of `name`'s signals in a random order, and values for them."""
    sigs = draw(st.permutations(list(CODEC.message(name).signals)))
    sigs = sigs[:draw(st.integers(0, len(sigs)))]
    values = []
    for s in sigs:
        lo, hi = CODEC.signal_range(name, s.name)
        if s.name in (COUNTER_SIGNAL, CRC_SIGNAL):
            values.append(draw(st.integers(0, 15)))
        elif s.unit:
            span = hi - lo
            values.append(draw(st.floats(lo - span, hi + span, allow_nan=False)))
        else:
            values.append(draw(st.integers(int(lo), int(hi))))
    return tuple(s.name for s in sigs), values


@PROPS
@given(groups())
def test_group_encoder_is_the_frames_encoders(case):
    """Frame for frame the bytes, IDs and Message fields of the single encoders, with the
    counters of both rolling on alike (the group is called twice)."""
    frames, flat, counter = case
    a, b = Codec(), Codec()
    group = a.group_encoder(frames)
    singles = [b.encoder(name, sigs) for name, sigs in frames]
    for _ in range(2):
        got = group(flat, counter)
        want, k = [], 0
        for enc, (_, sigs) in zip(singles, frames):
            want.append(enc(flat[k:k + len(sigs)], counter))
            k += len(sigs)
        assert len(got) == len(want)
        for g, w in zip(got, want):
            assert [getattr(g, f) for f in MESSAGE_FIELDS] == [getattr(w, f) for f in MESSAGE_FIELDS]


def test_group_encoder_errors_name_the_problem():
    codec = Codec()
    frames = [("DAQ_POST", ("POST_DISP_FL", "POST_DISP_FR")), ("RIG_HEARTBEAT", ("MODE",))]
    group = codec.group_encoder(frames)
    assert codec.group_encoder([(n, list(s)) for n, s in frames]) is group  # cached
    with pytest.raises(CodecError, match=r"DAQ_POST\+RIG_HEARTBEAT: 4 values for 3 signals"):
        group([0.0, 0.0, 1, 2])
    with pytest.raises(CodecError, match=r"DAQ_POST.POST_DISP_FR: value is NaN"):
        group([0.0, math.nan, 1])
    assert [m.data[0] for m in group([0.0, 0.0, "RUN"])][1] == Codec().encode("RIG_HEARTBEAT", {"MODE": "RUN"}).data[0]
    with pytest.raises(CodecError, match="at least one frame"):
        codec.group_encoder([])
    with pytest.raises(CodecError, match="named twice"):
        codec.group_encoder([("DAQ_POST", ()), ("DAQ_POST", ())])
    with pytest.raises(CodecError, match="no message 'NOPE'"):
        codec.group_encoder([("NOPE", ())])
