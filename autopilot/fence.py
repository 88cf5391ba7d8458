"""The geofence: inclusion and exclusion polygons and circles, from a fence plan.

:class:`Fence` reads a fence plan's items (refusing a bad one with a
:class:`~autopilot.mission.MissionError` naming the item and field), holds its zones in
the local NED frame, and answers :meth:`Fence.breach`. Pure geometry: no clock, no
vehicle state. The items, the margin and the inside rule are in docs/architecture.md (the geofence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.geodesy import LocalFrame
from autopilot.mission import GLOBAL_FRAMES, MavCmd, Mission, MissionError, MissionItem

#: The fence commands and the words a breach reason uses for them.
_POLYGON_KINDS = {
    MavCmd.NAV_FENCE_POLYGON_VERTEX_INCLUSION: "inclusion",
    MavCmd.NAV_FENCE_POLYGON_VERTEX_EXCLUSION: "exclusion",
}
_CIRCLE_KINDS = {
    MavCmd.NAV_FENCE_CIRCLE_INCLUSION: "inclusion",
    MavCmd.NAV_FENCE_CIRCLE_EXCLUSION: "exclusion",
}
#: A polygon with less area than this (m²) has no inside: its vertices are in a line.
_MIN_AREA_M2 = 1e-6


@dataclass(frozen=True, slots=True, kw_only=True)
class FencePolygon:
    """A polygon zone: vertices (north, east) in metres, and its first item's index."""

    vertices_ne_m: tuple[tuple[float, float], ...]
    first_index: int

    def contains(self, n_m: float, e_m: float) -> bool:
        """Inside by the even-odd rule (a point on an edge may come out either way)."""
        inside = False
        verts = self.vertices_ne_m
        j = len(verts) - 1
        for i in range(len(verts)):
            ni, ei = verts[i]
            nj, ej = verts[j]
            # Does the edge cross the ray from the point towards +east?
            if (ni > n_m) != (nj > n_m):
                e_cross = ei + (n_m - ni) * (ej - ei) / (nj - ni)
                if e_m < e_cross:
                    inside = not inside
            j = i
        return inside

    def boundary_distance_m(self, n_m: float, e_m: float) -> float:
        """Distance from the point to the nearest edge."""
        verts = self.vertices_ne_m
        return min(_segment_distance(n_m, e_m, verts[i - 1], verts[i]) for i in range(len(verts)))


@dataclass(frozen=True, slots=True, kw_only=True)
class FenceCircle:
    """A circle zone: centre (north, east) and radius in metres, and its item's index."""

    center_n_m: float
    center_e_m: float
    radius_m: float
    index: int

    def distance_m(self, n_m: float, e_m: float) -> float:
        """Distance from the centre."""
        return math.hypot(n_m - self.center_n_m, e_m - self.center_e_m)


@dataclass(frozen=True, slots=True, kw_only=True)
class Fence:
    """The zones of a fence plan in the local frame (docs/architecture.md, the geofence)."""

    inclusion_polygons: tuple[FencePolygon, ...] = ()
    exclusion_polygons: tuple[FencePolygon, ...] = ()
    inclusion_circles: tuple[FenceCircle, ...] = ()
    exclusion_circles: tuple[FenceCircle, ...] = ()
    return_point_ne_m: tuple[float, float] | None = None

    @classmethod
    def from_mission(cls, plan: Mission, frame: LocalFrame) -> Fence:
        """The fence a plan describes, or :class:`MissionError` naming the bad item."""
        items = plan.items
        polygons: dict[str, list[FencePolygon]] = {"inclusion": [], "exclusion": []}
        circles: dict[str, list[FenceCircle]] = {"inclusion": [], "exclusion": []}
        return_point: tuple[float, float] | None = None
        index = 0
        while index < len(items):
            item = items[index]
            command = item.command
            if command in _POLYGON_KINDS:
                polygon = _read_polygon(items, index, frame)
                polygons[_POLYGON_KINDS[MavCmd(command)]].append(polygon)
                index += len(polygon.vertices_ne_m)
                continue
            n_m, e_m = _position(item, index, frame)
            if command in _CIRCLE_KINDS:
                radius = item.param1
                if not (math.isfinite(radius) and radius > 0.0):
                    raise MissionError(f"circle radius {radius} is not positive", index, "param1")
                circle = FenceCircle(center_n_m=n_m, center_e_m=e_m, radius_m=radius, index=index)
                circles[_CIRCLE_KINDS[MavCmd(command)]].append(circle)
            elif command == MavCmd.NAV_FENCE_RETURN_POINT:
                if return_point is not None:
                    raise MissionError("a second fence return point", index, "command")
                return_point = (n_m, e_m)
            else:
                raise MissionError(f"command {command} is not a fence item", index, "command")
            index += 1
        return cls(
            inclusion_polygons=tuple(polygons["inclusion"]),
            exclusion_polygons=tuple(polygons["exclusion"]),
            inclusion_circles=tuple(circles["inclusion"]),
            exclusion_circles=tuple(circles["exclusion"]),
            return_point_ne_m=return_point,
        )

    @property
    def empty(self) -> bool:
        """No zone at all: nothing can be breached."""
        return not (
            self.inclusion_polygons
            or self.exclusion_polygons
            or self.inclusion_circles
            or self.exclusion_circles
        )

    def breach(self, n_m: float, e_m: float, margin_m: float = 0.0) -> str | None:
        """Why the point breaches the fence ("outside inclusion polygon 1"), or ``None``.

        Zones are numbered from 1 within each kind, in plan order. ``margin_m`` (≥ 0)
        brings every boundary that much closer to the allowed area. Non-finite
        arguments raise :class:`ValueError`.
        """
        if not (math.isfinite(n_m) and math.isfinite(e_m)):
            raise ValueError(f"position {n_m}, {e_m} is not finite")
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise ValueError(f"margin {margin_m} must be a non-negative number")
        for number, polygon in enumerate(self.inclusion_polygons, start=1):
            if not polygon.contains(n_m, e_m) or (
                margin_m > 0.0 and polygon.boundary_distance_m(n_m, e_m) < margin_m
            ):
                return f"outside inclusion polygon {number}"
        for number, circle in enumerate(self.inclusion_circles, start=1):
            if circle.distance_m(n_m, e_m) > circle.radius_m - margin_m:
                return f"outside inclusion circle {number}"
        for number, polygon in enumerate(self.exclusion_polygons, start=1):
            if polygon.contains(n_m, e_m) or (
                margin_m > 0.0 and polygon.boundary_distance_m(n_m, e_m) < margin_m
            ):
                return f"inside exclusion polygon {number}"
        for number, circle in enumerate(self.exclusion_circles, start=1):
            if circle.distance_m(n_m, e_m) < circle.radius_m + margin_m:
                return f"inside exclusion circle {number}"
        return None


