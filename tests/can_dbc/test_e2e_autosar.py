"""The bench's E2E protection against an independent implementation of AUTOSAR E2E Profile 11:
autosar-e2e (PyPI, a test-only dependency: its C code of E2E_P11Protect / E2E_P11Check's CRC,
counter-range and data ID part), data ID mode BOTH, the header where the DBC puts it.

autosar-e2e has no receiver state (its check says whether a frame's CRC and counter are valid), so
the counter verdicts come from `SpecifiedReceiver`: E2E_P11Check's sequence rules as the AUTOSAR E2E
protocol specification states them, on top of autosar-e2e's check. Both directions are tried:
frames our codec and the bench's senders build are accepted by autosar-e2e, frames autosar-e2e
protects are accepted by our codec and `E2EChecker`; and both receivers give the same verdict on
the same streams (in sequence across the wrap, repeated, jumps, another data ID, every flipped bit,
counter 15).
"""

from __future__ import annotations

import ast
import random
from pathlib import Path

import can
import e2e  # autosar-e2e
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_dbc import messages as dbc
from can_dbc.codec import Codec, FrameRejected, RejectReason
from can_dbc.e2e import PROFILE_TEXT, E2EChecker, E2EStatus, RollingCounter
from selector.behaviors import Behavior
from selector.command import DriveCommand

from bench.nodes.ecu_link import InProcessEcu
from bench.nodes.route_link import CommandCentreNode
from bench.plant.signals import PlantState
from selector.route_requests import RouteRequest

CODEC = Codec()
NAMES = CODEC.message_names()
S = E2EStatus
BOTH = e2e.p11.E2E_P11_DATAID_BOTH


def autosar_check(name: str, data: bytes, data_id: int | None = None) -> bool:
    """autosar-e2e's e2e_p11_check of a frame of `name` (its data ID unless another is given)."""
    return e2e.p11.e2e_p11_check(bytearray(data), CODEC.data_id(name) if data_id is None else data_id,
                                 data_id_mode=BOTH, offset=CODEC.e2e_header_byte(name))


def autosar_protect(name: str, data: bytes, increment_counter: bool) -> bytes:
    buf = bytearray(data)
    e2e.p11.e2e_p11_protect(buf, CODEC.data_id(name), data_id_mode=BOTH, offset=CODEC.e2e_header_byte(name),
                            increment_counter=increment_counter)
    return bytes(buf)


