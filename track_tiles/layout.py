"""Layout files: a human-editable grid of mats, parsed and validated with errors that say where.

A layout is YAML (see track_tiles/README.md for the full format)::

    name: loop
    description: six straights and four sharp turns
    tiles: |
      C:0   S:0  S:0  C:270
      S:90  .    .    S:90
      C:90  S:0  S:0  C:180
    routes:
      default: {start: {cell: [3, 2], heading: E}, goal: {cell: [1, 2], heading: W}}

Each grid token is `KIND[:ROTATION]`: a kind's name or one-letter alias from the catalogue,
rotation in degrees counter-clockwise (0, 90, 180, 270; default 0); `.` is grass; `+` is a mat
covered by a larger piece whose anchor is the piece's north-west mat. Rows run north to south,
columns west to east; in messages and in `cell: [row, column]` both count from 1.

Validation collects every problem and raises one LayoutError listing them, each with the file,
line, row and column, so a user fixes a layout in one pass.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import yaml

from selector.config_checks import PLAIN_NAME, PLAIN_NAME_RULE, duplicate_key

from .catalogue import ROTATIONS, Port, Side, TileKind, lookup, rotate_port, rotated_footprint, CATALOGUE

GRASS = "."
COVERED = "+"
SHIPPED_DIR = FsPath(__file__).parent / "layouts"


@dataclass(frozen=True)
class Problem:
    message: str
    line: int | None = None
    row: int | None = None  # 0-based internally; printed 1-based
    col: int | None = None

    def format(self, source: str) -> str:
        where = source
        if self.line is not None:
            where += f":{self.line}"
        if self.row is not None:
            where += f": row {self.row + 1}, column {self.col + 1}"
        return f"{where}: {self.message}"


class LayoutError(ValueError):
    def __init__(self, source: str, problems: list[Problem]):
        self.source = source
        self.problems = problems
        lines = [p.format(source) for p in problems]
        head = f"{len(problems)} problem(s) in layout {source}:" if len(problems) > 1 else ""
        super().__init__("\n".join(([head] if head else []) + lines))


@dataclass(frozen=True)
class PlacedTile:
    kind: TileKind
    rotation: int  # degrees counter-clockwise
    row: int  # grid row of the footprint's north-west mat (0 = northmost)
    col: int
    grid_rows: int  # rows of the whole layout: needed to turn rows into world y

    @property
    def quarter_turns(self) -> int:
        return self.rotation // 90

    @property
    def footprint(self) -> tuple[int, int]:
        return rotated_footprint(self.kind.footprint, self.quarter_turns)

    @property
    def origin(self) -> tuple[float, float]:
        """World position of the footprint's south-west corner (metres, tile size 1)."""
        return float(self.col), float(self.grid_rows - self.row - self.footprint[1])

    @property
    def label(self) -> str:
        return f"{self.kind.name}:{self.rotation} at row {self.row + 1}, column {self.col + 1}"

    def ports(self) -> tuple[Port, ...]:
        """Ports in footprint-local cells of the rotated tile."""
        return tuple(rotate_port(p, self.kind.footprint, self.quarter_turns)[0] for p in self.kind.ports)

    def grid_cells(self) -> list[tuple[int, int]]:
        w, h = self.footprint
        return [(self.row + r, self.col + c) for r in range(h) for c in range(w)]

    def port_grid_cell(self, port: Port) -> tuple[int, int]:
        dx, dy = port.cell
        return self.row + (self.footprint[1] - 1 - dy), self.col + dx

    def to_world(self, xy: tuple[float, float]) -> tuple[float, float]:
        ox, oy = self.origin
        return xy[0] + ox, xy[1] + oy


@dataclass(frozen=True)
class RoutePose:
    cell: tuple[int, int]  # 0-based (row, col)
    heading: Side | None


@dataclass(frozen=True)
class RouteSpec:
    name: str
    start: RoutePose
    goal: RoutePose


