"""E2E protection (AUTOSAR E2E Profile 11, data ID mode BOTH): CRC-8 SAE J1850 known answers, the
Profile 11 CRC as AUTOSAR's chained calls, data ID in the CRC, rolling counter, the receiver's
E2EChecker (every status from E2E_P11CheckInit's counter 14 on, counter wrap 14 -> 0) and the
E2EValidity state machine (every transition). `test_e2e_autosar.py` checks all of it against an
independent implementation (autosar-e2e)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from can_dbc.e2e import (
    E2EChecker,
    E2EReceiver,
    E2EStatus,
    E2EValidity,
    E2EValidityState,
    CRC8_POLY,
    CRC8_TABLE,
    RECEIVER_INITIAL_COUNTER,
    crc8_sae_j1850,
    crc8_table,
    e2e_crc,
    next_counter,
)

S = E2EStatus
V = E2EValidityState

# ---------------------------------------------------------------------------------- CRC

# Check values of CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF): the catalogue check value and
# the example table of the AUTOSAR CRC library specification for Crc_CalculateCRC8 (first call).
KNOWN_ANSWERS = [
    (b"123456789", 0x4B),
    (bytes.fromhex("00000000"), 0x59),
    (bytes.fromhex("F20183"), 0x37),
    (bytes.fromhex("0FAA0055"), 0x79),
    (bytes.fromhex("00FF5511"), 0xB8),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
    (bytes.fromhex("926B55"), 0x8C),
    (bytes.fromhex("FFFFFFFF"), 0x74),
    (b"", 0x00),  # init ^ xorout
]


@pytest.mark.parametrize("data,crc", KNOWN_ANSWERS, ids=[d.hex() or "empty" for d, _ in KNOWN_ANSWERS])
def test_crc8_known_answers(data, crc):
    assert crc8_sae_j1850(data) == crc


def _crc8_table_reference(data: bytes, init: int = 0xFF, xor_out: int = 0xFF) -> int:
    """The hand-written table CRC the codec used before crccheck: the reference the library must equal."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xor_out


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=16), st.integers(0, 255), st.integers(0, 255))
def test_crc8_equals_the_former_table_implementation(data, init, xor_out):
    assert crc8_sae_j1850(data) == _crc8_table_reference(data)
    assert crc8_sae_j1850(data, init=init, xor_out=xor_out) == _crc8_table_reference(data, init, xor_out)


def crc_calculate_crc8(data: bytes, start_value: int, first_call: bool) -> int:
    """AUTOSAR's Crc_CalculateCRC8 (SWS CRC library): the first call starts at 0xFF, a later one
    at start_value XOR 0xFF (undoing the previous call's final XOR); each ends XOR 0xFF."""
    return crc8_sae_j1850(data, init=0xFF if first_call else start_value ^ 0xFF)


def p11_crc_as_specified(data_id: int, frame: bytes, crc_byte: int = 0) -> int:
    """E2E_P11Protect's CRC, data ID mode BOTH, step by step as the specification writes it."""
    crc = crc_calculate_crc8(bytes([data_id & 0xFF]), 0xFF, False)
    crc = crc_calculate_crc8(bytes([data_id >> 8]), crc, False)
    if crc_byte > 0:
        crc = crc_calculate_crc8(frame[:crc_byte], crc, False)
    if crc_byte + 1 < len(frame):
        crc = crc_calculate_crc8(frame[crc_byte + 1:], crc, False)
    return crc ^ 0xFF


# Frames of a `make bench-run` under Profile 11 (expert pilot, can.log, first frames and mid-run):
# their CRC bytes must come out the same.
RECORDED_FRAMES = [
    ("DriveCommand", "D8003C0100000000"),
    ("DriveCommand", "7A1AE8033B0A0000"),
    ("VehicleState", "2E00000000000000"),
    ("VehicleState", "97859C3E1E86F404"),
    ("ActuatorCommand", "4B00000000000000"),
    ("ActuatorCommand", "E615C8E8033B0A00"),
    ("EcuStatus", "6D00000000000000"),
    ("EcuStatus", "5515000400000000"),
    ("RouteStatus", "70100000B3070500"),
    ("RouteStatus", "8F170000EE060500"),
]


