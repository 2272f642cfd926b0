"""The typed message classes (`can_dbc.messages`) against the DBC, and the codec's raw path.

Every class is one DBC message, field for signal; round trips through the codec are exact; the
enums are the value tables (and equal the selector's mirrors); a DBC the classes do not follow is
a `DbcError` naming the file and line, also at import; `Codec.encode_raw` builds the frames no valid
sender builds (out-of-range raw values, counter 15, another message's data ID) through the DBC.
"""

from __future__ import annotations

import dataclasses
import enum
import shutil
import subprocess
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_dbc import DEFAULT_DBC_PATH, Codec, DbcError, EncodeError, FrameRejected, RejectReason, load_codec
from can_dbc import messages as dbc
from can_dbc.e2e import COUNTER_MODULUS

CODEC = Codec()
DBC_TEXT = DEFAULT_DBC_PATH.read_text(encoding="utf-8")


def test_one_class_per_message_one_field_per_signal():
    assert set(dbc.MESSAGES) == set(CODEC.message_names())
    for name, cls in dbc.MESSAGES.items():
        assert cls.NAME == name
        assert list(cls.SIGNALS.values()) == list(CODEC.signal_names(name))  # declared in DBC order
        assert [f.name for f in dataclasses.fields(cls)] == list(cls.SIGNALS)
        assert dataclasses.fields(cls) and cls.__dataclass_params__.frozen


def _raw_frames():
    """A strategy of (class, raw values) over every message, raw values within the DBC ranges."""
    def one(cls):
        return st.fixed_dictionaries({sig: st.integers(*CODEC.raw_limits(sig)) for sig in cls.SIGNALS.values()}
                                     ).map(lambda raw, cls=cls: (cls, raw))
    return st.one_of(*(one(cls) for cls in dbc.MESSAGES.values()))


@settings(max_examples=400, deadline=None)
@given(_raw_frames(), st.integers(0, COUNTER_MODULUS - 1))
def test_round_trips_through_the_codec_are_exact(frame_raw, counter):
    cls, raw = frame_raw
    frame = cls.from_signals({sig: CODEC.to_physical(sig, r) for sig, r in raw.items()})
    msg = frame.encode(CODEC, counter)
    decoded = CODEC.decode(msg)
    assert decoded.counter == counter
    assert cls.from_decoded(decoded) == frame == dbc.from_decoded(decoded)
    assert frame.to_signals() == decoded.signals
    assert frame.to_raw(CODEC) == raw
    assert bytes(CODEC.encode_raw(cls.NAME, raw, counter).data) == bytes(msg.data)  # one packing, two paths
    for f, kind in cls.KINDS.items():
        value = getattr(frame, f)
        assert type(value) is kind, (cls.NAME, f, type(value))


def test_enums_are_the_value_tables_and_the_selectors_mirrors():
    from selector import route_requests
    from selector.behaviors import Behavior

    for ours, theirs in ((dbc.Behavior, Behavior), (dbc.RouteState, route_requests.RouteState),
                         (dbc.RequestResult, route_requests.RequestResult),
                         (dbc.RouteRejectReason, route_requests.RouteRejectReason)):
        assert [(m.name, int(m)) for m in ours] == [(m.name, int(m)) for m in theirs]
    for cls in dbc.MESSAGES.values():
        for f, sig in cls.SIGNALS.items():
            kind = cls.KINDS[f]
            if isinstance(kind, type) and issubclass(kind, enum.Enum):
                table = {int(m): m.name for m in kind if int(m)} | {0: kind(0).name}
                assert CODEC.choices(sig) == table, sig
            else:
                assert CODEC.choices(sig) == {}, sig


def test_enum_fields_take_a_mirror_enum_or_an_int_and_refuse_anything_else():
    from selector.behaviors import Behavior

    frame = dbc.DriveCommand(behavior=Behavior.STOP, target_speed=0.0, steering_angle=0.0, blend=0.0)
    assert type(frame.behavior) is dbc.Behavior and frame.behavior is dbc.Behavior.STOP
    assert dbc.EcuStatus(1, 5, 7, 0).fault_flags == dbc.FaultFlag.WATCHDOG | dbc.FaultFlag.E2E_ERROR
    with pytest.raises(ValueError):
        dbc.DriveCommand(behavior=9, target_speed=0.0, steering_angle=0.0, blend=0.0)
    with pytest.raises(ValueError, match="a VehicleState frame is no DriveCommand"):
        dbc.DriveCommand.from_decoded(CODEC.decode(dbc.VehicleState(0, 0.0, 0.0, 0.0).encode(CODEC, 0)))


