"""Random layouts: seeded, valid, varied."""

from __future__ import annotations

import pytest

from track_tiles.__main__ import main
from track_tiles.generator import random_layout
from track_tiles.layout import parse_layout
from track_tiles.network import build_network


def test_same_seed_same_layout():
    assert random_layout(7).grid_text == random_layout(7).grid_text


def test_seeds_give_varied_valid_layouts():
    texts = set()
    junctions = large = 0
    for seed in range(100):
        layout = random_layout(seed)
        # Round trip: the YAML it wrote is a valid layout on its own.
        again = parse_layout(layout.grid_text)
        assert again.content_hash == layout.content_hash
        assert "default" in layout.routes
        texts.add(layout.grid_text)
        net = build_network(layout)
        junctions += bool(net.junctions)
        large += any(t.kind.name == "large_curve" for t in layout.tiles)
    assert len(texts) == 100
    assert junctions > 80 and large > 30


def test_size_parameters_are_honoured():
    layout = random_layout(3, rows=6, cols=6, rectangles=2)
    assert layout.rows <= 6 and layout.cols <= 6


@pytest.mark.parametrize("flags, line", [
    (["--rows", "0"], "error: --rows must be an integer in [3, 64], got 0"),
    (["--rows", "1", "--cols", "1"], "error: --rows must be an integer in [3, 64], got 1"),
    (["--cols", "2"], "error: --cols must be an integer in [3, 64], got 2"),
    (["--rectangles", "0"], "error: --rectangles must be an integer in [1, 24], got 0"),
    # --rectangles 0 too: without the bound the call fails at once rather than hanging
    (["--rows", "100000", "--cols", "100000", "--rectangles", "0"],
     "error: --rows must be an integer in [3, 64], got 100000"),
])
def test_generate_names_a_bad_size_in_one_line(flags, line, capsys):
    assert main(["generate", "--seed", "1", *flags]) == 2
    assert capsys.readouterr().err.splitlines() == [line]


def test_generate_accepts_the_bounds(capsys):
    assert main(["generate", "--seed", "1", "--rows", "3", "--cols", "64", "--rectangles", "24"]) == 0
    assert "tiles:" in capsys.readouterr().out


def test_generates_help_says_what_the_seed_is(capsys):
    # --seed was the one option of the track_tiles command line without a help text
    with pytest.raises(SystemExit):
        main(["generate", "--help"])
    assert "the generator's seed: same seed, same layout" in " ".join(capsys.readouterr().out.split())
