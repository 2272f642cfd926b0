"""The DBC and its codec: attributes, value tables mirrored by the Python enums, `cantools dump`,
the wire layout (against an independent bit packer), round trips, encode range errors, every reject
reason from crafted frames, the data ID in the CRC, and malformed DBC files."""

from __future__ import annotations

import math
import subprocess
import sys

import can
import numpy as np
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_dbc import (
    DEFAULT_DBC_PATH,
    ClockMode,
    Codec,
    DbcError,
    Decoded,
    E2EStatus,
    EcuState,
    EncodeError,
    FaultFlag,
    FrameRejected,
    RejectReason,
    crc8_sae_j1850,
    e2e_crc,
    load_codec,
    reject_reason_for,
)
from selector.behaviors import Behavior

R = RejectReason

# The wire layout as documented in can_dbc/README.md: signal -> (start bit, length, signed, scale).
# An accidental change of the DBC's layout fails here (a real ECU's generated code depends on it).
LAYOUT = {
    "DriveCommand": (0x100, 0.020, {
        "DriveCommand_CRC": (0, 8, False, 1), "DriveCommand_Counter": (8, 4, False, 1),
        "Behavior": (12, 4, False, 1), "TargetSpeed": (16, 16, False, 0.001),
        "SteeringAngle": (32, 16, True, 0.0001), "Blend": (48, 8, False, 0.005)}),
    "VehicleState": (0x110, 0.010, {
        "VehicleState_CRC": (0, 8, False, 1), "VehicleState_Counter": (8, 4, False, 1),
        "Cycle": (12, 8, False, 1), "Speed": (20, 13, True, 0.001),
        "YawRate": (33, 14, True, 0.002), "MeasuredSteeringAngle": (47, 14, True, 0.0001)}),
    "ActuatorCommand": (0x120, 0.010, {
        "ActuatorCommand_CRC": (0, 8, False, 1), "ActuatorCommand_Counter": (8, 4, False, 1),
        "EcuMode": (12, 4, False, 1), "CycleEcho": (16, 8, False, 1),
        "WheelSpeedTarget": (24, 16, True, 0.001), "SteeringServoTarget": (40, 16, True, 0.0001)}),
    "EcuStatus": (0x130, 0.100, {
        "EcuStatus_CRC": (0, 8, False, 1), "EcuStatus_Counter": (8, 4, False, 1),
        "EcuState": (12, 4, False, 1), "FaultFlags": (16, 8, False, 1),
        "RejectReason": (24, 8, False, 1), "RejectCount": (32, 32, False, 1)}),
    "EcuControl": (0x140, None, {
        "EcuControl_CRC": (0, 8, False, 1), "EcuControl_Counter": (8, 4, False, 1),
        "ArmRequest": (12, 1, False, 1), "ClockMode": (13, 2, False, 1)}),
    "RouteRequest": (0x150, None, {
        "RouteRequest_CRC": (0, 8, False, 1), "RouteRequest_Counter": (8, 4, False, 1),
        "RequestId": (16, 8, False, 1), "GoalX": (24, 16, True, 0.001), "GoalY": (40, 16, True, 0.001)}),
    "RouteStatus": (0x151, 0.100, {
        "RouteStatus_CRC": (0, 8, False, 1), "RouteStatus_Counter": (8, 4, False, 1),
        "RouteState": (12, 4, False, 1), "AnsweredRequestId": (16, 8, False, 1),
        "RequestResult": (24, 4, False, 1), "RouteRejectReason": (28, 4, False, 1),
        "DistanceToGoal": (32, 16, False, 0.01), "InstructionsLeft": (48, 8, False, 1)}),
}
RANGES = {  # physical [min, max] from the brief
    "TargetSpeed": (0, 4.0), "SteeringAngle": (-0.6, 0.6), "Behavior": (0, 5), "Blend": (0, 1),
    "Cycle": (0, 255), "Speed": (-4, 4), "YawRate": (-16, 16), "MeasuredSteeringAngle": (-0.8, 0.8),
    "CycleEcho": (0, 255), "WheelSpeedTarget": (-4, 4), "SteeringServoTarget": (-0.6, 0.6),
    "EcuMode": (0, 3), "EcuState": (0, 3), "FaultFlags": (0, 15), "RejectReason": (0, 7),
    "RejectCount": (0, 2**32 - 1), "ArmRequest": (0, 1), "ClockMode": (0, 1),
    "RequestId": (1, 255), "GoalX": (-32, 32), "GoalY": (-32, 32), "RouteState": (0, 3),
    "AnsweredRequestId": (0, 255), "RequestResult": (0, 2), "RouteRejectReason": (0, 5),
    "DistanceToGoal": (0, 655.35), "InstructionsLeft": (0, 255),
}
NAMES = list(LAYOUT)


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


CODEC = Codec()  # for building hypothesis strategies at import time


def oracle_pack(name: str, raw: dict[str, int]) -> bytes:
    """Independent little-endian (Intel) packer, test-side only."""
    value = 0
    for sig, (start, length, _signed, _scale) in LAYOUT[name][2].items():
        value |= (raw.get(sig, 0) & ((1 << length) - 1)) << start
    return value.to_bytes(8, "little")


def raw_of(name: str, signal: str, physical: float) -> int:
    return round(physical / LAYOUT[name][2][signal][3])


def craft(codec: Codec, name: str, raw: dict[str, int], counter: int = 0, data_id: int | None = None,
          frame_id: int | None = None) -> can.Message:
    """A frame with arbitrary raw values (even out of range) and a correct CRC (for `data_id`)."""
    raw = {**raw, f"{name}_Counter": counter}
    payload = oracle_pack(name, raw)
    crc = e2e_crc(codec.data_id(name) if data_id is None else data_id, payload)
    return can.Message(arbitration_id=codec.frame_id(name) if frame_id is None else frame_id,
                       is_extended_id=False, data=bytes([crc]) + payload[1:])


