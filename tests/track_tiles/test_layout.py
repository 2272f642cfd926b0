"""Layout files: parsing, and every validation error names file, line, row and column."""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import pytest

from track_tiles.catalogue import Side
from track_tiles.layout import LayoutError, load_layout, parse_layout, route_pose_world, shipped_layouts

LOOP = """\
name: t
tiles: |
  C:0   S:0  C:270
  S:90  .    S:90
  C:90  S:0  C:180
"""


def _error(text: str) -> LayoutError:
    with pytest.raises(LayoutError) as info:
        parse_layout(text, source="t.yaml")
    return info.value


def test_shipped_layouts_are_the_four_promised():
    assert {"paper", "loop", "city", "speedway"} <= set(shipped_layouts())


@pytest.mark.parametrize("name", shipped_layouts())
def test_every_shipped_layout_loads_with_a_default_route(name):
    layout = load_layout(name)
    assert "default" in layout.routes
    assert layout.tiles


def test_minimal_loop_parses():
    layout = parse_layout(LOOP, source="t.yaml")
    assert (layout.rows, layout.cols) == (3, 3)
    assert len(layout.tiles) == 8
    assert layout.tile_at(1, 1) is None
    assert layout.tile_at(0, 1).kind.name == "straight"


def test_unknown_kind_is_named_with_line_row_column():
    err = _error(LOOP.replace("S:0  C:270", "Q:0  C:270"))
    assert len(err.problems) == 1
    msg = str(err)
    assert "t.yaml:3: row 1, column 2" in msg and "unknown tile kind 'Q'" in msg


def test_bad_rotation_is_named():
    msg = str(_error(LOOP.replace("S:90  .", "S:45  .")))
    assert "t.yaml:4: row 2, column 1" in msg and "bad rotation '45'" in msg


def test_edge_whose_lanes_do_not_meet_is_named():
    # The middle-left straight turned east-west: its lanes point at grass and at the curves' sides.
    msg = str(_error(LOOP.replace("S:90  .", "S:0   .")))
    assert "t.yaml:4: row 2, column 1" in msg
    assert "do not meet" in msg or "grass" in msg


def test_road_leaving_the_map_is_named():
    text = "name: t\ntiles: |\n  S:0\n"
    msg = str(_error(text))
    assert "leaving the map at its W edge" in msg and "row 1, column 1" in msg


def test_no_drivable_loop():
    msg = str(_error("name: t\ntiles: |\n  .  .\n  .  .\n"))
    assert "no drivable loop" in msg


def test_junction_next_to_junction_is_refused():
    text = """\
name: t
tiles: |
  C:0   T:0   T:0   C:270
  C:90  C:180 C:90  C:180
"""
    msg = str(_error(text))
    assert "junction next to junction" in msg


def test_all_problems_are_reported_at_once():
    err = _error(LOOP.replace("S:0  C:270", "Q:0  C:270").replace("S:90  .", "S:45  ."))
    assert len(err.problems) == 2


def test_ragged_rows_and_unknown_keys():
    err = _error("name: t\ncolour: red\ntiles: |\n  C:0 C:270\n  C:90\n")
    msg = str(err)
    assert "unknown key 'colour'" in msg
    assert "t.yaml:5" in msg and "same number of tokens" in msg


def test_not_yaml_and_not_a_mapping():
    assert "not valid YAML" in str(_error("tiles: [unclosed"))
    assert "YAML mapping" in str(_error("- just\n- a list\n"))


def test_large_curve_needs_covered_marks():
    ok = """\
name: t
tiles: |
  L:0   +     C:270
  +     +     S:90
  C:90  S:0   C:180
"""
    layout = parse_layout(ok, source="t.yaml")
    assert layout.tile_at(1, 1).kind.name == "large_curve"
    msg = str(_error(ok.replace("L:0   +", "L:0   .")))
    assert "row 1, column 2" in msg and "write '+' here" in msg
    msg = str(_error(ok.replace("C:90  S:0", "C:90  +  ")))
    assert "no piece covers it" in msg


def test_route_errors():
    bad_cell = LOOP + "routes:\n  r: {start: {cell: [2, 2], heading: E}, goal: {cell: [1, 2], heading: W}}\n"
    assert "must be a straight mat" in str(_error(bad_cell))
    bad_heading = LOOP + "routes:\n  r: {start: {cell: [1, 2], heading: N}, goal: {cell: [1, 2], heading: W}}\n"
    assert "does not run along the road" in str(_error(bad_heading))
    no_heading = LOOP + "routes:\n  r: {start: {cell: [1, 2]}, goal: {cell: [1, 2], heading: W}}\n"
    assert "needs a `heading`" in str(_error(no_heading))


