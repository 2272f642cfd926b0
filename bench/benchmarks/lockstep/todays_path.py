"""The lockstep loop's hot spots as they were before issue 14's part 4, for measuring against.

`todays_path()` puts them back for the time of a `with` block (in this process: the emulator
process of a bus run keeps the new ones), so the benchmark measures the path before and after side
by side in one run; the tests use the same functions as the reference the new ones must equal:

- `render_homography`: the homography camera's frame, every texel gathered through boolean masks
  and lit per frame (`_tiny_colour`), the sky written afterwards;
- `e2e_crc`: the Profile 11 CRC by crccheck's bitwise `Crc8GsmA`;
- `encode`: `Codec.encode` packing twice with cantools' strict checks (once for the CRC's input,
  once with it);
- `event_update`: `EventDetector.update` formatting every event's detail text every cycle.
"""

from __future__ import annotations

import contextlib
import numbers
from typing import Any, Iterator, Mapping

import can
import numpy as np
from crccheck.crc import Crc8GsmA

from bench.plant.camera import SKY_RGB, HomographyCamera, Lighting, _tiny_colour


def render_homography(camera: HomographyCamera, eye: np.ndarray, rotation: np.ndarray, lighting: Lighting,
                      tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """`HomographyCamera.render` before the colour table."""
    self = camera
    h, w = self.pinhole.height, self.pinhole.width
    n_rays = self._rays.shape[0]
    d = self._rays @ rotation.T
    dz = d[:, 2]
    hit = dz < -1e-12
    t = np.where(hit, -eye[2] / np.where(hit, dz, -1.0), np.inf)
    px = eye[0] + t * d[:, 0]
    py = eye[1] + t * d[:, 1]
    s = self.surround_m
    hit &= (t <= self.config.far) & (px >= -s) & (px <= self.size_x + s) & (py >= -s) & (py <= self.size_y + s)
    tex_h, tex_w = self.texture.shape[:2]
    u = px / self.size_x
    v = py / self.size_y
    inside = hit & (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
    tu = np.clip((np.where(inside, u, 0) * tex_w).astype(np.int64), 0, tex_w - 1)
    tv = np.clip(((1.0 - np.where(inside, v, 0)) * tex_h).astype(np.int64), 0, tex_h - 1)
    texel = np.empty((n_rays, 3), np.uint8)
    texel[:] = self.surround
    texel[inside] = self.texture[tv[inside], tu[inside]]
    out = _tiny_colour(texel, lighting, np.asarray(tint, np.float32))
    out[~hit] = SKY_RGB
    if self.supersample > 1:
        out = out.reshape(h, w, -1, 3).astype(np.float32).mean(axis=2).round().astype(np.uint8)
    return out.reshape(h, w, 3)


def e2e_crc(data_id: int, payload: bytes, crc_byte: int = 0) -> int:
    """`can_dbc.e2e.e2e_crc` by crccheck."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data ID must be 0..0xFFFF, got {data_id!r}")
    if not 0 <= crc_byte < len(payload):
        raise ValueError(f"CRC byte index {crc_byte} outside a {len(payload)}-byte payload")
    covered = bytes((data_id & 0xFF, data_id >> 8)) + bytes(payload[:crc_byte]) + bytes(payload[crc_byte + 1:])
    return Crc8GsmA.calc(covered)


def encode(codec, name: str, signals: Mapping[str, Any], counter: int) -> can.Message:
    """`Codec.encode` packing twice with cantools' strict checks."""
    import cantools

    from can_dbc.codec import FRAME_LENGTH, EncodeError
    from can_dbc.e2e import COUNTER_MODULUS

    try:
        spec = codec._by_name[name]
    except (KeyError, TypeError):
        raise EncodeError(f"no message {name!r} in {codec.path.name}") from None
    if not isinstance(signals, Mapping):
        raise EncodeError(f"{name}: signals must be a mapping of signal name to value, "
                          f"got {type(signals).__name__}")
    given = set(signals)
    for e2e_signal in (spec.crc_signal, spec.counter_signal):
        if e2e_signal in given:
            raise EncodeError(f"{name}: {e2e_signal} is set by the codec, not by the caller", e2e_signal,
                              signals[e2e_signal])
    unknown = sorted(map(str, given - set(spec.payload)))
    if unknown:
        raise EncodeError(f"{name}: unknown signal(s) {', '.join(unknown)} "
                          f"(signals: {', '.join(spec.payload)})", unknown[0], signals[unknown[0]])
    missing = [s for s in spec.payload if s not in given]
    if missing:
        raise EncodeError(f"{name}: missing signal(s) {', '.join(missing)}", missing[0])
    if (isinstance(counter, bool) or not isinstance(counter, numbers.Integral)
            or not 0 <= counter < COUNTER_MODULUS):
        raise EncodeError(f"{name}: E2E counter must be an integer 0..14, got {counter!r}",
                          spec.counter_signal, counter)
    data: dict[str, int | float] = {}
    for sig_name in spec.payload:
        data[sig_name] = codec._checked_value(name, spec.specs[sig_name], signals[sig_name])
    data[spec.counter_signal] = int(counter)
    data[spec.crc_signal] = 0
    msg = spec.message
    try:
        payload = msg.encode(data, strict=True)
        data[spec.crc_signal] = e2e_crc(spec.data_id, payload, spec.crc_byte)
        payload = msg.encode(data, strict=True)
    except cantools.database.EncodeError as e:  # the checks above should have caught it
        raise EncodeError(f"{name}: {e}") from e
    return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, dlc=FRAME_LENGTH,
                       data=payload)


def event_update(detector, t: float, s: float, wheel_offsets: np.ndarray, wheels_on_road: np.ndarray,
                 chassis_contacts: int):
    """`EventDetector.update` with every detail text formatted, event or not."""
    from bench.drive.metrics import EventKind, lane_bounds

    before = len(detector.events)
    right, left = lane_bounds(detector.spec)
    out = (wheel_offsets < right) | (wheel_offsets > left)
    detector._edge(EventKind.LANE_DEPARTURE, bool(out.any()), t, s,
                   f"wheel offsets {np.array2string(np.asarray(wheel_offsets), precision=3)} m")
    detector._edge(EventKind.LEFT_ROAD, not bool(np.all(wheels_on_road)), t, s,
                   f"{int(np.count_nonzero(~np.asarray(wheels_on_road)))} wheel(s) on grass")
    detector._edge(EventKind.COLLISION, chassis_contacts > 0, t, s, f"{chassis_contacts} chassis contact(s)")
    return detector.events[before:]


@contextlib.contextmanager
def todays_path() -> Iterator[None]:
    """Within the block, this process runs the functions above in place of the new ones."""
    import can_dbc.codec as codec_mod
    import can_dbc.e2e as e2e_mod
    from bench.drive.metrics import EventDetector

    patches = [
        (HomographyCamera, "render", render_homography),
        (codec_mod.Codec, "encode", encode),
        (codec_mod, "e2e_crc", e2e_crc),
        (e2e_mod, "e2e_crc", e2e_crc),
        (EventDetector, "update", event_update),
    ]
    saved = [(owner, attr, owner.__dict__[attr] if isinstance(owner, type) else getattr(owner, attr))
             for owner, attr, _ in patches]
    try:
        for owner, attr, fn in patches:
            setattr(owner, attr, fn)
        yield
    finally:
        for owner, attr, fn in saved:
            setattr(owner, attr, fn)