@dataclass
class Layout:
    name: str
    description: str
    rows: int
    cols: int
    tiles: list[PlacedTile]
    routes: dict[str, RouteSpec]
    source: str
    grid_text: str
    cell_owner: dict[tuple[int, int], int] = field(default_factory=dict)

    def tile_at(self, row: int, col: int) -> PlacedTile | None:
        i = self.cell_owner.get((row, col))
        return None if i is None else self.tiles[i]

    @property
    def content_hash(self) -> str:
        """Hash of what the layout *is* (grid and routes), not of its file's formatting."""
        payload = {
            "grid": [[t.kind.name, t.rotation, t.row, t.col] for t in self.tiles],
            "size": [self.rows, self.cols],
        }
        return hashlib.sha256(json.dumps(payload, sort_keys=True, allow_nan=False).encode()).hexdigest()[:16]

    @property
    def size_m(self) -> tuple[float, float]:
        return float(self.cols), float(self.rows)


# --------------------------------------------------------------------------- parsing


def _node_map(node: yaml.Node) -> dict[str, yaml.Node]:
    return {k.value: v for k, v in node.value} if isinstance(node, yaml.MappingNode) else {}


def _grid_rows(node: yaml.Node) -> list[tuple[int, str]]:
    """(file line 1-based, row text) for each non-blank row of the `tiles` value."""
    rows: list[tuple[int, str]] = []
    if isinstance(node, yaml.ScalarNode):
        # Literal block scalar: its content starts on the line after the `|` indicator.
        first = node.start_mark.line + (2 if node.style in ("|", ">") else 1)
        for i, text in enumerate(str(node.value).split("\n")):
            text = text.split("#", 1)[0]
            if text.strip():
                rows.append((first + i, text))
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            text = str(item.value).split("#", 1)[0]
            if text.strip():
                rows.append((item.start_mark.line + 1, text))
    return rows


_SIDE_WORDS = {"N": "NORTH", "E": "EAST", "S": "SOUTH", "W": "WEST"}


def _parse_side(value: object) -> Side | None:
    """A heading: N, E, S or W, or the word (any case). Anything else is refused: its first letter
    alone made `Wrong` a W and `Nonsense` an N."""
    if value is None:
        return None
    key = str(value).strip().upper() if isinstance(value, str) else ""
    for letter, word in _SIDE_WORDS.items():
        if key in (letter, word):
            return Side[letter]
    raise ValueError(f"heading {value!r} is not one of N, E, S, W (or north, east, south, west)")


def _layout_name(top: dict, source: str) -> tuple[str, Problem | None]:
    """The layout's name and a problem if it is none: it names the run's map file and the texture
    cache's files, so it must be a plain file name (a `../x` or `/tmp/x` wrote outside them)."""
    node = top.get("name")
    if node is None:
        name, where = FsPath(source).stem, "the file's name (no `name` given)"
        line = 1
    else:
        line = node.start_mark.line + 1
        if not isinstance(node, yaml.ScalarNode) or node.tag == "tag:yaml.org,2002:null":
            return FsPath(source).stem, Problem(f"`name` must be a plain name ({PLAIN_NAME_RULE})", line)
        name, where = str(node.value), "`name`"
    if not PLAIN_NAME.fullmatch(name):
        return name, Problem(f"{where} {name[:80]!r} is not a plain name: {PLAIN_NAME_RULE}", line)
    return name, None


def load_layout(path: str | FsPath) -> Layout:
    """Load a layout file, or a shipped layout by name (e.g. 'paper')."""
    p = FsPath(path)
    if not p.suffix and not p.exists():
        shipped = SHIPPED_DIR / f"{p.name}.yaml"
        if not shipped.exists():
            names = ", ".join(shipped_layouts())
            raise LayoutError(str(path), [Problem(f"no such layout file, and no shipped layout of that name (shipped: {names})")])
        p = shipped
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:  # a binary or non-UTF-8 file: name it and the line, not a traceback
        raise LayoutError(_display_path(p), [_not_utf8(p.read_bytes())]) from None
    except OSError as exc:
        raise LayoutError(str(path), [Problem(f"cannot read: {exc.strerror}")]) from None
    return parse_layout(text, source=_display_path(p))


