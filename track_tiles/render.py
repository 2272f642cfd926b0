"""Raster pictures of a layout: the simulator's ground texture and a top-down PNG for people.

Everything is drawn from the road network (centre lines from the catalogue) and the cross-section
of `TrackSpec`: asphalt bands, solid edge lines, a dashed centre line, stop lines at junction
entries and a chequered start/stop line; nothing inside a junction but the curb lines at its
corners. Bands are filled as anti-aliased polygons with sub-pixel vertices (OpenCV), so lines
keep their width at any resolution.

The ground texture is cached by content hash (layout, spec, resolution, renderer version) under
`build/cache/textures/` of the repository (an installed package, with no repository around it:
`$XDG_CACHE_HOME/selector-bench/textures`, by default `~/.cache/...`): building a world is
instant after the first time.
"""

from __future__ import annotations

import hashlib
import os
import json
import math
from dataclasses import dataclass
from typing import Callable
from pathlib import Path as FsPath

import cv2
import numpy as np

from .catalogue import Manoeuvre
from .layout import Layout, route_pose_world
from .network import RoadNetwork, build_network
from .paths import Path, line
from .spec import DEFAULT_SPEC, TrackSpec

RENDER_VERSION = 1  # bump when the drawing changes, so cached textures are rebuilt
REPO_ROOT = FsPath(__file__).resolve().parent.parent


def texture_cache_dir(package_root: FsPath = REPO_ROOT) -> FsPath:
    """Where ground textures are cached: the repository's build/ when the code runs from one (a
    clone, an editable install), else the user's cache folder (never into site-packages)."""
    if (package_root / "pyproject.toml").is_file():
        return package_root / "build" / "cache" / "textures"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return FsPath(base) / "selector-bench" / "textures"


DEFAULT_CACHE = texture_cache_dir()
SUBPIXEL_BITS = 4
SAMPLE_STEP_PX = 1.5  # polygon vertex spacing along curves
# Resolutions a texture or picture may be asked for: below, lines vanish; above, a layout of
# a few metres is already an image of hundreds of megabytes (checked by the configs and CLIs).
PX_PER_M_RANGE = "[16, 1024] px/m"


@dataclass(frozen=True)
class Canvas:
    image: np.ndarray  # H x W x 3, RGB
    px_per_m: float
    height_m: float

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        u = xy[:, 0] * self.px_per_m
        v = (self.height_m - xy[:, 1]) * self.px_per_m
        return np.round(np.stack([u, v], axis=1) * (1 << SUBPIXEL_BITS)).astype(np.int32)

    def fill(self, polygon_xy: np.ndarray, rgb: tuple[int, int, int]) -> None:
        cv2.fillPoly(self.image, [self.to_px(polygon_xy)], rgb, lineType=cv2.LINE_AA, shift=SUBPIXEL_BITS)

    def polyline(self, xy: np.ndarray, rgb: tuple[int, int, int], width_px: int = 2) -> None:
        cv2.polylines(self.image, [self.to_px(xy)], False, rgb, width_px, lineType=cv2.LINE_AA, shift=SUBPIXEL_BITS)

    def dot(self, xy: tuple[float, float], radius_px: int, rgb: tuple[int, int, int]) -> None:
        centre = tuple(int(v) for v in self.to_px(np.array([xy]))[0])
        cv2.circle(self.image, centre, radius_px << SUBPIXEL_BITS, rgb, -1, cv2.LINE_AA, SUBPIXEL_BITS)

    def text(self, xy: tuple[float, float], label: str, rgb: tuple[int, int, int], scale: float = 0.4) -> None:
        """`label` with its lower left at `xy`, moved inside the picture where it would leave it (an
        instruction near the east edge read '3 TURN_R')."""
        u, v = (self.to_px(np.array([xy]))[0] >> SUBPIXEL_BITS).tolist()
        (w, h), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 3)
        height, width = self.image.shape[:2]
        u = max(min(u, width - w - 2), 1)
        v = max(min(v, height - base - 2), h + 2)
        cv2.putText(self.image, label, (u, v), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 3, cv2.LINE_AA)
        cv2.putText(self.image, label, (u, v), cv2.FONT_HERSHEY_SIMPLEX, scale, rgb, 1, cv2.LINE_AA)


def band_polygon(path: Path, t0: float, t1: float, s0: float, s1: float, step: float) -> np.ndarray:
    """Polygon of the strip between lateral offsets t0 < t1 and arc lengths s0 < s1 of `path`."""
    left = path.offset(t1)
    right = path.offset(t0)
    # Arc lengths scale with the offset; map s on the centre line to s on each offset curve.
    scale_l = left.length / path.length
    scale_r = right.length / path.length
    a = left.sample_between(s0 * scale_l, s1 * scale_l, step)
    b = right.sample_between(s0 * scale_r, s1 * scale_r, step)
    return np.concatenate([a, b[::-1]])


