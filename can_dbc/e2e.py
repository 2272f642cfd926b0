"""End-to-end protection of every frame: AUTOSAR E2E Profile 11, variant 11A (data ID mode BOTH),
exactly; and the receiver's validity state machine, the bench's own.

Sender side (the codec does this for every message, see `Codec.encode`), as E2E_P11Protect:

- the CRC sits in the byte of the DBC's `<Message>_CRC` signal (byte 0 on this bus: CRCOffset 0),
  the counter in its `<Message>_Counter` (low nibble of byte 1: CounterOffset 8); DataLength 64;
- the CRC is AUTOSAR's chain of `Crc_CalculateCRC8` (CRC-8 SAE J1850, poly 0x1D) over the data ID's
  low byte (start value 0xFF, not the first call), its high byte, then every byte but the CRC byte,
  XORed with 0xFF at the end. The XORs cancel: that is poly 0x1D with start 0x00 and no final XOR,
  the catalogue's CRC-8/GSM-A (crccheck's `Crc8GsmA`, check value 0x37; computed here from a
  256-entry table of the polynomial, one lookup per byte, checked against crccheck). Data ID mode BOTH: the
  whole 16-bit data ID is in the CRC and never sent, so a frame under the wrong identifier, or
  built for another message, fails the CRC;
- the counter runs 0, 1, ..., 14, 0, ... from 0 (E2E_P11ProtectInit); 15 is invalid (the DBC's
  counter range is 0..14: the codec refuses to encode it and rejects it as OUT_OF_RANGE).

Receiver side, two small pure pieces (no clock, no I/O; the caller says when a cycle passed):

- `E2EChecker.check(counter, crc_ok)` is E2E_P11Check's status of one received frame against the
  last counter (E2E_P11CheckInit's 14 at first); `check_no_data()` is its NONEWDATA for a cycle in
  which nothing arrived;
- `E2EValidity.update(status)` turns the statuses into "may this frame's data be used": the bench's
  own rules (not AUTOSAR's window-based E2E_SM; `can_dbc/README.md` says how they differ).

`E2EReceiver` glues the two together for one message.
"""

from __future__ import annotations

import enum
import numbers
from dataclasses import dataclass
from typing import Iterable

from crccheck.crc import Crc, Crc8SaeJ1850

PROFILE = "AUTOSAR E2E Profile 11"
DATA_ID_MODE = "BOTH"  # variant 11A: the 16-bit data ID implicit, in the CRC only
PROFILE_TEXT = f"{PROFILE}, data ID mode {DATA_ID_MODE} (variant 11A)"

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF  # Crc_CalculateCRC8's start value (CRC-8 SAE J1850)
CRC8_XOR_OUT = 0xFF
COUNTER_MODULUS = 15  # counter values 0..14
COUNTER_MAX = COUNTER_MODULUS - 1
COUNTER_INVALID = 15
RECEIVER_INITIAL_COUNTER = COUNTER_MAX  # E2E_P11CheckInit: Counter = 0xE, so a first counter 0 is OK

#: crccheck's catalogue entry of the AUTOSAR CRC library's CRC-8 (SAE J1850, check value 0x4B).
_CRC8 = Crc8SaeJ1850


def crc8_table(poly: int = CRC8_POLY) -> tuple[int, ...]:
    """The 256-entry table of a CRC-8 (not reflected) with polynomial `poly`: entry b is the register
    after shifting byte b through it from 0, so one byte costs one lookup instead of eight shifts."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC8_POLY's table, for the E2E CRC of every frame: crccheck computes bit by bit (tests check
#: `e2e_crc` against crccheck's Crc8GsmA, the catalogue's name of Profile 11's net CRC).
CRC8_TABLE = crc8_table()


def crc8_sae_j1850(data: Iterable[int], init: int = CRC8_INIT, xor_out: int = CRC8_XOR_OUT) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, not reflected) of `data` (bytes or ints 0..255): with the defaults
    the AUTOSAR CRC library's first `Crc_CalculateCRC8` call. Not the E2E CRC: see `e2e_crc`."""
    if init == CRC8_INIT and xor_out == CRC8_XOR_OUT:
        return _CRC8.calc(data)
    return Crc(8, CRC8_POLY, initvalue=init, xor_output=xor_out).calc(data)


