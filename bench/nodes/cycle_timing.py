"""The bench's own timing in real time: how late each cycle started, how long the loop went
unscheduled, and whether a gap in the ECU's answers was the ECU's or the bench's.

In real time the bench keeps the DBC's plant cycle (10 ms) on the wall clock. Every cycle it
records its lateness (start - deadline) and the loop thread's `run_delay` since the cycle before:
the time it was runnable but waited for a CPU (`/proc/thread-self/schedstat`, Linux schedstats;
None where the kernel has none). From these:
- a **late** cycle started more than `LATE_S` after its deadline; a **missed** one a whole cycle
  or more after it (its slot on the bus went by without the bench's frames);
- a **stall** is the time from a late cycle's deadline to its start: the bench was not keeping its
  cycle; stalls decide who was lost (`classify_ecu_gap`): the ECU is judged on the time the bench
  kept its cycle, so a gap in its answers that a stall of the bench explains is the bench's
  overrun, not `ecu_lost`;
- an **overrun** episode is a run of consecutive cycles later than `overrun_s` (default one
  cycle): one BENCH_OVERRUN event each, with its longest lateness and the run_delay in it;
- the run's timing **contract** is broken when a cycle started later than `contract_s` (what the
  ECU tolerates of the bench's frames: the emulator's VehicleState timeout) or an ECU gap was the
  bench's: the run then says so as its result.
"""

from __future__ import annotations

import enum
import os
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

LATE_S = 1e-3  # s: a cycle started later than this after its deadline is late (the 1 ms jitter target)
SCHEDSTAT_PATHS = ("/proc/thread-self/schedstat", "/proc/self/schedstat")


class RunDelayProbe:
    """The calling thread's run_delay (ns, time runnable but waiting for a CPU) from Linux
    schedstats, opened once and re-read with pread; `read()` is None where the kernel has none."""

    def __init__(self, paths: Sequence[str] = SCHEDSTAT_PATHS) -> None:
        self.fd: int | None = None
        self.source = "none (no schedstat in /proc)"
        for path in paths:
            try:
                fd = os.open(path, os.O_RDONLY)
            except OSError:
                continue
            if _run_delay(os.pread(fd, 128, 0)) is not None:
                self.fd, self.source = fd, path
                break
            os.close(fd)

    def read(self) -> int | None:
        if self.fd is None:
            return None
        try:
            return _run_delay(os.pread(self.fd, 128, 0))
        except OSError:
            return None

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def _run_delay(text: bytes) -> int | None:
    """schedstat's second field: "<cpu time ns> <run_delay ns> <timeslices>"."""
    parts = text.split()
    return int(parts[1]) if len(parts) >= 3 and parts[1].isdigit() else None


def process_run_delay_ns(pid: int) -> int | None:
    """Summed run_delay of every thread of process `pid` (None where unreadable)."""
    base = f"/proc/{pid}/task"
    try:
        tasks = os.listdir(base)
    except OSError:
        return None
    total, seen = 0, False
    for tid in tasks:
        try:
            with open(f"{base}/{tid}/schedstat", "rb") as f:
                value = _run_delay(f.read())
        except OSError:
            continue
        if value is not None:
            total, seen = total + value, True
    return total if seen else None


# ----------------------------------------------------------------------------- pure parts


def stall_intervals(deadlines: Sequence[float], starts: Sequence[float], late_s: float = LATE_S
                    ) -> list[tuple[float, float]]:
    """[deadline, start] of every cycle that started more than `late_s` late, overlapping ones merged."""
    out: list[tuple[float, float]] = []
    for d, s in zip(deadlines, starts):
        if s - d > late_s:
            if out and d <= out[-1][1]:
                out[-1] = (out[-1][0], max(out[-1][1], s))
            else:
                out.append((d, s))
    return out


def overlap(intervals: Sequence[tuple[float, float]], a: float, b: float) -> float:
    """How much of [a, b] the (disjoint) intervals cover."""
    return sum(max(0.0, min(e, b) - max(s, a)) for s, e in intervals)


class GapVerdict(enum.Enum):
    WITHIN = "within"  # the ECU answered within its timeout
    BENCH_OVERRUN = "bench_overrun"  # longer than the timeout, but not counting the bench's own stalls
    ECU_LOST = "ecu_lost"  # silent longer than the timeout while the bench kept its cycle