def value_strategy(name: str, signal: str):
    """Valid physical values of a signal: any on the raw grid, from the DBC limits."""
    start, length, signed, scale = LAYOUT[name][2][signal]
    lo, hi = CODEC.limits(signal)
    raw_lo, raw_hi = round(lo / scale), round(hi / scale)
    if scale == 1:
        return st.integers(raw_lo, raw_hi)
    return st.integers(raw_lo, raw_hi).map(lambda r: r * scale)


def signals_strategy(name: str):
    return st.fixed_dictionaries({s: value_strategy(name, s) for s in CODEC.signal_names(name)})


def valid_signals(codec: Codec, name: str) -> dict[str, float]:
    return {s: codec.limits(s)[0] for s in codec.signal_names(name)}


# ---------------------------------------------------------------------------------- the DBC

def test_dbc_loads_strict_with_cantools():
    db = cantools.database.load_file(DEFAULT_DBC_PATH, strict=True)
    assert sorted(m.name for m in db.messages) == sorted(NAMES)
    assert sorted(n.name for n in db.nodes) == ["ACTUATOR_ECU", "COMMAND_CENTRE", "PILOT", "PLANT"]


def test_cantools_dump_is_clean():
    proc = subprocess.run([sys.executable, "-m", "cantools", "dump", "--with-comments", str(DEFAULT_DBC_PATH)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    out = proc.stdout
    for name, (frame_id, cycle, signals) in LAYOUT.items():
        assert f"Name:           {name}" in out
        assert f"Id:             0x{frame_id:x}" in out
        for sig in signals:
            assert sig in out
    assert "Cycle time:     20 ms" in out and "Cycle time:     100 ms" in out
    assert "CROSS_CROSSING" in out and "SAFE_STOP" in out and "WRONG_SEQUENCE" in out


@pytest.mark.parametrize("name", NAMES)
def test_messages_ids_senders_layout(codec, name):
    frame_id, cycle, layout = LAYOUT[name]
    msg = codec.db.get_message_by_name(name)
    assert codec.frame_id(name) == frame_id and codec.name_of(frame_id) == name
    assert msg.length == 8 and not msg.is_extended_frame and frame_id <= 0x7FF
    assert codec.cycle_time_s(name) == cycle
    assert {s.name: (s.start, s.length, s.is_signed, s.scale) for s in msg.signals} == layout
    assert all(s.byte_order == "little_endian" for s in msg.signals)
    assert set(codec.signal_names(name)) == set(layout) - {f"{name}_CRC", f"{name}_Counter"}
    for sig in codec.signal_names(name):
        assert codec.limits(sig) == pytest.approx(RANGES[sig]), sig
    senders = {"DriveCommand": "PILOT", "EcuControl": "PILOT", "VehicleState": "PLANT",
               "ActuatorCommand": "ACTUATOR_ECU", "EcuStatus": "ACTUATOR_ECU",
               "RouteRequest": "COMMAND_CENTRE", "RouteStatus": "PILOT"}
    receivers = {"DriveCommand": "ACTUATOR_ECU", "EcuControl": "ACTUATOR_ECU", "VehicleState": "ACTUATOR_ECU",
                 "ActuatorCommand": "PLANT", "EcuStatus": "PILOT",
                 "RouteRequest": "PILOT", "RouteStatus": "COMMAND_CENTRE"}
    assert msg.senders == [senders[name]]
    assert all(s.receivers == [receivers[name]] for s in msg.signals)


def test_every_message_signal_and_node_has_a_comment(codec):
    for msg in codec.db.messages:
        assert msg.comment, msg.name
        for sig in msg.signals:
            assert sig.comment, f"{msg.name}.{sig.name}"
    for node in codec.db.nodes:
        assert node.comment, node.name


def test_e2e_attributes(codec):
    ids = {name: codec.data_id(name) for name in NAMES}
    assert len(set(ids.values())) == len(ids)  # distinct per message
    assert all(0 < i <= 0xFFFF for i in ids.values())
    # sharing the high byte guarantees no two IDs ever give the same CRC (see test_e2e)
    assert len({i >> 8 for i in ids.values()}) == 1 and len({i & 0xFF for i in ids.values()}) == len(ids)
    # RouteRequest is an event message from a tool that may restart: any forward jump is new data
    assert all(codec.max_delta_counter(name) == (14 if name == "RouteRequest" else 1) for name in NAMES)
    assert 1 <= codec.watchdog_cycles() <= 5
    assert codec.watchdog_cycles("DriveCommand") == 5
    assert codec.attribute("EcuControl", "GenMsgSendType") == 1  # Spontan (event)
    assert codec.attribute("EcuControl", "GenMsgCycleTimeFast") == 100
    assert codec.db.get_message_by_name("EcuControl").send_type == "Spontan"
    assert codec.attribute("RouteRequest", "GenMsgCycleTimeFast") == 100  # repeated until answered
    events = ("EcuControl", "RouteRequest")
    assert all(codec.db.get_message_by_name(n).send_type == "Spontan" for n in events)
    assert all(codec.db.get_message_by_name(n).send_type == "Cyclic" for n in NAMES if n not in events)
    assert codec.db.dbc.attributes["Baudrate"].value == 500000


def test_enums_mirror_the_dbc_value_tables(codec):
    """The DBC stays the single source of truth: the Python enums must say exactly what it says."""
    from selector.behaviors import Behavior

    def table(enum_cls):
        return {int(m): m.name for m in enum_cls}

    assert codec.choices("RejectReason") == table(RejectReason)
    assert codec.choices("EcuState") == table(EcuState)
    assert codec.choices("EcuMode") == table(EcuState)
    assert codec.choices("ClockMode") == table(ClockMode)
    assert codec.choices("FaultFlags") == {0: "NONE", **{int(f): f.name for f in FaultFlag if f}}
    assert codec.choices("Behavior") == table(Behavior)
    assert codec.choices("ArmRequest") == {0: "NO_REQUEST", 1: "ARM"}
    assert codec.choice_name("Behavior", 3) == "CROSS_CROSSING"
    assert codec.choice_name("Behavior", 9) is None
    assert codec.choices("TargetSpeed") == {}
    # the enum ranges are the signals' DBC ranges
    assert codec.limits("Behavior") == (0, max(Behavior))
    assert codec.limits("RejectReason") == (0, max(RejectReason))
    assert codec.limits("FaultFlags") == (0, int(FaultFlag(15)))


def test_clip_to_dbc_range(codec):
    assert codec.clip("YawRate", 25.0) == 16 and codec.clip("YawRate", -25.0) == -16
    assert codec.clip("TargetSpeed", -0.1) == 0 and codec.clip("TargetSpeed", 1.5) == 1.5
    assert math.isnan(codec.clip("Speed", math.nan))
    signals = {"Cycle": 0, "Speed": codec.clip("Speed", 9.0), "YawRate": codec.clip("YawRate", -99.0),
               "MeasuredSteeringAngle": codec.clip("MeasuredSteeringAngle", 1.0)}
    assert codec.decode(codec.encode("VehicleState", signals, 0)).signals["YawRate"] == pytest.approx(-16)


def test_unknown_names(codec):
    with pytest.raises(KeyError, match="Nope"):
        codec.frame_id("Nope")
    with pytest.raises(KeyError):
        codec.limits("Nope")
    assert codec.name_of(0x7FF) is None


def test_can_dbc_imports_no_simulator():
    code = ("import sys, can_dbc; can_dbc.Codec(); "
            "bad = [m for m in ('pybullet', 'torch', 'selector', 'bench') if m in sys.modules]; "
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


# ---------------------------------------------------------------------------------- encode

def test_known_frame_drive_command(codec):
    msg = codec.encode("DriveCommand", {"TargetSpeed": 1.2, "SteeringAngle": -0.6, "Behavior": 1,
                                        "Blend": 1.0}, counter=3)
    payload = bytes([0x13, 0xB0, 0x04, 0x90, 0xE8, 0xC8, 0x00])  # counter 3 | TURN_LEFT<<4, 1200, -6000, 200
    assert msg.data[1:] == payload
    # Profile 11: CRC-8 SAE J1850's polynomial from 0x00, no final XOR, over data ID 0x5B01 (low byte first)
    assert msg.data[0] == crc8_sae_j1850(bytes([0x01, 0x5B]) + payload, init=0x00, xor_out=0x00) == 0x03
    assert msg.arbitration_id == 0x100 and not msg.is_extended_id and msg.dlc == 8
    assert not msg.is_fd and not msg.is_remote_frame


@pytest.mark.parametrize("name", NAMES)
def test_round_trip_every_message(name):
    codec = CODEC

    @settings(max_examples=150, deadline=None)
    @given(signals=signals_strategy(name), counter=st.integers(0, 14))
    def check(signals, counter):
        msg = codec.encode(name, signals, counter)
        # the wire bytes are exactly what an independent packer makes of the DBC layout
        raw = {s: raw_of(name, s, v) for s, v in signals.items()}
        raw[f"{name}_Counter"] = counter
        expected = oracle_pack(name, raw)
        assert msg.data[1:] == expected[1:]
        assert msg.data[0] == e2e_crc(codec.data_id(name), expected)
        decoded = codec.decode(msg)
        assert decoded.name == name and decoded.counter == counter and decoded.crc_ok
        assert set(decoded.signals) == set(signals)
        for s, v in signals.items():
            scale = LAYOUT[name][2][s][3]
            assert decoded.signals[s] == pytest.approx(v, abs=scale * 1e-6), s
            if scale == 1:
                assert type(decoded.signals[s]) is int, s  # enums as plain ints
        # re-encoding what was decoded gives the same frame, bit for bit
        assert codec.encode(name, decoded.signals, decoded.counter).data == msg.data

    check()


@pytest.mark.parametrize("name", NAMES)
def test_encode_packs_as_cantools_strict_encode_does(name):
    """The codec checks the ranges itself and packs once without cantools' checks: the frame is
    the one cantools' strict encode makes (payload, then its CRC), off-grid values and values just
    inside the tolerance at the limits included."""
    codec = CODEC
    spec_message = codec.db.get_message_by_name(name)

    def physical(signal):
        lo, hi = codec.limits(signal)
        sig = spec_message.get_signal_by_name(signal)
        if sig.scale == 1 and sig.offset == 0:  # an integer signal
            return st.integers(int(lo), int(hi))
        tol = abs(sig.scale) * 1e-6
        return st.one_of(st.floats(lo, hi), st.sampled_from([lo - 0.9 * tol, hi + 0.9 * tol]))

    @settings(max_examples=150, deadline=None)
    @given(signals=st.fixed_dictionaries({s: physical(s) for s in codec.signal_names(name)}),
           counter=st.integers(0, 14))
    def check(signals, counter):
        data = {**signals, f"{name}_Counter": counter, f"{name}_CRC": 0}
        payload = spec_message.encode(data, strict=True)
        data[f"{name}_CRC"] = e2e_crc(codec.data_id(name), payload)
        assert codec.encode(name, signals, counter).data == spec_message.encode(data, strict=True)

    check()


def _outcome(fn, *args):
    try:
        return ("frame", bytes(fn(*args).data))
    except EncodeError as exc:
        return ("error", str(exc), exc.signal)


@pytest.mark.parametrize("name", NAMES)
def test_encode_fast_path_is_the_checked_path(name):
    """`encode` takes plain, complete, in-range input without its error reporting and hands
    anything else to `_encode_checked`: for any input both give the same frame or the same error
    (NaN, inf, out of range, bools, numpy numbers, a missing, extra or E2E signal, a bad counter)."""
    codec = CODEC
    payload = codec.signal_names(name)

    def value(signal):
        lo, hi = codec.limits(signal)
        return st.one_of(st.floats(lo, hi), st.integers(int(math.floor(lo)) - 2, int(math.ceil(hi)) + 2),
                         st.floats(allow_nan=True, allow_infinity=True), st.booleans(),
                         st.floats(lo, hi).map(np.float64), st.sampled_from([lo, hi, "1", None]))

    @settings(max_examples=300, deadline=None)
    @given(signals=st.fixed_dictionaries({s: value(s) for s in payload}),
           drop=st.one_of(st.none(), st.sampled_from(payload)),
           extra=st.one_of(st.none(), st.sampled_from(["Nope", f"{name}_CRC", f"{name}_Counter"])),
           counter=st.one_of(st.integers(-1, 16), st.booleans(), st.just(3.0)))
    def check(signals, drop, extra, counter):
        if drop is not None:
            signals.pop(drop)
        if extra is not None:
            signals[extra] = 0
        assert _outcome(codec.encode, name, signals, counter) == _outcome(codec._encode_checked, name, signals, counter)

    check()


@pytest.mark.parametrize("name", NAMES)
def test_frames_equal_those_of_the_path_before_and_it_is_restored(name):
    """`bench.benchmarks.lockstep.todays_path` (crccheck's CRC, two strict packs: what the benchmark
    measures against) makes the same frames as the codec now, and puts the codec back after."""
    import can_dbc.codec as codec_mod
    import can_dbc.e2e as e2e_mod
    from bench.benchmarks.lockstep.todays_path import todays_path

    now = (Codec.encode, codec_mod.e2e_crc, e2e_mod.e2e_crc)

    @settings(max_examples=50, deadline=None)
    @given(signals=signals_strategy(name), counter=st.integers(0, 14))
    def check(signals, counter):
        frame = CODEC.encode(name, signals, counter)
        with todays_path():
            assert (Codec.encode, codec_mod.e2e_crc) != now[:2]
            before = CODEC.encode(name, signals, counter)
        assert before.data == frame.data and before.arbitration_id == frame.arbitration_id
        assert (Codec.encode, codec_mod.e2e_crc, e2e_mod.e2e_crc) == now

    check()


@settings(max_examples=200, deadline=None)
@given(speed=st.floats(0, 4), steer=st.floats(-0.6, 0.6), blend=st.floats(0, 1), behavior=st.integers(0, 5))
def test_round_trip_off_grid_values_within_half_a_step(speed, steer, blend, behavior):
    msg = CODEC.encode("DriveCommand", {"TargetSpeed": speed, "SteeringAngle": steer, "Blend": blend,
                                        "Behavior": behavior}, counter=0)
    d = CODEC.decode(msg).signals
    assert abs(d["TargetSpeed"] - speed) <= 0.0005 + 1e-12
    assert abs(d["SteeringAngle"] - steer) <= 0.00005 + 1e-12
    assert abs(d["Blend"] - blend) <= 0.0025 + 1e-12
    assert d["Behavior"] == behavior


def test_enum_and_bool_values_encode(codec):
    from selector.behaviors import Behavior

    msg = codec.encode("DriveCommand", {"TargetSpeed": 0, "SteeringAngle": 0, "Blend": 0,
                                        "Behavior": Behavior.STOP}, counter=14)
    assert codec.decode(msg).signals["Behavior"] == 5 and codec.decode(msg).counter == 14
    msg = codec.encode("EcuControl", {"ArmRequest": True, "ClockMode": ClockMode.REALTIME}, counter=0)
    assert codec.decode(msg).signals == {"ArmRequest": 1, "ClockMode": 1}
    flags = FaultFlag.WATCHDOG | FaultFlag.RANGE_ERROR
    msg = codec.encode("EcuStatus", {"EcuState": EcuState.SAFE_STOP, "FaultFlags": flags,
                                     "RejectReason": RejectReason.DECODE_ERROR, "RejectCount": 2**32 - 1}, 7)
    d = codec.decode(msg).signals
    assert FaultFlag(d["FaultFlags"]) == flags and d["RejectCount"] == 2**32 - 1


def _range_cases():
    for name in NAMES:
        for sig in CODEC.signal_names(name):
            lo, hi = CODEC.limits(sig)
            scale = LAYOUT[name][2][sig][3]
            yield pytest.param(name, sig, hi + 2 * scale, id=f"{sig}-above")
            yield pytest.param(name, sig, lo - 2 * scale, id=f"{sig}-below")


@pytest.mark.parametrize("name,signal,value", list(_range_cases()))
def test_encode_range_error_names_signal_and_value(codec, name, signal, value):
    signals = valid_signals(codec, name)
    signals[signal] = value
    with pytest.raises(EncodeError) as err:
        codec.encode(name, signals, counter=0)
    assert err.value.signal == signal and err.value.value == value
    assert signal in str(err.value) and name in str(err.value)


def test_encode_accepts_exact_limits(codec):
    for name in NAMES:
        for pick in (0, 1):
            signals = {s: codec.limits(s)[pick] for s in codec.signal_names(name)}
            assert codec.decode(codec.encode(name, signals, 0)).signals == pytest.approx(signals)


@pytest.mark.parametrize("value,why", [
    (math.nan, "not finite"), (math.inf, "not finite"), (-math.inf, "not finite"),
    ("1.0", "expected a number"), (None, "expected a number"),
])
def test_encode_rejects_non_numbers(codec, value, why):
    signals = valid_signals(codec, "DriveCommand")
    signals["TargetSpeed"] = value
    with pytest.raises(EncodeError, match=why) as err:
        codec.encode("DriveCommand", signals, 0)
    assert err.value.signal == "TargetSpeed"


def test_encode_rejects_non_integer_in_integer_signal(codec):
    signals = valid_signals(codec, "DriveCommand")
    signals["Behavior"] = 2.5
    with pytest.raises(EncodeError, match="not an integer"):
        codec.encode("DriveCommand", signals, 0)
    signals["Behavior"] = 2.0  # integral float is fine
    assert codec.decode(codec.encode("DriveCommand", signals, 0)).signals["Behavior"] == 2


def test_encode_signal_set_errors(codec):
    good = valid_signals(codec, "DriveCommand")
    with pytest.raises(EncodeError, match="missing signal.*Blend"):
        codec.encode("DriveCommand", {k: v for k, v in good.items() if k != "Blend"}, 0)
    with pytest.raises(EncodeError, match="unknown signal.*Bogus"):
        codec.encode("DriveCommand", {**good, "Bogus": 1}, 0)
    with pytest.raises(EncodeError, match="set by the codec"):
        codec.encode("DriveCommand", {**good, "DriveCommand_CRC": 0}, 0)
    with pytest.raises(EncodeError, match="set by the codec"):
        codec.encode("DriveCommand", {**good, "DriveCommand_Counter": 0}, 0)
    with pytest.raises(EncodeError, match="no message"):
        codec.encode("Nope", good, 0)
    with pytest.raises(EncodeError, match="mapping"):
        codec.encode("DriveCommand", [("Blend", 0)], 0)


@pytest.mark.parametrize("counter", [15, -1, 16, 1.0, True, None])
def test_encode_rejects_invalid_counter(codec, counter):
    with pytest.raises(EncodeError, match="counter") as err:
        codec.encode("DriveCommand", valid_signals(codec, "DriveCommand"), counter)
    assert err.value.signal == "DriveCommand_Counter"


# ---------------------------------------------------------------------------------- decode rejects

def good_frame(codec: Codec, name: str = "DriveCommand", counter: int = 4) -> can.Message:
    return codec.encode(name, valid_signals(codec, name), counter)


def reject(codec: Codec, msg, **kw) -> FrameRejected:
    with pytest.raises(FrameRejected) as err:
        codec.decode(msg, **kw)
    return err.value


@pytest.mark.parametrize("frame_id,extended", [(0x7FF, False), (0x101, False), (0x000, False),
                                               (0x100, True), (0x1ABCDEF0, True)])
def test_unknown_id(codec, frame_id, extended):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, data=good_frame(codec).data)
    err = reject(codec, msg)
    assert err.reason is R.UNKNOWN_ID and err.frame_id == frame_id


@pytest.mark.parametrize("length", [0, 1, 7])
def test_wrong_dlc(codec, length):
    data = good_frame(codec).data[:length]
    err = reject(codec, can.Message(arbitration_id=0x100, is_extended_id=False, data=data))
    assert err.reason is R.WRONG_DLC and "DLC" in err.detail


def test_wrong_dlc_when_dlc_and_data_disagree(codec):
    data = good_frame(codec).data
    assert reject(codec, can.Message(arbitration_id=0x100, is_extended_id=False, dlc=8,
                                     data=data[:7])).reason is R.WRONG_DLC
    assert reject(codec, can.Message(arbitration_id=0x100, is_extended_id=False, dlc=7,
                                     data=data)).reason is R.WRONG_DLC


@pytest.mark.parametrize("name", NAMES)
def test_every_single_bit_flip_is_a_crc_error(codec, name):
    good = good_frame(codec, name)
    for bit in range(64):
        data = bytearray(good.data)
        data[bit // 8] ^= 1 << (bit % 8)
        err = reject(codec, can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                                        data=bytes(data)))
        assert err.reason is R.CRC_ERROR, bit


@pytest.mark.parametrize("name,other", [(a, b) for a in NAMES for b in NAMES if a != b])
def test_data_id_is_in_the_crc_same_payload_other_id(codec, name, other):
    """A valid frame of `name` arriving under `other`'s identifier fails the CRC (never a range
    or decode reason first), for every pair: the data ID is really in the CRC."""
    good = good_frame(codec, name)
    msg = can.Message(arbitration_id=codec.frame_id(other), is_extended_id=False, data=good.data)
    assert reject(codec, msg).reason is R.CRC_ERROR


@settings(max_examples=100, deadline=None)
@given(signals=signals_strategy("DriveCommand"), counter=st.integers(0, 14))
def test_drive_command_payload_relabelled_as_ecu_control_fails(signals, counter):
    good = CODEC.encode("DriveCommand", signals, counter)
    msg = can.Message(arbitration_id=0x140, is_extended_id=False, data=good.data)
    with pytest.raises(FrameRejected) as err:
        CODEC.decode(msg)
    assert err.value.reason is R.CRC_ERROR


def test_frame_built_with_another_data_id_fails(codec):
    raw = {"TargetSpeed": 1000, "SteeringAngle": 0, "Behavior": 0, "Blend": 0}
    assert codec.decode(craft(codec, "DriveCommand", raw)).signals["TargetSpeed"] == pytest.approx(1.0)
    for other in NAMES[1:]:
        bad = craft(codec, "DriveCommand", raw, data_id=codec.data_id(other))
        assert reject(codec, bad).reason is R.CRC_ERROR


def test_check_crc_false_reports_instead_of_raising(codec):
    good = good_frame(codec)
    data = bytearray(good.data)
    data[0] ^= 0xFF
    d = codec.decode(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(data)),
                     check_crc=False)
    assert isinstance(d, Decoded) and d.crc_ok is False and d.counter == 4
    assert codec.decode(good, check_crc=False).crc_ok is True


def _out_of_range_cases():
    """Every signal that has raw values outside its DBC range, just outside at both ends."""
    for name in NAMES:
        for sig, (start, length, signed, scale) in LAYOUT[name][2].items():
            if sig.endswith("_CRC"):
                continue
            if sig.endswith("_Counter"):
                yield pytest.param(name, sig, 15, id=f"{sig}-15")
                continue
            lo, hi = CODEC.limits(sig)
            raw_lo, raw_hi = round(lo / scale), round(hi / scale)
            bit_lo, bit_hi = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)
            if raw_hi < bit_hi:
                yield pytest.param(name, sig, raw_hi + 1, id=f"{sig}-above")
                yield pytest.param(name, sig, bit_hi, id=f"{sig}-bitmax")
            if raw_lo > bit_lo:
                yield pytest.param(name, sig, raw_lo - 1, id=f"{sig}-below")


