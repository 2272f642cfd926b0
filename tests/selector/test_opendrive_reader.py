"""OpenDRIVE reader: geometry against closed forms and independent quadrature, lanes, errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from selector.opendrive import (OpenDriveError, ParamPoly3Geometry, SpiralGeometry,
                                parse_opendrive, read_opendrive)

FIXTURES = Path(__file__).parent / "fixtures"
GAUSS_X, GAUSS_W = np.polynomial.legendre.leggauss(20)


def gauss_integral(f, a: float, b: float, pieces: int = 400) -> float:
    """Composite 20-point Gauss-Legendre quadrature: an integrator independent of the reader's."""
    edges = np.linspace(a, b, pieces + 1)
    lo, hi = edges[:-1, None], edges[1:, None]
    x = 0.5 * (hi - lo) * GAUSS_X + 0.5 * (lo + hi)
    return float(np.sum(0.5 * (hi - lo) * GAUSS_W * f(x)))


def bisect(f, lo: float, hi: float, target: float) -> float:
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def geometries():
    return read_opendrive(FIXTURES / "geometries.xodr")


def pose(road, s):
    ref = road.reference_line(s)
    return float(ref.x[0]), float(ref.y[0]), float(ref.heading[0])


# -- planView geometry --------------------------------------------------------------------------


def test_line(geometries):
    x, y, h = pose(geometries.roads["line"], 7.25)
    assert (x, y, h) == pytest.approx((7.25, 0.0, 0.0), abs=1e-12)


def test_arc_endpoints_and_midpoint(geometries):
    road = geometries.roads["arc"]  # from (0, 20) heading east, radius 10, a quarter circle
    assert pose(road, road.length) == pytest.approx((10.0, 30.0, math.pi / 2), abs=1e-9)
    mid = pose(road, road.length / 2)
    assert mid == pytest.approx((10 * math.sin(math.pi / 4), 20 + 10 * (1 - math.cos(math.pi / 4)),
                                 math.pi / 4), abs=1e-9)
    assert road.reference_line(road.length / 2).curvature[0] == pytest.approx(0.1)


@pytest.mark.parametrize("s", [0.0, 3.3, 10.0, 17.77, 20.0])
def test_spiral_against_gauss_legendre(geometries, s):
    road = geometries.roads["spiral"]  # (0, 50), heading 0.3, curvature 0 -> 0.2 over 20 m
    geometry = road.geometries[0]
    assert isinstance(geometry, SpiralGeometry)

    def heading(t):
        return 0.3 + 0.5 * (0.2 / 20.0) * t * t

    x_ref = gauss_integral(lambda t: np.cos(heading(t)), 0.0, s) if s > 0 else 0.0
    y_ref = 50.0 + (gauss_integral(lambda t: np.sin(heading(t)), 0.0, s) if s > 0 else 0.0)
    x, y, h = pose(road, s)
    assert math.hypot(x - x_ref, y - y_ref) < 1e-7  # far below the 1 mm the planner needs
    assert h == pytest.approx(heading(s), abs=1e-12)
    assert road.reference_line(s).curvature[0] == pytest.approx(0.01 * s, abs=1e-12)


@pytest.mark.parametrize("s", [1.0, 5.0, 9.9])
def test_poly3_by_true_arc_length(geometries, s):
    road = geometries.roads["poly3"]  # v(u) = 0.01 u^2 + 0.0005 u^3 from (0, 80), heading 0

    def arc_length(u):
        return gauss_integral(lambda t: np.sqrt(1 + (0.02 * t + 0.0015 * t * t) ** 2), 0.0, u, 50)

    u = bisect(arc_length, 0.0, s, s)
    x, y, h = pose(road, s)
    assert math.hypot(x - u, y - (80.0 + 0.01 * u * u + 0.0005 * u ** 3)) < 1e-7
    assert h == pytest.approx(math.atan(0.02 * u + 0.0015 * u * u), abs=1e-7)
    assert road.length == pytest.approx(arc_length(10.0), abs=1e-9)  # the fixture's own length


@pytest.mark.parametrize("road_id, origin, hdg", [("pp3_normalized", (0.0, 110.0), 0.5),
                                                  ("pp3_arclength", (0.0, 120.0), -0.5)])
@pytest.mark.parametrize("s", [0.0, 2.5, 6.0, 10.0])
def test_param_poly3_straight_line_is_evaluated_by_true_s(geometries, road_id, origin, hdg, s):
    # Both are straight lines whose parameter p runs non-uniformly (u = 5p + 5p^2 and
    # u = 0.5p + 0.05p^2): taking p for s would put the point up to 2.5 m off.
    road = geometries.roads[road_id]
    assert isinstance(road.geometries[0], ParamPoly3Geometry)
    x, y, h = pose(road, s)
    assert (x, y) == pytest.approx((origin[0] + s * math.cos(hdg), origin[1] + s * math.sin(hdg)),
                                   abs=1e-7)
    assert h == pytest.approx(hdg, abs=1e-12)