def classify_ecu_gap(last_answer: float, now: float, stalls: Sequence[tuple[float, float]],
                     timeout_s: float) -> GapVerdict:
    """Whose is a gap in the ECU's answers from `last_answer` to `now`: the ECU is judged only on
    the time the bench kept its cycle (the gap less the bench's stalls in it)."""
    gap = now - last_answer
    if gap <= timeout_s:
        return GapVerdict.WITHIN
    if gap - overlap(stalls, last_answer, now) > timeout_s:
        return GapVerdict.ECU_LOST
    return GapVerdict.BENCH_OVERRUN


@dataclass(frozen=True)
class Overrun:
    """A run of consecutive cycles each later than the overrun threshold."""

    t: float  # run time of its first cycle
    first_cycle: int
    cycles: int
    max_lateness_s: float
    run_delay_s: float | None  # the loop's unscheduled time over these cycles

    def detail(self, contract_s: float) -> str:
        unscheduled = "" if self.run_delay_s is None else f", unscheduled {self.run_delay_s * 1e3:.1f} ms of it"
        broke = f"; beyond the {contract_s * 1e3:.0f} ms the ECU tolerates" if self.max_lateness_s > contract_s else ""
        return (f"the bench was late: {self.cycles} cycle(s) from cycle {self.first_cycle}, up to "
                f"{self.max_lateness_s * 1e3:.1f} ms after the deadline{unscheduled}{broke}")


def overrun_episodes(t: Sequence[float], lateness: Sequence[float], run_delay: Sequence[float | None],
                     overrun_s: float, first_cycle: int = 0) -> list[Overrun]:
    """The overrun episodes of a series of cycles (run time, lateness s, run_delay delta s or None)."""
    out: list[Overrun] = []
    start = None
    for i in range(len(lateness) + 1):
        over = i < len(lateness) and lateness[i] > overrun_s
        if over and start is None:
            start = i
        elif not over and start is not None:
            delays = run_delay[start:i]
            out.append(Overrun(float(t[start]), first_cycle + start, i - start, float(max(lateness[start:i])),
                               None if any(d is None for d in delays) else float(sum(delays))))
            start = None
    return out


def _stats_ms(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(values, 50) * 1e3), "p99": float(np.percentile(values, 99) * 1e3),
            "max": float(values.max() * 1e3)}


def timing_summary(lateness: Sequence[float], run_delay: Sequence[float | None], cycle_s: float,
                   periods: Sequence[float] = (), late_s: float = LATE_S) -> dict:
    """The timing block of a run's summary from its cycles' lateness (s) and run_delay deltas (s,
    None where unmeasured); `periods` are the times between consecutive cycle starts (s)."""
    late = np.asarray(lateness, dtype=float)
    deadlines = np.arange(late.size) * cycle_s  # the cycles' deadlines are on one grid
    stalls = stall_intervals(deadlines, deadlines + late, late_s)
    delays = [d for d in run_delay if d is not None]
    jitter = np.abs(np.asarray(periods, dtype=float) - cycle_s)
    return {
        "applicable": True,
        "cycles": int(late.size),
        "lateness_ms": _stats_ms(late),
        "period_jitter_ms": _stats_ms(jitter),
        "late_cycles": int(np.count_nonzero(late > late_s)),
        "missed_cycles": int(np.count_nonzero(late >= cycle_s)),
        "longest_stall_ms": float(max((e - a for a, e in stalls), default=0.0) * 1e3),
        "run_delay_ms": None if len(delays) < len(run_delay) or not delays else {
            "total": float(sum(delays) * 1e3), "max_per_cycle": float(max(delays) * 1e3)},
    }


# ----------------------------------------------------------------------------- the recorder