@pytest.mark.parametrize("name,signal,raw", list(_out_of_range_cases()))
def test_out_of_range(codec, name, signal, raw):
    base = {s: raw_of(name, s, codec.limits(s)[0]) for s in codec.signal_names(name)}
    counter = raw if signal.endswith("_Counter") else 0
    if not signal.endswith("_Counter"):
        base[signal] = raw
    err = reject(codec, craft(codec, name, base, counter=counter))
    assert err.reason is R.OUT_OF_RANGE and signal in err.detail


def test_out_of_range_cases_cover_the_brief():
    ids = {p.id for p in _out_of_range_cases()}
    for case in ["TargetSpeed-above", "SteeringAngle-above", "SteeringAngle-below", "Behavior-above",
                 "Blend-above", "DriveCommand_Counter-15", "Speed-below", "YawRate-above",
                 "MeasuredSteeringAngle-below", "EcuState-above", "RejectReason-above", "ClockMode-above"]:
        assert case in ids


@pytest.mark.parametrize("kind", ["error", "remote", "fd"])
def test_special_frames_are_decode_errors(codec, kind):
    data = good_frame(codec).data
    msg = {"error": can.Message(is_error_frame=True, data=data),
           "remote": can.Message(arbitration_id=0x100, is_extended_id=False, is_remote_frame=True, dlc=8),
           "fd": can.Message(arbitration_id=0x100, is_extended_id=False, is_fd=True, data=data)}[kind]
    assert reject(codec, msg).reason is R.DECODE_ERROR


