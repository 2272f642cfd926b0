"""Parsing an OpenDRIVE file into the model of `selector/opendrive_model.py`: every element and
attribute the planner needs, checked, each problem one `OpenDriveError` naming file, line and
element. Part of the reader `selector/opendrive.py` (which says what is read).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Iterable, Mapping

from lxml import etree

from .opendrive_geometry import (ArcGeometry, Cubic, Geometry, LineGeometry, ParamPoly3Geometry,
                                 Poly3Geometry, SpiralGeometry)
from .opendrive_model import (Connection, Header, Junction, Lane, LaneSection, OpenDriveError,
                              OpenDriveMap, Road, RoadLink)

__all__ = ["LENGTH_TOLERANCE", "parse_opendrive", "read_opendrive"]

#: Road length and the sum of its geometry lengths may differ by this much (m).
LENGTH_TOLERANCE = 1e-3
#: Where a geometry may lie and how long it may be (m): the planner's coordinates end at +-100 km
#: (route_planner.COORDINATE_RANGE); a longer road overflowed its sampling (1e308 m: a traceback).
MAP_EXTENT_M = 100_000.0


def read_opendrive(path: str | os.PathLike[str]) -> OpenDriveMap:
    """Read and check an OpenDRIVE file."""
    source = os.fspath(path)
    try:
        with open(source, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise OpenDriveError(f"{source}: cannot read: {exc.strerror or exc}") from None
    return parse_opendrive(data, source)


def parse_opendrive(data: bytes | str, source: str = "<string>") -> OpenDriveMap:
    """Parse OpenDRIVE text; ``source`` names it in error messages."""
    if isinstance(data, str):
        data = data.encode("utf-8")
    parser = etree.XMLParser(remove_comments=True, resolve_entities=False, no_network=True,
                             huge_tree=True)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        line = exc.lineno if exc.lineno else 1
        raise OpenDriveError(f"{source}:{line}: not an XML file: {exc.msg}") from None
    road_map = _Reader(source).read(root)
    from .opendrive_links import check_link_continuity  # here: that module builds on this one

    check_link_continuity(road_map)
    return road_map


_GEOMETRY_TYPES = ("line", "arc", "spiral", "poly3", "paramPoly3")


def _local_name(element: etree._Element) -> str:
    return etree.QName(element).localname


def _children(element: etree._Element, name: str | None = None) -> Iterable[etree._Element]:
    for child in element:
        if isinstance(child.tag, str) and (name is None or _local_name(child) == name):
            yield child


def _child(element: etree._Element, name: str) -> etree._Element | None:
    return next(iter(_children(element, name)), None)


@dataclass(frozen=True)
class _Reader:
    source: str

    # -- error reporting ---------------------------------------------------------------------

    def _where(self, element: etree._Element) -> str:
        """``<tag> in road 'id'`` (or junction), naming the element's enclosing road/lane."""
        tag = _local_name(element)
        context = []
        for ancestor in element.iterancestors():
            name = _local_name(ancestor) if isinstance(ancestor.tag, str) else ""
            if name == "lane" and ancestor.get("id") is not None and tag != "lane":
                context.append(f"lane {ancestor.get('id')}")
            if name in ("road", "junction"):
                context.append(f"{name} {ancestor.get('id')!r}")
                break
        if tag in ("road", "junction") and element.get("id") is not None:
            return f"<{tag}> {element.get('id')!r}"
        name = f"<{tag}> {element.get('id')}" if tag == "lane" and element.get("id") else f"<{tag}>"
        return name + (" in " + " ".join(reversed(context)) if context else "")

    def error(self, element: etree._Element, message: str) -> OpenDriveError:
        return OpenDriveError(f"{self.source}:{element.sourceline}: {self._where(element)}: {message}")

    # -- attributes --------------------------------------------------------------------------

    def text(self, element: etree._Element, name: str, default: str | None = None) -> str:
        value = element.get(name)
        if value is None:
            if default is None:
                raise self.error(element, f"missing required attribute '{name}'")
            return default
        return value.strip()

    def number(self, element: etree._Element, name: str, default: float | None = None) -> float:
        value = element.get(name)
        if value is None:
            if default is None:
                raise self.error(element, f"missing required attribute '{name}'")
            return default
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not math.isfinite(number):
            raise self.error(element, f"attribute '{name}' is not a finite number: {value!r}")
        return number

    def integer(self, element: etree._Element, name: str) -> int:
        value = self.number(element, name)
        if value != int(value):
            raise self.error(element, f"attribute '{name}' is not an integer: {element.get(name)!r}")
        return int(value)

    def choice(self, element: etree._Element, name: str, allowed: tuple[str, ...],
               default: str | None = None) -> str:
        value = self.text(element, name, default)
        if value not in allowed:
            raise self.error(element, f"attribute '{name}' must be one of {', '.join(allowed)}: "
                                      f"{value!r}")
        return value

    def cubic(self, element: etree._Element, start: float) -> Cubic:
        return Cubic(start, *(self.number(element, k) for k in "abcd"))

    # -- document ----------------------------------------------------------------------------

    def read(self, root: etree._Element) -> OpenDriveMap:
        if not isinstance(root.tag, str) or _local_name(root) != "OpenDRIVE":
            tag = _local_name(root) if isinstance(root.tag, str) else "?"
            raise OpenDriveError(f"{self.source}:{root.sourceline}: <{tag}>: root element is not "
                                 f"<OpenDRIVE>")
        header_el = _child(root, "header")
        if header_el is None:
            raise OpenDriveError(f"{self.source}:{root.sourceline}: <OpenDRIVE>: missing <header>")
        header = Header(self.integer(header_el, "revMajor"), self.integer(header_el, "revMinor"),
                        header_el.get("name", ""))
        roads: dict[str, Road] = {}
        road_elements: dict[str, etree._Element] = {}
        for road_el in _children(root, "road"):
            road = self.road(road_el)
            if road.id in roads:
                raise self.error(road_el, f"duplicate road id (first at line "
                                          f"{roads[road.id].sourceline})")
            roads[road.id] = road
            road_elements[road.id] = road_el
        junctions: dict[str, Junction] = {}
        junction_elements: list[etree._Element] = []
        for junction_el in _children(root, "junction"):
            junction = self.junction(junction_el)
            if junction.id in junctions:
                raise self.error(junction_el, "duplicate junction id")
            junctions[junction.id] = junction
            junction_elements.append(junction_el)
        self.check_references(roads, road_elements, junctions, junction_elements)
        return OpenDriveMap(self.source, header, roads, junctions)

    def road(self, el: etree._Element) -> Road:
        road_id = self.text(el, "id")
        length = self.number(el, "length")
        if not 0 <= length <= MAP_EXTENT_M:
            raise self.error(el, f"road length {length:g} m is outside [0, {MAP_EXTENT_M / 1000:g} km]")
        junction = el.get("junction", "-1").strip()
        rule = self.choice(el, "rule", ("RHT", "LHT"), "RHT")
        predecessor = successor = None
        link_el = _child(el, "link")
        if link_el is not None:
            pred_el, succ_el = _child(link_el, "predecessor"), _child(link_el, "successor")
            predecessor = self.road_link(pred_el) if pred_el is not None else None
            successor = self.road_link(succ_el) if succ_el is not None else None
        plan_view = _child(el, "planView")
        if plan_view is None:
            raise self.error(el, "missing <planView>")
        geometries = tuple(sorted((self.geometry(g) for g in _children(plan_view, "geometry")),
                                  key=lambda g: g.s))
        if not geometries:
            raise self.error(plan_view, "has no <geometry>")
        total = sum(g.length for g in geometries)
        if abs(total - length) > LENGTH_TOLERANCE:
            raise self.error(el, f"road length {length:g} m differs from the sum of its geometry "
                                 f"lengths {total:.6g} m by more than {LENGTH_TOLERANCE * 1000:g} mm")
        lanes_el = _child(el, "lanes")
        if lanes_el is None:
            raise self.error(el, "missing <lanes>")
        offsets = tuple(sorted((self.cubic(o, self.number(o, "s"))
                                for o in _children(lanes_el, "laneOffset")),
                               key=lambda c: c.start))
        sections = tuple(sorted((self.lane_section(sec) for sec in
                                 _children(lanes_el, "laneSection")), key=lambda sec: sec.s))
        if not sections:
            raise self.error(lanes_el, "has no <laneSection>")
        return Road(road_id, el.get("name", ""), length,
                    None if junction in ("", "-1") else junction, rule,  # type: ignore[arg-type]
                    predecessor, successor, geometries, offsets, sections, el.sourceline)

    def road_link(self, el: etree._Element) -> RoadLink:
        element_type = self.choice(el, "elementType", ("road", "junction"))
        element_id = self.text(el, "elementId")
        contact = None
        if element_type == "road":
            contact = self.choice(el, "contactPoint", ("start", "end"))
        return RoadLink(element_type, element_id, contact, el.sourceline)  # type: ignore[arg-type]

    def geometry(self, el: etree._Element) -> Geometry:
        common = dict(s=self.number(el, "s"), x=self.number(el, "x"), y=self.number(el, "y"),
                      hdg=self.number(el, "hdg"), length=self.number(el, "length"),
                      sourceline=el.sourceline)
        if common["length"] < 0:
            raise self.error(el, f"negative length {common['length']:g}")
        for name in ("s", "x", "y", "length"):
            if abs(common[name]) > MAP_EXTENT_M:
                raise self.error(el, f"attribute '{name}' {common[name]:g} m is beyond the "
                                     f"{MAP_EXTENT_M / 1000:g} km a map may span")
        kinds = list(_children(el))
        if not kinds:
            raise self.error(el, "has no geometry type (one of " + ", ".join(
                f"<{t}>" for t in _GEOMETRY_TYPES) + ")")
        kind_el = kinds[0]
        kind = _local_name(kind_el)
        if kind == "line":
            return LineGeometry(**common)
        if kind == "arc":
            return ArcGeometry(**common, curvature=self.number(kind_el, "curvature"))
        if kind == "spiral":
            return SpiralGeometry(**common, curv_start=self.number(kind_el, "curvStart"),
                                  curv_end=self.number(kind_el, "curvEnd"))
        if kind == "poly3":
            return Poly3Geometry(**common, **{k: self.number(kind_el, k) for k in "abcd"})
        if kind == "paramPoly3":
            coefficients = {k.lower(): self.number(kind_el, k) for k in
                            ("aU", "bU", "cU", "dU", "aV", "bV", "cV", "dV")}
            p_range = self.choice(kind_el, "pRange", ("normalized", "arcLength"), "normalized")
            return ParamPoly3Geometry(**common, **coefficients, p_range=p_range)  # type: ignore[arg-type]
        raise self.error(el, f"unsupported geometry type <{kind}>")

    def lane_section(self, el: etree._Element) -> LaneSection:
        s = self.number(el, "s")
        sides: dict[str, list[Lane]] = {"left": [], "right": []}
        for side in sides:
            side_el = _child(el, side)
            if side_el is not None:
                sides[side] = sorted((self.lane(lane_el, s, side) for lane_el in
                                      _children(side_el, "lane")), key=lambda lane: abs(lane.id))
        return LaneSection(s, tuple(sides["left"]), tuple(sides["right"]), el.sourceline)

    def lane(self, el: etree._Element, section_s: float, side: str) -> Lane:
        lane_id = self.integer(el, "id")
        if lane_id == 0 or (lane_id > 0) != (side == "left"):
            raise self.error(el, f"lane id {lane_id} does not belong in <{side}>")
        lane_type = self.text(el, "type")
        widths = tuple(sorted((self.cubic(w, section_s + self.number(w, "sOffset"))
                               for w in _children(el, "width")), key=lambda c: c.start))
        borders = tuple(sorted((self.cubic(b, section_s + self.number(b, "sOffset"))
                                for b in _children(el, "border")), key=lambda c: c.start))
        predecessors: list[int] = []
        successors: list[int] = []
        link_el = _child(el, "link")
        if link_el is not None:
            predecessors = [self.integer(p, "id") for p in _children(link_el, "predecessor")]
            successors = [self.integer(p, "id") for p in _children(link_el, "successor")]
        return Lane(lane_id, lane_type, widths, borders, tuple(predecessors), tuple(successors),
                    el.get("direction", "standard"), el.sourceline)

    def junction(self, el: etree._Element) -> Junction:
        junction_id = self.text(el, "id")
        connections = []
        for c in _children(el, "connection"):
            if c.get("connectingRoad") is None and c.get("linkedRoad") is not None:
                target = self.text(c, "linkedRoad")  # direct junction (OpenDRIVE 1.7+)
            else:
                target = self.text(c, "connectingRoad")
            links = tuple((self.integer(l, "from"), self.integer(l, "to"))
                          for l in _children(c, "laneLink"))
            connections.append(Connection(
                self.text(c, "id", ""), self.text(c, "incomingRoad"), target,
                self.choice(c, "contactPoint", ("start", "end")),  # type: ignore[arg-type]
                links, c.sourceline))
        return Junction(junction_id, el.get("name", ""), el.get("type", "default"),
                        tuple(connections), el.sourceline)

    def check_references(self, roads: Mapping[str, Road], road_elements: Mapping[str, etree._Element],
                         junctions: Mapping[str, Junction],
                         junction_elements: list[etree._Element]) -> None:
        for road in roads.values():
            road_el = road_elements[road.id]
            if road.junction is not None and road.junction not in junctions:
                raise self.error(road_el, f"attribute 'junction' names a missing junction "
                                          f"{road.junction!r}")
            for link in (road.predecessor, road.successor):
                if link is None:
                    continue
                table = roads if link.element_type == "road" else junctions
                if link.element_id not in table:
                    link_el = next(e for e in road_el.iter() if e.sourceline == link.sourceline
                                   and isinstance(e.tag, str)
                                   and _local_name(e) in ("predecessor", "successor"))
                    raise self.error(link_el, f"links to a missing {link.element_type} "
                                              f"{link.element_id!r}")
        for junction_el in junction_elements:
            for c in _children(junction_el, "connection"):
                for attribute in ("incomingRoad", "connectingRoad", "linkedRoad"):
                    road_id = c.get(attribute)
                    if road_id is not None and road_id.strip() not in roads:
                        raise self.error(c, f"{attribute} {road_id.strip()!r} is not a road "
                                            f"of the map")
