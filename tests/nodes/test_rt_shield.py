"""The real-time shield (bench/nodes/rt_shield.py): what the system does not permit is a note, not
an error; everything is restored on exit."""

from __future__ import annotations

import ctypes
import errno
import gc
import os

import pytest

from bench.nodes import rt_shield
from bench.nodes.rt_shield import RealTimeShield, collect_in_slack

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no sched_setscheduler (not Linux)")


def _refuse(*args, **kwargs):
    raise PermissionError(errno.EPERM, "Operation not permitted")


class _NoLockLibc:
    def mlockall(self, flags):
        ctypes.set_errno(errno.ENOMEM)
        return -1

    def munlockall(self):
        raise AssertionError("nothing was locked")


def test_scheduling_not_permitted_is_a_note(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    with RealTimeShield(20, pids=[os.getpid()]) as shield:
        report = shield.report
        assert not report.permitted
        assert report.scheduling.startswith("not permitted (SCHED_FIFO 20: loop: Operation not permitted; "
                                            "emulator: Operation not permitted")
        assert "limits.conf" in report.scheduling
        line = report.line()
        assert line.startswith("NOT fully shielded: scheduling not permitted") and "\n" not in line
        assert report.to_dict()["permitted"] is False
    assert gc.isenabled()


def test_memory_lock_not_permitted_is_a_note(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    monkeypatch.setattr(rt_shield, "_libc", lambda: _NoLockLibc())
    with RealTimeShield(20) as shield:
        assert shield.report.memory.startswith("not permitted (mlockall: Cannot allocate memory; memlock limit")
        assert shield.holds_gc and not gc.isenabled()  # the collector is held whatever else is refused
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_shield_restores_what_it_changed():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with RealTimeShield(20) as shield:
        assert not gc.isenabled()
        if "SCHED_FIFO 20 (loop)" in shield.report.scheduling:  # permitted here (root, or an rtprio limit)
            assert os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_FIFO
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_priority_zero_changes_nothing():
    before = os.sched_getscheduler(0)
    with RealTimeShield(0) as shield:
        assert gc.isenabled() and shield.report.permitted and "shielding off" in shield.report.scheduling
        assert os.sched_getscheduler(0) == before


def test_collect_in_slack_only_when_held_due_and_with_time_left():
    assert collect_in_slack(1.0) == 0.0  # the collector runs by itself: nothing to do
    gc.disable()
    try:
        for _ in range(gc.get_threshold()[0] + 10):
            [[]]  # container allocations: generation 0 comes due
        junk = [[] for _ in range(gc.get_threshold()[0] + 10)]
        assert gc.get_count()[0] >= gc.get_threshold()[0]
        assert collect_in_slack(0.0005) == 0.0  # too little slack: not now
        assert collect_in_slack(0.5) > 0.0 and gc.get_count()[0] < gc.get_threshold()[0]
        del junk
    finally:
        gc.enable()