@pytest.mark.parametrize("thing", [None, object(), b"\x00" * 8, "frame", 42])
def test_garbage_objects_are_decode_errors_never_other_exceptions(codec, thing):
    assert reject(codec, thing).reason is R.DECODE_ERROR


@settings(max_examples=500, deadline=None)
@given(frame_id=st.one_of(st.sampled_from([0x100, 0x110, 0x120, 0x130, 0x140]), st.integers(0, 0x7FF)),
       data=st.binary(min_size=0, max_size=8))
def test_fuzz_decode_only_raises_frame_rejected(frame_id, data):
    msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=data)
    try:
        d = CODEC.decode(msg)
    except FrameRejected as err:
        assert isinstance(err.reason, RejectReason)
        return
    for s, v in d.signals.items():  # whatever passes is within the DBC ranges
        lo, hi = CODEC.limits(s)
        assert lo - 1e-9 <= v <= hi + 1e-9


@settings(max_examples=300, deadline=None)
@given(frame_id=st.sampled_from([0x100, 0x110, 0x120, 0x130, 0x140]), data=st.binary(min_size=8, max_size=8))
def test_fuzz_with_fixed_crc_is_accepted_or_out_of_range(frame_id, data):
    """Random payloads with a correct CRC: decoded within range, or OUT_OF_RANGE, nothing else."""
    name = CODEC.name_of(frame_id)
    data = bytearray(data)
    data[1] = (data[1] & 0xF0) | (data[1] & 0x0F) % 15  # a valid counter
    data[0] = e2e_crc(CODEC.data_id(name), bytes(data))
    msg = can.Message(arbitration_id=frame_id, is_extended_id=False, data=bytes(data))
    try:
        d = CODEC.decode(msg)
    except FrameRejected as err:
        assert err.reason is R.OUT_OF_RANGE
        return
    assert d.crc_ok and d.name == name


