"""Golden frames: the encoding of every message is pinned byte for byte (tests/golden/frames.json).

A change to the DBC layout or to the codec that changes any byte on the wire fails here. If
the change is intended, regenerate the file and say so in docs/contract.md:

    .venv/bin/python tests/test_codec_golden.py --regenerate
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import can
import pytest
from crccheck.crc import Crc8SaeJ1850

from rig.wire.codec import COUNTER_SIGNAL, CRC_SIGNAL, Codec

GOLDEN = Path(__file__).resolve().parent / "golden" / "frames.json"


def _cases(codec: Codec) -> list[dict]:
    """Inputs of the golden file: zeros, typical values, both range ends, clipping, choices."""
    typical = {
        "RIG_HEARTBEAT": {"MODE": "RUN"},
        "RIG_DAMPER_CMD": {"COIL_CURRENT_FL": 0.5, "COIL_CURRENT_FR": 1.234, "COIL_CURRENT_RL": 2.0,
                           "COIL_CURRENT_RR": 3.3, "SAMPLE_ECHO": 9},
        "RIG_DRIVE_CMD": {"POST_SETPOINT_FL": 0.012, "POST_SETPOINT_FR": -0.0305,
                          "POST_SETPOINT_RL": 0.1, "POST_SETPOINT_RR": -0.00005},
        "DAQ_ACCEL_BODY": {"BODY_ACCEL_FL": 1.23, "BODY_ACCEL_FR": -9.81, "BODY_ACCEL_RL": 0.02, "BODY_ACCEL_RR": -0.5},
        "DAQ_ACCEL_WHEEL": {"WHEEL_ACCEL_FL": 45.6, "WHEEL_ACCEL_FR": -30.1, "WHEEL_ACCEL_RL": 0.0, "WHEEL_ACCEL_RR": 7.77},
        "DAQ_DEFLECTION": {"DEFLECTION_FL": 0.0123, "DEFLECTION_FR": -0.0456, "DEFLECTION_RL": 0.0, "DEFLECTION_RR": 0.1},
        "DAQ_POST": {"POST_DISP_FL": 0.05, "POST_DISP_FR": -0.05, "POST_DISP_RL": 0.00125, "POST_DISP_RR": -0.2},
        "DAQ_TYRE_LOAD": {"TYRE_LOAD_FL": 1500.0, "TYRE_LOAD_FR": -2500.4, "TYRE_LOAD_RL": 3.6, "TYRE_LOAD_RR": -4096.0},
        "BENCH_FORCE": {"FORCE": -1234.0, "ROD_DISP": 0.025, "ROD_VEL": -0.5},
        "DRV_STATUS": {"COIL_CURRENT_FL": 1.0, "COIL_CURRENT_FR": 0.001, "COIL_CURRENT_RL": 4.0,
                       "COIL_CURRENT_RR": 0.0, "WATCHDOG": 1, "FAULT": 0, "FAILSAFE": 1},
        "SHAKER_STATUS": {"STATE": "INTERLOCK", "CAUSE": "SETPOINT_STROKE", "CHALLENGE": 0xBEEF},
        "DRV_LATCH": {"LATCHED": 1, "CAUSE": "ESTOP", "CHALLENGE": 0x1234},
        "RIG_RESET": {"SHAKER_CHALLENGE": 0xBEEF, "DRV_CHALLENGE": 0x1234},
        "DAQ_TIMING": {"LATE_SAMPLES": 1234, "OVERRUNS": 21, "LATE_MAX": 0.0123, "FIRST_LATE_AGE": 40,
                       "LAST_LATE_AGE": 4000},
    }
    cases = []
    for name in codec.names:
        payload = [s.name for s in codec.message(name).signals if s.name not in (COUNTER_SIGNAL, CRC_SIGNAL)]
        ranges = {sig: codec.signal_range(name, sig) for sig in payload}
        cases.append({"case": "zero", "name": name, "values": {}, "counter": 0})
        cases.append({"case": "typical", "name": name, "values": typical[name], "counter": 7})
        cases.append({"case": "max", "name": name, "values": {s: ranges[s][1] for s in payload}, "counter": 15})
        cases.append({"case": "min", "name": name, "values": {s: ranges[s][0] for s in payload}, "counter": 1})
        over = {s: ranges[s][1] + (ranges[s][1] - ranges[s][0]) for s in payload}
        cases.append({"case": "clipped", "name": name, "values": over, "counter": 22})
    return cases


def _encode(codec: Codec, case: dict) -> str:
    return bytes(codec.encode(case["name"], case["values"], case["counter"]).data).hex()


def regenerate() -> None:
    codec = Codec()
    frames = [{**case, "hex": _encode(codec, case)} for case in _cases(codec)]
    GOLDEN.parent.mkdir(exist_ok=True)
    GOLDEN.write_text(json.dumps({"dbc": "dbc/rig.dbc", "frames": frames}, indent=1) + "\n")


def _golden() -> list[dict]:
    if not GOLDEN.exists():  # only while regenerating; the coverage test then fails
        return []
    return json.loads(GOLDEN.read_text())["frames"]


def test_golden_file_covers_every_message_and_case():
    codec = Codec()
    present = {(f["name"], f["case"]) for f in _golden()}
    assert present == {(c["name"], c["case"]) for c in _cases(codec)}


@pytest.mark.parametrize("frame", _golden(), ids=lambda f: f"{f['name']}-{f['case']}")
def test_encoding_is_byte_for_byte_stable(frame):
    assert _encode(Codec(), frame) == frame["hex"]


@pytest.mark.parametrize("frame", _golden(), ids=lambda f: f"{f['name']}-{f['case']}")
def test_golden_bytes_carry_an_independent_crc_and_decode_back(frame):
    codec = Codec()
    data = bytes.fromhex(frame["hex"])
    message = codec.message(frame["name"])
    assert len(data) == message.length
    crc_signal = message.get_signal_by_name(CRC_SIGNAL)
    k = crc_signal.start // 8
    assert data[k] == Crc8SaeJ1850.calc(message.frame_id.to_bytes(2, "little") + data[:k] + data[k + 1 :])
    decoded = codec.decode(can.Message(arbitration_id=message.frame_id, data=data, is_extended_id=False))
    assert decoded.counter == frame["counter"] % 16
    for sig, sent in frame["values"].items():
        if isinstance(sent, str):
            assert decoded.values[sig] == codec.choice_value(frame["name"], sig, sent)
            continue
        lo, hi = codec.signal_range(frame["name"], sig)
        lsb = codec.message(frame["name"]).get_signal_by_name(sig).conversion.scale
        lsb_si = lsb * (1e-3 if codec.si_unit(frame["name"], sig) in ("m", "m/s") else 1.0)
        assert abs(decoded.values[sig] - min(max(sent, lo), hi)) <= lsb_si / 2 + 1e-12


if __name__ == "__main__":
    if "--regenerate" in sys.argv:
        regenerate()
        print(f"wrote {GOLDEN}")
    else:
        print(__doc__)
