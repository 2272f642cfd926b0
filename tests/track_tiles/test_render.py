"""Ground rendering: markings where the spec says, nothing inside a crossing, texture cache."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from track_tiles.layout import load_layout, parse_layout
from track_tiles.render import Canvas, ground_texture, render_layout, render_picture
from track_tiles.spec import DEFAULT_SPEC as SPEC

PPM = 200
# A plus-shaped network: a 4-way crossing at row 2, column 2 (world mat x 1..2, y 1..2).
PLUS = """\
name: plus
tiles: |
  C:0   S:0  T:0   S:0  C:270
  S:90  .    S:90  .    S:90
  T:90  S:0  X     S:0  T:270
  S:90  .    S:90  .    S:90
  C:90  S:0  T:180 G:0  C:180
"""


@pytest.fixture(scope="module")
def plus():
    layout = parse_layout(PLUS)
    return layout, render_layout(layout, PPM)


def _px(image, layout, x, y):
    u = int(x * PPM)
    v = int((layout.rows - y) * PPM)
    return image[v, u].astype(int)


def _is(rgb, colour, tol=12):
    return bool(np.all(np.abs(rgb - np.array(colour)) <= tol))


def test_cross_section_of_a_straight(plus):
    layout, img = plus
    # Straight at row 1, column 2: world mat x 1..2, y 4..5, road along y = 4.5.
    y0 = 4.5
    assert _is(_px(img, layout, 1.5, y0 + SPEC.lane_centre_offset), SPEC.asphalt_rgb)
    assert _is(_px(img, layout, 1.5, y0 - SPEC.lane_centre_offset), SPEC.asphalt_rgb)
    assert _is(_px(img, layout, 1.5, y0 + SPEC.edge_line_offset), SPEC.line_rgb)
    assert _is(_px(img, layout, 1.5, y0 - SPEC.edge_line_offset), SPEC.line_rgb)
    assert _is(_px(img, layout, 1.5, y0 + 0.235), SPEC.asphalt_rgb)  # shoulder
    assert _is(_px(img, layout, 1.5, y0 + 0.3), SPEC.grass_rgb)


def test_centre_line_is_dashed(plus):
    layout, img = plus
    row = img[int((layout.rows - 4.5) * PPM), int(1.0 * PPM):int(2.0 * PPM)]
    white = np.array([_is(p.astype(int), SPEC.line_rgb, 40) for p in row])
    assert 0.3 < white.mean() < 0.7  # dash and gap of equal length
    assert np.count_nonzero(np.diff(white.astype(int)) == 1) >= 5  # several dashes per mat


def test_nothing_is_painted_inside_the_crossing(plus):
    layout, img = plus
    # The crossing's central square between the four arms' edge lines: asphalt only.
    x0, y0, half = 2.5, 2.5, SPEC.lane_width - 0.01
    u0, u1 = int((x0 - half) * PPM), int((x0 + half) * PPM)
    v0, v1 = int((layout.rows - y0 - half) * PPM), int((layout.rows - y0 + half) * PPM)
    square = img[v0:v1, u0:u1].reshape(-1, 3).astype(int)
    assert np.all(np.abs(square - np.array(SPEC.asphalt_rgb)) <= 2)


def test_stop_line_across_the_incoming_lane_only(plus):
    layout, img = plus
    # Entering the crossing from the south (x = 2.5 at y = 2.0): the incoming lane is east of the centre.
    y = 2.0 + SPEC.stop_line_inset + SPEC.stop_line_width / 2
    assert _is(_px(img, layout, 2.5 + SPEC.lane_centre_offset, y), SPEC.line_rgb)
    assert _is(_px(img, layout, 2.5 - SPEC.lane_centre_offset, y), SPEC.asphalt_rgb)


def test_corners_of_the_crossing_are_grass_with_curb_lines(plus):
    layout, img = plus
    assert _is(_px(img, layout, 2.05, 2.05), SPEC.grass_rgb)
    # The right-turn curb: radius 0.5 - edge_line_offset around the corner.
    r = 0.5 - SPEC.edge_line_offset
    assert _is(_px(img, layout, 2.0 + r / np.sqrt(2), 2.0 + r / np.sqrt(2)), SPEC.line_rgb)


def test_start_stop_line(plus):
    layout, img = plus
    # G:0 at row 5, column 4: world x 3..4, y 0..1; the chequered line across x = 3.5.
    strip = img[int((layout.rows - 0.5 - SPEC.lane_width) * PPM):int((layout.rows - 0.5 + SPEC.lane_width) * PPM),
                int((3.5 - SPEC.finish_line_width / 4) * PPM)]
    white = np.mean([_is(p.astype(int), SPEC.finish_rgb, 40) for p in strip])
    assert 0.3 < white < 0.7


def test_texture_is_cached_by_content(tmp_path):
    layout = load_layout("loop")
    a = ground_texture(layout, px_per_m=64, cache_dir=tmp_path)
    mtime = a.stat().st_mtime_ns
    assert ground_texture(layout, px_per_m=64, cache_dir=tmp_path) == a
    assert a.stat().st_mtime_ns == mtime
    b = ground_texture(layout, px_per_m=32, cache_dir=tmp_path)
    assert b != a
    img = cv2.imread(str(a))
    assert img.shape == (layout.rows * 64, layout.cols * 64, 3)


def test_picture_for_people(tmp_path):
    out = render_picture(load_layout("paper"), tmp_path / "paper.png", px_per_m=50)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 8 * 50 and img.shape[1] > 10 * 50


def test_texture_cache_is_the_repositorys_build_or_the_users_cache(tmp_path, monkeypatch):
    from track_tiles.render import DEFAULT_CACHE, REPO_ROOT, texture_cache_dir

    assert DEFAULT_CACHE == REPO_ROOT / "build" / "cache" / "textures"  # running from the repository
    (tmp_path / "repo").mkdir()
    (tmp_path / "repo" / "pyproject.toml").touch()
    assert texture_cache_dir(tmp_path / "repo") == tmp_path / "repo" / "build" / "cache" / "textures"
    # an installed package (site-packages has no pyproject.toml): never a folder inside it
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert texture_cache_dir(tmp_path / "site-packages") == tmp_path / "xdg" / "selector-bench" / "textures"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert texture_cache_dir(tmp_path / "site-packages") == tmp_path / "home" / ".cache" / "selector-bench" / "textures"


def test_an_int_and_a_float_resolution_are_one_texture(tmp_path):
    # `python -m track_tiles texture paper` (px_per_m 256) printed another file than a run's (256.0)
    layout = load_layout("loop")
    assert ground_texture(layout, px_per_m=64, cache_dir=tmp_path) == ground_texture(layout, px_per_m=64.0,
                                                                                        cache_dir=tmp_path)
    assert len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("command", [["render", "loop"], ["xodr", "loop"], ["generate", "--seed", "1"]])
def test_an_output_it_cannot_write_is_one_line_naming_it(tmp_path, capsys, command):
    # it was the OSError's repr: "error: [Errno 20] Not a directory: '.../afile/x'"
    from track_tiles.__main__ import main

    afile = tmp_path / "afile"
    afile.touch()
    assert main([*command, "-o", str(afile / "x" / "out")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("error: cannot write to ") and str(afile) in err[0], err
    assert err[0].endswith(": Not a directory") and "[Errno" not in err[0], err


@pytest.mark.parametrize("xy", [(3.95, 0.5), (0.5, 0.01), (0.5, 1.99), (-0.2, 1.0)])
def test_a_label_near_the_edge_is_drawn_whole_inside_the_picture(xy):
    # route.png's instruction labels by the east edge were cut ("3 TURN_R"): the label moves inside.
    def inked(at):
        canvas = Canvas(np.zeros((200, 400, 3), np.uint8), 100.0, 2.0)
        canvas.text(at, "3 TURN_RIGHT", (230, 120, 20))
        return int(np.count_nonzero(canvas.image.any(axis=2)))

    assert inked(xy) == inked((1.0, 1.0)) > 0