def test_a_route_cannot_start_or_end_on_a_curve_mat():
    """A curve mat has two ports too, but no straight lane: the car would be put off its lane."""
    for which in ("start", "goal"):
        curve = {"start": "{cell: [1, 1], heading: E}", "goal": "{cell: [1, 2], heading: W}"}
        if which == "goal":
            curve = {"start": "{cell: [1, 2], heading: E}", "goal": "{cell: [1, 1], heading: S}"}
        text = LOOP + f"routes:\n  r: {{start: {curve['start']}, goal: {curve['goal']}}}\n"
        assert "cell [1, 1] must be a straight mat" in str(_error(text)) and "not curve" in str(_error(text))


def test_route_spec_shape_errors_name_the_route():
    ok = "{start: {cell: [1, 2], heading: E}, goal: {cell: [3, 2], heading: W}}"
    assert "`r` is given twice (first on line" in str(_error(LOOP + f"routes:\n  r: {ok}\n  r: {ok}\n"))
    assert "route 'r': needs `start` and `goal`, got 5" in str(_error(LOOP + "routes:\n  r: 5\n"))
    flag = "{start: {cell: [true, 2], heading: E}, goal: {cell: [3, 2], heading: W}}"
    assert "must be [row, column]" in str(_error(LOOP + f"routes:\n  r: {flag}\n"))  # a YAML bool is no row


def test_route_pose_is_in_the_right_hand_lane():
    layout = parse_layout(LOOP + "routes:\n  r: {start: {cell: [1, 2], heading: E}, goal: {cell: [3, 2], heading: W}}\n")
    route = layout.routes["r"]
    assert route.start.heading is Side.E
    x, y, yaw = route_pose_world(layout, route.start, 0.1)
    # Row 1 is the northmost row: its centre is at y = 2.5; driving east, the lane is south of it.
    assert (x, y, yaw) == pytest.approx((1.5, 2.4, 0.0))
    x, y, yaw = route_pose_world(layout, route.goal, 0.1)
    assert (x, y) == pytest.approx((1.5, 0.6)) and yaw == pytest.approx(math.pi)


def test_missing_file_names_shipped_layouts():
    with pytest.raises(LayoutError) as info:
        load_layout("no-such-layout")
    assert "paper" in str(info.value)


def test_content_hash_ignores_formatting():
    a = parse_layout(LOOP)
    b = parse_layout(LOOP.replace("C:0   S:0  C:270", "curve:0 straight C:270") + "# comment\n")
    assert a.content_hash == b.content_hash
    c = parse_layout(LOOP.replace("S:90  .    S:90", "S:90  .    S:270"))
    assert c.content_hash != a.content_hash


def test_a_file_that_is_not_utf8_is_one_layout_error_naming_file_and_line(tmp_path, capsys):
    from track_tiles.__main__ import main

    path = tmp_path / "BIN.yaml"
    path.write_bytes(b"name: bin\ntiles: |\n  S:0 \xd7\xff\x00\n")
    said = f"{path}:3: not UTF-8 text (byte 0xd7 at offset 25); a layout is a YAML text file"
    with pytest.raises(LayoutError) as info:
        load_layout(path)
    assert str(info.value) == said
    # every command that loads a layout says that one line (bench run --layout: tests/cli)
    assert main(["validate", str(path)]) == 2
    assert capsys.readouterr().err.splitlines() == [said]
    assert main(["xodr", str(path), "-o", str(tmp_path / "x.xodr")]) == 2
    assert capsys.readouterr().err.splitlines() == [said] and not (tmp_path / "x.xodr").exists()



def test_a_key_given_twice_anywhere_is_one_problem_naming_its_line():
    # YAML kept the last one silently: the second name, the second start of a route
    assert "t.yaml:2: `name` is given twice (first on line 1)" in str(_error(LOOP.replace("name: t\n", "name: t\nname: u\n")))
    text = LOOP + "routes:\n  r:\n    start: {cell: [1, 2], heading: E}\n    goal: {cell: [3, 2], heading: W}\n" \
                  "    start: {cell: [3, 2], heading: W}\n"
    assert "t.yaml:10: `start` is given twice (first on line 8)" in str(_error(text))