@pytest.mark.parametrize("name,data", RECORDED_FRAMES, ids=[f"{n}-{d}" for n, d in RECORDED_FRAMES])
def test_recorded_frames_keep_their_crc(name, data):
    from can_dbc.codec import Codec

    payload = bytes.fromhex(data)
    assert e2e_crc(Codec().data_id(name), payload) == payload[0]


def test_p11_crc_is_start_0_no_xor_over_data_id_then_payload():
    """The chained calls' XORs cancel: one CRC-8 (poly 0x1D) register from 0x00, no final XOR
    (CRC-8/GSM-A, check value 0x37), over data ID low byte, high byte, then the bytes but the CRC."""
    assert crc8_sae_j1850(b"123456789", init=0x00, xor_out=0x00) == 0x37
    assert e2e_crc(0x3231, bytes([0xAA]) + b"3456789") == 0x37  # data ID bytes "1", "2", then "3".."9"


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=2, max_size=16), st.integers(0, 0xFFFF), st.data())
def test_e2e_crc_is_the_specified_chain_of_crc_calculate_crc8(frame, data_id, data):
    crc_byte = data.draw(st.integers(0, len(frame) - 1))
    assert e2e_crc(data_id, frame, crc_byte) == p11_crc_as_specified(data_id, frame, crc_byte)


def test_crc8_table_is_crccheck_gsm_a_of_every_byte():
    """The table e2e_crc looks up, entry by entry, against crccheck's bitwise CRC-8/GSM-A."""
    from crccheck.crc import Crc8GsmA

    assert CRC8_TABLE == crc8_table(CRC8_POLY)
    assert len(CRC8_TABLE) == 256
    assert list(CRC8_TABLE) == [Crc8GsmA.calc(bytes([b])) for b in range(256)]


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=16), st.integers(0, 0xFFFF), st.data())
def test_e2e_crc_table_equals_crccheck_gsm_a(frame, data_id, data):
    from crccheck.crc import Crc8GsmA

    crc_byte = data.draw(st.integers(0, len(frame) - 1))
    covered = bytes((data_id & 0xFF, data_id >> 8)) + frame[:crc_byte] + frame[crc_byte + 1:]
    assert e2e_crc(data_id, frame, crc_byte) == Crc8GsmA.calc(covered)
    assert e2e_crc(data_id, bytearray(frame), crc_byte) == Crc8GsmA.calc(covered)


def test_e2e_crc_covers_data_id_low_then_high_and_skips_crc_byte():
    payload = bytes([0xAA, 0x13, 0xB0, 0x04, 0x90, 0xE8, 0xC8, 0x00])
    expected = crc8_sae_j1850(bytes([0x01, 0x5B]) + payload[1:], init=0x00, xor_out=0x00)
    assert e2e_crc(0x5B01, payload) == expected
    # byte order of the data ID matters (low byte first)
    assert e2e_crc(0x015B, payload) != expected
    # whatever the CRC byte holds is not covered
    assert e2e_crc(0x5B01, bytes([0x00]) + payload[1:]) == expected
    # another CRC position
    assert e2e_crc(0x5B01, payload, crc_byte=7) == crc8_sae_j1850(bytes([0x01, 0x5B]) + payload[:7], 0, 0)


def test_e2e_crc_argument_checks():
    with pytest.raises(ValueError):
        e2e_crc(0x10000, bytes(8))
    with pytest.raises(ValueError):
        e2e_crc(-1, bytes(8))
    with pytest.raises(ValueError):
        e2e_crc(1, bytes(8), crc_byte=8)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=8, max_size=8), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF))
def test_data_id_is_in_the_crc(payload, id_a, id_b):
    """CRC is affine in its input: crc(a, p) ^ crc(b, p) does not depend on p, and is zero only if
    the polynomial of (a ^ b) is a multiple of the generator. Two IDs that differ in one byte only
    (like the DBC's, which share the high byte) never collide, whatever the payload."""
    diff = e2e_crc(id_a, payload) ^ e2e_crc(id_b, payload)
    assert diff == e2e_crc(id_a, bytes(8)) ^ e2e_crc(id_b, bytes(8))
    if id_a != id_b and ((id_a ^ id_b) >> 8 == 0 or (id_a ^ id_b) & 0xFF == 0):
        assert diff != 0