def test_clipped_clamps_scaled_fields_only_and_keeps_nan():
    frame = dbc.VehicleState(cycle=300, speed=9.0, yaw_rate=-99.0, measured_steering_angle=0.1).clipped(CODEC)
    assert (frame.cycle, frame.speed, frame.yaw_rate, frame.measured_steering_angle) == (300, 4, -16, 0.1)
    nan = dbc.DriveCommand(0, float("nan"), 0.0, 0.0).clipped(CODEC)
    with pytest.raises(EncodeError, match="TargetSpeed: nan is not finite"):
        nan.encode(CODEC, 0)


def test_node_use_is_what_load_codec_checks():
    from bench.ecu.logic import ActuatorEcu

    use = dbc.node_use(dbc.EcuStatus)
    assert use == {"EcuStatus": {"EcuState": dbc.EcuState, "FaultFlags": dbc.FaultFlag,
                                 "RejectReason": dbc.RejectReason, "RejectCount": None}}
    assert ActuatorEcu.RECEIVES == dbc.node_use(dbc.DriveCommand, dbc.VehicleState, dbc.EcuControl)
    load_codec(receives=ActuatorEcu.RECEIVES, sends=ActuatorEcu.SENDS)


# ----------------------------------------------------------------------------- a DBC the classes do not follow


def _variant(tmp_path, *changes: tuple[str, str]):
    text = DBC_TEXT
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new, 1)
    path = tmp_path / "variant.dbc"
    path.write_text(text, encoding="utf-8")
    return path, text


def _line_of(text: str, start: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), start=1) if line.startswith(start))


EXTRA_MESSAGE = ('BO_ 337 RouteStatus: 8 PILOT',
                 'BO_ 338 Extra: 8 PILOT\n SG_ Extra_CRC : 0|8@1+ (1,0) [0|255] "" COMMAND_CENTRE\n'
                 ' SG_ Extra_Counter : 8|4@1+ (1,0) [0|14] "" COMMAND_CENTRE\n\nBO_ 337 RouteStatus: 8 PILOT')


@pytest.mark.parametrize("changes,why,line_start", [
    ([(" SG_ TargetSpeed :", " SG_ TargetVelocity :")],
     "message DriveCommand: signals Behavior, TargetVelocity", "BO_ 256 DriveCommand"),
    ([(' SG_ Blend : 48|8@1+ (0.005,0) [0|1] "" ACTUATOR_ECU',
       ' SG_ Blend : 48|8@1+ (0.005,0) [0|1] "" ACTUATOR_ECU\n SG_ Spare : 56|8@1+ (1,0) [0|255] "" ACTUATOR_ECU')],
     "message DriveCommand: signals", "BO_ 256 DriveCommand"),
    ([(" SG_ Behavior : 12|4@1+ (1,0) [0|5]", " SG_ Behavior : 12|4@1+ (1,0) [0|6]")],
     r"signal DriveCommand.Behavior: range \[0\|6\] holds values no Behavior names", " SG_ Behavior :"),
    ([('5 "GOAL_IN_MANOEUVRE" ;', '5 "IN_MANOEUVRE" ;')],
     "signal RouteStatus.RouteRejectReason: value table", " SG_ RouteRejectReason :"),
    ([(" SG_ Cycle : 12|8@1+ (1,0) [0|255]", " SG_ Cycle : 12|8@1+ (2,0) [0|510]")],
     "signal VehicleState.Cycle: a scaled signal, declared int", " SG_ Cycle :"),
    ([('VAL_ 320 ArmRequest 0 "NO_REQUEST" 1 "ARM" ;\n', '')],
     "signal EcuControl.ArmRequest: has no value table, declared ArmRequest", " SG_ ArmRequest :"),
    ([(" SG_ CycleEcho : 16|8@1+ (1,0) [0|255]", " SG_ CycleEcho : 16|8@1+ (1,0) [0|127]")],
     r"signal ActuatorCommand.CycleEcho: range must be \[0\|255\]", " SG_ CycleEcho :"),
    ([EXTRA_MESSAGE, ('BA_ "E2EDataID" BO_ 337 23303;', 'BA_ "E2EDataID" BO_ 337 23303;\nBA_ "E2EDataID" BO_ 338 23304;')],
     "the DBC's messages .* are not can_dbc.messages'", None),
])
def test_a_dbc_the_classes_do_not_follow_is_a_dbc_error_at_its_line(tmp_path, changes, why, line_start):
    path, text = _variant(tmp_path, *changes)
    codec = Codec(path)  # the bench's rules hold: only the classes disagree
    with pytest.raises(DbcError, match=why) as err:
        dbc.check_against(codec)
    assert str(err.value).startswith(str(path))
    if line_start is not None:
        assert err.value.line == _line_of(text, line_start)