ISLANDS = (FsPath(__file__).parent / "fixtures" / "islands.yaml").read_text()  # two loops, a route across


def test_validate_names_a_route_whose_goal_lies_on_another_part_of_the_track(tmp_path, capsys):
    # it said OK, and `bench run --route across` failed at planning time
    from track_tiles.__main__ import main
    from track_tiles.network import build_network

    path = tmp_path / "islands.yaml"
    path.write_text(ISLANDS)
    assert build_network(load_layout(path)).unreachable_routes() == ["across"]
    assert main(["validate", str(path)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"{path}: route 'across': its goal cannot be reached from its start (no lane path: the track has separate "
        "parts)"]
    for name in shipped_layouts():
        assert build_network(load_layout(name)).unreachable_routes() == []


@pytest.mark.parametrize("name", ["../evil", "a/b", "/tmp/abs", ".hidden", "n" * 65, "[1, 2]", "a b", '""'])
def test_a_layout_name_that_is_no_plain_file_name_is_refused(name):
    """The name names the run's map file and the texture cache's files: `../evil` wrote outside the
    run folder, `/tmp/abs` anywhere, 300 characters crashed the run."""
    text = LOOP.replace("name: t", f"name: {name}")
    msg = str(_error(text))
    assert "t.yaml:1" in msg and ("not a plain name" in msg or "must be a plain name" in msg)


def test_a_layout_name_as_list_or_null_is_refused_and_plain_names_load():
    assert "must be a plain name" in str(_error(LOOP.replace("name: t", "name: [1, 2]")))
    assert "must be a plain name" in str(_error(LOOP.replace("name: t", "name: null")))
    for name in ("paper", "random-10001", "v1.2_test"):
        assert parse_layout(LOOP.replace("name: t", f"name: {name}"), source="t.yaml").name == name
    assert "is not a plain name" in str(_error_at(LOOP.replace("name: t\n", ""), "my layout.yaml"))


def _error_at(text: str, source: str) -> LayoutError:
    with pytest.raises(LayoutError) as info:
        parse_layout(text, source=source)
    return info.value


def test_route_keys_are_checked_and_headings_are_whole_words():
    """A `via:` or `speed:` used to be dropped without a word, and a heading read by its first letter
    (`Wrong` was W)."""
    ok = {"start": "{cell: [1, 2], heading: E}", "goal": "{cell: [3, 2], heading: W}"}
    via = LOOP + f"routes:\n  r: {{start: {ok['start']}, goal: {ok['goal']}, via: [1, 2]}}\n"
    assert "unknown key(s) 'via' in a route (known: start, goal)" in str(_error(via))
    speed = LOOP + "routes:\n  r: {start: {cell: [1, 2], heading: E, speed: 5}, goal: " + ok["goal"] + "}\n"
    assert "unknown key(s) 'speed' in a start or goal" in str(_error(speed))
    wrong = LOOP + "routes:\n  r: {start: {cell: [1, 2], heading: East}, goal: {cell: [3, 2], heading: Wrong}}\n"
    assert "heading 'Wrong' is not one of N, E, S, W" in str(_error(wrong))
    words = LOOP + "routes:\n  r: {start: {cell: [1, 2], heading: east}, goal: {cell: [3, 2], heading: WEST}}\n"
    route = parse_layout(words, source="t.yaml").routes["r"]
    assert (route.start.heading, route.goal.heading) == (Side.E, Side.W)


def test_a_routes_start_and_goal_problems_are_reported_together():
    """Validation reports every problem at once: a bad goal was hidden behind a bad start."""
    both = LOOP + "routes:\n  r: {start: {cell: [9, 9], heading: E}, goal: {cell: [1, 2]}}\n"
    msg = str(_error(both))
    assert "route 'r': start: cell [9, 9] is outside the grid of 3 rows and 3 columns" in msg
    assert "route 'r': goal: cell [1, 2] needs a `heading`" in msg


def test_a_cell_outside_a_grid_that_is_not_square_names_its_rows_and_columns():
    # 'outside the 2x3 grid' beside validate's 'OK, 3 x 2 mats' (x by y): which is the row?
    wide = "name: w\ntiles: |\n  C:0   G:0  C:270\n  C:90  S:0  C:180\n"
    msg = str(_error(wide + "routes:\n  r: {start: {cell: [1, 4], heading: E}, goal: {cell: [2, 2], heading: W}}\n"))
    assert "route 'r': start: cell [1, 4] is outside the grid of 2 rows and 3 columns" in msg
