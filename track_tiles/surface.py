"""Where the asphalt is: a raster query "is this point on the road?" for the metrics.

Built from the same drawing as the ground texture, so "on the road" means exactly what the
camera sees as road, junction corners included (no separate geometry to drift out of step).
"""

from __future__ import annotations

import math

import numpy as np

from .layout import Layout
from .render import layout_drawing
from .spec import DEFAULT_SPEC, TrackSpec


class RoadSurface:
    def __init__(self, layout: Layout, px_per_m: float = 100.0, spec: TrackSpec = DEFAULT_SPEC):
        image = layout_drawing(layout, px_per_m, spec).astype(np.int16)  # from the texture cache
        grass = np.array(spec.grass_rgb, np.int16)
        # Anti-aliased edge pixels count as road once they are more than half asphalt or paint.
        distance_from_grass = np.abs(image - grass).sum(axis=2)
        half = np.abs(np.array(spec.asphalt_rgb, np.int16) - grass).sum() / 2
        self.mask = distance_from_grass > half
        self.px_per_m = px_per_m
        self.height_m = layout.rows * spec.tile_size

    def on_road(self, xy: np.ndarray) -> np.ndarray:
        """Boolean per point (N, 2) of world x, y; points outside the layout are off the road."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        if len(xy) <= 8 and xy.ndim == 2 and xy.shape[1] == 2:
            return self._on_road_few(xy)
        return self._on_road_many(xy)

    def _on_road_many(self, xy: np.ndarray) -> np.ndarray:
        u = np.floor(xy[:, 0] * self.px_per_m).astype(int)
        v = np.floor((self.height_m - xy[:, 1]) * self.px_per_m).astype(int)
        h, w = self.mask.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        result = np.zeros(len(xy), dtype=bool)
        result[inside] = self.mask[v[inside], u[inside]]
        return result

    def _on_road_few(self, xy: np.ndarray) -> np.ndarray:
        """`on_road` for a handful of points (the four wheels, every pilot cycle), point by point:
        the same arithmetic on floats, without the cost of a dozen array operations on four."""
        h, w = self.mask.shape
        k, top, mask = self.px_per_m, self.height_m, self.mask
        result = np.zeros(len(xy), dtype=bool)
        for i, (x, y) in enumerate(xy.tolist()):
            if not (math.isfinite(x) and math.isfinite(y)):
                continue  # nowhere: off the road (as the array path's out-of-range index)
            u, v = math.floor(x * k), math.floor((top - y) * k)
            result[i] = 0 <= u < w and 0 <= v < h and mask[v, u]
        return result
