"""Seeded random layouts, for held-out evaluation and property tests.

A random layout is the union of the outlines of a few random rectangles of mats: every mat on
an outline has two road sides, so the union never has a dead end; where outlines cross or touch
the union's sides make T-junctions and crossings. Rectangles are added only where they overlap
the network so far (one connected network) and never put two junctions next to each other
(OpenDRIVE needs a road between junctions). Some corners become 2x2 large curves where the
space is free, some straights become start/stop mats.

The result is written as layout YAML and parsed back: a generated layout is validated exactly
like a hand-written one, and can be saved and edited.
"""

from __future__ import annotations

import random

from .catalogue import CATALOGUE, ROTATIONS, Side
from .layout import COVERED, GRASS, Layout, PlacedTile, parse_layout
from .network import DirectedLane, RoadNetwork, build_network

Cell = tuple[int, int]

GRID_RANGE = "[3, 64]"  # rows and cols: a rectangle outline is at least 3 mats; 100000 would never end
RECTANGLES_RANGE = "[1, 24]"  # more may search for minutes and then find no layout
HOLDOUT_SEED_BASE = 10000  # seeds >= this are reserved for evaluation: bench/drive/record.py never records from them


def _outline(r0: int, c0: int, r1: int, c1: int) -> dict[Cell, set[Side]]:
    sides: dict[Cell, set[Side]] = {}
    for c in range(c0, c1 + 1):
        for r in (r0, r1):
            s = sides.setdefault((r, c), set())
            if c > c0:
                s.add(Side.W)
            if c < c1:
                s.add(Side.E)
    for r in range(r0, r1 + 1):
        for c in (c0, c1):
            s = sides.setdefault((r, c), set())
            if r > r0:
                s.add(Side.N)
            if r < r1:
                s.add(Side.S)
    return sides


def _sides_of(kind_name: str, rotation: int) -> frozenset[Side]:
    tile = PlacedTile(CATALOGUE[kind_name], rotation, 0, 0, 1)
    return frozenset(p.side for p in tile.ports())


# Which single-mat kind and rotation has exactly a given set of road sides.
_KIND_BY_SIDES: dict[frozenset[Side], str] = {}
for _name in ("straight", "curve", "tjunction", "crossing"):
    for _rot in ROTATIONS:
        _KIND_BY_SIDES.setdefault(_sides_of(_name, _rot), f"{CATALOGUE[_name].alias}:{_rot}")


def _junction_next_to_junction(sides: dict[Cell, set[Side]]) -> bool:
    for (r, c), s in sides.items():
        if len(s) < 3:
            continue
        for side in s:
            dr, dc = side.cell_step
            if len(sides.get((r + dr, c + dc), ())) >= 3:
                return True
    return False


def _large_curve_tokens(sides: dict[Cell, set[Side]], cell: Cell, used: set[Cell]) -> dict[Cell, str] | None:
    """Tokens for a 2x2 large curve replacing the corner at `cell`, if the space allows."""
    s = sides.get(cell, set())
    if len(s) != 2:
        return None
    a, b = sorted(s)
    if a.opposite == b:
        return None
    (ra, ca), (rb, cb) = a.cell_step, b.cell_step
    r, c = cell
    na, nb, diag = (r + ra, c + ca), (r + rb, c + cb), (r + ra + rb, c + ca + cb)
    if sides.get(na) != {a, a.opposite} or sides.get(nb) != {b, b.opposite} or diag in sides:
        return None
    block = [cell, na, nb, diag]
    if used & set(block):
        return None
    anchor = (min(x[0] for x in block), min(x[1] for x in block))
    # The large curve's two ports: leave `na` across `a` and `nb` across `b`.
    want = {(na, a), (nb, b)}
    for rot in ROTATIONS:
        tile = PlacedTile(CATALOGUE["large_curve"], rot, anchor[0], anchor[1], 10_000)
        if {(tile.port_grid_cell(p), p.side) for p in tile.ports()} == want:
            tokens = {x: COVERED for x in block}
            tokens[anchor] = f"L:{rot}"
            return tokens
    return None