def _band(canvas: Canvas, path: Path, t0: float, t1: float, rgb, s0: float = 0.0, s1: float | None = None) -> None:
    step = SAMPLE_STEP_PX / canvas.px_per_m
    canvas.fill(band_polygon(path, t0, t1, s0, path.length if s1 is None else s1, step), rgb)


def _dashes(length: float, dash: float, gap: float) -> list[tuple[float, float]]:
    # Fit a whole number of periods to the road, dashes centred in each: seams between mats
    # then fall in the middle of a gap and the pattern looks continuous.
    n = max(1, round(length / (dash + gap)))
    period = length / n
    d = period * dash / (dash + gap)
    return [(i * period + (period - d) / 2, i * period + (period + d) / 2) for i in range(n)]


def draw_network(canvas: Canvas, net: RoadNetwork) -> None:
    spec = net.spec
    hw, lw, ew = spec.road_half_width, spec.lane_width, spec.edge_line_width
    white = spec.line_rgb
    conns = net.connecting_roads
    for road in net.roads:
        _band(canvas, road.centreline, -hw, hw, spec.asphalt_rgb)
    for conn in conns:
        _band(canvas, conn.centreline, -hw, hw, spec.asphalt_rgb)

    for road in net.roads:
        _band(canvas, road.centreline, lw, lw + ew, white)
        _band(canvas, road.centreline, -lw - ew, -lw, white)
        half = spec.centre_line_width / 2
        for s0, s1 in _dashes(road.centreline.length, spec.centre_dash_length, spec.centre_gap_length):
            _band(canvas, road.centreline, -half, half, white, s0, s1)
        if road.tile.kind.has_finish_line:
            _finish_line(canvas, road.centreline, spec)

    for junction in net.junctions:
        rights = {c.entry_edge for c in junction.connecting_roads if c.manoeuvre is Manoeuvre.RIGHT}
        for conn in junction.connecting_roads:
            # Curb line on the right of a right turn (the corner), and on the right of a straight
            # that has no arm to its right (the closed side of a T-junction).
            if conn.manoeuvre is Manoeuvre.RIGHT or (conn.manoeuvre is Manoeuvre.STRAIGHT and conn.entry_edge not in rights):
                _band(canvas, conn.centreline, -lw - ew, -lw, white)
        for edge in junction.arms:
            entering = next(c for c in junction.connecting_roads if c.entry_edge == edge)
            x, y, h = entering.centreline.start_pose
            stop = line(x, y, h, spec.stop_line_inset + spec.stop_line_width)
            _band(canvas, stop, -lw, 0.0, white, spec.stop_line_inset, spec.stop_line_inset + spec.stop_line_width)


def _finish_line(canvas: Canvas, centreline: Path, spec: TrackSpec) -> None:
    n_across = 8
    cell_t = 2 * spec.lane_width / n_across
    cell_s = spec.finish_line_width / 2
    mid = centreline.length / 2
    for j in range(2):
        s0 = mid - cell_s + j * cell_s
        for i in range(n_across):
            if (i + j) % 2 == 0:
                t0 = -spec.lane_width + i * cell_t
                _band(canvas, centreline, t0, t0 + cell_t, spec.finish_rgb, s0, s0 + cell_s)


def render_layout(layout: Layout, px_per_m: float, spec: TrackSpec = DEFAULT_SPEC) -> np.ndarray:
    """The ground as an RGB image, north up, (rows * px_per_m) x (cols * px_per_m) pixels."""
    h_m, w_m = layout.rows * spec.tile_size, layout.cols * spec.tile_size
    image = np.empty((int(round(h_m * px_per_m)), int(round(w_m * px_per_m)), 3), np.uint8)
    image[:] = spec.grass_rgb
    canvas = Canvas(image, px_per_m, h_m)
    draw_network(canvas, build_network(layout, spec))
    return image


def texture_key(layout: Layout, px_per_m: float, spec: TrackSpec) -> str:
    """The cache key of a texture; 256 and 256.0 are one resolution (JSON would spell them apart)."""
    payload = json.dumps({"layout": layout.content_hash, "spec": spec.as_dict(), "px_per_m": float(px_per_m),
                          "version": RENDER_VERSION}, sort_keys=True, allow_nan=False)
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def ground_texture(layout: Layout, px_per_m: float = 256, spec: TrackSpec = DEFAULT_SPEC,
                   cache_dir: FsPath = DEFAULT_CACHE) -> FsPath:
    """Path of the layout's ground texture PNG, rendered once per content hash."""
    out = FsPath(cache_dir) / f"{layout.name}-{texture_key(layout, px_per_m, spec)}.png"
    if not out.exists():
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(f".{os.getpid()}.tmp.png")  # per process: parallel first renders never collide
        _write_png(tmp, render_layout(layout, px_per_m, spec))
        tmp.replace(out)  # atomic: parallel runs never read a half-written texture
    return out