# ---------------------------------------------------------------------------------- counter

def test_next_counter_rolls_over_at_14():
    assert [next_counter(c) for c in range(15)] == list(range(1, 15)) + [0]
    seq = [0]
    for _ in range(30):
        seq.append(next_counter(seq[-1]))
    assert 15 not in seq and seq[15] == 0 and seq[30] == 0
    for bad in (15, -1, 16):
        with pytest.raises(ValueError):
            next_counter(bad)


# ---------------------------------------------------------------------------------- checker

def expected_status(last: int, counter: int, max_delta: int) -> E2EStatus:
    delta = (counter - last) % 15
    if delta == 0:
        return S.REPEATED
    if delta == 1:
        return S.OK
    return S.OK_SOME_LOST if delta <= max_delta else S.WRONG_SEQUENCE


def test_checker_starts_at_counter_14_as_e2e_p11checkinit():
    """The first frame is judged against 14: a sender starting at 0 is OK at once, 14 is a repeat,
    and whatever else by its delta (OK_SOME_LOST within max_delta_counter, else WRONG_SEQUENCE)."""
    assert RECEIVER_INITIAL_COUNTER == 14 and E2EChecker().last_counter == 14
    for max_delta in (1, 2, 14):
        got = [E2EChecker(max_delta).check(c, True) for c in range(15)]
        assert got == [expected_status(14, c, max_delta) for c in range(15)]
    assert [E2EChecker(1).check(c, True) for c in (0, 1, 14)] == [S.OK, S.WRONG_SEQUENCE, S.REPEATED]
    assert [E2EChecker(3).check(c, True) for c in (0, 1, 2, 3)] == [S.OK, S.OK_SOME_LOST, S.OK_SOME_LOST,
                                                                   S.WRONG_SEQUENCE]


@pytest.mark.parametrize("max_delta", [1, 2, 3, 14])
def test_checker_every_counter_pair(max_delta):
    """Exhaustive: every last counter x every received counter, including the wrap."""
    for last, counter in itertools.product(range(15), range(15)):
        checker = E2EChecker(max_delta)
        assert checker.check(last, True) is expected_status(14, last, max_delta)
        assert checker.last_counter == last  # every good CRC's counter is the last one, whatever its status
        got = checker.check(counter, True)
        assert got is expected_status(last, counter, max_delta), (last, counter, max_delta)
        assert checker.last_counter == counter  # accepted, repeated or resynchronised


def test_counter_wrap_14_to_0_is_ok():
    checker = E2EChecker()
    assert [checker.check(c, True) for c in [*range(15), 0, 1]] == [S.OK] * 17


def test_long_in_sequence_run_is_all_ok():
    checker, c = E2EChecker(), 0
    for _ in range(100):
        assert checker.check(c, True) is S.OK
        c = next_counter(c)


def test_lost_frames_within_and_beyond_max_delta():
    checker = E2EChecker(max_delta_counter=2)
    checker.last_counter = 13
    assert checker.check(0, True) is S.OK_SOME_LOST  # 14 lost, across the wrap
    assert checker.check(3, True) is S.WRONG_SEQUENCE  # 1 and 2 lost: delta 3 > 2
    assert checker.check(4, True) is S.OK  # resynchronised on 3


def test_counter_going_back_is_wrong_sequence():
    checker = E2EChecker()
    checker.check(0, True)
    assert checker.check(14, True) is S.WRONG_SEQUENCE  # delta 14: an old frame
    assert checker.check(0, True) is S.OK  # resynchronised on 14


def test_repeated_keeps_state():
    checker = E2EChecker()
    checker.check(5, True)
    assert checker.check(5, True) is S.REPEATED
    assert checker.check(5, True) is S.REPEATED
    assert checker.check(6, True) is S.OK


