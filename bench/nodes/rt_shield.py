"""The real-time loop shielded from the rest of the machine, as far as the system permits.

For the length of a real-time drive (`RealTimeShield`, a context manager):
- **scheduling**: the loop's thread (and the emulator process, when the bench started one) on
  SCHED_FIFO at `priority`, so other processes on the machine (a campaign beside it) cannot take
  its CPU; with SCHED_RESET_ON_FORK, so threads and processes started later (torch's pool, the
  figures) do not inherit it. Needs CAP_SYS_NICE or an rtprio limit (`/etc/security/limits.conf`);
- **memory**: `mlockall` (current and future pages, locked as they are touched where the kernel
  has MCL_ONFAULT), so no page of the loop is paged out and faulted back in mid-cycle; needs
  CAP_IPC_LOCK or a memlock limit above the process's size;
- **garbage collector**: `gc.freeze()` after the setup (everything alive then is never scanned
  again) and `gc.disable()`; the loop calls `collect_in_slack` where it would otherwise sleep, and
  a collection runs only when due and only with enough time left before the deadline.
What is not permitted is left as it is and said in one line (`ShieldReport.line`) and in the
summary; nothing here raises. Everything is restored on exit.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import resource
import time
from dataclasses import asdict, dataclass, field
from typing import Sequence

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
SLACK_MIN_S = 0.002  # s: a collection runs only with at least this long left before the deadline
DEFAULT_PRIORITY = 20  # SCHED_FIFO priority: above every normal process, below the kernel's IRQ threads (50)


@dataclass
class ShieldReport:
    """What the shield did: each part as done, or why not."""

    scheduling: str = "not asked"
    memory: str = "not asked"
    gc: str = "not asked"
    permitted: bool = True  # every part that was asked for was done

    def line(self) -> str:
        if "shielding off" in self.scheduling:
            return "not shielded (priority 0: normal scheduling, memory not locked, the collector automatic)"
        head = "shielded" if self.permitted else "NOT fully shielded"
        return f"{head}: scheduling {self.scheduling}; memory {self.memory}; garbage collector {self.gc}"

    def to_dict(self) -> dict:
        return asdict(self)


def _limit_text(limit: int) -> str:
    soft, _ = resource.getrlimit(limit)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)


@dataclass
class RealTimeShield:
    """Scheduling, locked memory and the garbage collector for a real-time drive (see the module)."""

    priority: int = DEFAULT_PRIORITY  # 0: nothing is changed (the unshielded loop)
    pids: Sequence[int] = ()  # other processes of the loop on this host (the emulator)
    report: ShieldReport = field(default_factory=ShieldReport)
    _restore_sched: list = field(default_factory=list)
    _locked: bool = False
    _gc_was_enabled: bool = False
    _gc_owned: bool = False

    def __enter__(self) -> RealTimeShield:
        if self.priority <= 0:
            self.report = ShieldReport("normal (shielding off)", "not locked (shielding off)",
                                       "automatic (shielding off)", True)
            return self
        self.report = ShieldReport(self._schedule(), self._lock_memory(), self._hold_gc())
        self.report.permitted = not any("not permitted" in p for p in
                                        (self.report.scheduling, self.report.memory, self.report.gc))
        return self

    def _schedule(self) -> str:
        if not hasattr(os, "sched_setscheduler"):
            return "not permitted (no SCHED_FIFO on this system)"
        policy = os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0)
        done, refused = [], []
        for who, pid in (("loop", 0), *(("emulator", p) for p in self.pids)):
            try:
                before = (os.sched_getscheduler(pid), os.sched_getparam(pid))
                os.sched_setscheduler(pid, policy, os.sched_param(self.priority))
            except (PermissionError, OSError) as exc:
                refused.append(f"{who}: {exc.strerror or exc}")
                continue
            self._restore_sched.append((pid, before))
            done.append(who)
        if refused and not done:
            return (f"not permitted (SCHED_FIFO {self.priority}: {'; '.join(refused)}; rtprio limit "
                    f"{_limit_text(resource.RLIMIT_RTPRIO)}, see /etc/security/limits.conf)")
        text = f"SCHED_FIFO {self.priority} ({', '.join(done)})"
        return text + (f", not permitted for {'; '.join(refused)}" if refused else "")

    def _lock_memory(self) -> str:
        try:
            libc = _libc()
            flags = MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT
            rc = libc.mlockall(flags)
            if rc != 0 and ctypes.get_errno() == errno.EINVAL:  # a kernel without MCL_ONFAULT
                flags = MCL_CURRENT | MCL_FUTURE
                rc = libc.mlockall(flags)
            err = ctypes.get_errno() if rc != 0 else 0
        except (OSError, AttributeError) as exc:
            return f"not permitted (no mlockall here: {exc})"
        if err:
            return (f"not permitted (mlockall: {os.strerror(err)}; memlock limit "
                    f"{_limit_text(resource.RLIMIT_MEMLOCK)} (bytes), see /etc/security/limits.conf)")
        self._locked = True
        return "locked (mlockall" + (", on fault)" if flags & MCL_ONFAULT else ")")

    def _hold_gc(self) -> str:
        self._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self._gc_owned = True
        return "frozen after setup, collected only in slack time"

    def __exit__(self, *exc) -> None:
        for pid, (policy, param) in reversed(self._restore_sched):
            try:
                os.sched_setscheduler(pid, policy, param)
            except OSError:
                pass  # the emulator may have ended already
        self._restore_sched.clear()
        if self._locked:
            _libc().munlockall()
            self._locked = False
        if self._gc_owned:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
            self._gc_owned = False

    @property
    def holds_gc(self) -> bool:
        return self._gc_owned


def collect_in_slack(left_s: float, clock=time.monotonic) -> float:
    """With the collector held (`gc.isenabled()` False), collect the generation that is due, as
    CPython would, if `left_s` before the deadline allow it; the seconds it took (0: none ran)."""
    if gc.isenabled() or left_s < SLACK_MIN_S:
        return 0.0
    counts, thresholds = gc.get_count(), gc.get_threshold()
    if counts[0] < thresholds[0]:
        return 0.0
    generation = 2 if counts[2] >= thresholds[2] else 1 if counts[1] >= thresholds[1] else 0
    t0 = clock()
    gc.collect(generation)
    return clock() - t0
