"""How the ECU moves the car, judged on a session's recording: R8 (the watchdog: SAFE_STOP, braking
to standstill, re-arm) and R9 (acceleration, braking and steering-rate limits, the car's range)."""

from __future__ import annotations

from typing import Any

from can_dbc import messages as dbc
from can_dbc.codec import EcuState, FaultFlag
from can_dbc.e2e import COUNTER_MODULUS

from .judge import REQUIREMENTS, Judge, Result
from .script import STEPS, ramp_cycles
from .session import Rec


def _targets(rec: Rec) -> tuple[float, float]:
    return rec.frame.wheel_speed_target, rec.frame.steering_servo_target


def r8(j: Judge) -> Result:
    missing = j.missing("R8", "silence", "resume", "arm", "steps")
    if missing:
        return missing
    s = j.s
    n_wd = j.codec.watchdog_cycles(dbc.DriveCommand.NAME)
    ev: list[Rec] = []
    problems: list[str] = []
    last_drive = next(r for r in reversed(s.recs[:j.index("silence", 0)]) if r.kind == "drive")
    silent = j.between(j.acts, "silence", "resume")
    before = [a for a in j.acts if a.index < j.index("silence", 0)][-1:]
    if before and before[0].frame.ecu_mode is not EcuState.ACTIVE:
        problems.append("not ACTIVE when the DriveCommands stopped")
    entry = next((a for a in silent if a.frame.ecu_mode is EcuState.SAFE_STOP), None)
    ev.append(last_drive)
    lo, hi = (n_wd - 1) * j.drive_s, n_wd * j.drive_s + j.tick + j.slack
    details: dict[str, Any] = {"watchdog_cycles": n_wd, "window_ms": [round(lo * 1e3, 1), round(hi * 1e3, 1)]}
    bits = []
    if entry is None:
        problems.append(f"no SAFE_STOP in {len(silent)} cycles without DriveCommands (WatchdogCycles {n_wd} "
                        f"= {n_wd * j.drive_s * 1e3:.0f} ms)")
        ev.extend(silent[-1:])
    else:
        delay = j.T(entry) - j.T(last_drive)
        details["safe_stop_after_ms"] = round(delay * 1e3, 2)
        ev.append(entry)
        bits.append(f"SAFE_STOP {delay * 1e3:.0f} ms after the last DriveCommand (allowed {lo * 1e3:.0f}.."
                    f"{hi * 1e3:.0f} ms)")
        if not lo - 1e-9 <= delay <= hi + 1e-9:
            problems.append(f"SAFE_STOP {delay * 1e3:.0f} ms after the last DriveCommand, outside "
                            f"{lo * 1e3:.0f}..{hi * 1e3:.0f} ms")
        stopping = [a for a in silent if a.index >= entry.index]
        prev = None
        for a in stopping:
            v, st = _targets(a)
            if a.frame.ecu_mode is not EcuState.SAFE_STOP:
                problems.append(f"left SAFE_STOP without valid commands and a re-arm ({a.describe()})")
                ev.append(a)
                break
            if prev is not None and (v > prev[0] + s.speed_lsb * 1.1 or abs(st) > abs(prev[1]) + s.steer_lsb * 1.1):
                problems.append(f"not braking / straightening monotonically ({a.describe()})")
                ev.append(a)
                break
            prev = (v, st)
        still = next((a for a in stopping if j.near(a, (0.0, 0.0))), None)
        bound = ramp_cycles(s, _targets(entry), (0.0, 0.0)) * j.tick + 0.1 + j.slack
        if still is None:
            problems.append("never at 0 m/s with the wheels straight in SAFE_STOP")
            ev.extend(stopping[-1:])
        else:
            took = j.T(still) - j.T(entry)
            bits.append(f"standstill, wheels straight {took:.2f} s later")
            ev.append(still)
            if took > bound + 1e-9:
                problems.append(f"standstill only {took:.2f} s after SAFE_STOP (limits allow {bound:.2f} s)")
            drift = [a for a in stopping if a.index > still.index and not j.near(a, (0.0, 0.0))]
            if drift:
                problems.append(f"moved again in SAFE_STOP ({drift[0].describe()})")
                ev.append(drift[0])
        st_frames = [r for r in j.statuses if j.T(r) >= j.T(entry) + j.tick and r.index < j.index("arm", 0)]
        wrong = [r for r in st_frames if r.frame.ecu_state is not EcuState.SAFE_STOP
                 or not r.frame.fault_flags & FaultFlag.WATCHDOG]
        if not st_frames:
            problems.append("no EcuStatus during SAFE_STOP")
        elif wrong:
            problems.append(f"EcuStatus during SAFE_STOP without SAFE_STOP and WATCHDOG ({wrong[0].describe()})")
            ev.append(wrong[0])
        else:
            ev.append(st_frames[0])
            bits.append("EcuStatus SAFE_STOP with WATCHDOG")
        resumed = j.between(j.acts, "resume", "arm")
        early = [a for a in resumed if a.frame.ecu_mode is not EcuState.SAFE_STOP or not j.near(a, (0.0, 0.0))]
        if early:
            problems.append(f"left SAFE_STOP on valid DriveCommands without a valid re-arm ({early[0].describe()})")
            ev.append(early[0])
        else:
            bits.append(f"held on {len(resumed)} cycles of valid commands")
        armed = j.between(j.acts, "arm", "steps")
        arm_tx = next((r for r in s.recs[j.index("arm", 0):] if r.kind == "arm"), None)
        back = next((a for a in armed if a.frame.ecu_mode is EcuState.ACTIVE), None)
        if back is None or arm_tx is None:
            problems.append("not ACTIVE again after valid commands and re-arm requests")
            ev.extend(armed[-1:])
        else:
            took = j.T(back) - j.T(arm_tx)
            ev.extend([arm_tx, back])
            bits.append(f"ACTIVE {took * 1e3:.0f} ms after the re-arm")
            if took > j.status_s + j.tick + j.slack:  # one EcuControl repetition (GenMsgCycleTimeFast)
                problems.append(f"ACTIVE only {took * 1e3:.0f} ms after the first re-arm request")
            drives = [a for a in armed if a.index >= back.index and a.frame.wheel_speed_target > 0]
            if not drives:
                problems.append("ACTIVE again but not driving")
    ok = not problems
    return Result("R8", REQUIREMENTS["R8"], ok, "; ".join(bits if ok else problems), ev, details)


