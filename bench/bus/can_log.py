"""CAN logs on disk: reading them with line-numbered errors, and the frame texts reports use.

One module for what every reader of a captured log needs (replay onto a bus, the ECU regression
check, the re-drive, the conformance suite's evidence): `read_log` (a candump `.log` checked line
by line, other formats through python-can's `LogReader`), `load_log` (with each frame's line
number), `frame_text` (candump's `ID#DATA`) and `CandumpWriter` (python-can's `.log` writer,
with a remote frame's DLC).
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import can

CANFD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))

# candump -L / python-can CanutilsLogWriter: "(timestamp) channel ID#DATA [R|T]"
_CANDUMP_LINE = re.compile(
    r"""^\((?P<ts>[0-9]+(?:\.[0-9]*)?)\)[ \t]+(?P<channel>\S+)[ \t]+
        (?P<id>[0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})\#
        (?: (?P<rtr>[Rr][0-8]?)
          | \#(?P<fd_flags>[0-9A-Fa-f])(?P<fd_data>(?:[0-9A-Fa-f]{2})*)
          | (?P<data>(?:[0-9A-Fa-f]{2}){0,8}) )
        (?:[ \t]+(?P<direction>[RrTt]))?$""",
    re.VERBOSE,
)




class LogFormatError(ValueError):
    """A log that cannot be replayed; the message names the file and, for a .log, the line."""


class ReplayError(ValueError):
    """Input that cannot be replayed (a malformed log, a run folder without what is needed)."""


def _candump_problem(text: str) -> str:
    if not text.startswith("("):
        return "expected '(timestamp) channel ID#DATA'"
    if "#" not in text:
        return "no 'ID#DATA' frame"
    frame = text.split()[-1] if text.split()[-1] not in ("R", "T", "r", "t") else text.split()[-2]
    ident, _, data = frame.partition("#")
    if len(ident) not in (3, 8) or not re.fullmatch(r"[0-9A-Fa-f]+", ident):
        return f"CAN ID {ident!r} must be 3 (standard) or 8 (extended) hex digits"
    if data and not data.startswith(("#", "R", "r")):
        if len(data) % 2:
            return f"data {data!r} has an odd number of hex digits"
        if len(data) > 16:
            return f"data {data!r} is longer than 8 bytes (a CAN FD frame is written ID##FLAGSDATA)"
        if not re.fullmatch(r"[0-9A-Fa-f]*", data):
            return f"data {data!r} is not hex"
    return "not a candump log line"


def read_candump(path: str | Path) -> list[can.Message]:
    """Every frame of a candump `.log`, checked line by line (python-can's CanutilsLogReader per line,
    then `frame_problem`, as every other format).
    A last line without its newline is rejected: a writer stopped in the middle of it (a full disk,
    a kill), and what is left may still parse as another frame (`123#000000` of `123#00000000`)."""
    path = Path(path)
    messages: list[can.Message] = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            if not text:
                continue
            if not line.endswith("\n"):
                raise LogFormatError(f"{path}:{lineno}: the last line has no end of line: the writer stopped in "
                                     f"the middle of it (a full disk, a killed writer); cut it off to use the "
                                     f"rest: {text[:120]!r}")
            match = _CANDUMP_LINE.match(text)
            if match is None:
                raise LogFormatError(f"{path}:{lineno}: {_candump_problem(text)}: {text[:120]!r}")
            if match["fd_flags"] is not None and len(match["fd_data"]) // 2 not in CANFD_LENGTHS:
                raise LogFormatError(f"{path}:{lineno}: a CAN FD frame cannot have {len(match['fd_data']) // 2} "
                                     f"data bytes: {text[:120]!r}")
            try:
                frames = list(can.CanutilsLogReader(io.StringIO(text + "\n")))
            except Exception as exc:
                raise LogFormatError(f"{path}:{lineno}: {exc}: {text[:120]!r}") from exc
            for msg in frames:  # the same check as every other format's (e.g. 800#00: no 11-bit ID)
                if (problem := frame_problem(msg)) is not None:
                    raise LogFormatError(f"{path}:{lineno}: {problem}: {text[:120]!r}")
            messages.extend(frames)
    return messages


def read_log(path: str | Path) -> list[can.Message]:
    """Every frame of a log: `.log` with line-numbered errors, other formats through `can.LogReader`."""
    path = Path(path)
    if path.is_dir():  # a run folder, most likely: its log is can.log in it
        hint = f" (its log: {path / 'can.log'})" if (path / "can.log").is_file() else ""
        raise LogFormatError(f"{path}: a folder, not a CAN log{hint}")
    if not path.is_file():
        raise LogFormatError(f"{path}: no such file")
    if path.suffix.lower() == ".log":
        return read_candump(path)
    if (problem := _cut_short(path)) is not None:
        raise LogFormatError(f"{path}: {problem}")
    try:
        with can.LogReader(path) as reader:
            messages = list(reader)
    except Exception as exc:
        raise LogFormatError(f"{path}: cannot read it as a CAN log: {exc}") from exc
    for number, msg in enumerate(messages, start=1):  # python-can's readers take what no bus could carry
        problem = frame_problem(msg)
        if problem:
            raise LogFormatError(f"{path}: frame {number} (t={msg.timestamp:.6f} s, ID {msg.arbitration_id:X}): "
                                 f"{problem}")
    return messages


def _cut_short(path: Path) -> str | None:
    """Why an .asc or .blf is cut short (None: it is not, or another format): python-can's readers
    take what is there without a word, an .asc's torn last line as a frame (`... 00 0` for `... 00 05`)."""
    suffix = path.suffix.lower()
    try:
        with open(path, "rb") as f:
            if suffix == ".asc":
                f.seek(max(0, path.stat().st_size - 200))
                tail = f.read()
                last = tail.rstrip(b"\r\n").rsplit(b"\n", 1)[-1].strip()
                if tail and not tail.endswith(b"\n") and last != b"End TriggerBlock":
                    return (f"the last line has no end of line: the writer stopped in the middle of it (a killed "
                            f"writer, a full disk): {last[-120:].decode('utf-8', 'replace')!r}")
                if tail and last.lower() != b"end triggerblock":
                    return ("it does not end with 'End TriggerBlock': its writer never closed it (killed), the "
                            "last frames may be lost (append that line to use the rest)")
            elif suffix == ".blf":
                head = f.read(_BLF_HEADER_SIZE)
                if len(head) < _BLF_HEADER_SIZE:
                    return (f"{len(head)} bytes, less than a BLF header: its writer never closed it (killed)"
                            if len(head) < 4 or head[:4] == b"LOGG" else None)
                if head[:4] == b"LOGG":
                    said = int.from_bytes(head[_BLF_SIZE_AT:_BLF_SIZE_AT + 8], "little")
                    size = path.stat().st_size
                    if said != size:
                        return (f"its header says {said} bytes, the file has {size}: "
                                + ("cut short (frames are missing)" if size < said else
                                   "its writer never closed it (killed), the last frames may be lost"))
    except OSError as exc:
        return f"cannot read it: {exc.strerror or exc}"
    return None


