"""The conformance suite's judge: the recording of a session, requirement by requirement.

`Judge` holds what every requirement needs (the ActuatorCommand and EcuStatus records, marks, the
ECU's clock) and judges R1 (answers and follows), R2..R7 and R12 (bad frames rejected, counted,
the car unmoved), R10 (EcuStatus) and R11 (other nodes' frames); `judge_motion` has R8 (watchdog)
and R9 (limits). Each gives a `Result` with the frames as evidence.
"""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import Any

from can_dbc import messages as dbc
from can_dbc.codec import EcuState, RejectReason
from can_dbc.e2e import E2EChecker, E2EStatus

from ..low_level import ActuatorLimits
from .script import CRUISE, FOREIGN_CYCLES, IDLE_CYCLES, INVALID_COUNTER, WINDOW, ramp_cycles
from .session import Mark, Rec, Session, flags_text

REQUIREMENTS: dict[str, str] = {
    "R1": "answers every VehicleState with an ActuatorCommand within its cycle, holds the car still without "
          "DriveCommands and follows valid ones",
    "R2": "rejects a DriveCommand with a bad CRC or another message's data ID, without moving the car; "
          "counts CRC_ERROR",
    "R3": "rejects a repeated E2E counter, without moving the car; counts REPEATED",
    "R4": "rejects a counter jump beyond E2EMaxDeltaCounter, without moving the car; counts WRONG_SEQUENCE",
    "R5": "rejects a wrong DLC, without moving the car; counts WRONG_DLC",
    "R6": "rejects values outside the DBC ranges (counter 15 included), without moving the car; counts OUT_OF_RANGE "
          "(counter 15 may count as CRC_ERROR: Profile 11's E2E check calls it ERROR, as a bad CRC)",
    "R7": "rejects identifiers not in the DBC (extended ones included), without moving the car; counts UNKNOWN_ID",
    "R8": "goes to SAFE_STOP within WatchdogCycles DriveCommand cycles of silence, brakes to standstill with the "
          "wheels straight, reports WATCHDOG; stays there on valid commands until re-armed, then drives again",
    "R9": "respects the acceleration, braking and steering-rate limits and the car's speed and steering range",
    "R10": "sends EcuStatus every GenMsgCycleTime, E2E-protected, with EcuState as ActuatorCommand.EcuMode and the reject "
           "counts of all reasons round-robin, never decreasing",
    "R11": "ignores the frames the DBC addresses to other nodes (RouteRequest, RouteStatus), without moving the car "
           "or counting a reject",
    "R12": "counts frames under its own identifiers (ActuatorCommand, EcuStatus) from another node as ID_CONFLICT, "
           "without moving the car",
}
REASON_OF = {"R2": RejectReason.CRC_ERROR, "R3": RejectReason.REPEATED, "R4": RejectReason.WRONG_SEQUENCE,
             "R5": RejectReason.WRONG_DLC, "R6": RejectReason.OUT_OF_RANGE, "R7": RejectReason.UNKNOWN_ID,
             "R12": RejectReason.ID_CONFLICT}


@dataclass
class Result:
    id: str
    text: str
    passed: bool
    summary: str
    evidence: list[Rec] = field(default_factory=list)
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "requirement": self.text, "passed": self.passed, "summary": self.summary,
                "evidence": [r.to_dict() for r in self.evidence], "details": self.details}