def test_error_and_no_data_keep_state():
    checker = E2EChecker()
    checker.check(5, True)
    assert checker.check(6, False) is S.ERROR  # CRC / data ID wrong: counter not trusted
    assert checker.last_counter == 5
    assert checker.check_no_data() is S.NO_DATA
    assert checker.last_counter == 5
    assert checker.check(6, True) is S.OK


@pytest.mark.parametrize("counter", [15, -1, 16, 1.0, True, None, "3"])
def test_invalid_counter_is_error(counter):
    checker = E2EChecker()
    checker.check(13, True)
    assert checker.check(counter, True) is S.ERROR
    assert checker.last_counter == 13


def test_crc_error_on_first_frame_and_reset():
    checker = E2EChecker()
    assert checker.check(3, False) is S.ERROR
    assert checker.last_counter == 14  # untouched
    checker.check(3, True)
    checker.reset()
    assert checker.last_counter == 14
    assert checker.check(0, True) is S.OK  # judged from 14 again
    checker.reset()
    assert checker.check(9, True) is S.WRONG_SEQUENCE


@pytest.mark.parametrize("bad", [0, 15, -1])
def test_checker_parameter_checks(bad):
    with pytest.raises(ValueError):
        E2EChecker(bad)


# ---------------------------------------------------------------------------------- validity

def run(validity: E2EValidity, statuses) -> list[bool]:
    return [validity.update(s) for s in statuses]


def test_init_to_valid_after_two_ok():
    v = E2EValidity()
    assert v.state is V.INIT
    assert v.update(S.OK) is False and v.state is V.INIT
    assert v.update(S.OK) is True and v.state is V.VALID and v.valid


def test_ok_some_lost_counts_as_fresh():
    v = E2EValidity()
    assert run(v, [S.OK, S.OK_SOME_LOST, S.OK_SOME_LOST]) == [False, True, True]
    assert v.state is V.VALID


@pytest.mark.parametrize("ok_to_valid", [1, 2, 3, 5])
def test_ok_to_valid_parameter(ok_to_valid):
    v = E2EValidity(ok_to_valid=ok_to_valid)
    got = run(v, [S.OK] * (ok_to_valid + 2))
    assert got == [False] * (ok_to_valid - 1) + [True] * 3


@pytest.mark.parametrize("status", [S.NO_DATA, S.REPEATED])
def test_init_stays_init_without_new_data_and_restarts_the_run(status):
    v = E2EValidity()
    assert run(v, [status] * 10) == [False] * 10
    assert v.state is V.INIT
    assert run(v, [S.OK, status, S.OK]) == [False, False, False]  # run interrupted
    assert v.state is V.INIT
    assert v.update(S.OK) is True


@pytest.mark.parametrize("start", ["INIT", "VALID", "INVALID"])
@pytest.mark.parametrize("bad", [S.ERROR, S.WRONG_SEQUENCE])
def test_error_and_wrong_sequence_make_invalid_from_every_state(start, bad):
    v = E2EValidity()
    if start == "VALID":
        run(v, [S.OK, S.OK])
    elif start == "INVALID":
        run(v, [S.ERROR])
    assert v.state is V[start]
    assert v.update(bad) is False
    assert v.state is V.INVALID
    assert run(v, [S.OK, S.OK]) == [False, True]  # back only after ok_to_valid fresh frames
    assert v.state is V.VALID


@pytest.mark.parametrize("status", [S.NO_DATA, S.REPEATED])
def test_valid_tolerates_max_no_new_data_then_invalid(status):
    v = E2EValidity(max_no_new_data=2)
    run(v, [S.OK, S.OK])
    assert run(v, [status, status]) == [False, False]  # no new data is never "usable"...
    assert v.state is V.VALID  # ...but within tolerance the state holds
    assert v.update(status) is False
    assert v.state is V.INVALID
    assert run(v, [S.OK, S.OK]) == [False, True]


def test_no_new_data_run_is_consecutive_only():
    v = E2EValidity(max_no_new_data=2)
    run(v, [S.OK, S.OK])
    statuses = [S.NO_DATA, S.REPEATED, S.OK] * 5  # never more than 2 in a row
    assert run(v, statuses) == [False, False, True] * 5
    assert v.state is V.VALID
    assert run(v, [S.REPEATED, S.NO_DATA, S.NO_DATA]) == [False] * 3  # mixed run of 3
    assert v.state is V.INVALID


