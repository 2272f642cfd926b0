"""What the codec's callers name: the reject reasons, the ECU's states and flags, the codec's
errors and a decoded frame. The enums mirror the DBC's value tables (`can_dbc.messages` checks
them against the DBC on import); `can_dbc.codec` re-exports everything here.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .e2e import E2EStatus


class RejectReason(enum.IntEnum):
    """Why a received frame was not used; mirrors the DBC value table of EcuStatus.RejectReason."""

    UNKNOWN_ID = 0
    WRONG_DLC = 1
    CRC_ERROR = 2  # bad CRC or wrong data ID
    REPEATED = 3
    WRONG_SEQUENCE = 4
    OUT_OF_RANGE = 5
    DECODE_ERROR = 6
    ID_CONFLICT = 7  # a frame under the receiver's own identifiers that it did not send


class EcuState(enum.IntEnum):
    """Mirrors the DBC value tables of EcuStatus.EcuState and ActuatorCommand.EcuMode."""

    INIT = 0
    ACTIVE = 1
    SAFE_STOP = 2
    FAULT = 3


class ClockMode(enum.IntEnum):
    """Mirrors the DBC value table of EcuControl.ClockMode."""

    LOCKSTEP = 0
    REALTIME = 1


class FaultFlag(enum.IntFlag):
    """Bits of EcuStatus.FaultFlags; mirrors its DBC value table (which names the single bits)."""

    NONE = 0
    WATCHDOG = 1
    VEHICLE_STATE_TIMEOUT = 2
    E2E_ERROR = 4
    RANGE_ERROR = 8


_STATUS_REASON = {E2EStatus.REPEATED: RejectReason.REPEATED, E2EStatus.WRONG_SEQUENCE: RejectReason.WRONG_SEQUENCE,
                  E2EStatus.ERROR: RejectReason.CRC_ERROR}


def reject_reason_for(status: E2EStatus) -> RejectReason | None:
    """The reject reason to count for a receiver E2E status (None for OK, OK_SOME_LOST, NO_DATA)."""
    return _STATUS_REASON.get(E2EStatus(status))


class DbcError(Exception):
    """The DBC could not be loaded or breaks the bench's rules; names the file and, where known, the line."""

    def __init__(self, path: Path | str, message: str, line: int | None = None) -> None:
        self.path = str(path)
        self.line = line
        first, *rest = [part.strip() for part in str(message).splitlines() if part.strip()] or [""]
        self.message = " ".join([first, ", ".join(rest)]) if rest else first  # one line, for a command line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {self.message}")


class EncodeError(ValueError):
    """A frame could not be encoded; `signal` and `value` say which (None if not signal-specific)."""

    def __init__(self, message: str, signal: str | None = None, value: Any = None) -> None:
        self.signal = signal
        self.value = value
        super().__init__(message)


class FrameRejected(Exception):
    """A received frame that must not be used, with the reason to count it under."""

    def __init__(self, reason: RejectReason, detail: str, frame_id: int | None = None) -> None:
        self.reason = RejectReason(reason)
        self.detail = detail
        self.frame_id = frame_id
        super().__init__(f"{self.reason.name}: {detail}")


@dataclass(frozen=True)
class Decoded:
    name: str
    signals: dict[str, int | float]  # payload signals, physical values; enums as ints
    counter: int
    crc_ok: bool  # always True unless decoded with check_crc=False
