"""The car's camera: a pinhole model on the camera link and two renderers of it.

- `tiny` (default): PyBullet's TinyRenderer (`ER_TINY_RENDERER`), which renders every body in the
  world (the ground, the car, anything added later). It samples textures nearest-neighbour.
- `homography`: a flat-world renderer in numpy: each pixel's ray is cut with the ground plane
  z = 0 and the ground texture is looked up there, with the same lighting formula as TinyRenderer.
  It sees only the ground (no car, no obstacles), which is all the camera sees on the mats; it
  exists to be faster and is measured against `tiny` (`python -m bench.benchmarks.plant_speed`):
  on the paper layout, with or without domain randomisation, at most 0.01 % of the pixels of a
  frame differ (by 1); 0.86 ms against 3.9 ms per 160x120 frame (4.6x), 3.7 ms against 14.2 ms
  at 320x240 (3.8x). A lighting with a specular term is refused (the ground is matte).

The camera (CarSpec): vertical field of view 48.8 deg (62.3 deg horizontal at 4:3, focal length
132.3 px at 160x120), 0.12 m above the ground, 0.16 m ahead of the rear axle, pitched 12 deg
down: horizon at row 32 of 120, ground 1.5 m ahead at row 43, 0.3 m at row 83, bottom row
0.16 m ahead of the lens. The sky (nothing hit) is white, TinyRenderer's clear colour.

Camera frame (the URDF's `camera_link`): x along the optical axis, y left, z up in the image.
Image: row 0 at the top, column 0 on the left, RGB uint8. Pixel (row, col) looks along the
camera-frame ray (f, W/2 - col, H/2 - (row + 1)) with f = (H/2) / tan(vfov/2): square pixels,
sampled at their lower-left corners, as TinyRenderer's rasteriser does (measured: with this
convention the two backends give bit-identical ground images).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nets.dataset import INPUT_H, INPUT_W
from selector.config_checks import check_numbers
from track_tiles.render import PX_PER_M_RANGE
from vehicle_urdf.car_spec import DEFAULT_CAR

BACKENDS = ("tiny", "homography")
SKY_RGB = (255, 255, 255)  # TinyRenderer's clear colour (pixels that hit nothing)


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer's directional light (PyBullet 3.2.7). Per channel, with c the texel times the
    shape's colour: out = ambient * c + (diffuse * max(0, n.l) + specular * s) * c * colour,
    truncated and clipped to 255 (the light colour tints only the direct part)."""

    direction: tuple[float, float, float] = (0.35, -0.25, 1.0)  # towards the light, world frame
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.0  # a printed mat is matte; also keeps the flat ground's shading uniform

    def __post_init__(self) -> None:
        check_numbers(self, {"direction": "[-10, 10]", "colour": "[0, 1]", "ambient": "[0, 1]",
                             "diffuse": "[0, 1]", "specular": "[0, 1]"})

    def unit_direction(self) -> np.ndarray:
        d = np.asarray(self.direction, float)
        return d / np.linalg.norm(d)

    def ground_intensity(self) -> float:
        """Shading factor of the flat ground (normal +z) under a white light."""
        return self.ambient + self.diffuse * max(0.0, float(self.unit_direction()[2]))


@dataclass(frozen=True)
class CameraConfig:
    width: int = 160
    height: int = 120
    rate_hz: float = 20.0  # frames per simulated second; the plant renders only when asked
    backend: str = "tiny"  # "tiny" | "homography"
    # Ground texture resolution. TinyRenderer samples textures nearest-neighbour, and a coarser
    # (pre-filtered: the texture is drawn anti-aliased) texture was measured worse than a finer
    # one in every image band, far rows included: against an 8x8-supersampled reference, mean
    # abs error near / mid / far 17.9 / 11.2 / 7.3 at 64 px/m, 3.0 / 2.8 / 5.6 at 256 px/m,
    # 1.8 / 2.2 / 5.6 at 400 px/m (160x120). Far rows alias whatever the texture (a pixel there
    # spans 6 cm of ground along the road); 256 px/m is the knee and what `bench run` builds.
    # `python -m bench.benchmarks.plant_speed` repeats the measurement (section "texture").
    texture_px_per_m: float = 256.0
    near: float = 0.01  # m
    far: float = 50.0  # m
    lighting: Lighting = field(default_factory=Lighting)

    def __post_init__(self) -> None:
        check_numbers(self, {"width": "[8, 4096] px", "height": "[8, 4096] px", "rate_hz": "(0, 1000] Hz",
                             "texture_px_per_m": PX_PER_M_RANGE, "near": "(0, 10] m", "far": "(0, 10000] m"})
        if self.backend not in BACKENDS:
            raise ValueError(f"camera backend must be one of {BACKENDS}, got {self.backend!r}")
        if not self.near < self.far:
            raise ValueError("need 0 < near < far")