@pytest.mark.parametrize("p", [0.0, 0.3, 0.7, 1.0])
def test_param_poly3_parabola(geometries, p):
    road = geometries.roads["pp3_parabola"]  # u = 10 p, v = 5 p^2: s(p) = 5 (p sqrt(1+p^2) + asinh p)
    s = 5.0 * (p * math.sqrt(1 + p * p) + math.asinh(p))
    x, y, h = pose(road, s)
    assert math.hypot(x - 10 * p, y - (130 + 5 * p * p)) < 1e-7
    assert h == pytest.approx(math.atan(p), abs=1e-7)
    assert road.geometries[0].arc_length == pytest.approx(road.length, abs=1e-9)


def test_chained_geometries_meet(geometries):
    # 'mixed' = line, spiral, arc, spiral, line; each start point in the file was computed by
    # independent quadrature, so every geometry's end must land on the next one's start.
    road = geometries.roads["mixed"]
    for before, after in zip(road.geometries, road.geometries[1:]):
        x, y, h, _ = before.evaluate(np.array([before.length]))
        assert math.hypot(x[0] - after.x, y[0] - after.y) < 1e-7
        assert h[0] == pytest.approx(after.hdg, abs=1e-9)


# -- lanes ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lanes_map():
    return read_opendrive(FIXTURES / "lanes.xodr")


@pytest.mark.parametrize("section, lane_id, s, t", [
    (0, -1, 5.0, 0.5 - 1.5),
    (0, -2, 5.0, 0.5 - 3.0 - 1.5),
    (0, 1, 5.0, 0.5 + 1.5),
    (0, -3, 5.0, 0.5 - 6.0 - 1.0),        # sidewalk: read, if not drivable
    (1, -2, 15.0, 0.5 - 3.0 - 3.5 / 2),  # width 3 + 0.1 * 5
    (2, -1, 25.0, 0.25 - 1.5),           # laneOffset 0.5 - 0.05 * 5
    (2, -2, 25.0, 0.25 - 3.0 - 1.5),     # from <border>: outer edge at t = -5.5 - 0.05 * 5
])
def test_lane_centre_offset(lanes_map, section, lane_id, s, t):
    road = lanes_map.roads["7"]
    got, _, _ = road.lane_t(section, lane_id, np.array([s]))
    assert got[0] == pytest.approx(t, abs=1e-12)
    samples = road.sample_lane(section, lane_id, 0.01)
    i = int(np.argmin(abs(samples.s_ref - s)))
    assert (samples.x[i], samples.y[i]) == pytest.approx((s, t), abs=1e-9)


def test_lane_sampling_has_exact_ends_fine_steps_and_heading(lanes_map):
    road = lanes_map.roads["7"]
    samples = road.sample_lane(1, -2, 0.01)
    assert samples.s_ref[0] == 10.0 and samples.s_ref[-1] == 20.0
    assert np.diff(samples.s_ref).max() <= 0.01 + 1e-12
    # t(s) = -2.5 - (3 + 0.1 ds) / 2: the centre drifts right at 0.05 m per m.
    assert samples.heading == pytest.approx(np.full_like(samples.heading, math.atan(-0.05)))
    assert samples.length == pytest.approx(10 * math.hypot(1, 0.05), abs=1e-9)
    assert samples.width[-1] == pytest.approx(4.0)


def test_lane_length_on_an_arc(geometries):
    road = geometries.roads["arc"]  # radius 10 turning left: lane -1 at radius 11.5, +1 at 8.5
    assert road.sample_lane(0, -1).length == pytest.approx(11.5 * math.pi / 2, abs=1e-5)
    assert road.sample_lane(0, 1).length == pytest.approx(8.5 * math.pi / 2, abs=1e-5)


def test_model_of_roads_links_and_junctions():
    m = read_opendrive(FIXTURES / "junction.xodr")
    assert (m.header.rev_major, m.header.rev_minor) == (1, 4)
    assert set(m.roads) == {"1", "2", "3", "4", "10", "11", "12", "13"}
    south, connecting = m.roads["1"], m.roads["13"]
    assert south.junction is None and south.rule == "RHT"
    assert (south.successor.element_type, south.successor.element_id) == ("junction", "100")
    assert connecting.junction == "100"
    assert (connecting.predecessor.element_id, connecting.predecessor.contact_point) == ("1", "end")
    assert [lane.type for lane in south.sections[0].right] == ["driving", "sidewalk"]
    assert connecting.sections[0].lane(1).successors == (1,)
    junction = m.junctions["100"]
    assert [(c.incoming_road, c.connecting_road, c.contact_point, c.lane_links)
            for c in junction.connections][-1] == ("3", "13", "end", ((1, 1),))