def e2e_crc(data_id: int, payload: bytes, crc_byte: int = 0) -> int:
    """The Profile 11 CRC of a frame (data ID mode BOTH): over `data_id` (low byte, then high byte)
    and every byte of `payload` except the one at index `crc_byte` (whatever it holds is ignored)."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID must be 0..0xFFFF, got {data_id!r}")
    if not 0 <= crc_byte < len(payload):
        raise ValueError(f"CRC byte index {crc_byte} outside a {len(payload)}-byte payload")
    table = CRC8_TABLE
    crc = table[table[data_id & 0xFF] ^ (data_id >> 8)]
    for byte in payload[:crc_byte]:
        crc = table[crc ^ byte]
    for byte in payload[crc_byte + 1:]:
        crc = table[crc ^ byte]
    return crc


def next_counter(counter: int) -> int:
    """The counter value after `counter`: 0..14 rolling, 14 -> 0."""
    if not 0 <= counter < COUNTER_MODULUS:
        raise ValueError(f"E2E counter must be 0..14, got {counter!r}")
    return (counter + 1) % COUNTER_MODULUS


class RollingCounter:
    """A sender's 4-bit rolling counter: 0, 1, ..., 14, 0, ... (`next_counter`; 15 is never sent)."""

    def __init__(self, start: int = 0) -> None:
        self.value = start % COUNTER_MODULUS

    def next(self) -> int:
        """The counter for this transmission; the next call gives the one after it."""
        v, self.value = self.value, next_counter(self.value)
        return v


class E2EStatus(enum.IntEnum):
    """Status of one reception cycle: E2E_P11CheckStatusType (AUTOSAR's name after each; the values
    here are the bench's, also in C and in no frame)."""

    OK = 0  # E2E_P11STATUS_OK: CRC good, counter one more than the last one
    OK_SOME_LOST = 1  # _OKSOMELOST: CRC good, 1 < counter delta <= max_delta_counter: frames lost, data new
    REPEATED = 2  # _REPEATED: CRC good, the same counter as the last frame: no new data
    WRONG_SEQUENCE = 3  # _WRONGSEQUENCE: CRC good, counter delta > max_delta_counter (or it went back)
    ERROR = 4  # _ERROR: CRC or data ID wrong, or counter 15 (invalid)
    NO_DATA = 5  # _NONEWDATA: nothing received in this cycle


class E2EChecker:
    """E2E_P11Check's counter handling for one message (pure; state = the last counter).

    - The state starts (and `reset` restarts it) at counter 14, E2E_P11CheckInit's: a sender that
      starts at 0 gets OK at once; any other first counter is judged by its delta from 14 (14 is
      REPEATED, a jump beyond max_delta_counter WRONG_SEQUENCE). `E2EValidity` needs `ok_to_valid`
      consecutive fresh frames anyway, so a first frame alone never makes data usable.
    - delta = (counter - last) mod 15: 0 -> REPEATED; 1 -> OK; 2..max_delta_counter -> OK_SOME_LOST;
      larger (including a counter that went back, e.g. delta 14) -> WRONG_SEQUENCE. Every frame with
      a good CRC makes its counter the last one, so after a jump the next in-sequence frame is OK.
    - ERROR (bad CRC / data ID, or counter 15) and NO_DATA leave the state untouched: a corrupt
      frame's counter is not trusted.
    """

    def __init__(self, max_delta_counter: int = 1) -> None:
        if not 1 <= max_delta_counter <= COUNTER_MAX:
            raise ValueError(f"max_delta_counter must be 1..14, got {max_delta_counter!r}")
        self.max_delta_counter = max_delta_counter
        self.reset()

    def reset(self) -> None:
        self.last_counter = RECEIVER_INITIAL_COUNTER

    def check(self, counter: int, crc_ok: bool) -> E2EStatus:
        if (not crc_ok or isinstance(counter, bool) or not isinstance(counter, numbers.Integral)
                or not 0 <= counter < COUNTER_MODULUS):
            return E2EStatus.ERROR
        counter = int(counter)
        delta = (counter - self.last_counter) % COUNTER_MODULUS
        self.last_counter = counter
        if delta == 0:
            return E2EStatus.REPEATED
        if delta == 1:
            return E2EStatus.OK
        if delta <= self.max_delta_counter:
            return E2EStatus.OK_SOME_LOST
        return E2EStatus.WRONG_SEQUENCE

    def check_no_data(self) -> E2EStatus:
        return E2EStatus.NO_DATA