def test_the_check_runs_when_the_module_is_imported(tmp_path):
    """A DBC changed in the repository without the classes: `import can_dbc` fails, naming it."""
    shutil.copytree(DEFAULT_DBC_PATH.parent, tmp_path / "can_dbc", ignore=shutil.ignore_patterns("__pycache__"))
    dbc_path = tmp_path / "can_dbc" / DEFAULT_DBC_PATH.name
    dbc_path.write_text(DBC_TEXT.replace(" SG_ TargetSpeed :", " SG_ TargetVelocity :", 1), encoding="utf-8")
    proc = subprocess.run([sys.executable, "-c", "import can_dbc"], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("can_dbc.codec_types.DbcError: ") and f"{dbc_path}:{_line_of(DBC_TEXT, 'BO_ 256')}:" in last
    assert "TargetVelocity" in last


# ----------------------------------------------------------------------------- the codec's raw path


def test_raw_values_by_the_dbc_scale():
    sig = dbc.DriveCommand.signal("target_speed")
    assert sig == "TargetSpeed"
    assert CODEC.raw_limits(sig) == (0, 4000) and CODEC.to_raw(sig, 1.2) == 1200
    assert CODEC.to_physical(sig, 4500) == pytest.approx(4.5)
    steer = dbc.DriveCommand.signal("steering_angle")
    assert CODEC.raw_limits(steer) == (-6000, 6000) and CODEC.to_raw(steer, -0.5) == -5000
    assert CODEC.is_integer("Cycle") and not CODEC.is_integer(steer)
    with pytest.raises(KeyError):
        CODEC.raw_limits("Nope")


def test_encode_raw_builds_what_a_receiver_must_reject():
    bad = dbc.DriveCommand(0, 0.0, -0.5, 0.0)
    raw = bad.to_raw(CODEC)
    over = {**raw, "TargetSpeed": CODEC.raw_limits("TargetSpeed")[1] + 500}
    with pytest.raises(FrameRejected) as rej:
        CODEC.decode(CODEC.encode_raw("DriveCommand", over, 3))
    assert rej.value.reason is RejectReason.OUT_OF_RANGE and "TargetSpeed: 4.5 m/s (raw 4500)" in rej.value.detail
    with pytest.raises(FrameRejected) as rej:
        CODEC.decode(CODEC.encode_raw("DriveCommand", raw, COUNTER_MODULUS))  # counter 15: reserved
    assert rej.value.reason is RejectReason.OUT_OF_RANGE and "Counter: 15" in rej.value.detail
    other = CODEC.encode_raw("DriveCommand", raw, 3, data_id=CODEC.data_id("VehicleState"))
    with pytest.raises(FrameRejected) as rej:
        CODEC.decode(other)
    assert rej.value.reason is RejectReason.CRC_ERROR
    assert CODEC.decode(other, check_crc=False).signals == bad.to_signals()  # only the CRC is off


@pytest.mark.parametrize("raw,counter,why", [
    ({"Behavior": 0, "TargetSpeed": 1 << 16, "SteeringAngle": 0, "Blend": 0}, 0, "TargetSpeed: raw 65536"),
    ({"Behavior": 0, "TargetSpeed": 0, "SteeringAngle": -(1 << 15) - 1, "Blend": 0}, 0, "SteeringAngle: raw"),
    ({"Behavior": 0, "TargetSpeed": 0.5, "SteeringAngle": 0, "Blend": 0}, 0, "TargetSpeed: raw 0.5"),
    ({"Behavior": 0, "TargetSpeed": 0, "SteeringAngle": 0, "Blend": 0}, 16, "DriveCommand_Counter: raw 16"),
    ({"Behavior": 0, "TargetSpeed": 0, "SteeringAngle": 0}, 0, "got Behavior, TargetSpeed, SteeringAngle$"),
    ({"Behavior": 0, "TargetSpeed": 0, "SteeringAngle": 0, "Blend": 0, "Speed": 0}, 0, "got .*, Speed$"),
])
def test_encode_raw_refuses_what_the_frame_cannot_carry(raw, counter, why):
    with pytest.raises(EncodeError, match=why):
        CODEC.encode_raw("DriveCommand", raw, counter)


def test_the_emulator_refuses_a_dbc_without_a_field_of_its_classes(tmp_path):
    """`--dbc FILE` is checked for every field of the messages the ECU uses (`node_use`): before,
    VehicleState without YawRate passed (the ECU did not read it)."""
    path, text = _variant(tmp_path, (" SG_ YawRate :", " SG_ YawVelocity :"))
    proc = subprocess.run([sys.executable, "-m", "bench.ecu.emulator", "--dbc", str(path)], capture_output=True,
                          text=True, timeout=60, cwd=DEFAULT_DBC_PATH.parent.parent)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == (f"actuator_emulator: {path}:{_line_of(text, 'BO_ 272 VehicleState')}: "
                                   "message VehicleState: no signal YawRate")
