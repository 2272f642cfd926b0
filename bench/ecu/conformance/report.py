"""The conformance suite's verdict: every requirement judged on a session (`evaluate`), the
`Report` (text and JSON), and `run_check`, which plays the script on a bus and reports."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from can_dbc.codec import Codec
from can_dbc.e2e import PROFILE_TEXT

from bench.bus.can_log import frame_text

from ..logic import EcuConfig
from .judge import Judge, Result
from .judge_motion import r8, r9
from .script import run_script
from .session import Session, Transport


def e2e_text(codec: Codec) -> str:
    """The E2E protection the check sends and expects, for the report's header."""
    offsets = sorted({codec.e2e_header_byte(name) for name in codec.message_names()})
    where = (f"CRC byte {offsets[0]}, counter in the low nibble of byte {offsets[0] + 1}" if len(offsets) == 1
             else "CRC and counter where the DBC puts them")
    return f"{PROFILE_TEXT}; {where}"


def evaluate(s: Session) -> list[Result]:
    """R1..R12 on the session's recording, in that order."""
    j = Judge(s)
    return [j.r1(), *(j.reject(r) for r in ("R2", "R3", "R4", "R5", "R6", "R7")), r8(j), r9(j), j.r10(), j.r11(),
            j.reject("R12")]


@dataclass
class Report:
    results: list[Result]
    bus: str
    clock: str
    ecu: str
    cycles: int
    frames: int
    wall_s: float
    aborted: str | None = None
    e2e: str = PROFILE_TEXT  # the E2E protection checked (`e2e_text`)

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    def to_dict(self) -> dict[str, Any]:
        return {"passed": self.passed, "bus": self.bus, "clock": self.clock, "ecu": self.ecu, "e2e": self.e2e,
                "cycles": self.cycles,
                "frames": self.frames, "wall_s": round(self.wall_s, 3), "aborted": self.aborted,
                "requirements": [r.to_dict() for r in self.results]}

    def format(self, show: int = 4) -> str:
        n_pass = sum(r.passed for r in self.results)
        lines = [f"ecu-check  {self.ecu}",
                 f"bus        {self.bus}",
                 f"e2e        {self.e2e}",
                 f"clock      {self.clock}; {self.cycles} plant cycles, {self.frames} frames, {self.wall_s:.1f} s wall"
                 + (f"; ABORTED: {self.aborted}" if self.aborted else ""),
                 "",
                 f"{'id':<4} {'result':<6} requirement / evidence"]
        for r in self.results:
            lines.append(f"{r.id:<4} {'PASS' if r.passed else 'FAIL':<6} {r.text}")
            lines.append(f"{'':<11}-> {r.summary}")
            for e in r.evidence[:show]:
                lines.append(f"{'':<14}{e.t:8.3f} s  c{e.cycle:<5} {'TX' if e.tx else 'RX'} "
                             f"{frame_text(e.msg):<26} {e.describe()}")
        lines += ["", f"result     {n_pass}/{len(self.results)} requirements passed"
                  + ("" if self.passed else f"; FAILED: {', '.join(r.id for r in self.results if not r.passed)}")]
        return "\n".join(lines)


def run_check(bus: Transport, codec: Codec | None = None, ecu_config: EcuConfig | None = None,
              clock: str = "lockstep", reply_timeout: float = 0.5, bus_text: str = "", ecu_text: str = "") -> Report:
    """Drive the ECU on `bus` through the script and judge it (the module API of the CLI)."""
    codec = codec or Codec()
    session = Session(bus, codec, ecu_config or EcuConfig.from_dbc(codec), clock, reply_timeout)
    t0 = time.monotonic()
    run_script(session)
    wall = time.monotonic() - t0
    return Report(evaluate(session), bus_text, clock, ecu_text, session.n, len(session.recs), wall, session.aborted,
                  e2e_text(codec))