def test_reject_reason_for_e2e_status():
    assert reject_reason_for(E2EStatus.REPEATED) is R.REPEATED
    assert reject_reason_for(E2EStatus.WRONG_SEQUENCE) is R.WRONG_SEQUENCE
    assert reject_reason_for(E2EStatus.ERROR) is R.CRC_ERROR
    for ok in (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.NO_DATA):
        assert reject_reason_for(ok) is None


# ---------------------------------------------------------------------------------- malformed DBC

DBC_TEXT = DEFAULT_DBC_PATH.read_text(encoding="utf-8")


def write_variant(tmp_path, old: str, new: str):
    assert old in DBC_TEXT
    path = tmp_path / "variant.dbc"
    path.write_text(DBC_TEXT.replace(old, new, 1), encoding="utf-8")
    return path, DBC_TEXT[:DBC_TEXT.index(old)].count("\n") + 1


def test_syntax_error_names_file_and_line(tmp_path):
    path, line = write_variant(tmp_path, " SG_ Blend : 48|8@1+", " SG_ Blend : 48|8@1x")
    with pytest.raises(DbcError) as err:
        Codec(path)
    assert err.value.line == line
    assert f"variant.dbc:{line}:" in str(err.value) and f"line {line}" in str(err.value)


def test_overlapping_signals_name_the_message_line(tmp_path):
    path, _ = write_variant(tmp_path, " SG_ Blend : 48|8@1+", " SG_ Blend : 40|8@1+")
    with pytest.raises(DbcError, match="overlapping") as err:
        Codec(path)
    assert err.value.line == DBC_TEXT[:DBC_TEXT.index("BO_ 256 DriveCommand")].count("\n") + 1


