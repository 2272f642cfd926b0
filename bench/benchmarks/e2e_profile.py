"""E2E protection figures (AUTOSAR E2E Profile 11, data ID mode BOTH): what it costs per frame.

    python -m bench.benchmarks.e2e_profile [--frames N]

Per message: the codec's encode and decode of one frame (cantools packing, range checks, the
Profile 11 CRC), the CRC alone (`e2e_crc`, crccheck) and the receiver's counter check
(`E2EChecker.check`); the CRC against the plain CRC-8 SAE J1850 the bench used before (init and
XOR 0xFF) over the same bytes; and the E2E share of the lockstep plant cycle's frames. Ratios
measured side by side in this run travel better than microseconds on these shared machines.
"""

from __future__ import annotations

import random
import time

from can_dbc.codec import Codec
from can_dbc.e2e import PROFILE_TEXT, E2EChecker, crc8_sae_j1850, e2e_crc

from bench.arguments import OneLineErrorParser

PLANT_CYCLE_US = 10_000.0


def _per_call_us(fn, items: list) -> float:
    t0 = time.perf_counter()
    for item in items:
        fn(item)
    return (time.perf_counter() - t0) / len(items) * 1e6


def _values(codec: Codec, name: str, rng: random.Random) -> dict:
    return {sig: codec.to_physical(sig, rng.randint(*codec.raw_limits(sig))) for sig in codec.signal_names(name)}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineErrorParser(prog="python -m bench.benchmarks.e2e_profile", description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=3000, help="frames timed per message and figure (default 3000)")
    args = ap.parse_args(argv)
    if args.frames < 1:
        ap.error(f"--frames must be at least 1, got {args.frames}")
    codec, rng = Codec(), random.Random(0)
    print(f"E2E: {PROFILE_TEXT}; {args.frames} frames per message and figure")
    print(f"{'message':<16} {'encode us':>9} {'decode us':>9} {'CRC us':>7} {'check us':>8} {'E2E/codec':>9}")
    costs = {}
    for name in codec.message_names():
        signals = [_values(codec, name, rng) for _ in range(args.frames)]
        frames = [codec.encode(name, s, i % 15) for i, s in enumerate(signals)]
        data = [bytes(f.data) for f in frames]
        data_id, checker = codec.data_id(name), E2EChecker(codec.max_delta_counter(name))
        encode_us = _per_call_us(lambda s: codec.encode(name, s, 3), signals)
        decode_us = _per_call_us(codec.decode, frames)
        crc_us = _per_call_us(lambda d: e2e_crc(data_id, d), data)
        check_us = _per_call_us(lambda d: checker.check(d[1] & 0x0F, True), data)
        e2e_us = 2 * crc_us + check_us  # the CRC once to send, once to check, and the counter check
        costs[name] = (encode_us, decode_us, e2e_us)
        print(f"{name:<16} {encode_us:>9.1f} {decode_us:>9.1f} {crc_us:>7.2f} {check_us:>8.2f} "
              f"{e2e_us / (encode_us + decode_us):>9.3f}")
    payloads = [bytes(rng.randrange(256) for _ in range(8)) for _ in range(args.frames)]
    p11_us = _per_call_us(lambda p: e2e_crc(0x5B01, p), payloads)
    plain_us = _per_call_us(lambda p: crc8_sae_j1850(bytes((0x01, 0x5B)) + p[1:]), payloads)
    print(f"\nProfile 11 CRC {p11_us:.2f} us vs the former plain CRC-8 SAE J1850 (init/XOR 0xFF) {plain_us:.2f} us over "
          f"the same data ID and 7 bytes: {p11_us / plain_us:.2f}x")
    # One lockstep plant cycle (10 ms): VehicleState and ActuatorCommand every cycle, DriveCommand
    # every other one, EcuStatus every tenth; each encoded once and decoded once.
    per_cycle = {"VehicleState": 1.0, "ActuatorCommand": 1.0, "DriveCommand": 0.5, "EcuStatus": 0.1}
    codec_us = sum(n * (costs[m][0] + costs[m][1]) for m, n in per_cycle.items())
    e2e_us = sum(n * costs[m][2] for m, n in per_cycle.items())
    print(f"per plant cycle: codec {codec_us:.0f} us, of it E2E {e2e_us:.1f} us ({e2e_us / codec_us:.3f}); "
          f"E2E/plant cycle (10 ms) {e2e_us / PLANT_CYCLE_US:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
