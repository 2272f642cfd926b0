"""The run folder's files: a writable check before a run starts, whole-line files, and one error
that names the file that could not be written and why.

- `check_writable(folder)`: create the folder and a probe file in it (written and synced, then
  removed), so a read-only or full folder is reported before any process starts.
- `WholeLineFile`: a text file written one whole line (or several) per `write()`, each handed to the
  kernel with `os.write` at once. If the kernel takes only part of it (disk full, a file size
  limit), the file is cut back to its last whole line and `OutputError` is raised: a reader never
  meets a torn last line that still parses (`123#000000` of `123#00000000`). Used for `can.log`
  (under python-can's `CanutilsLogWriter`, which writes each frame with one `write()`) and
  `series.csv` (under `csv.writer`, one `write()` per row).
- `writing(path)`: turns an `OSError` of writing `path` into `OutputError(path, cause)`.
- `HeldCtrlC`: Ctrl-C (SIGINT) held while a run drives and writes its results: the drive loop asks
  `pressed` every cycle and ends as on a KeyboardInterrupt, and the files after it are written
  whole however often Ctrl-C comes (a second one in the wind-down used to cut the summary off).
"""

from __future__ import annotations

import os
import signal
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


class OutputError(Exception):
    """A file or folder of a run's output that cannot be written; `path` and `cause` say which and why."""

    def __init__(self, path: str | os.PathLike, cause: str) -> None:
        self.path = Path(path)
        self.cause = cause
        super().__init__(f"cannot write to {self.path}: {cause}")


def _cause(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


def check_writable(folder: str | os.PathLike) -> Path:
    """Create `folder` (and its parents) and write, sync and remove a probe file in it."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
        try:
            os.write(fd, b"probe\n")
            os.fsync(fd)  # a full disk may only say so here
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as exc:
        raise OutputError(folder, _cause(exc)) from None
    return folder


@contextmanager
def writing(path: str | os.PathLike) -> Iterator[None]:
    """`OSError` inside -> `OutputError` naming `path` (the file meant, not a temporary one)."""
    try:
        yield
    except OSError as exc:
        raise OutputError(path, _cause(exc)) from None


class WholeLineFile:
    """A text file that only ever holds whole lines (see the module's docstring). File-like enough
    for `csv.writer` and python-can's text log writers: `write`, `flush`, `tell`, `close`."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise OutputError(self.path, _cause(exc)) from None
        self._size = 0  # bytes of whole lines in the file
        self.lines = 0

    @property
    def closed(self) -> bool:
        return self._fd < 0

    def write(self, text: str) -> int:
        if not text.endswith("\n"):
            raise ValueError(f"{self.path}: WholeLineFile.write takes whole lines, got {text[-40:]!r}")
        data = text.encode("utf-8")
        done = 0
        try:
            while done < len(data):  # a short write: the next one says why (ENOSPC, EFBIG) or goes on
                done += os.write(self._fd, data[done:])
        except OSError as exc:
            self._cut_back()
            raise OutputError(self.path, _cause(exc)) from None
        self._size += done
        self.lines += text.count("\n")
        return len(text)

    def _cut_back(self) -> None:
        """Back to the last whole line. If even that fails (an I/O error), the torn tail stays, and
        the readers reject a last line without its newline."""
        try:
            os.ftruncate(self._fd, self._size)
            os.lseek(self._fd, self._size, os.SEEK_SET)
        except OSError:
            pass

    def flush(self) -> None:  # every write is already in the kernel's hands
        pass

    def tell(self) -> int:
        return self._size

    def close(self) -> None:
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            os.close(fd)

    def __enter__(self) -> WholeLineFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class HeldCtrlC:
    """SIGINT held inside the `with`: counted in `pressed`, never raised, for the caller to act on
    where it can (the drive loop, once per cycle; after the results are written). Nested, the inner
    one shares the outer's count. Outside the main thread, or where SIGINT is not Python's default
    handler (ignored in a campaign's workers), it changes nothing and `pressed` stays 0."""

    def __init__(self) -> None:
        self._pressed = 0
        self._outer: HeldCtrlC | None = None
        self._previous = None

    @property
    def pressed(self) -> int:
        return self._outer.pressed if self._outer is not None else self._pressed

    def _on_sigint(self, signum, frame) -> None:
        self._pressed += 1

    def __enter__(self) -> HeldCtrlC:
        if threading.current_thread() is threading.main_thread():
            current = signal.getsignal(signal.SIGINT)
            if getattr(current, "__self__", None).__class__ is HeldCtrlC:
                self._outer = current.__self__
            elif current is signal.default_int_handler:
                self._previous = signal.signal(signal.SIGINT, self._on_sigint)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