_BLF_HEADER_SIZE = 72  # the fixed part of a BLF header (python-can's FILE_HEADER_STRUCT); the file size at byte 16
_BLF_SIZE_AT = 16


def frame_problem(msg: can.Message) -> str | None:
    """Why `msg` is no frame a CAN bus carries (None: it is one): an ID beyond its 11 or 29 bits, a
    DLC that does not match its data (an .asc's `d 9` reads as 12 bytes announced, 8 given), more
    than 8 bytes on classic CAN, a CAN FD length that does not exist."""
    if msg.is_error_frame:
        return None
    bits = 29 if msg.is_extended_id else 11
    if not 0 <= msg.arbitration_id < 1 << bits:
        return f"the ID does not fit in {bits} bits"
    if msg.is_remote_frame:
        return None if 0 <= msg.dlc <= 8 else f"a remote frame's DLC is 0-8, not {msg.dlc}"
    n = len(msg.data)
    if msg.is_fd:
        return None if n in CANFD_LENGTHS and msg.dlc == n else f"a CAN FD frame cannot have {msg.dlc} / {n} data bytes"
    if n > 8 or msg.dlc != n:
        return f"a classic CAN frame has 0-8 data bytes and its DLC says how many; here DLC {msg.dlc}, {n} bytes"
    return None



def frame_text(msg: can.Message) -> str:
    """candump style: `120#3700000000000000` (error frames: `ERR#...`)."""
    if msg.is_error_frame:
        return f"ERR#{bytes(msg.data).hex().upper()}"
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        return f"{ident}#R{msg.dlc if msg.dlc else ''}"
    return f"{ident}#{bytes(msg.data).hex().upper()}"


class CandumpWriter(can.CanutilsLogWriter):
    """python-can's candump `.log` writer, with a remote frame's DLC: it writes `123#R` for a
    remote frame of DLC 5, where candump (and `frame_text`) write `123#R5`, so a replayed or
    re-read log lost the DLC. Still one `write()` per frame (the capture relies on it)."""

    def on_message_received(self, msg: can.Message) -> None:
        if not msg.is_remote_frame or not msg.dlc or msg.is_error_frame:
            super().on_message_received(msg)
            return
        file, lines = self.file, []
        self.file = _Lines(lines)  # python-can's own formatting (timestamp order, channel, direction)
        try:
            super().on_message_received(msg)
        finally:
            self.file = file
        head, _, tail = "".join(lines).rpartition("#R")  # the frame's "#R": the last one on the line
        file.write(f"{head}#R{msg.dlc}{tail}")


class _Lines:
    def __init__(self, into: list[str]) -> None:
        self.write = into.append


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id == b.arbitration_id and a.is_extended_id == b.is_extended_id
            and a.is_remote_frame == b.is_remote_frame and a.is_error_frame == b.is_error_frame
            and a.dlc == b.dlc and bytes(a.data) == bytes(b.data))


def line_numbers(path: Path, count: int) -> list[int | None]:
    """Line number of each frame of a candump `.log` (read_log skips blank lines only)."""
    if path.suffix.lower() != ".log":
        return [None] * count
    with open(path, encoding="utf-8", errors="replace") as f:
        lines = [n for n, text in enumerate(f, start=1) if text.strip()]
    return lines if len(lines) == count else [None] * count


def load_log(path: str | Path) -> tuple[Path, list[can.Message], list[int | None]]:
    path = Path(path)
    try:
        messages = read_log(path)
    except LogFormatError as exc:
        raise ReplayError(str(exc)) from exc
    return path, messages, line_numbers(path, len(messages))