def _not_utf8(data: bytes) -> Problem:
    """The first byte of `data` that is not UTF-8: its line and offset."""
    try:
        data.decode("utf-8")
        start = 0
    except UnicodeDecodeError as exc:
        start = exc.start
    return Problem(f"not UTF-8 text (byte 0x{data[start]:02x} at offset {start}); a layout is a YAML text file",
                   data.count(b"\n", 0, start) + 1)


def _display_path(p: FsPath) -> str:
    try:
        return str(p.resolve().relative_to(FsPath.cwd()))
    except ValueError:
        return str(p)


def shipped_layouts() -> list[str]:
    return sorted(f.stem for f in SHIPPED_DIR.glob("*.yaml"))


def parse_layout(text: str, source: str = "<layout>") -> Layout:
    try:
        root = yaml.compose(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = mark.line + 1 if mark else None
        raise LayoutError(source, [Problem(f"not valid YAML: {getattr(exc, 'problem', exc)}", line)]) from None
    twice = duplicate_key(root)
    if twice:  # YAML would keep the last one silently (a route or a row given twice)
        raise LayoutError(source, [Problem(twice[1], twice[0])])
    if not isinstance(root, yaml.MappingNode):
        raise LayoutError(source, [Problem("a layout is a YAML mapping with at least `name` and `tiles`", 1)])
    top = _node_map(root)
    problems: list[Problem] = []
    known_keys = {"name", "description", "tiles", "routes"}
    for key_node, _ in root.value:
        if key_node.value not in known_keys:
            problems.append(Problem(f"unknown key {key_node.value!r} (known: {', '.join(sorted(known_keys))})",
                                    key_node.start_mark.line + 1))
    if "tiles" not in top:
        raise LayoutError(source, problems + [Problem("missing `tiles`: the grid of mats", root.start_mark.line + 1)])
    name, bad_name = _layout_name(top, source)
    if bad_name is not None:
        problems.append(bad_name)
    description = str(top["description"].value) if "description" in top else ""

    rows_text = _grid_rows(top["tiles"])
    if not rows_text:
        raise LayoutError(source, problems + [Problem("`tiles` is empty", top["tiles"].start_mark.line + 1)])
    tokens = [(line, t.split()) for line, t in rows_text]
    n_rows = len(tokens)
    n_cols = max(len(t) for _, t in tokens)
    for r, (line, row) in enumerate(tokens):
        if len(row) != n_cols:
            problems.append(Problem(f"row has {len(row)} mats but the widest row has {n_cols}: every row needs "
                                    f"the same number of tokens (use '.' for grass)", line, r, len(row) - 1 if row else 0))

    tiles: list[PlacedTile] = []
    owner: dict[tuple[int, int], int] = {}
    covered: dict[tuple[int, int], int] = {}  # '+' cells: file line
    for r, (line, row) in enumerate(tokens):
        for c, token in enumerate(row):
            if token == GRASS:
                continue
            if token == COVERED:
                covered[(r, c)] = line
                continue
            kind_txt, _, rot_txt = token.partition(":")
            kind = lookup(kind_txt)
            if kind is None:
                known = ", ".join(f"{k.name} ({k.alias})" for k in CATALOGUE.values())
                problems.append(Problem(f"unknown tile kind {kind_txt!r} (known: {known}, '.' grass, "
                                        f"'+' covered by a larger piece)", line, r, c))
                continue
            try:
                rotation = int(rot_txt) if rot_txt else 0
            except ValueError:
                rotation = -1
            if rotation not in ROTATIONS:
                problems.append(Problem(f"bad rotation {rot_txt!r} in {token!r}: use 0, 90, 180 or 270 "
                                        f"(degrees counter-clockwise)", line, r, c))
                continue
            tile = PlacedTile(kind, rotation, r, c, n_rows)
            cells = tile.grid_cells()
            outside = [rc for rc in cells if not (0 <= rc[0] < n_rows and 0 <= rc[1] < n_cols)]
            if outside:
                problems.append(Problem(f"{kind.name} covers {tile.footprint[0]}x{tile.footprint[1]} mats "
                                        f"from its north-west mat, which runs off the grid", line, r, c))
                continue
            tiles.append(tile)
            for rc in cells:
                if rc in owner:
                    other = tiles[owner[rc]]
                    problems.append(Problem(f"{kind.name} overlaps {other.label}", line, *rc))
                owner.setdefault(rc, len(tiles) - 1)
            for rc in cells:
                if rc == (r, c):
                    continue
                if rc not in covered and rc[0] < n_rows and rc[1] < len(tokens[rc[0]][1]) \
                        and tokens[rc[0]][1][rc[1]] != COVERED:
                    problems.append(Problem(f"mat is under the {kind.name} whose north-west mat is at row "
                                            f"{r + 1}, column {c + 1}: write '+' here",
                                            tokens[rc[0]][0], *rc))
    for rc, line in covered.items():
        if rc not in owner:
            problems.append(Problem("'+' marks a mat covered by a larger piece, but no piece covers it "
                                    "(a piece is written on its north-west mat)", line, *rc))

    layout = Layout(name, description, n_rows, n_cols, tiles, {}, source, text, owner)
    line_of_row = {r: line for r, (line, _) in enumerate(tokens)}
    if not problems:
        problems += check_connections(layout, line_of_row)
    if "routes" in top:
        routes, route_problems = _parse_routes(top["routes"], layout)
        layout.routes = routes
        problems += route_problems
    if problems:
        raise LayoutError(source, problems)
    return layout


def check_connections(layout: Layout, line_of_row: dict[int, int]) -> list[Problem]:
    """Every port must face a neighbour's port; junctions may not touch; some loop must exist."""
    problems: list[Problem] = []
    for tile in layout.tiles:
        for port in tile.ports():
            r, c = tile.port_grid_cell(port)
            dr, dc = port.side.cell_step
            nr, nc = r + dr, c + dc
            where = dict(line=line_of_row.get(r), row=r, col=c)
            side = port.side.name
            if not (0 <= nr < layout.rows and 0 <= nc < layout.cols):
                problems.append(Problem(f"{tile.kind.name}:{tile.rotation} has a road leaving the map at its "
                                        f"{side} edge", **where))
                continue
            other = layout.tile_at(nr, nc)
            if other is None:
                problems.append(Problem(f"{tile.kind.name}:{tile.rotation} has a road at its {side} edge, but the "
                                        f"neighbour (row {nr + 1}, column {nc + 1}) is grass", **where))
                continue
            if not any(other.port_grid_cell(q) == (nr, nc) and q.side == port.side.opposite for q in other.ports()):
                problems.append(Problem(f"the lanes of {tile.kind.name}:{tile.rotation} at its {side} edge do not "
                                        f"meet the neighbour {other.kind.name}:{other.rotation} (row {nr + 1}, column "
                                        f"{nc + 1}), which has no road at its {port.side.opposite.name} edge: "
                                        f"check the rotations", **where))
                continue
            if tile.kind.is_junction and other.kind.is_junction and (r, c) < (nr, nc):
                problems.append(Problem(f"junction next to junction ({other.label}): OpenDRIVE needs a road "
                                        f"between two junctions, put a straight mat between them", **where))
    if not problems and not has_drivable_loop(layout):
        problems.append(Problem("the layout has no drivable loop: a car could not drive around it"))
    return problems


def has_drivable_loop(layout: Layout) -> bool:
    """True if the mats' roads contain a cycle (with every port matched, any road piece lies on one)."""
    return any(len(t.ports()) >= 2 for t in layout.tiles)


def _parse_routes(node: yaml.Node, layout: Layout) -> tuple[dict[str, RouteSpec], list[Problem]]:
    routes: dict[str, RouteSpec] = {}
    problems: list[Problem] = []
    if not isinstance(node, yaml.MappingNode):
        return routes, [Problem("`routes` must map route names to {start: ..., goal: ...}", node.start_mark.line + 1)]
    for name_node, spec_node in node.value:  # a name given twice: parse_layout's duplicate_key
        line = spec_node.start_mark.line + 1
        try:
            data = yaml.safe_load(yaml.serialize(spec_node))
            if not isinstance(data, dict):
                raise ValueError(f"needs `start` and `goal`, got {data!r}")
            _known_keys(data, ("start", "goal"), "a route")
        except (ValueError, AttributeError, TypeError) as exc:
            problems.append(Problem(f"route {name_node.value!r}: {exc}", line))
            continue
        poses = {}
        for end in ("start", "goal"):  # each end's problem: validation reports every one at once
            try:
                poses[end] = _parse_route_pose(data.get(end), layout, need_heading=True)
            except (ValueError, AttributeError, TypeError) as exc:
                problems.append(Problem(f"route {name_node.value!r}: {end}: {exc}", line))
        if len(poses) == 2:
            routes[name_node.value] = RouteSpec(name_node.value, poses["start"], poses["goal"])
    return routes, problems


def _parse_route_pose(data: object, layout: Layout, need_heading: bool) -> RoutePose:
    if not isinstance(data, dict) or "cell" not in data:
        raise ValueError("start and goal need `cell: [row, column]` (counted from 1)")
    _known_keys(data, ("cell", "heading"), "a start or goal")
    cell = data["cell"]
    if not (isinstance(cell, list) and len(cell) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in cell)):
        raise ValueError(f"cell {cell!r} must be [row, column]")
    r, c = cell[0] - 1, cell[1] - 1
    if not (0 <= r < layout.rows and 0 <= c < layout.cols):
        raise ValueError(f"cell {cell} is outside the grid of {layout.rows} rows and {layout.cols} columns")
    tile = layout.tile_at(r, c)
    sides = [p.side for p in tile.ports()] if tile is not None else []
    if (tile is None or tile.kind.footprint != (1, 1) or tile.kind.is_junction or len(sides) != 2
            or sides[0].opposite != sides[1]):  # a curve mat has two ports, but not opposite
        raise ValueError(f"cell {cell} must be a straight mat (straight or start_stop), not "
                         f"{'grass' if tile is None else tile.kind.name}")
    heading = _parse_side(data.get("heading"))
    if heading is None and need_heading:
        raise ValueError(f"cell {cell} needs a `heading`, the direction of travel (one of "
                         f"{', '.join(s.name for s in sides)})")
    if heading is not None and heading not in sides:
        raise ValueError(f"heading {heading.name} at cell {cell} does not run along the road "
                         f"(which goes {' - '.join(s.name for s in sides)})")
    return RoutePose((r, c), heading)


def _known_keys(data: dict, known: tuple[str, ...], what: str) -> None:
    unknown = [str(k) for k in data if k not in known]
    if unknown:  # a `via:` or `speed:` was read as nothing at all
        raise ValueError(f"unknown key(s) {', '.join(map(repr, unknown))} in {what} (known: {', '.join(known)})")


def route_pose_world(layout: Layout, pose: RoutePose, lane_offset: float) -> tuple[float, float, float]:
    """Centre of the lane at the cell's centre for a car heading `pose.heading` (x, y, yaw)."""
    r, c = pose.cell
    x, y = c + 0.5, layout.rows - r - 0.5
    if pose.heading is None:
        return x, y, float("nan")
    yaw = pose.heading.outward_heading
    # Right-hand traffic: the lane lies to the right of the heading.
    return x + lane_offset * math.sin(yaw), y - lane_offset * math.cos(yaw), yaw