@pytest.mark.parametrize("old,new,why", [
    ('BA_ "E2EDataID" BO_ 272 23298;', 'BA_ "E2EDataID" BO_ 272 23297;', "already used by DriveCommand"),
    ('BA_ "E2EDataID" BO_ 320 23301;', '', "E2EDataID must be set"),
    ("DriveCommand_Counter : 8|4@1+ (1,0) [0|14]", "DriveCommand_Counter : 8|4@1+ (1,0) [0|15]",
     "DriveCommand_Counter must be"),
    ("Blend : 48|8@1+ (0.005,0) [0|1]", "Blend : 48|8@1+ (0.005,0) [0|2]", "cannot hold"),
    ("Blend : 48|8@1+ (0.005,0) [0|1]", "Blend : 48|8@1+ (0.005,0) [0|0.9993]", "whole number of steps"),
    ("Blend : 48|8@1+", "Blend : 48|8@0+", "little-endian"),
    (" SG_ EcuControl_CRC :", " SG_ EcuControl_Crc :", "EcuControl_CRC is missing"),
    ("EcuControl_Counter : 8|4@1+", "EcuControl_Counter : 16|4@1+", "low nibble of the byte after EcuControl_CRC"),
])
def test_rule_breaking_dbc_is_a_dbc_error(tmp_path, old, new, why):
    path, _ = write_variant(tmp_path, old, new)
    with pytest.raises(DbcError, match=why) as err:
        Codec(path)
    assert "variant.dbc" in str(err.value)