def layout_drawing(layout: Layout, px_per_m: float, spec: TrackSpec = DEFAULT_SPEC) -> np.ndarray:
    """`render_layout`'s drawing (H, W, 3 uint8 RGB), read from the texture cache: rendered once per
    layout, resolution and spec; PNG is lossless, so the same pixels as rendering it afresh, at a
    fraction of the cost (the road surface and every run's figures start from it)."""
    bgr = cv2.imread(str(ground_texture(layout, px_per_m, spec)), cv2.IMREAD_COLOR)
    if bgr is None:  # a cache file another process is replacing, or removed meanwhile
        return render_layout(layout, px_per_m, spec)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _write_png(path: FsPath, rgb: np.ndarray) -> None:
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    try:  # not cv2.imwrite: it only says False, not why (a full disk, a read-only folder)
        FsPath(path).write_bytes(png.tobytes())
    except OSError as exc:
        FsPath(path).unlink(missing_ok=True)  # no half picture
        raise OSError(exc.errno, exc.strerror, str(path)) from None


def render_picture(layout: Layout, out: str | FsPath, px_per_m: float = 100, grid: bool = True,
                   routes: bool = True, spec: TrackSpec = DEFAULT_SPEC,
                   overlay: Callable[[Canvas], None] | None = None) -> FsPath:
    """Top-down PNG for people: the ground, mat seams and numbers, and each route's start and goal.

    `overlay(canvas)` may draw more in world coordinates (e.g. a planned route) before saving.
    """
    image = layout_drawing(layout, px_per_m, spec)
    margin = int(0.4 * px_per_m)
    framed = np.full((image.shape[0] + margin, image.shape[1] + margin, 3), 255, np.uint8)
    framed[margin:, margin:] = image
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, px_per_m / 250
    ink = (40, 40, 40)
    tile = px_per_m * spec.tile_size
    for c in range(layout.cols):
        cv2.putText(framed, str(c + 1), (int(margin + (c + 0.42) * tile), int(margin * 0.7)), font, scale, ink, 1, cv2.LINE_AA)
    for r in range(layout.rows):
        cv2.putText(framed, str(r + 1), (int(margin * 0.2), int(margin + (r + 0.55) * tile)), font, scale, ink, 1, cv2.LINE_AA)
    if grid:
        for c in range(layout.cols + 1):
            x = int(round(margin + c * tile))
            cv2.line(framed, (x, margin), (x, framed.shape[0] - 1), (200, 200, 200), 1)
        for r in range(layout.rows + 1):
            y = int(round(margin + r * tile))
            cv2.line(framed, (margin, y), (framed.shape[1] - 1, y), (200, 200, 200), 1)
    canvas = Canvas(framed[margin:, margin:], px_per_m, layout.rows * spec.tile_size)
    if overlay is not None:
        overlay(canvas)
    if routes:
        for route in layout.routes.values():
            _marker(canvas, route_pose_world(layout, route.start, spec.lane_centre_offset), (40, 200, 60), spec)
            _marker(canvas, route_pose_world(layout, route.goal, spec.lane_centre_offset), (220, 40, 40), spec)
    out = FsPath(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    _write_png(out, framed)
    return out


def draw_route_ends(canvas: Canvas, start: tuple[float, float, float], goal: tuple[float, float, float],
                    spec: TrackSpec = DEFAULT_SPEC) -> None:
    """One route's start (green) and goal (red) arrows, poses (x, y, yaw) in the world: a run's
    figures show its own route's, not every route of the layout (`render_picture(routes=False)`)."""
    _marker(canvas, start, (40, 200, 60), spec)
    _marker(canvas, goal, (220, 40, 40), spec)


def _marker(canvas: Canvas, pose: tuple[float, float, float], rgb, spec: TrackSpec) -> None:
    """An arrow in the lane: green for a route's start, red for its goal."""
    x, y, yaw = pose
    size = spec.lane_width * 0.9
    c, s = math.cos(yaw), math.sin(yaw)
    tip = (x + c * size, y + s * size)
    left = (x - c * size * 0.6 - s * size * 0.5, y - s * size * 0.6 + c * size * 0.5)
    right = (x - c * size * 0.6 + s * size * 0.5, y - s * size * 0.6 - c * size * 0.5)
    canvas.fill(np.array([tip, left, right]), rgb)