def test_zero_tolerance():
    v = E2EValidity(max_no_new_data=0)
    run(v, [S.OK, S.OK])
    assert v.update(S.NO_DATA) is False and v.state is V.INVALID


def test_invalid_stays_invalid_without_fresh_run():
    v = E2EValidity()
    v.update(S.ERROR)
    assert run(v, [S.NO_DATA] * 5 + [S.REPEATED] * 5) == [False] * 10
    assert v.state is V.INVALID
    assert run(v, [S.OK, S.NO_DATA, S.OK, S.ERROR, S.OK]) == [False] * 5
    assert v.state is V.INVALID


def test_reset_and_parameter_checks():
    v = E2EValidity()
    run(v, [S.OK, S.OK])
    v.reset()
    assert v.state is V.INIT and v.update(S.OK) is False
    with pytest.raises(ValueError):
        E2EValidity(ok_to_valid=0)
    with pytest.raises(ValueError):
        E2EValidity(max_no_new_data=-1)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from(list(E2EStatus)), max_size=60), st.integers(1, 4), st.integers(0, 3))
def test_validity_invariants(statuses, ok_to_valid, max_no_new):
    """Usable only for a fresh frame in VALID; ERROR / WRONG_SEQUENCE always end in INVALID; a run
    of ok_to_valid fresh frames always makes data usable."""
    v = E2EValidity(ok_to_valid, max_no_new)
    fresh_run = 0  # consecutive fresh statuses
    for status in statuses:
        before = v.state
        usable = v.update(status)
        fresh = status in (S.OK, S.OK_SOME_LOST)
        fresh_run = fresh_run + 1 if fresh else 0
        if status in (S.ERROR, S.WRONG_SEQUENCE):
            assert v.state is V.INVALID
        if usable:
            assert fresh and v.state is V.VALID
        if not fresh:
            assert not usable
        if fresh and fresh_run >= ok_to_valid:
            assert usable  # a long enough fresh run always makes data usable
        if usable and before is not V.VALID:
            assert fresh_run >= ok_to_valid  # never valid again without a full run


# ---------------------------------------------------------------------------------- receiver

def test_receiver_sequence():
    rx = E2EReceiver(max_delta_counter=1, ok_to_valid=2, max_no_new_data=1)
    rx.checker.last_counter = 12  # as if 12 had come before
    events = [(13, True), (14, True), (0, True), (0, True), None, (1, True), (3, True),
              (4, True), (5, False), (6, True), (7, True), None, None, (8, True), (9, True)]
    trace = [(r.status.name, r.usable) for r in
             (rx.on_no_data() if e is None else rx.on_frame(*e) for e in events)]
    assert trace == [
        ("OK", False), ("OK", True),  # first fresh frame, then VALID on the second OK
        ("OK", True),  # 14 -> 0 wrap
        ("REPEATED", False),  # 1 cycle without new data: tolerated, still VALID
        ("NO_DATA", False),  # the 2nd in a row: > max_no_new_data=1 -> INVALID
        ("OK", False),  # 1 fresh frame of the 2 needed
        ("WRONG_SEQUENCE", False),  # 2 lost: delta 2 > 1, resynchronised on 3
        ("OK", False),
        ("ERROR", False),  # bad CRC, counter 5 not accepted
        ("WRONG_SEQUENCE", False),  # 6 after 4
        ("OK", False),
        ("NO_DATA", False), ("NO_DATA", False),  # break the run of fresh frames
        ("OK", False), ("OK", True),  # two consecutive fresh frames: VALID again
    ]
    assert rx.validity.state is V.VALID
    rx.reset()
    assert rx.validity.state is V.INIT and rx.checker.last_counter == 14


def test_rolling_counter_runs_0_to_14_and_never_sends_15():
    from can_dbc.e2e import RollingCounter

    c = RollingCounter()
    assert [c.next() for _ in range(31)] == list(range(15)) * 2 + [0]
    assert RollingCounter(start=14).next() == 14 and RollingCounter(start=16).next() == 1