def random_layout(seed: int, rows: int = 8, cols: int = 10, rectangles: int = 3,
                  large_curve_prob: float = 0.5, start_stop_count: int = 2) -> Layout:
    """A valid random layout with a default route between its two farthest-apart straights."""
    rng = random.Random(seed)
    for _attempt in range(200):
        sides: dict[Cell, set[Side]] = {}
        placed = 0
        for _try in range(400):
            if placed == rectangles:
                break
            h = rng.randint(3, max(3, rows // 2 + 2))
            w = rng.randint(3, max(3, cols // 2 + 2))
            r0, c0 = rng.randint(0, rows - h), rng.randint(0, cols - w)
            outline = _outline(r0, c0, r0 + h - 1, c0 + w - 1)
            if sides and not (outline.keys() & sides.keys()):
                continue  # keep one connected network
            merged = {k: set(v) for k, v in sides.items()}
            for cell, s in outline.items():
                merged.setdefault(cell, set()).update(s)
            if _junction_next_to_junction(merged):
                continue
            sides = merged
            placed += 1
        if placed < rectangles:
            continue
        tokens: dict[Cell, str] = {cell: _KIND_BY_SIDES[frozenset(s)] for cell, s in sides.items()}
        used: set[Cell] = set()
        for cell in sorted(sides):
            if rng.random() < large_curve_prob:
                big = _large_curve_tokens(sides, cell, used)
                if big:
                    tokens.update(big)
                    used.update(big)
        straights = sorted(c for c, t in tokens.items() if t.startswith("S:"))
        for cell in rng.sample(straights, min(start_stop_count, len(straights))):
            tokens[cell] = "G" + tokens[cell][1:]
        text = _to_yaml(f"random-{seed}", tokens, rows, cols, seed)
        layout = parse_layout(text, source=f"<random layout seed {seed}>")
        route = _farthest_route(layout)
        if route is None:
            continue
        return parse_layout(text + route, source=f"<random layout seed {seed}>")
    raise RuntimeError(f"no valid random layout found for seed {seed} at {rows}x{cols}")


def _to_yaml(name: str, tokens: dict[Cell, str], rows: int, cols: int, seed: int) -> str:
    # Crop to the network's bounding box: no rows or columns of grass only.
    r_lo, r_hi = min(r for r, _ in tokens), max(r for r, _ in tokens)
    c_lo, c_hi = min(c for _, c in tokens), max(c for _, c in tokens)
    grid = []
    for r in range(r_lo, r_hi + 1):
        grid.append("  " + " ".join(f"{tokens.get((r, c), GRASS):<6}" for c in range(c_lo, c_hi + 1)).rstrip())
    return (f"name: {name}\n"
            f"description: random layout generated by track_tiles.generator (seed {seed})\n"
            f"tiles: |\n" + "\n".join(grid) + "\n")


def route_pose_yaml(net: RoadNetwork, lane: DirectedLane) -> str:
    """A layout file's route pose (1-based cell, heading) of a route-end lane (`is_route_end_lane`)."""
    tile = net.road(lane.road_id).tile
    return f"{{cell: [{tile.row + 1}, {tile.col + 1}], heading: {lane.to_edge[2].name}}}"


def _farthest_route(layout: Layout) -> str | None:
    """`routes:` YAML from the first straight to the lane reachable from it over the most mats."""
    net = build_network(layout)
    lanes = net.directed_lanes()
    straight_lanes = [i for i, lane in enumerate(lanes) if net.is_route_end_lane(lane)]
    if not straight_lanes:
        return None
    start = straight_lanes[0]
    depth = net.lanes_reachable(lanes, start)
    goal = max((i for i in straight_lanes if i in depth and i != start), key=lambda i: depth[i], default=None)
    if goal is None:
        return None
    return (f"routes:\n  default:\n    start: {route_pose_yaml(net, lanes[start])}\n"
            f"    goal: {route_pose_yaml(net, lanes[goal])}\n")