def _position(item: MissionItem, index: int, frame: LocalFrame) -> tuple[float, float]:
    """North and east (m) of a fence item, or :class:`MissionError`."""
    if item.frame not in GLOBAL_FRAMES:
        raise MissionError(f"fence item needs a global frame, not {item.frame}", index, "frame")
    lat, lon = item.x, item.y
    if not (math.isfinite(lat) and math.isfinite(lon)):
        raise MissionError("position is not a number", index, "position")
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise MissionError(f"position {lat}, {lon} is not on the Earth", index, "position")
    if lat == 0.0 and lon == 0.0:
        raise MissionError("position 0,0 is not a fence point", index, "position")
    n_m, e_m, _ = frame.to_ned(lat, lon, frame.origin.alt_m)
    return n_m, e_m


def _read_polygon(items: tuple[MissionItem, ...], first: int, frame: LocalFrame) -> FencePolygon:
    """The polygon whose first vertex is ``items[first]``."""
    head = items[first]
    count_value = head.param1
    if not (math.isfinite(count_value) and count_value == int(count_value)):
        raise MissionError(f"vertex count {count_value} is not a whole number", first, "param1")
    count = int(count_value)
    if count < 3:
        raise MissionError(f"a polygon needs at least 3 vertices, not {count}", first, "param1")
    vertices: list[tuple[float, float]] = []
    for index in range(first, first + count):
        if index >= len(items) or items[index].command != head.command:
            raise MissionError(
                f"polygon has {len(vertices)} of its {count} vertices", first, "param1"
            )
        item = items[index]
        if item.param1 != count_value:
            raise MissionError(
                f"vertex count {item.param1} differs from its polygon's {count}", index, "param1"
            )
        vertices.append(_position(item, index, frame))
    if abs(_signed_area_m2(vertices)) < _MIN_AREA_M2:
        raise MissionError("polygon has no area (its vertices are in a line)", first, "position")
    return FencePolygon(vertices_ne_m=tuple(vertices), first_index=first)


def _signed_area_m2(vertices: list[tuple[float, float]]) -> float:
    """The shoelace formula."""
    total = 0.0
    for i in range(len(vertices)):
        n0, e0 = vertices[i - 1]
        n1, e1 = vertices[i]
        total += n0 * e1 - n1 * e0
    return 0.5 * total


def _segment_distance(
    n_m: float, e_m: float, a: tuple[float, float], b: tuple[float, float]
) -> float:
    """Distance from a point to the segment a-b."""
    dn, de = b[0] - a[0], b[1] - a[1]
    length2 = dn * dn + de * de
    if length2 <= 0.0:
        return math.hypot(n_m - a[0], e_m - a[1])
    t = ((n_m - a[0]) * dn + (e_m - a[1]) * de) / length2
    t = min(1.0, max(0.0, t))
    return math.hypot(n_m - (a[0] + t * dn), e_m - (a[1] + t * de))