@dataclass
class CycleTiming:
    """Per-cycle timing of a real-time loop (the caller paces; this records and judges).

    `cycle(t, deadline, start)` once per cycle, from the loop's own thread (its run_delay is read);
    `ecu_gap(last_answer, now, timeout_s)` when the ECU's answers are overdue; `take_events()`
    hands over what ended since (overrun episodes, the ECU gaps that were the bench's)."""

    cycle_s: float
    overrun_s: float | None = None  # default: one cycle
    contract_s: float = 0.05
    late_s: float = LATE_S
    clock: Callable[[], float] = time.monotonic
    probe: RunDelayProbe | None = None
    t: list[float] = field(default_factory=list)
    lateness: list[float] = field(default_factory=list)
    run_delay: list[float | None] = field(default_factory=list)
    periods: list[float] = field(default_factory=list)
    stalls: list[tuple[float, float]] = field(default_factory=list)
    overruns: list[Overrun] = field(default_factory=list)
    bench_gaps: list[tuple[float, float, float]] = field(default_factory=list)  # (run time, gap s, stalled s)
    gc_in_slack_s: float = 0.0
    _pending: list = field(default_factory=list)
    _open: int | None = None  # index of the current overrun episode's first cycle
    _last_delay_ns: int | None = None
    _last_start: float | None = None

    def __post_init__(self) -> None:
        if self.overrun_s is None:
            self.overrun_s = self.cycle_s
        if self.probe is None:
            self.probe = RunDelayProbe()

    def cycle(self, t: float, deadline: float, start: float) -> None:
        late = start - deadline
        now_ns = self.probe.read()
        if not self.lateness:  # the first cycle is the baseline: what came before it is the setup's
            delay = None if now_ns is None else 0.0
        else:
            delay = None if now_ns is None or self._last_delay_ns is None else (now_ns - self._last_delay_ns) * 1e-9
        self._last_delay_ns = now_ns
        i = len(self.lateness)
        self.t.append(t)
        self.lateness.append(late)
        self.run_delay.append(delay)
        if self._last_start is not None:
            self.periods.append(start - self._last_start)
        self._last_start = start
        if late > self.late_s:
            if self.stalls and deadline <= self.stalls[-1][1]:
                self.stalls[-1] = (self.stalls[-1][0], max(self.stalls[-1][1], start))
            else:
                self.stalls.append((deadline, start))
        if late > self.overrun_s and self._open is None:
            self._open = i
        elif late <= self.overrun_s and self._open is not None:
            self._close(i)

    def _close(self, end: int) -> None:
        start, self._open = self._open, None
        episode = overrun_episodes(self.t[start:end], self.lateness[start:end], self.run_delay[start:end],
                                   self.overrun_s, start)[0]
        self.overruns.append(episode)
        self._pending.append(("overrun", episode.t, episode.detail(self.contract_s)))

    def ecu_gap(self, t: float, last_answer: float, now: float, timeout_s: float,
                what: str = "ActuatorCommand") -> GapVerdict:
        """Judge a gap in the ECU's answers; a gap that was the bench's is recorded (once per gap)."""
        verdict = classify_ecu_gap(last_answer, now, self.stalls, timeout_s)
        if verdict is GapVerdict.BENCH_OVERRUN and not (self.bench_gaps and self.bench_gaps[-1][0] == last_answer):
            stalled = overlap(self.stalls, last_answer, now)
            self.bench_gaps.append((last_answer, now - last_answer, stalled))
            self._pending.append(("ecu_gap", t, f"no {what} for {(now - last_answer) * 1e3:.0f} ms after the "
                                                f"bench itself stalled {stalled * 1e3:.0f} ms of it: the bench's "
                                                "overrun, not the ECU's"))
        return verdict

    def take_events(self, final: bool = False) -> list[tuple[str, float, str]]:
        """(kind, run time, detail) of what ended since the last call; `final`: close an open episode."""
        if final and self._open is not None:
            self._close(len(self.lateness))
        out, self._pending = self._pending, []
        return out

    def broken(self) -> str | None:
        """Why the bench broke its timing contract in this run (None: it kept it)."""
        worst = max((o.max_lateness_s for o in self.overruns), default=0.0)
        if self.bench_gaps:
            _, gap, stalled = self.bench_gaps[0]
            return (f"bench overrun: the bench stalled {stalled * 1e3:.0f} ms and the ECU's answers were missing "
                    f"{gap * 1e3:.0f} ms ({len(self.bench_gaps)} such gap(s))")
        if worst > self.contract_s:
            return (f"bench overrun: a cycle started {worst * 1e3:.0f} ms late, beyond the "
                    f"{self.contract_s * 1e3:.0f} ms the ECU tolerates")
        return None

    def summary(self) -> dict:
        out = timing_summary(self.lateness, self.run_delay, self.cycle_s, self.periods, self.late_s)
        out.update({
            "overrun_threshold_ms": float(self.overrun_s * 1e3),
            "contract_ms": float(self.contract_s * 1e3),
            "overruns": len(self.overruns) + (self._open is not None),
            "ecu_gaps_from_bench": len(self.bench_gaps),
            "contract_kept": self.broken() is None,
            "run_delay_source": self.probe.source,
            "gc_in_slack_ms": float(self.gc_in_slack_s * 1e3),
        })
        return out

    def close(self) -> None:
        self.probe.close()


def not_applicable(why: str) -> dict:
    """The timing block of a run without deadlines (lockstep, or no bus)."""
    return {"applicable": False, "why": why}