class E2EValidityState(enum.IntEnum):
    INIT = 0  # never valid since construction / reset
    VALID = 1  # data may be used
    INVALID = 2  # was valid or saw an error; needs ok_to_valid consecutive OKs again


_FRESH = (E2EStatus.OK, E2EStatus.OK_SOME_LOST)
_NO_NEW = (E2EStatus.REPEATED, E2EStatus.NO_DATA)
_BAD = (E2EStatus.ERROR, E2EStatus.WRONG_SEQUENCE)


class E2EValidity:
    """Validity state machine: `update(status)` returns True iff this frame's data may be used.

    The bench's own rules, stricter than AUTOSAR's E2E_SM (which counts OK and ERROR in a window and
    ignores REPEATED, WRONG_SEQUENCE and NONEWDATA); its input is E2E_P11MapStatusToSM's view of
    the statuses (OK_SOME_LOST is as good as OK). One `update` per received frame or empty cycle:

    - OK and OK_SOME_LOST are "fresh" frames. In INIT/INVALID they count towards `ok_to_valid`
      consecutive fresh frames, and the frame that completes the run makes the state VALID and is
      itself usable. In VALID a fresh frame is usable.
    - REPEATED and NO_DATA bring no new data: never usable. In VALID up to `max_no_new_data`
      consecutive such cycles are tolerated (the state stays VALID, the caller keeps its last
      value and its own watchdog runs); one more makes INVALID. In INIT they keep INIT.
    - ERROR and WRONG_SEQUENCE make INVALID at once, from any state.
    - Any non-fresh status restarts the run of consecutive fresh frames.
    """

    def __init__(self, ok_to_valid: int = 2, max_no_new_data: int = 2) -> None:
        if ok_to_valid < 1:
            raise ValueError(f"ok_to_valid must be >= 1, got {ok_to_valid!r}")
        if max_no_new_data < 0:
            raise ValueError(f"max_no_new_data must be >= 0, got {max_no_new_data!r}")
        self.ok_to_valid = ok_to_valid
        self.max_no_new_data = max_no_new_data
        self.reset()

    def reset(self) -> None:
        self.state = E2EValidityState.INIT
        self.fresh_run = 0  # consecutive fresh frames (while not VALID)
        self.no_new_run = 0  # consecutive cycles without new data (while VALID)

    @property
    def valid(self) -> bool:
        return self.state is E2EValidityState.VALID

    def update(self, status: E2EStatus) -> bool:
        status = E2EStatus(status)
        if status in _BAD:
            self.state = E2EValidityState.INVALID
            self.fresh_run = self.no_new_run = 0
            return False
        if status in _NO_NEW:
            self.fresh_run = 0
            if self.state is E2EValidityState.VALID:
                self.no_new_run += 1
                if self.no_new_run > self.max_no_new_data:
                    self.state = E2EValidityState.INVALID
                    self.no_new_run = 0
            return False
        # fresh frame
        self.no_new_run = 0
        if self.state is E2EValidityState.VALID:
            return True
        self.fresh_run += 1
        if self.fresh_run >= self.ok_to_valid:
            self.state = E2EValidityState.VALID
            self.fresh_run = 0
            return True
        return False


@dataclass(frozen=True)
class E2EResult:
    status: E2EStatus
    usable: bool  # the frame's data may be used (validity VALID after this frame)


class E2EReceiver:
    """`E2EChecker` + `E2EValidity` for one message: `on_frame` per received frame (after the codec
    decoded it, or with crc_ok False when the codec rejected it for its CRC), `on_no_data` per
    reception cycle in which none arrived."""

    def __init__(self, max_delta_counter: int = 1, ok_to_valid: int = 2, max_no_new_data: int = 2) -> None:
        self.checker = E2EChecker(max_delta_counter)
        self.validity = E2EValidity(ok_to_valid, max_no_new_data)

    def reset(self) -> None:
        self.checker.reset()
        self.validity.reset()

    def on_frame(self, counter: int, crc_ok: bool) -> E2EResult:
        status = self.checker.check(counter, crc_ok)
        return E2EResult(status, self.validity.update(status))

    def on_no_data(self) -> E2EResult:
        status = self.checker.check_no_data()
        return E2EResult(status, self.validity.update(status))