def test_rule_error_points_at_the_signal_line(tmp_path):
    path, line = write_variant(tmp_path, " SG_ Blend : 48|8@1+ (0.005,0) [0|1]",
                               " SG_ Blend : 48|8@1+ (0.005,0) [0|2]")
    with pytest.raises(DbcError) as err:
        Codec(path)
    assert err.value.line == line


def test_missing_file_is_a_dbc_error(tmp_path):
    with pytest.raises(DbcError, match="cannot read"):
        Codec(tmp_path / "absent.dbc")


# ---------------------------------------------------------------------------------- loading for a node

ECU_RECEIVES = {"DriveCommand": {"TargetSpeed": None, "Behavior": None}, "VehicleState": {"Cycle": None}}
ECU_SENDS = {"EcuStatus": {"EcuState": EcuState, "FaultFlags": FaultFlag, "RejectReason": RejectReason,
                           "RejectCount": None}}


def test_load_codec_checks_what_the_node_uses(tmp_path):
    assert load_codec(receives=ECU_RECEIVES, sends=ECU_SENDS).path == DEFAULT_DBC_PATH
    path, line = write_variant(tmp_path, " SG_ RejectReason : 24|8@1+ (1,0) [0|7]",
                               " SG_ RejectReason : 24|8@1+ (1,0) [0|6]")
    with pytest.raises(DbcError, match="cannot carry RejectReason 7") as err:
        load_codec(path, sends=ECU_SENDS)
    assert err.value.line == line
    path, line = write_variant(tmp_path, " SG_ Behavior : 12|4@1+ (1,0) [0|5]", " SG_ Behavior : 12|4@1+ (1,0) [0|7]")
    with pytest.raises(DbcError, match="allows 6, which is no Behavior") as err:
        load_codec(path, receives={"DriveCommand": {"Behavior": Behavior}})
    assert err.value.line == line
    with pytest.raises(DbcError, match="no message Nope"):
        load_codec(receives={"Nope": {}})
    with pytest.raises(DbcError, match="no signal Speed") as err:
        load_codec(receives={"DriveCommand": {"Speed": None}})
    assert err.value.line == DBC_TEXT[:DBC_TEXT.index("BO_ 256 DriveCommand")].count("\n") + 1
    with pytest.raises(DbcError, match="signal EcuState, FaultFlags, RejectCount the sender cannot fill"):
        load_codec(sends={"EcuStatus": {"RejectReason": RejectReason}})


@pytest.mark.parametrize("changes,why", [
    ([('BA_DEF_ BO_  "E2EDataID" INT 0 65535;', 'BA_DEF_ BO_  "E2EDataID" STRING;'),
      ('BA_ "E2EDataID" BO_ 256 23297;', 'BA_ "E2EDataID" BO_ 256 "x";')], "cannot use the DBC: ValueError"),
    ([(" SG_ Blend : 48|8@1+ (0.005,0)", " SG_ Blend : 48|8@1+ (0,0)")], "cannot use the DBC: ZeroDivisionError"),
])
def test_any_dbc_cantools_takes_but_the_codec_cannot_use_is_a_dbc_error(tmp_path, changes, why):
    text = DBC_TEXT
    for old, new in changes:
        assert old in text
        text = text.replace(old, new, 1)
    path = tmp_path / "variant.dbc"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(DbcError, match=why) as err:
        Codec(path)
    assert "\n" not in str(err.value) and "variant.dbc" in str(err.value)