def camera_settings(camera: CameraConfig | None = None, car=None) -> dict:
    """The camera as the networks' weights record it (`nets.weights.CAMERA_KEYS`, in the datasets'
    units): the bench's camera and the car's mount (defaults if None), to check weights against."""
    camera = camera or CameraConfig()
    car = car or DEFAULT_CAR
    return {"width": camera.width, "height": camera.height, "vfov_deg": math.degrees(car.camera_vfov),
            "mount_height": car.camera_height, "mount_x": car.camera_x,
            "pitch_deg": math.degrees(car.camera_pitch), "input_width": INPUT_W, "input_height": INPUT_H,
            "texture_px_per_m": camera.texture_px_per_m}


@dataclass(frozen=True)
class Pinhole:
    width: int
    height: int
    vfov: float  # rad

    @property
    def focal_px(self) -> float:
        return (self.height / 2) / math.tan(self.vfov / 2)

    @property
    def hfov(self) -> float:
        return 2 * math.atan((self.width / 2) / self.focal_px)

    def rays(self) -> np.ndarray:
        """(H, W, 3) camera-frame ray directions (not normalised; x component = 1)."""
        f = self.focal_px
        cols = np.arange(self.width, dtype=np.float64)
        rows = np.arange(self.height, dtype=np.float64)
        c, r = np.meshgrid(cols, rows)
        return np.stack([np.ones_like(c), (self.width / 2 - c) / f, (self.height / 2 - (r + 1)) / f], axis=-1)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) with x > 0 to (row, col) image coordinates (N, 2): the
        pixel containing the point is (floor(row), floor(col))."""
        f = self.focal_px
        x = points_cam[:, 0]
        col = self.width / 2 - f * points_cam[:, 1] / x
        row = self.height / 2 - f * points_cam[:, 2] / x
        return np.stack([row, col], axis=1)


def _tiny_colour(texel: np.ndarray, lighting: Lighting, tint: np.ndarray) -> np.ndarray:
    """TinyRenderer's fragment colour of the flat ground, in its float32 arithmetic and order:
    c = trunc(texel * tint); out = min(trunc(a * c + ((kd * n.l) * c) * light), 255)."""
    f32 = np.float32
    c = np.floor(texel.astype(f32) * tint.astype(f32))
    n_dot_l = f32(max(0.0, float(lighting.unit_direction()[2])))
    direct = f32(f32(lighting.diffuse) * n_dot_l)  # specular is 0 (HomographyCamera checks)
    light = np.asarray(lighting.colour, f32)
    out = f32(lighting.ambient) * c + (direct * c) * light
    return np.minimum(np.floor(out), 255).astype(np.uint8)


class TinyRendererCamera:
    """PyBullet TinyRenderer in the plant's physics client."""

    def __init__(self, client: int, pinhole: Pinhole, config: CameraConfig):
        import pybullet as p

        self._p = p
        self.client = client
        self.pinhole = pinhole
        self.config = config
        self._proj = p.computeProjectionMatrixFOV(math.degrees(pinhole.vfov), pinhole.width / pinhole.height,
                                                  config.near, config.far, physicsClientId=client)

    def render(self, eye: np.ndarray, rotation: np.ndarray, lighting: Lighting) -> np.ndarray:
        p = self._p
        forward, up = rotation[:, 0], rotation[:, 2]
        view = p.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), up.tolist(), physicsClientId=self.client)
        w, h = self.pinhole.width, self.pinhole.height
        _, _, rgba, _, _ = p.getCameraImage(
            w, h, view, self._proj, renderer=p.ER_TINY_RENDERER, shadow=0,
            lightDirection=list(lighting.unit_direction()), lightColor=list(lighting.colour),
            lightAmbientCoeff=lighting.ambient, lightDiffuseCoeff=lighting.diffuse,
            lightSpecularCoeff=lighting.specular, flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self.client)
        return rgb_of_rgba(np.reshape(np.asarray(rgba, dtype=np.uint8), (-1, 4))).reshape(h, w, 3)