class SpecifiedReceiver:
    """E2E_P11Check for one message, as specified: E2E_P11CheckInit sets Counter to 0xE; a frame that
    fails the CRC / counter-range check (here autosar-e2e's) is ERROR and changes nothing; else
    DeltaCounter = ReceivedCounter - Counter, plus 15 if negative: 0 REPEATED, 1 OK, up to
    MaxDeltaCounter OKSOMELOST, more WRONGSEQUENCE; Counter = ReceivedCounter."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.max_delta = CODEC.max_delta_counter(name)
        self.counter = 0xE

    def check(self, data: bytes) -> E2EStatus:
        if len(data) != 8 or not autosar_check(self.name, data):
            return S.ERROR
        received = data[CODEC.e2e_header_byte(self.name) + 1] & 0x0F
        delta = received - self.counter if received >= self.counter else 0xE + received - self.counter + 1
        self.counter = received
        if delta == 0:
            return S.REPEATED
        if delta == 1:
            return S.OK
        return S.OK_SOME_LOST if delta <= self.max_delta else S.WRONG_SEQUENCE


class BenchReceiver:
    """The bench's receiver of one message: the codec's checks, then `E2EChecker` (every receiver in
    the bench, the ECU's included, goes this way). A frame the codec rejects is an E2E ERROR here;
    `reasons` keeps what the bench counts it as."""

    def __init__(self, name: str) -> None:
        self.checker = E2EChecker(CODEC.max_delta_counter(name))
        self.frame_id = CODEC.frame_id(name)
        self.reasons: list[RejectReason | None] = []

    def check(self, data: bytes) -> E2EStatus:
        try:
            decoded = CODEC.decode(can.Message(arbitration_id=self.frame_id, is_extended_id=False, dlc=len(data),
                                               data=data))
        except FrameRejected as rejected:
            self.reasons.append(rejected.reason)
            return S.ERROR
        self.reasons.append(None)
        return self.checker.check(decoded.counter, decoded.crc_ok)


def both_verdicts(name: str, frames: list[bytes]) -> tuple[list[E2EStatus], list[E2EStatus]]:
    ours, theirs = BenchReceiver(name), SpecifiedReceiver(name)
    return [ours.check(f) for f in frames], [theirs.check(f) for f in frames]


@st.composite
def payloads(draw, name: str) -> dict[str, int | float]:
    """Valid physical values of every payload signal of `name` (raw steps in the DBC range)."""
    return {sig: CODEC.to_physical(sig, draw(st.integers(*CODEC.raw_limits(sig)))) for sig in CODEC.signal_names(name)}


def frame_of(name: str, values: dict, counter: int) -> bytes:
    return bytes(CODEC.encode(name, values, counter).data)


# ---------------------------------------------------------------------------------- our frames, their check

def test_the_profile_is_named():
    assert PROFILE_TEXT == "AUTOSAR E2E Profile 11, data ID mode BOTH (variant 11A)"
    assert {CODEC.e2e_header_byte(name) for name in NAMES} == {0}  # CRC byte 0, counter low nibble of byte 1


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=150, deadline=None)
@given(data=st.data(), counter=st.integers(0, 14))
def test_every_message_our_codec_encodes_passes_autosar_e2e(name, data, counter):
    frame = frame_of(name, data.draw(payloads(name)), counter)
    assert autosar_check(name, frame)
    assert autosar_protect(name, frame, increment_counter=False) == frame  # the very bytes it would send
    others = [n for n in NAMES if n != name]
    assert not any(autosar_check(name, frame, CODEC.data_id(o)) for o in others)  # no other message's


def _bench_session() -> list[can.Message]:
    """What the bench's nodes and the ECU put on the bus in 400 lockstep cycles (the ECU logic in
    process): DriveCommand every other cycle, a re-arm request every 20, the command centre's requests and the
    pilot's RouteStatus as their senders build them; every counter wraps several times."""
    link = InProcessEcu(CODEC)
    centre = CommandCentreNode(CODEC)
    route_status = RollingCounter()
    frames: list[can.Message] = []
    for cycle in range(400):
        if cycle % 20 == 10:
            link.arm()  # an EcuControl (re-arm request)
        command = DriveCommand(0.4 + cycle % 7 * 0.1, 0.05 * (cycle % 5 - 2), Behavior(cycle % 6)) if cycle % 2 == 0 \
            else None
        measured = PlantState(t=cycle * 0.01, x=0.0, y=0.0, yaw=0.0, speed=0.1 * (cycle % 9), lateral_speed=0.0,
                              yaw_rate=0.02 * (cycle % 11 - 5), steering_angle=0.01 * (cycle % 13 - 6), wheel_speed=0.0)
        link.actuate(cycle, measured, command)
        if cycle % 10 == 0:
            frames.append(centre.request(RouteRequest(cycle // 10 + 1, (1.0 + cycle / 100, -2.0))))
            frames.append(dbc.RouteStatus(route_state=dbc.RouteState.DRIVING, answered_request_id=cycle // 10,
                                          request_result=dbc.RequestResult.ACCEPTED,
                                          route_reject_reason=dbc.RouteRejectReason.NONE,
                                          distance_to_goal=20.0 - cycle / 20, instructions_left=5 - cycle // 100,
                                          ).encode(CODEC, route_status.next()))
    return link.frames + frames


def test_every_frame_the_bench_and_the_ecu_send_passes_autosar_e2e_and_its_sequence():
    frames = _bench_session()
    by_name: dict[str, list[bytes]] = {}
    for msg in frames:
        by_name.setdefault(CODEC.name_of(msg.arbitration_id), []).append(bytes(msg.data))
    assert sorted(by_name) == sorted(NAMES)  # every message of the DBC
    for name, stream in by_name.items():
        assert len(stream) >= 16, name  # at least one wrap 14 -> 0
        rejected = [f.hex() for f in stream if not autosar_check(name, f)]
        assert not rejected, f"{name}: autosar-e2e rejects {len(rejected)} of {len(stream)}, e.g. {rejected[0]}"
        ours, theirs = both_verdicts(name, stream)
        assert ours == theirs == [S.OK] * len(stream), name


# ---------------------------------------------------------------------------------- their frames, our check

@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_frames_autosar_e2e_protects_pass_our_codec_and_checker(name, data):
    """E2E_P11Protect's counter from 0 (our frame's counter set to 14, then incremented by autosar-e2e)
    over 40 frames: two wraps, every one OK to the bench's receiver, the payload untouched."""
    values = data.draw(payloads(name))
    frame = bytearray(frame_of(name, values, 14))
    rx = BenchReceiver(name)
    for i in range(40):
        frame = bytearray(autosar_protect(name, bytes(frame), increment_counter=True))
        assert rx.check(bytes(frame)) is S.OK, (i, frame.hex())
        decoded = CODEC.decode(can.Message(arbitration_id=CODEC.frame_id(name), is_extended_id=False, dlc=8,
                                           data=bytes(frame)))
        assert decoded.counter == i % 15 and decoded.signals == CODEC.decode(
            CODEC.encode(name, values, i % 15)).signals


@settings(max_examples=400, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.integers(0, 0xFFFF), st.integers(0, 14))
def test_our_crc_is_autosar_e2e_s_for_any_bytes_and_data_id(raw, data_id, counter):
    frame = bytearray(raw)
    frame[1] = frame[1] & 0xF0 | counter
    e2e.p11.e2e_p11_protect(frame, data_id, data_id_mode=BOTH, increment_counter=False)
    from can_dbc.e2e import e2e_crc
    assert frame[0] == e2e_crc(data_id, bytes(frame))


# ---------------------------------------------------------------------------------- the same verdicts

def _drive(counter: int, speed: float = 0.6) -> bytes:
    return frame_of("DriveCommand", {"Behavior": 0, "TargetSpeed": speed, "SteeringAngle": 0.1, "Blend": 0.0}, counter)


def test_both_receivers_agree_on_wrap_repeat_jump_data_id_bit_flips_and_counter_15():
    name = "DriveCommand"
    flipped = bytearray(_drive(5))
    flips = []
    for bit in range(64):
        f = bytearray(flipped)
        f[bit // 8] ^= 1 << bit % 8
        flips.append(bytes(f))
    other_id = bytes(CODEC.encode_raw(name, dbc.DriveCommand(behavior=0, target_speed=0.6, steering_angle=0.1,
                                                             blend=0.0).to_raw(CODEC), 5,
                                      data_id=CODEC.data_id("VehicleState")).data)
    counter_15 = bytes(CODEC.encode_raw(name, dbc.DriveCommand(behavior=0, target_speed=0.6, steering_angle=0.1,
                                                               blend=0.0).to_raw(CODEC), 15).data)
    script = [
        *[(_drive(c), S.OK) for c in range(15)],  # 0 (after the initial 14) .. 14
        (_drive(0), S.OK),  # the wrap 14 -> 0
        (_drive(1), S.OK),
        (_drive(1, 0.9), S.REPEATED),  # the same counter again (new data or not)
        (_drive(2), S.OK),
        (_drive(6), S.WRONG_SEQUENCE),  # 3, 4, 5 lost: delta 4 > E2EMaxDeltaCounter 1; resynchronised
        (_drive(7), S.OK),
        (other_id, S.ERROR),  # counter 5 with VehicleState's data ID in the CRC
        *[(f, S.ERROR) for f in flips],  # every single-bit error of a frame with counter 5
        (counter_15, S.ERROR),  # CRC right, counter 15 invalid
        (_drive(8), S.OK),  # none of the errors moved the counter: 7 -> 8
        (_drive(7), S.WRONG_SEQUENCE),  # back by one: delta 14
        (_drive(8), S.OK),
    ]
    frames, expected = [f for f, _ in script], [s for _, s in script]
    ours, theirs = both_verdicts(name, frames)
    assert ours == expected
    assert theirs == expected
    assert autosar_check(name, other_id, CODEC.data_id("VehicleState"))  # right for the other message
    rx = BenchReceiver(name)
    for f in frames:
        rx.check(f)
    errors = [r for r, s in zip(rx.reasons, expected) if s is S.ERROR]
    # what the bench counts them as: the wrong data ID and every flip a CRC error, counter 15 the
    # DBC's range (OUT_OF_RANGE); to Profile 11 all of them are ERROR
    assert errors == [RejectReason.CRC_ERROR] * 65 + [RejectReason.OUT_OF_RANGE]


def test_both_receivers_agree_where_every_forward_jump_is_new_data():
    """RouteRequest's E2EMaxDeltaCounter 14 (a command centre that may restart)."""
    name = "RouteRequest"
    assert CODEC.max_delta_counter(name) == 14
    frames = [frame_of(name, {"RequestId": i + 1, "GoalX": 1.0, "GoalY": 2.0}, c)
              for i, c in enumerate([3, 4, 4, 12, 11, 11, 0, 14, 14])]
    ours, theirs = both_verdicts(name, frames)
    assert ours == theirs == [S.OK_SOME_LOST, S.OK, S.REPEATED, S.OK_SOME_LOST, S.OK_SOME_LOST, S.REPEATED,
                              S.OK_SOME_LOST, S.OK_SOME_LOST, S.REPEATED]


@pytest.mark.parametrize("name", ["DriveCommand", "VehicleState", "RouteRequest"])
def test_both_receivers_agree_on_random_streams(name):
    """Random counter steps (in order, repeats, jumps, back), bit flips, other data IDs, counter 15
    and short frames, 3,000 frames per message: the same status, frame by frame."""
    rng = random.Random(name)
    values = {sig: CODEC.to_physical(sig, CODEC.raw_limits(sig)[0]) for sig in CODEC.signal_names(name)}
    raw = {sig: CODEC.raw_limits(sig)[1] for sig in CODEC.signal_names(name)}
    frames, counter = [], 14
    for _ in range(3000):
        counter = (counter + rng.choice([1, 1, 1, 1, 0, 2, 3, 5, 14])) % 15
        kind = rng.random()
        if kind < 0.08:
            frame = bytearray(frame_of(name, values, counter))
            frame[rng.randrange(8)] ^= 1 << rng.randrange(8)
        elif kind < 0.12:
            other = rng.choice([n for n in NAMES if n != name])
            frame = CODEC.encode_raw(name, raw, counter, data_id=CODEC.data_id(other)).data
        elif kind < 0.15:
            frame = CODEC.encode_raw(name, raw, 15).data
        elif kind < 0.17:
            frame = frame_of(name, values, counter)[:rng.randint(1, 7)]
        else:
            frame = frame_of(name, values if rng.random() < 0.5 else
                             {s: CODEC.to_physical(s, v) for s, v in raw.items()}, counter)
        frames.append(bytes(frame))
    ours, theirs = both_verdicts(name, frames)
    assert ours == theirs
    max_delta = CODEC.max_delta_counter(name)  # every status the stream can give came up
    assert set(ours) == ({S.OK, S.REPEATED, S.ERROR} | ({S.OK_SOME_LOST} if max_delta > 1 else set())
                         | ({S.WRONG_SEQUENCE} if max_delta < 14 else set()))


def test_the_header_is_where_the_dbc_puts_it(tmp_path):
    """A DBC with EcuControl's CRC in byte 2 and its counter in byte 3: our frames pass autosar-e2e
    with that offset (and not with offset 0), its frames pass our codec."""
    from can_dbc.codec import DEFAULT_DBC_PATH

    text = DEFAULT_DBC_PATH.read_text().replace(" SG_ EcuControl_CRC : 0|8@1+", " SG_ EcuControl_CRC : 16|8@1+") \
        .replace(" SG_ EcuControl_Counter : 8|4@1+", " SG_ EcuControl_Counter : 24|4@1+")
    (tmp_path / "moved.dbc").write_text(text)
    codec = Codec(tmp_path / "moved.dbc")
    data_id = codec.data_id("EcuControl")
    for counter in range(15):
        frame = bytearray(codec.encode("EcuControl", {"ArmRequest": 1, "ClockMode": 0}, counter).data)
        assert frame[3] & 0x0F == counter
        assert e2e.p11.e2e_p11_check(bytearray(frame), data_id, data_id_mode=BOTH, offset=2)
        assert not e2e.p11.e2e_p11_check(bytearray(frame), data_id, data_id_mode=BOTH, offset=0)
        frame[2] = 0
        e2e.p11.e2e_p11_protect(frame, data_id, data_id_mode=BOTH, offset=2, increment_counter=False)
        assert codec.decode(can.Message(arbitration_id=0x140, is_extended_id=False, dlc=8, data=frame)).counter \
            == counter


# ---------------------------------------------------------------------------------- test only

def test_no_module_of_the_bench_imports_autosar_e2e():
    """autosar-e2e is a test-only dependency: nothing but the tests may import it."""
    repo = Path(__file__).resolve().parents[2]
    found = []
    for pkg in ("bench", "can_dbc", "nets", "selector", "track_tiles", "vehicle_urdf"):
        for path in (repo / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
                found += [f"{path.relative_to(repo)}:{node.lineno}" for n in names if n.split(".")[0] == "e2e"]
    assert not found