def test_namespaced_opendrive_1_8_and_lht_rule_are_read():
    text = (FIXTURES / "end_to_end.xodr").read_text()
    text = text.replace("<OpenDRIVE>", '<OpenDRIVE xmlns="http://code.asam.net/simulation/'
                                       'standard/opendrive_schema">')
    text = text.replace('id="A" junction="-1"', 'id="A" junction="-1" rule="LHT"')
    m = parse_opendrive(text, "ns.xodr")
    assert set(m.roads) == {"A", "B", "C", "D"}
    assert m.roads["A"].rule == "LHT" and m.roads["B"].rule == "RHT"


# -- errors -----------------------------------------------------------------------------------

MINIMAL = """<?xml version="1.0" encoding="UTF-8"?>
<OpenDRIVE>
  <header revMajor="1" revMinor="6"/>
  <road id="7" length="10" junction="-1">
    <link>LINK</link>
    <planView>
      <geometry s="0" x="0" y="0" hdg="0" length="10">GEOMETRY</geometry>
    </planView>
    <lanes><laneSection s="0"><right><lane id="-1" type="driving"><width sOffset="0" a="3" b="0" c="0" d="0"/></lane></right></laneSection></lanes>
  </road>
  JUNCTION
</OpenDRIVE>
"""


def minimal(link="", geometry="<line/>", junction="", **replace) -> str:
    text = MINIMAL.replace("LINK", link).replace("GEOMETRY", geometry).replace("JUNCTION", junction)
    for old, new in replace.items():
        text = text.replace(old.replace("_", " "), new)
    return text


def line_of(text: str, marker: str) -> int:
    return next(n for n, line in enumerate(text.splitlines(), 1) if marker in line)


ERROR_CASES = {
    "not XML": (minimal().replace("</planView>", "</planview>"), "</planview>", "not an XML file"),
    "wrong root": ('<?xml version="1.0"?>\n<osm version="0.6"/>\n', "<osm", "<osm>: root element "
                   "is not <OpenDRIVE>"),
    "missing attribute": (minimal().replace(' hdg="0"', ""), "<geometry",
                          "<geometry> in road '7': missing required attribute 'hdg'"),
    "non-numeric": (minimal().replace('length="10">', 'length="ten">'), "<geometry",
                    "<geometry> in road '7': attribute 'length' is not a finite number: 'ten'"),
    "unknown geometry": (minimal(geometry="<clothoid/>"), "<geometry",
                         "<geometry> in road '7': unsupported geometry type <clothoid>"),
    "huge length": (minimal().replace('length="10" junction', 'length="1e308" junction')
                    .replace('length="10">', 'length="1e308">'), "<road",
                    "<road> '7': road length 1e+308 m is outside [0, 100 km]"),
    "far geometry": (minimal().replace('x="0" y="0"', 'x="0" y="2e5"'), "<geometry",
                     "<geometry> in road '7': attribute 'y' 200000 m is beyond the 100 km a map may span"),
    "length mismatch": (minimal().replace('length="10" junction', 'length="10.002" junction'),
                        "<road", "<road> '7': road length 10.002 m differs from the sum of its "
                                 "geometry lengths 10 m"),
    "missing road": (minimal(link='<successor elementType="road" elementId="99" '
                                  'contactPoint="start"/>'), "<link>",
                     "<successor> in road '7': links to a missing road '99'"),
    "missing junction": (minimal(link='<predecessor elementType="junction" elementId="5"/>'),
                         "<link>", "<predecessor> in road '7': links to a missing junction '5'"),
    "connection to missing road": (
        minimal(junction='<junction id="1">\n    <connection id="0" incomingRoad="7" '
                         'connectingRoad="42" contactPoint="start"/>\n  </junction>'),
        "<connection", "<connection> in junction '1': connectingRoad '42' is not a road"),
}


@pytest.mark.parametrize("case", list(ERROR_CASES))
def test_errors_name_file_line_and_element(tmp_path, case):
    text, marker, message = ERROR_CASES[case]
    path = tmp_path / "map.xodr"
    path.write_text(text)
    with pytest.raises(OpenDriveError) as info:
        read_opendrive(path)
    error = str(info.value)
    line = line_of(text, marker)
    assert error.startswith(f"{path}:{line}: "), error
    assert message in error


def test_unreadable_file_is_an_opendrive_error(tmp_path):
    with pytest.raises(OpenDriveError, match="cannot read"):
        read_opendrive(tmp_path / "absent.xodr")


def test_harmless_elements_are_ignored():
    # Elevation, superelevation, objects, signals, road marks and unknown user data change
    # nothing in x/y: a map full of them reads like one without.
    extra = ('<elevationProfile><elevation s="0" a="3" b="0" c="0" d="0"/></elevationProfile>'
             '<objects><object id="1" s="1" t="0"/></objects><signals/><userData code="x"/>')
    plain = parse_opendrive(minimal(), "plain.xodr").roads["7"].sample_lane(0, -1)
    rich = parse_opendrive(minimal().replace("</planView>", "</planView>" + extra),
                           "rich.xodr").roads["7"].sample_lane(0, -1)
    assert np.array_equal(plain.x, rich.x) and np.array_equal(plain.y, rich.y)