def rgb_of_rgba(rgba: np.ndarray) -> np.ndarray:
    """(N, 3) contiguous copy of an (N, 4) uint8 array's first three channels, channel by
    channel: numpy's copy of the (N, 3) slice itself is about 6x slower (a strided 3-byte loop)."""
    out = np.empty((rgba.shape[0], 3), np.uint8)
    for c in range(3):
        out[:, c] = rgba[:, c]
    return out


class HomographyCamera:
    """Flat-ground renderer: ray / plane intersection and a nearest-neighbour texture lookup.

    Per frame the rays' texels are gathered in one lookup (texture and surround packed one texel
    per 32-bit word) and lit by three lookups of their bytes in per-channel tables of
    TinyRenderer's lighting (made once per lighting and tint): the same pixels as lighting each
    texel per frame (tested against `bench.benchmarks.lockstep.todays_path`), for less work.

    `texture` is the layout's ground texture (north up) covering world x in [0, size_x], y in
    [0, size_y]; around it the ground is `surround_rgb` (grass) for `surround_m`, beyond it (or
    beyond the far clip) sky, as in the plant's world.

    `supersample` = n > 1 averages n x n rays spread over each pixel's footprint (centred on
    the point TinyRenderer samples): an anti-aliased reference for measuring, not a backend that
    matches `tiny`.
    """

    def __init__(self, pinhole: Pinhole, config: CameraConfig, texture: np.ndarray,
                 size_m: tuple[float, float], surround_rgb: tuple[int, int, int], surround_m: float,
                 supersample: int = 1):
        self.pinhole = pinhole
        self.config = config
        self.texture = np.ascontiguousarray(texture)
        self.size_x, self.size_y = size_m
        self.surround = np.asarray(surround_rgb, np.uint8)
        self.surround_m = surround_m
        if config.lighting.specular:
            raise ValueError("the homography backend renders a matte ground: lighting.specular must be 0")
        self.supersample = n = int(supersample)
        rays = pinhole.rays()  # (H, W, 3)
        if n > 1:
            f = pinhole.focal_px
            offs = (np.arange(n) + 0.5) / n - 0.5
            dc, dr = np.meshgrid(offs, offs)
            # (H, W, n*n, 3): sub-rays shifted by (dc, dr) pixels from the sample point
            sub = np.repeat(rays[:, :, None, :], n * n, axis=2)
            sub[..., 1] -= dc.ravel() / f
            sub[..., 2] -= dr.ravel() / f
            rays = sub
        self._rays = rays.reshape(-1, 3)
        # Per image row, the corners of the box its rays span: a ray's world z is linear in its
        # camera-frame direction, so a row whose corners all point above the horizon has no ray
        # that meets the ground, and `render` leaves it out (sky: the same pixels, less work).
        by_row = rays.reshape(pinhole.height, -1, 3)
        lo, hi = by_row.min(axis=1), by_row.max(axis=1)  # (H, 3)
        self._row_corners = np.stack([np.where(np.array(m, bool), hi, lo) for m in np.ndindex(2, 2, 2)],
                                     axis=1)  # (H, 8, 3)
        self._rays_per_row = by_row.shape[1]
        # The texture's texels row by row, then the surround's (grass), each RGB in one 32-bit word
        # (the fourth byte 0): a frame's texels are one lookup per pixel in it.
        texels = np.zeros((self.texture.shape[0] * self.texture.shape[1] + 1, 4), np.uint8)
        texels[:-1, :3] = self.texture.reshape(-1, 3)
        texels[-1, :3] = self.surround
        self._texels = texels.view(np.uint32).reshape(-1)
        self._surround_index = self._texels.shape[0] - 1
        self._sky = np.array([*SKY_RGB, 0], np.uint8).view(np.uint32)[0]
        self._colour_key: tuple | None = None
        self._colour_table: np.ndarray | None = None
        self._words_key: tuple | None = None
        self._words: tuple[np.ndarray, ...] = ()

    def colour_table(self, lighting: Lighting, tint: tuple[float, float, float]) -> np.ndarray:
        """(3, 256) uint8: entry [c, v] is what `_tiny_colour` makes of the value v in channel c under
        `lighting` and `tint`. The colour of a texel's channel depends on nothing else, so a frame
        is coloured by lookups in this table (computed once per lighting and tint: per episode)."""
        key = (lighting, tuple(float(c) for c in tint))
        if key != self._colour_key:
            values = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, axis=1)
            self._colour_table = np.ascontiguousarray(
                _tiny_colour(values, lighting, np.asarray(tint, np.float32)).T)
            self._colour_key = key
        return self._colour_table

    def _channel_words(self, lighting: Lighting, tint: tuple[float, float, float]) -> tuple[np.ndarray, ...]:
        """`colour_table` as three (256,) uint32 tables, channel c's colour in byte c: a texel word
        is lit by three lookups of its bytes, OR-ed (made once per lighting and tint)."""
        key = (lighting, tuple(float(c) for c in tint))
        if key != self._words_key:
            table = self.colour_table(lighting, tint)
            self._words = tuple(table[c].astype(np.uint32) << np.uint32(8 * c) for c in range(3))
            self._words_key = key
        return self._words

    def render(self, eye: np.ndarray, rotation: np.ndarray, lighting: Lighting,
               tint: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> np.ndarray:
        h, w = self.pinhole.height, self.pinhole.width
        lit = np.full(self._rays.shape[0], self._sky, np.uint32)
        first, last = self._ground_rows(rotation)
        if first < last:
            per_row = self._rays_per_row
            lit[first * per_row:last * per_row] = self._ground(self._rays[first * per_row:last * per_row],
                                                                eye, rotation, lighting, tint)
        out = rgb_of_rgba(lit.view(np.uint8).reshape(-1, 4))
        if self.supersample > 1:
            out = out.reshape(h, w, -1, 3).astype(np.float32).mean(axis=2).round().astype(np.uint8)
        return out.reshape(h, w, 3)

    GROUND_MARGIN = 1e-9  # world z of a ray direction: far above the rounding of the corners' test

    def _ground_rows(self, rotation: np.ndarray) -> tuple[int, int]:
        """[first, last) image rows that may see the ground under `rotation` (the rows whose
        rays' box has a corner pointing below the horizon; a contiguous band, as the rows' z is)."""
        low = (self._row_corners @ rotation[2]).min(axis=1) < self.GROUND_MARGIN
        rows = np.flatnonzero(low)
        return (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)

    def _ground(self, rays: np.ndarray, eye: np.ndarray, rotation: np.ndarray, lighting: Lighting,
                tint: tuple[float, float, float]) -> np.ndarray:
        """The lit texel word of each of `rays` (camera frame): ground, grass or sky."""
        d = rays @ rotation.T  # world ray directions
        dz = d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):  # rays that miss the ground: masked out below
            t = -eye[2] / dz
            px = eye[0] + t * d[:, 0]
            py = eye[1] + t * d[:, 1]
        # Depth along the optical axis (x component of the camera-frame ray is 1): the far clip.
        s = self.surround_m
        hit = (dz < -1e-12) & (t <= self.config.far) & (px >= -s) & (px <= self.size_x + s) & (py >= -s) \
            & (py <= self.size_y + s)
        tex_h, tex_w = self.texture.shape[:2]
        u = px / self.size_x
        v = py / self.size_y
        inside = hit & (u >= 0) & (u < 1) & (v >= 0) & (v < 1)
        tu = (np.where(inside, u, 0) * tex_w).astype(np.int64)
        tv = ((1.0 - np.where(inside, v, 0)) * tex_h).astype(np.int64)
        np.clip(tu, 0, tex_w - 1, out=tu)
        np.clip(tv, 0, tex_h - 1, out=tv)
        texel = self._texels.take(np.where(inside, tv * tex_w + tu, self._surround_index))
        red, green, blue = self._channel_words(lighting, tint)
        lit = red.take(texel & 0xFF)
        lit |= green.take((texel >> 8) & 0xFF)
        lit |= blue.take((texel >> 16) & 0xFF)
        lit[~hit] = self._sky
        return lit