def test_a_multi_line_parser_message_becomes_one_line_with_its_line(tmp_path):
    start, end = DBC_TEXT.index("BO_ 304 EcuStatus"), DBC_TEXT.index("BO_ 320 EcuControl")
    path = tmp_path / "no_status.dbc"
    path.write_text(DBC_TEXT[:start] + DBC_TEXT[end:], encoding="utf-8")  # its VAL_ lines stay
    with pytest.raises(DbcError, match="unused VAL_ entries") as err:
        Codec(path)
    assert "\n" not in str(err.value)
    assert err.value.line == (DBC_TEXT[:start] + DBC_TEXT[end:]).split("\n").index(
        next(l for l in DBC_TEXT.split("\n") if l.startswith("VAL_ 304 EcuState"))) + 1


def test_every_truncation_of_the_dbc_is_a_dbc_error_or_a_usable_codec(tmp_path):
    """A file cut anywhere: one DbcError naming the file (a hint when it ends mid-line), or a DBC
    that loads; never another exception."""
    outcomes = {"error": 0, "loads": 0}
    path = tmp_path / "cut.dbc"
    for n in range(0, len(DBC_TEXT), 37):
        path.write_text(DBC_TEXT[:n], encoding="utf-8")
        try:
            load_codec(path, receives=ECU_RECEIVES, sends=ECU_SENDS)
            outcomes["loads"] += 1
        except DbcError as exc:
            assert str(exc).startswith(str(path)) and "\n" not in str(exc), exc
            if n and DBC_TEXT[n - 1] != "\n":
                assert "truncated?" in str(exc)
            outcomes["error"] += 1
    assert outcomes["error"] > 300


# The bad DBCs of issue 12.9, each as a change of the shipped one (None: the file does not exist).
BAD_DBCS = {
    "syntax": (" SG_ Blend : 48|8@1+", " SG_ Blend : 48|8@1x"),
    "truncated": None,
    "big-endian": ("Blend : 48|8@1+", "Blend : 48|8@0+"),
    "counter-range": ("DriveCommand_Counter : 8|4@1+ (1,0) [0|14]", "DriveCommand_Counter : 8|4@1+ (1,0) [0|15]"),
    "missing": None,
    "multi-line": None,
}
# What only the ECU cannot run on (every other entry point takes any DBC of the bench's rules).
BAD_FOR_THE_ECU = {
    "old-reasons": (" SG_ RejectReason : 24|8@1+ (1,0) [0|7]", " SG_ RejectReason : 24|8@1+ (1,0) [0|6]"),
    "no-tick": ('BA_ "GenMsgCycleTime" BO_ 288 10;', 'BA_ "GenMsgCycleTime" BO_ 288 0;'),
    "watchdog": ('BA_ "WatchdogCycles" BO_ 256 5;', 'BA_ "WatchdogCycles" BO_ 256 9;'),
}


def _bad_dbc(tmp_path, kind: str):
    """(path, the line the message must name or None)."""
    path = tmp_path / f"{kind}.dbc"
    change = {**BAD_DBCS, **BAD_FOR_THE_ECU}[kind]
    if kind == "truncated":
        path.write_text(DBC_TEXT[:DBC_TEXT.index(' "" COMMAND_CENTRE\n\n\nCM_ "')], encoding="utf-8")
        return path, None
    if kind == "multi-line":
        start, end = DBC_TEXT.index("BO_ 304 EcuStatus"), DBC_TEXT.index("BO_ 320 EcuControl")
        text = DBC_TEXT[:start] + DBC_TEXT[end:]
        path.write_text(text, encoding="utf-8")
        return path, text[:text.index("VAL_ 304 EcuState")].count("\n") + 1
    if change is None:
        return path, None
    variant, line = write_variant(tmp_path, *change)
    variant.rename(path)
    return path, line if kind not in ("no-tick", "watchdog") else DBC_TEXT.split("\n").index(change[0]) + 1


def _one_line_exit_2(cmd: list[str], path, line) -> str:
    proc = subprocess.run([sys.executable, *cmd], capture_output=True, text=True, timeout=60,
                          cwd=DEFAULT_DBC_PATH.parent.parent)
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, proc.stdout, err)
    assert "Traceback" not in proc.stderr and len(err.splitlines()) == 1, err
    assert str(path) + (f":{line}:" if line else ":") in err, err
    return err


@pytest.mark.parametrize("kind", sorted(BAD_DBCS))
@pytest.mark.parametrize("entry", ["bench.ecu.emulator", "can_dbc.generate_c"])
def test_every_entry_point_taking_a_dbc_says_what_is_wrong_in_one_line(tmp_path, entry, kind):
    path, line = _bad_dbc(tmp_path, kind)
    extra = ["--out", str(tmp_path / "out")] if entry == "can_dbc.generate_c" else []
    err = _one_line_exit_2(["-m", entry, "--dbc", str(path), *extra], path, line)
    assert err.startswith("actuator_emulator: " if entry == "bench.ecu.emulator" else "generate_c: ")


@pytest.mark.parametrize("kind", sorted(BAD_FOR_THE_ECU))
def test_the_emulator_refuses_a_dbc_it_cannot_run_on_in_one_line(tmp_path, kind):
    path, line = _bad_dbc(tmp_path, kind)
    _one_line_exit_2(["-m", "bench.ecu.emulator", "--dbc", str(path)], path, line)
