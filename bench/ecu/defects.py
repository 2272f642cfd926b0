"""Deliberately broken ECUs, for the conformance suite's self-tests only (`bench.ecu.conformance`).

`python -m bench.ecu.emulator --defect NAME` runs one of these instead of the real ECU
logic; each disables exactly one check of `bench.ecu.ActuatorEcu`, so that
`python -m bench ecu-check` must fail exactly the matching requirement:

| defect | what is off | the requirement that must fail |
| --- | --- | --- |
| `no-watchdog` | silence never leads to SAFE_STOP: the last valid command is kept for ever | R8 (watchdog) |
| `no-crc-check` | the CRC (and with it the data ID) is not checked | R2 (bad CRC / data ID) |
| `no-rate-limit` | acceleration, braking and steering-rate limits are off (range clipping stays) | R9 (limits) |
| `rejects-foreign` | frames of the contract for other nodes (RouteRequest, RouteStatus) are rejected as unknown | R11 (other nodes' frames) |
| `ignores-id-conflict` | frames under its own identifiers are dropped unseen, as its own loop-back, and never counted | R12 (ID_CONFLICT) |

Never use one to drive a car.
"""

from __future__ import annotations

import dataclasses

import can

from can_dbc import messages as dbc
from can_dbc.codec import Codec, Decoded, RejectReason

from .logic import ActuatorEcu, EcuConfig

DEFECTS = {
    "no-watchdog": "no SAFE_STOP when DriveCommands stop (the last valid command is kept)",
    "no-crc-check": "CRC and data ID not checked",
    "no-rate-limit": "no acceleration, braking or steering-rate limit",
    "rejects-foreign": "the other nodes' route frames counted as UNKNOWN_ID",
    "ignores-id-conflict": "another node's frames under the ECU's identifiers not counted (taken for its loop-back)",
}
# The largest limits an ECU may declare (low_level.LIMIT_RANGES), far beyond any a car follows:
# 0.2 m/s and 1 rad of change per 10 ms tick, so a step of the commands is taken in a few ticks.
_UNLIMITED_ACCEL = 20.0  # m/s^2
_UNLIMITED_STEER_RATE = 100.0  # rad/s


class _NoCrcCodec(Codec):
    """Decodes as the real codec but never looks at the CRC."""

    def decode(self, msg: can.Message, *, check_crc: bool = True) -> Decoded:
        return dataclasses.replace(super().decode(msg, check_crc=False), crc_ok=True)


class _NoWatchdogEcu(ActuatorEcu):
    def _drive_fresh(self, now: float) -> bool:
        return self._last_valid_drive is not None  # once commanded, always "fresh"


class _RejectsForeignEcu(ActuatorEcu):
    """Takes only its own messages for known: everything else is an UNKNOWN_ID reject."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        if not msg.is_extended_id and self.codec.name_of(msg.arbitration_id) in (dbc.RouteRequest.NAME,
                                                                                dbc.RouteStatus.NAME):
            self._reject(RejectReason.UNKNOWN_ID)
            return None
        return super().receive(msg, now)


class _IgnoresIdConflictEcu(ActuatorEcu):
    """Takes every frame under its own identifiers for its own loop-back: a second sender goes unseen."""

    def receive(self, msg: can.Message, now: float | None = None) -> str | None:
        if msg.arbitration_id in self._own_ids and not msg.is_error_frame and not msg.is_extended_id:
            return None
        return super().receive(msg, now)


def make_ecu(codec: Codec, config: EcuConfig, lockstep: bool = True, defect: str | None = None) -> ActuatorEcu:
    """The emulator's ECU: `ActuatorEcu`, or (for the suite's self-tests) one with `defect`."""
    if defect is None:
        return ActuatorEcu(codec, config, lockstep)
    if defect == "no-watchdog":
        return _NoWatchdogEcu(codec, config, lockstep)
    if defect == "no-crc-check":
        return ActuatorEcu(_NoCrcCodec(codec.path), config, lockstep)
    if defect == "rejects-foreign":
        return _RejectsForeignEcu(codec, config, lockstep)
    if defect == "ignores-id-conflict":
        return _IgnoresIdConflictEcu(codec, config, lockstep)
    if defect == "no-rate-limit":
        limits = dataclasses.replace(config.limits, max_accel=_UNLIMITED_ACCEL, max_decel=_UNLIMITED_ACCEL,
                                     max_steer_rate=_UNLIMITED_STEER_RATE)
        return ActuatorEcu(codec, dataclasses.replace(config, limits=limits), lockstep)
    raise ValueError(f"unknown defect {defect!r} (known: {', '.join(DEFECTS)})")
