"""ECU conformance suite: does the ECU on the bus honour the bus contract of `can_dbc/selector_bench.dbc`?

    python -m bench ecu-check [-i INTERFACE -c CHANNEL | --run-id ID] [--clock lockstep|realtime] [--json]
    python -m bench ecu-check --spawn-emulator      # our own emulator on a fresh host-local bus

The check plays the bench's nodes, PILOT (DriveCommand every 20 ms, EcuControl re-arm requests)
and PLANT (VehicleState every 10 ms: an ideal car whose measured speed and steering angle are the
last ActuatorCommand's targets), drives the ECU through one scripted sequence, records every frame
with its time, and then judges the recording requirement by requirement:

| id | requirement |
| --- | --- |
| R1 | answers every VehicleState with an ActuatorCommand within its cycle, holds still without commands, follows valid DriveCommands |
| R2..R7 | rejects a bad CRC or wrong data ID / a repeated counter (a DriveCommand's; a VehicleState's with its Cycle 100 ahead) / a counter jump / a wrong DLC / out-of-range values / unknown identifiers; none of them moves the car, each is counted under its reason in EcuStatus |
| R8 | SAFE_STOP within WatchdogCycles DriveCommand cycles of silence, braking to standstill with the wheels straight, WATCHDOG reported; stays there on a re-arm without commands and on valid commands with re-arm requests that fail a check (bad CRC, another data ID, a repeated counter), ACTIVE again after a valid re-arm |
| R9 | acceleration, braking and steering-rate limits and the car's speed and steering range |
| R10 | EcuStatus every 100 ms, E2E-protected, EcuState as ActuatorCommand.EcuMode, reject counts round-robin over all reasons and never decreasing |
| R11 | ignores the frames the DBC addresses to other nodes (RouteRequest, RouteStatus: command centre and pilot): the car unaffected, no reject counted |
| R12 | counts frames under its own identifiers (ActuatorCommand, EcuStatus) from another node as ID_CONFLICT; the car unaffected |

The script: idle (VehicleState only), valid commands (0.6 m/s, 0.1 rad) until the ECU is ACTIVE and
holds them (re-arming it if it starts in SAFE_STOP or FAULT), one bad DriveCommand (or VehicleState) at a time on the
plant cycles between two valid ones (each carrying a very different command, 0 m/s and -0.5 rad, so
that using it would show at once; then an ActuatorCommand and an EcuStatus as another node would
send them under the ECU's identifiers), a quiet round of EcuStatus, the other nodes' route frames
beside valid commands, another quiet round, silence for the watchdog (with one valid re-arm request),
valid commands with rejected re-arm requests, then with a valid one, and two steps beyond the car's
range (4.0 m/s, 0.6 rad; 0.2 m/s, -0.6 rad) for the limits.
Every number comes from the DBC (cycle times, WatchdogCycles, E2EMaxDeltaCounter, ranges, data
IDs) or from the ECU's limits (`bench.ecu.logic.EcuConfig` / `bench.ecu.low_level.ActuatorLimits`).

Clocks (`--clock`, as the ECU's):
- lockstep (default; the emulator's default): the check sends one plant cycle's frames and waits
  for the ActuatorCommand echoing that cycle before the next; the ECU's time is the VehicleState
  cycle (10 ms each), so every time bound is exact and the check takes well under a second;
- realtime: the check keeps the 10 ms plant cycle on the wall clock, the ECU ticks on its own;
  time bounds are judged on the wall clock with one cycle of slack, and the run takes about as many
  seconds as it has hundreds of cycles (about 7 s).

The check must be the only PILOT and PLANT on the bus (no bench run at the same time). It works
on an ECU that ran before: the first VehicleStates may go unanswered while the ECU resynchronises
on our counters, and one found in SAFE_STOP or FAULT is re-armed. R7 needs the ECU to see unknown
identifiers; one whose hardware acceptance filter drops them cannot count them and fails R7's count.

Exit 0 every requirement passed, 1 some failed, 2 bad input or bus error.

The package: `session` (plays PILOT and PLANT, records every frame), `script` (the sequence and
its bad frames), `judge` and `judge_motion` (the requirements on the recording), `report`
(`evaluate`, `Report`, `run_check`) and `cli` (`main`).
"""

from __future__ import annotations


from .cli import build_parser, main
from .judge import REASON_OF, REQUIREMENTS, Judge, Result
from .report import Report, evaluate, run_check
from .script import run_script
from .session import CheckError, LoopbackEcu, Rec, Session, Transport

__all__ = ["REASON_OF", "REQUIREMENTS", "CheckError", "Judge", "LoopbackEcu", "Rec", "Report", "Result", "Session",
           "Transport", "build_parser", "evaluate", "main", "run_check", "run_script"]