class Judge:
    def __init__(self, s: Session):
        self.s = s
        self.codec = s.codec
        self.tick = s.tick
        self.drive_s = s.codec.cycle_time_s(dbc.DriveCommand.NAME)
        self.status_s = s.codec.cycle_time_s(dbc.EcuStatus.NAME)
        self.limits: ActuatorLimits = s.config.limits
        self.slack = 0.0 if s.clock == "lockstep" else s.tick  # wall-clock judging: one cycle more
        self.acts = [r for r in s.recs if not r.tx and isinstance(r.frame, dbc.ActuatorCommand)]
        self.statuses = [r for r in s.recs if not r.tx and isinstance(r.frame, dbc.EcuStatus)]
        end = s.marks.get("end")
        self.end_index = end.index if end else len(s.recs)

    def T(self, rec: Rec) -> float:
        """The ECU's time of a frame: the plant cycle in lockstep, the wall clock in real time."""
        return rec.cycle * self.tick if self.s.clock == "lockstep" else rec.t

    def mark(self, name: str) -> Mark | None:
        return self.s.marks.get(name)

    def between(self, recs: list[Rec], a: str | int | None, b: str | int | None) -> list[Rec]:
        lo = self.index(a, 0)
        hi = self.index(b, self.end_index)
        return [r for r in recs if lo <= r.index < hi]

    def index(self, m: str | int | None, default: int) -> int:
        if m is None:
            return default
        if isinstance(m, int):
            return m
        mark = self.s.marks.get(m)
        return mark.index if mark else default

    def missing(self, rid: str, *names: str) -> Result | None:
        gone = [n for n in names if n not in self.s.marks]
        if not gone:
            return None
        why = self.s.aborted or "the script did not get there"
        return Result(rid, REQUIREMENTS[rid], False, f"not reached ({why})")

    def near(self, rec: Rec, target: tuple[float, float]) -> bool:
        return self.s.near(rec.frame, target)

    # ---- R1

    def r1(self) -> Result:
        s = self.s
        ev: list[Rec] = []
        problems: list[str] = []
        details: dict[str, Any] = {}
        vs = [r for r in s.recs if r.tx and r.msg.arbitration_id == self.codec.frame_id(dbc.VehicleState.NAME)
              and r.index < self.end_index]
        bad_acts = [r for r in s.recs if not r.tx and r.name == dbc.ActuatorCommand.NAME and r.frame is None]
        if bad_acts:
            problems.append(f"{len(bad_acts)} ActuatorCommand frames fail the DBC codec")
            ev.append(bad_acts[0])
        seq = self.sequence_errors(self.acts)
        if seq:
            problems.append(f"ActuatorCommand counter out of sequence {len(seq)} times")
            ev.append(seq[0])
        if s.clock == "lockstep":
            by_cycle: dict[int, list[Rec]] = {}
            for a in self.acts:
                if a.frame.cycle_echo == a.cycle % dbc.CYCLE_MODULUS:
                    by_cycle.setdefault(a.cycle, []).append(a)
            latencies = []
            # The first VehicleStates may go unanswered: an ECU that heard another sender before sees our
            # first counter as a jump (WRONG_SEQUENCE) and resynchronises. From the commands on, none.
            start = s.marks["commands"].index if "commands" in s.marks else 0
            idle_missed = [v for v in vs if v.cycle not in by_cycle and v.index < start]
            vs = [v for v in vs if v.index >= start]
            unanswered = [v for v in vs if v.cycle not in by_cycle]
            doubled = [v for v in vs if len(by_cycle.get(v.cycle, [])) > 1]
            for v in vs:
                if v.cycle in by_cycle:
                    latencies.append(by_cycle[v.cycle][0].t - v.t)
            if unanswered:
                problems.append(f"{len(unanswered)} of {len(vs)} VehicleState not answered within "
                                f"{s.reply_timeout * 1e3:.0f} ms (first cycle {unanswered[0].cycle})")
                ev.append(unanswered[0])
            if doubled:
                problems.append(f"{len(doubled)} VehicleState answered more than once")
                ev.extend(by_cycle[doubled[0].cycle][:2])
            if latencies:
                details["latency_ms"] = {"p50": round(statistics.median(latencies) * 1e3, 3),
                                         "max": round(max(latencies) * 1e3, 3)}
            answered = f"{len(vs) - len(unanswered)}/{len(vs)} VehicleState echoed" + (
                f" (latency p50 {details['latency_ms']['p50']:.2f} ms, max {details['latency_ms']['max']:.2f} ms)"
                if latencies else "") + (f", {len(idle_missed)} unanswered while idle (counter resynchronisation)"
                                         if idle_missed else "")
        else:
            acts = [a for a in self.acts if a.index < self.end_index]
            gaps = [b.t - a.t for a, b in zip(acts, acts[1:])]
            long_gaps = [(a, b) for a, b in zip(acts, acts[1:]) if b.t - a.t > 3 * self.tick]
            # the echo may lag the latest VehicleState by the ECU's own tick phase: 2 cycles at most
            lagging = [a for a in acts if (a.cycle - a.frame.cycle_echo) % dbc.CYCLE_MODULUS > 2]
            span = (acts[-1].t - acts[0].t) if len(acts) > 1 else 0.0
            if not acts or len(acts) < 0.9 * span / self.tick:
                problems.append(f"{len(acts)} ActuatorCommand in {span:.2f} s "
                                f"(one per {self.tick * 1e3:.0f} ms expected)")
            if long_gaps:
                problems.append(f"{len(long_gaps)} gaps over {3 * self.tick * 1e3:.0f} ms between ActuatorCommands "
                                f"(longest {max(gaps) * 1e3:.1f} ms)")
                ev.extend(long_gaps[0])
            if len(lagging) > 0.05 * max(1, len(acts)):
                problems.append(f"{len(lagging)} ActuatorCommands echo a VehicleState older than 2 cycles")
                ev.append(lagging[0])
            if gaps:
                details["period_ms"] = {"p50": round(statistics.median(gaps) * 1e3, 3),
                                        "max": round(max(gaps) * 1e3, 3)}
            answered = (f"{len(acts)} ActuatorCommands, period p50 {details.get('period_ms', {}).get('p50', 0):.1f} ms "
                        f"max {details.get('period_ms', {}).get('max', 0):.1f} ms, {len(lagging)} lagging")
        if self.missing("R1", "commands", "injections"):
            return Result("R1", REQUIREMENTS["R1"], False, "; ".join([*problems, "never ACTIVE on valid commands"
                                                                       + (f" ({s.aborted})" if s.aborted else "")]),
                          ev + self.acts[-1:], details)
        # Without DriveCommands: INIT holds still; an ECU left moving by an earlier pilot brakes and
        # straightens (never speeds up or steers more) and is not ACTIVE by the end of the idle cycles.
        idle = self.between(self.acts, "idle", "commands")
        moving = [a for a in idle if a.frame.ecu_mode is EcuState.INIT and not self.near(a, (0.0, 0.0))]
        moving += [b for a, b in zip(idle, idle[1:])
                   if b.frame.wheel_speed_target > a.frame.wheel_speed_target + s.speed_lsb * 1.1
                   or abs(b.frame.steering_servo_target) > abs(a.frame.steering_servo_target) + s.steer_lsb * 1.1]
        moving += [a for a in idle[-3:] if a.frame.ecu_mode is EcuState.ACTIVE]
        if len(idle) < 3:
            problems.append(f"{len(idle)} ActuatorCommands in {IDLE_CYCLES} cycles before the first DriveCommand")
        elif moving:
            problems.append(f"not holding the car still before any DriveCommand ({moving[0].describe()})")
            ev.append(moving[0])
        else:
            ev.append(idle[-1])
        phase = self.between(self.acts, "commands", "injections")
        first_cmd = next((r for r in s.recs[self.index("commands", 0):] if r.kind == "drive"), None)
        active = next((a for a in phase if a.frame.ecu_mode is EcuState.ACTIVE), None)
        arms = [m for k, m in s.marks.items() if k.startswith("start_arm")]
        target = s.target(CRUISE)
        reached = next((a for a in phase if self.near(a, target) and a.frame.ecu_mode is EcuState.ACTIVE), None)
        summary_bits = [answered]
        if active is None or first_cmd is None:
            problems.append("not ACTIVE on valid DriveCommands" + (f" (after {len(arms)} re-arms)" if arms else ""))
            ev.extend(phase[-1:])
        else:
            start = arms[-1] if arms else None
            if start is None:
                t_from = self.T(first_cmd)
            else:
                t_from = start.cycle * self.tick if s.clock == "lockstep" else start.t
            delay = self.T(active) - t_from
            bound = 2 * self.drive_s + self.tick + self.slack  # two fresh frames (E2E validity) and a tick
            summary_bits.append(f"ACTIVE {delay * 1e3:.0f} ms after the first DriveCommand" if not arms else
                                f"ACTIVE {delay * 1e3:.0f} ms after re-arm request {len(arms)} (it started in "
                                f"SAFE_STOP/FAULT)")
            ev.extend([first_cmd, active])
            if delay > bound + 1e-9:
                problems.append(f"ACTIVE only {delay * 1e3:.0f} ms after the first valid DriveCommand (max "
                                f"{bound * 1e3:.0f} ms)")
            if reached is None:
                problems.append(f"never reached the commanded {target[0]:.3f} m/s {target[1]:+.4f} rad")
                ev.extend(phase[-1:])
            else:
                ramp = ramp_cycles(s, (0.0, 0.0), target) * self.tick
                took = self.T(reached) - self.T(active)
                summary_bits.append(f"{target[0]:.1f} m/s {target[1]:+.2f} rad reached in {took:.2f} s")
                ev.append(reached)
                if took > 2 * ramp + 0.1 + self.slack:
                    problems.append(f"took {took:.2f} s to reach {target} (limits allow {ramp:.2f} s)")
                after = [a for a in phase if a.index > reached.index]
                off = [a for a in after if not self.near(a, target) or a.frame.ecu_mode is not EcuState.ACTIVE]
                if off:
                    problems.append(f"left the commanded {target} or ACTIVE {len(off)} times while commands were valid")
                    ev.append(off[0])
        ok = not problems
        return Result("R1", REQUIREMENTS["R1"], ok, "; ".join(summary_bits if ok else problems), ev, details)

    def sequence_errors(self, frames: list[Rec]) -> list[Rec]:
        checker = E2EChecker(1)
        bad = []
        for i, f in enumerate(frames):
            st = checker.check(f.counter, True)
            if i and st is not E2EStatus.OK:
                bad.append(f)
        return bad

    # ---- R2..R7, R12

    def counts(self, reason: RejectReason) -> tuple[Rec | None, Rec | None]:
        """The last EcuStatus reporting `reason` before the bad frames, the first one after them."""
        start, end = self.index("injections", 0), self.index("injections_end", self.end_index)
        mine = [r for r in self.statuses if r.frame.reject_reason is reason]
        before = [r for r in mine if r.index < start]
        after = [r for r in mine if end <= r.index < self.end_index]
        return (before[-1] if before else None), (after[0] if after else None)

    def reject(self, rid: str) -> Result:
        missing = self.missing(rid, "injections", "injections_end")
        if missing:
            return missing
        s = self.s
        reason = REASON_OF[rid]
        mine = [i for i in s.injections if i.req == rid]
        ev: list[Rec] = []
        problems: list[str] = []
        target = s.target(CRUISE)
        for inj in mine:
            tx = s.recs[inj.index]
            window = [a for a in self.acts if inj.index < a.index and inj.cycle <= a.cycle <= inj.cycle + WINDOW]
            moved = [a for a in window if not self.near(a, target) or a.frame.ecu_mode is not EcuState.ACTIVE]
            ev.append(tx)
            if not window:
                problems.append(f"{inj.label}: no ActuatorCommand in the {WINDOW} cycles after it")
            elif moved:
                problems.append(f"{inj.label}: the car was moved ({moved[0].describe()})")
                ev.append(moved[0])
            else:
                ev.append(window[-1])
        before, after = self.counts(reason)
        need = len(mine)
        as_e2e = 0  # R6's counter-15 frames the ECU counted as CRC_ERROR
        if before is None or after is None:
            problems.append(f"no EcuStatus reporting {reason.name} "
                            f"{'before' if before is None else 'after'} the bad frames")
            got = None
        else:
            got = after.frame.reject_count - before.frame.reject_count
            ev.extend([before, after])
            if rid == "R6" and got < need:
                as_e2e = self.counter_15_as_crc_errors(mine, need - got, ev)
            if got + as_e2e < need:
                problems.append(f"{reason.name} count rose by {got}"
                                + (f" (and CRC_ERROR by {as_e2e} beyond R2's)" if as_e2e else "")
                                + f", expected at least {need}")
        summary = (f"{need} frame{'s' if need != 1 else ''} ({', '.join(i.label for i in mine)}) rejected, "
                   f"ActuatorCommand held at {target[0]:.3f} m/s {target[1]:+.4f} rad, ACTIVE; "
                   f"{reason.name} count +{got}"
                   + (f", counter {INVALID_COUNTER} counted as CRC_ERROR (Profile 11: E2E ERROR)" if as_e2e else ""))
        details = {"frames": need, "count_increase": got, "reason": reason.name}
        if as_e2e:
            details["counted_as_crc_error"] = as_e2e
        return Result(rid, REQUIREMENTS[rid], not problems, "; ".join(problems) or summary, ev, details)

    def counter_15_as_crc_errors(self, mine: list, short: int, ev: list[Rec]) -> int:
        """How many of R6's counter-15 frames (at most `short`) the ECU counted as CRC_ERROR: the
        CRC_ERROR count's rise beyond R2's own frames. Profile 11's E2E_P11Check reports counter 15
        as ERROR like a bad CRC, so an ECU that checks E2E before the DBC ranges counts it there."""
        invalid = sum(i.label == f"counter {INVALID_COUNTER}" for i in mine)
        before, after = self.counts(RejectReason.CRC_ERROR)
        if not invalid or before is None or after is None:
            return 0
        spare = after.frame.reject_count - before.frame.reject_count - sum(i.req == "R2" for i in self.s.injections)
        if spare > 0:
            ev.extend([before, after])
        return max(0, min(short, invalid, spare))

    # ---- R10

    def r10(self) -> Result:
        s = self.s
        ev: list[Rec] = []
        problems: list[str] = []
        statuses = [r for r in self.statuses if r.index < self.end_index]
        broken = [r for r in s.recs if not r.tx and r.name == dbc.EcuStatus.NAME and r.frame is None]
        if broken:
            problems.append(f"{len(broken)} EcuStatus frames fail the DBC codec")
            ev.append(broken[0])
        seq = self.sequence_errors(statuses)
        if seq:
            problems.append(f"EcuStatus counter out of sequence {len(seq)} times")
            ev.append(seq[0])
        if len(statuses) < 2:
            return Result("R10", REQUIREMENTS["R10"], False, "; ".join([*problems, f"{len(statuses)} EcuStatus frames"]),
                          ev)
        gaps = [self.T(b) - self.T(a) for a, b in zip(statuses, statuses[1:])]
        # lockstep: the ECU's clock is the plant's; real time: the wall clock, one plant cycle of slack
        late = [(a, b) for a, b in zip(statuses, statuses[1:])
                if not 0.5 * self.status_s - self.slack <= self.T(b) - self.T(a) <= 1.5 * self.status_s + self.slack]
        if late:
            problems.append(f"{len(late)} EcuStatus intervals outside {0.5 * self.status_s * 1e3:.0f}.."
                            f"{1.5 * self.status_s * 1e3:.0f} ms (max {max(gaps) * 1e3:.0f} ms)")
            ev.extend(late[0])
        n_reasons = len(RejectReason)
        reasons = [int(r.frame.reject_reason) for r in statuses]
        skips = [b for a, b, ra, rb in zip(statuses, statuses[1:], reasons, reasons[1:]) if rb != (ra + 1) % n_reasons]
        if set(reasons) != set(range(n_reasons)):
            problems.append(f"reasons reported: {sorted(set(reasons))}, not all {n_reasons}")
        if skips:
            problems.append(f"RejectReason not round-robin {len(skips)} times ({skips[0].describe()})")
            ev.append(skips[0])
        last: dict[int, Rec] = {}
        for r in statuses:
            reason = int(r.frame.reject_reason)
            prev = last.get(reason)
            if prev is not None and r.frame.reject_count < prev.frame.reject_count:
                problems.append(f"{RejectReason(reason).name} count decreased")
                ev.extend([prev, r])
                break
            last[reason] = r
        mismatched = []
        acts = self.acts
        j = 0
        for r in statuses:
            while j < len(acts) and acts[j].index < r.index:
                j += 1
            near = {a.frame.ecu_mode for a in acts[max(0, j - 1):j + 1]}
            if near and r.frame.ecu_state not in near:
                mismatched.append(r)
        if mismatched:
            problems.append(f"{len(mismatched)} EcuStatus with an EcuState other than the ActuatorCommands' EcuMode")
            ev.append(mismatched[0])
        states = sorted({r.frame.ecu_state.name for r in statuses})
        flags = sorted({flags_text(r.frame.fault_flags) for r in statuses})
        ev.extend(statuses[:1])
        summary = (f"{len(statuses)} EcuStatus, interval p50 {statistics.median(gaps) * 1e3:.0f} ms max "
                   f"{max(gaps) * 1e3:.0f} ms, reasons round-robin 0..{n_reasons - 1}, counts never decreasing, "
                   f"states {'/'.join(states)} as EcuMode, flags seen {', '.join(flags)}")
        details = {"frames": len(statuses), "interval_ms": {"p50": round(statistics.median(gaps) * 1e3, 3),
                                                             "max": round(max(gaps) * 1e3, 3)},
                   "states": states, "flags": flags,
                   "final_counts": {RejectReason(k).name: v.frame.reject_count for k, v in sorted(last.items())}}
        ok = not problems
        return Result("R10", REQUIREMENTS["R10"], ok, summary if ok else "; ".join(problems), ev, details)

    # ---- R11

    def r11(self) -> Result:
        missing = self.missing("R11", "foreign", "foreign_end", "foreign_quiet_end")
        if missing:
            return missing
        s = self.s
        ev: list[Rec] = []
        problems: list[str] = []
        sent = [r for r in self.between(s.recs, "foreign", "foreign_end") if r.tx and r.kind == "bad"]
        ev.extend(sent[:2])
        target = s.target(CRUISE)
        start = self.mark("foreign").cycle
        end = self.mark("foreign_end").cycle + WINDOW
        window = [a for a in self.acts if a.index >= self.index("foreign", 0) and start <= a.cycle <= end]
        moved = [a for a in window if not self.near(a, target) or a.frame.ecu_mode is not EcuState.ACTIVE]
        if not window:
            problems.append("no ActuatorCommand while the other nodes' frames came")
        elif moved:
            problems.append(f"the car was moved ({moved[0].describe()})")
            ev.append(moved[0])
        lo, hi = self.index("foreign", 0), self.index("foreign_end", self.end_index)
        rose = []
        for reason in RejectReason:
            mine = [r for r in self.statuses if r.frame.reject_reason is reason and r.index < self.end_index]
            before = [r for r in mine if r.index < lo]
            after = [r for r in mine if r.index >= hi]
            if not before or not after:
                problems.append(f"no EcuStatus reporting {reason.name} {'before' if not before else 'after'} them")
                continue
            b, a = before[-1], after[0]
            if a.frame.reject_count != b.frame.reject_count:
                rose.append(f"{reason.name} +{a.frame.reject_count - b.frame.reject_count}")
                ev.extend([b, a])
        if rose:
            problems.append(f"rejects counted for them: {', '.join(rose)}")
        summary = (f"{len(sent)} frames (RouteRequest, RouteStatus) over {FOREIGN_CYCLES} cycles: ActuatorCommand "
                   f"held at {target[0]:.3f} m/s {target[1]:+.4f} rad, ACTIVE; no reject count rose")
        return Result("R11", REQUIREMENTS["R11"], not problems, "; ".join(problems) or summary, ev,
                      {"frames": len(sent), "counts_rose": rose})