def r9(j: Judge) -> Result:
    missing = j.missing("R9", "steps")
    if missing:
        return missing
    s = j.s
    lim = j.limits
    acts = [a for a in j.acts if a.index < j.end_index]
    worst = {"accel": 0.0, "decel": 0.0, "steer_rate": 0.0, "speed": 0.0, "steer": 0.0}
    violations: list[tuple[str, Rec, Rec | None]] = []
    for a, b in zip(acts, acts[1:]):
        k = max(1, (b.counter - a.counter) % COUNTER_MODULUS) if a.counter is not None and b.counter is not None else 1
        dt = k * j.tick
        dv = b.frame.wheel_speed_target - a.frame.wheel_speed_target
        ds = b.frame.steering_servo_target - a.frame.steering_servo_target
        worst["accel"] = max(worst["accel"], dv / dt)
        worst["decel"] = max(worst["decel"], -dv / dt)
        worst["steer_rate"] = max(worst["steer_rate"], abs(ds) / dt)
        if dv > lim.max_accel * dt + s.speed_lsb * 1.5:
            violations.append((f"accelerates {dv / dt:.1f} m/s^2 > {lim.max_accel}", a, b))
        if -dv > lim.max_decel * dt + s.speed_lsb * 1.5:
            violations.append((f"brakes {-dv / dt:.1f} m/s^2 > {lim.max_decel}", a, b))
        if abs(ds) > lim.max_steer_rate * dt + s.steer_lsb * 1.5:
            violations.append((f"steers {abs(ds) / dt:.1f} rad/s > {lim.max_steer_rate}", a, b))
    for a in acts:
        v, st = _targets(a)
        worst["speed"] = max(worst["speed"], abs(v))
        worst["steer"] = max(worst["steer"], abs(st))
        if v > lim.max_speed + s.speed_lsb * 1.1 or v < -s.speed_lsb * 1.1:
            violations.append((f"wheel speed {v:.3f} m/s outside 0..{lim.max_speed}", a, None))
        if abs(st) > lim.max_steer + s.steer_lsb * 1.1:
            violations.append((f"steering {st:+.4f} rad outside +-{lim.max_steer}", a, None))
    ev: list[Rec] = []
    problems = []
    if violations:
        text, a, b = violations[0]
        problems.append(f"{len(violations)} violations, first: {text}")
        ev.extend([a] + ([b] if b else []))
    bits = [f"max accel {worst['accel']:.2f} (limit {lim.max_accel}), brake {worst['decel']:.2f} "
            f"({lim.max_decel}) m/s^2, steer rate {worst['steer_rate']:.2f} ({lim.max_steer_rate}) rad/s over "
            f"{len(acts)} ActuatorCommands"]
    for k, step in enumerate(STEPS):
        name = f"step{k}"
        if name not in s.marks:
            problems.append(f"step {step} not reached ({s.aborted})")
            continue
        nxt = f"step{k + 1}" if f"step{k + 1}" in s.marks else "end"
        phase = j.between(j.acts, name, nxt)
        target = s.target(step)
        reached = next((a for a in phase if j.near(a, target)), None)
        cmd = next((r for r in s.recs[j.index(name, 0):] if r.kind == "drive"), None)
        if reached is None or cmd is None:
            problems.append(f"command {step[0]} m/s {step[1]:+} rad: never at the car's {target[0]:.3f} m/s "
                            f"{target[1]:+.4f} rad")
            ev.extend(phase[-1:])
            continue
        before = [a for a in j.acts if a.cycle < cmd.cycle][-1]  # what the ECU starts the ramp from
        ramp = ramp_cycles(s, _targets(before), target) * j.tick
        took = j.T(reached) - j.T(cmd)
        ev.extend([cmd, reached])
        bits.append(f"{step[0]} m/s {step[1]:+} rad -> {target[0]:.2f} m/s {target[1]:+.2f} rad in {took:.2f} s "
                    f"(at the limits: {ramp:.2f} s)")
        if took > 2 * ramp + 0.1 + j.slack:
            problems.append(f"command {step}: {took:.2f} s to reach {target} (limits allow {ramp:.2f} s)")
        beyond = [a for a in phase if a.index > reached.index and not j.near(a, target)]
        if beyond:
            problems.append(f"command {step}: did not hold {target} ({beyond[0].describe()})")
            ev.append(beyond[0])
    details = {k: round(v, 4) for k, v in worst.items()}
    details["limits"] = {"max_accel": lim.max_accel, "max_decel": lim.max_decel,
                         "max_steer_rate": lim.max_steer_rate, "max_speed": lim.max_speed,
                         "max_steer": lim.max_steer}
    ok = not problems
    return Result("R9", REQUIREMENTS["R9"], ok, "; ".join(bits if ok else problems), ev, details)
