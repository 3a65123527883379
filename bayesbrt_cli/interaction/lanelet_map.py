"""Lanelet2 ``.osm`` maps: a safe reader, UTM projection, re-oriented lanelets, route matching.

Pure Python + numpy + pyproj (no pandas). Coordinates are local metres as in the INTERACTION
dataset recordings: UTM (WGS84) in the zone of the map origin's longitude, minus the
projected origin. Angles are radians, counter-clockwise from +x.

The reader is built directly on :mod:`xml.parsers.expat` and refuses every DTD entity
declaration, external entity and skipped entity reference, so entity-expansion ("billion
laughs") and external-entity files fail at once with a :class:`~bayesbrt_cli.errors.MapError`.

Lanelet bounds are re-oriented on load: in the published maps the left and right ways of many
lanelets run in opposite directions, or both against the direction of travel. Each lanelet is
turned so that both bounds run in the driving direction and the ``left`` bound really is on the
left (lanelet2 convention).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path
from xml.parsers import expat

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import CRS, Transformer

from bayesbrt_cli.errors import MapError
from bayesbrt_cli.interaction.geometry import (
    PreparedPolylines,
    concat_ranges,
    first_min_per_run,
    map_on_threads,
    points_in_polygon,
    polygon_self_intersects,
    polygon_signed_area,
    polyline_arc_length,
    project_onto_candidates,
    project_onto_polyline,
    project_onto_polyline_segments,
    resample_polyline_to_count,
    wrap_angle,
)

__all__ = [
    "CENTERLINE_SPACING_M",
    "Lanelet",
    "LaneletMap",
    "LaneletRaster",
    "load_lanelet_map",
    "local_to_latlon",
    "match_brute_force",
    "match_points",
    "match_points_to_lanelets",
    "match_with_heading",
    "project_latlon_to_local",
    "reference_path_xy",
    "route_of_track",
    "routes_from_matches",
    "routes_of_tracks",
    "successor_chains",
    "utm_zone_for_longitude",
]

#: Largest distance between consecutive centreline vertices, metres.
CENTERLINE_SPACING_M = 1.0
#: Two lanelets are connected when the end points of one's bounds lie this close (metres) to the
#: start points of the other's.
_SUCCESSOR_TOLERANCE_M = 0.5
#: Consecutive reference-path vertices closer than this (metres) are junction duplicates.
_JUNCTION_DUPLICATE_M = 0.01

#: Bounds whose vertices all lie this close (metres) to the other bound: a lanelet of no
#: width (left bound equal to right), which no car can drive in.
_ZERO_WIDTH_M = 0.05
#: Element ids are 64-bit signed integers in lanelet2 (and in every table they reach here).
_ID_RANGE = (-(1 << 63), (1 << 63) - 1)

_ENTITY_PROBLEM = "entity declarations are not allowed (possible entity-expansion attack)"


# --------------------------------------------------------------------------------------------
# Projection
# --------------------------------------------------------------------------------------------


def utm_zone_for_longitude(lon_deg: float) -> int:
    """UTM zone number (1-60) of a longitude in degrees: ``floor((lon + 180) / 6) + 1``.

    This is the plain 6-degree rule the INTERACTION tools use (no Norway/Svalbard exceptions).
    """
    if not math.isfinite(lon_deg):
        raise ValueError(f"origin longitude must be finite, got {lon_deg}")
    zone = int(math.floor((lon_deg + 180.0) / 6.0)) + 1
    return min(max(zone, 1), 60)


@cache
def _utm_transformer(zone: int) -> Transformer:
    # EPSG:326zz = WGS84 / UTM zone zz north. The southern variant only adds a constant false
    # northing, which cancels when the projected origin is subtracted.
    return Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(32600 + zone), always_xy=True)


def _origin_xy(origin_lat_deg: float, origin_lon_deg: float) -> tuple[int, float, float]:
    zone = utm_zone_for_longitude(origin_lon_deg)
    ox, oy = _utm_transformer(zone).transform(origin_lon_deg, origin_lat_deg)
    return zone, float(ox), float(oy)


def project_latlon_to_local(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    origin_lat_deg: float = 0.0,
    origin_lon_deg: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project WGS84 latitude/longitude to the dataset's local metres.

    UTM (WGS84 ellipsoid) in the zone of the origin's longitude, minus the projected origin:
    the origin maps to ``(0, 0)``. This matches the INTERACTION dataset's own tools; a
    flat-earth (equirectangular) conversion is off by about a metre per kilometre because it
    ignores the UTM scale factor.

    Args:
        lat_deg, lon_deg: latitudes and longitudes in degrees, broadcastable shapes.
        origin_lat_deg, origin_lon_deg: map origin in degrees (the INTERACTION maps use 0, 0).

    Returns:
        ``(x_m, y_m)`` arrays of the broadcast shape (0-d for scalar input), metres east and
        north of the origin.
    """
    lat = np.asarray(lat_deg, dtype=np.float64)
    lon = np.asarray(lon_deg, dtype=np.float64)
    lat, lon = np.broadcast_arrays(lat, lon)
    zone, ox, oy = _origin_xy(origin_lat_deg, origin_lon_deg)
    x, y = _utm_transformer(zone).transform(lon, lat)
    return np.asarray(x, dtype=np.float64) - ox, np.asarray(y, dtype=np.float64) - oy


def local_to_latlon(
    x_m: ArrayLike,
    y_m: ArrayLike,
    origin_lat_deg: float = 0.0,
    origin_lon_deg: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Inverse of :func:`project_latlon_to_local`: local metres to WGS84 degrees.

    Args:
        x_m, y_m: metres east and north of the origin, broadcastable shapes.
        origin_lat_deg, origin_lon_deg: map origin in degrees.

    Returns:
        ``(lat_deg, lon_deg)`` arrays of the broadcast shape (0-d for scalar input).
    """
    x = np.asarray(x_m, dtype=np.float64)
    y = np.asarray(y_m, dtype=np.float64)
    x, y = np.broadcast_arrays(x, y)
    zone, ox, oy = _origin_xy(origin_lat_deg, origin_lon_deg)
    lon, lat = _utm_transformer(zone).transform(x + ox, y + oy, direction="INVERSE")
    return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Safe OSM reader
# --------------------------------------------------------------------------------------------


@dataclass
class _Way:
    line: int
    node_refs: list[int] = field(default_factory=list)
    tags: dict[str, str] = field(default_factory=dict)
    bad_refs: int = 0


@dataclass
class _Relation:
    line: int
    members: list[tuple[str, int, str]] = field(default_factory=list)  # (type, ref, role)
    tags: dict[str, str] = field(default_factory=dict)
    bad_refs: int = 0


@dataclass
class _OsmData:
    node_ids: list[int] = field(default_factory=list)
    node_lat: list[float] = field(default_factory=list)
    node_lon: list[float] = field(default_factory=list)
    ways: dict[int, _Way] = field(default_factory=dict)
    relations: dict[int, _Relation] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def _parse_int(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        return int(text.strip())
    except ValueError:
        return None


def _parse_float(text: str | None) -> float | None:
    if text is None:
        return None
    try:
        value = float(text.strip())
    except ValueError:
        return None
    return value if math.isfinite(value) else None


class _OsmReader:
    """Expat event handlers collecting nodes, ways and relations; refuses entities."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.data = _OsmData()
        self.parser = expat.ParserCreate()
        self.parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
        self.parser.EntityDeclHandler = self._refuse_entity_decl
        self.parser.UnparsedEntityDeclHandler = self._refuse_unparsed_entity
        self.parser.ExternalEntityRefHandler = self._refuse_external_entity
        self.parser.SkippedEntityHandler = self._refuse_skipped_entity
        self.parser.StartElementHandler = self._start
        self.parser.EndElementHandler = self._end
        self.depth = 0
        self.seen_root = False
        self.current: _Way | _Relation | None = None
        self.current_label = ""
        self.node_seen: set[int] = set()

    # -- entity refusal ------------------------------------------------------------------

    def _here(self) -> str:
        return f"line {self.parser.CurrentLineNumber}"

    def _refuse_entity_decl(self, *_args: object) -> None:
        raise MapError(self.path, self._here(), _ENTITY_PROBLEM)

    def _refuse_unparsed_entity(self, *_args: object) -> None:
        raise MapError(self.path, self._here(), _ENTITY_PROBLEM)

    def _refuse_external_entity(self, *_args: object) -> int:
        raise MapError(self.path, self._here(), "external entity references are not allowed")

    def _refuse_skipped_entity(self, name: str, _is_parameter: bool) -> None:
        raise MapError(
            self.path,
            self._here(),
            f"entity reference &{name}; is not allowed (entities are never expanded)",
        )

    # -- elements ------------------------------------------------------------------------

    def _warn(self, label: str, problem: str) -> None:
        self.data.warnings.append(f"{self.path}: {label}: {problem}")

    def _start(self, name: str, attrs: dict[str, str]) -> None:
        self.depth += 1
        if self.depth == 1:
            if name != "osm":
                raise MapError(
                    self.path,
                    self._here(),
                    f"root element is <{name[:40]}>, expected <osm> (not a lanelet2/OSM map)",
                )
            self.seen_root = True
            return
        if self.depth == 2:
            self._start_top_level(name, attrs)
        elif self.depth == 3 and self.current is not None:
            self._start_child(name, attrs)

    def _start_top_level(self, name: str, attrs: dict[str, str]) -> None:
        self.current = None
        if name not in ("node", "way", "relation"):
            return
        raw_id = attrs.get("id")
        element_id = _parse_int(raw_id)
        label = f"{name} {raw_id}" if raw_id is not None else f"{name} at {self._here()}"
        if element_id is None:
            self._warn(label, f"missing or non-integer id {raw_id!r}; skipped")
            return
        if not _ID_RANGE[0] <= element_id <= _ID_RANGE[1]:
            shown = raw_id.strip()
            shown = shown if len(shown) <= 40 else f"{shown[:40]}... ({len(shown)} characters)"
            raise MapError(
                self.path,
                f"{name} {shown} ({self._here()})",
                "id outside the 64-bit integer range of lanelet2 ids "
                f"[{_ID_RANGE[0]}, {_ID_RANGE[1]}]",
            )
        if name == "node":
            if element_id in self.node_seen:
                self._warn(label, "duplicate node id; the first definition is kept")
                return
            lat = _parse_float(attrs.get("lat"))
            lon = _parse_float(attrs.get("lon"))
            if lat is None or lon is None or not (-90.0 <= lat <= 90.0 and -180 <= lon <= 180):
                self._warn(
                    label,
                    f"invalid lat/lon ({attrs.get('lat')!r}, {attrs.get('lon')!r}); skipped",
                )
                return
            self.node_seen.add(element_id)
            self.data.node_ids.append(element_id)
            self.data.node_lat.append(lat)
            self.data.node_lon.append(lon)
            return
        table: dict = self.data.ways if name == "way" else self.data.relations
        if element_id in table:
            self._warn(label, f"duplicate {name} id; the first definition is kept")
            return
        element: _Way | _Relation = (
            _Way(self.parser.CurrentLineNumber)
            if name == "way"
            else _Relation(self.parser.CurrentLineNumber)
        )
        table[element_id] = element
        self.current = element
        self.current_label = label

    def _start_child(self, name: str, attrs: dict[str, str]) -> None:
        element = self.current
        if name == "tag":
            key = attrs.get("k")
            if key is not None:
                element.tags[key] = attrs.get("v", "")
        elif name == "nd" and isinstance(element, _Way):
            ref = _parse_int(attrs.get("ref"))
            if ref is None:
                element.bad_refs += 1
            else:
                element.node_refs.append(ref)
        elif name == "member" and isinstance(element, _Relation):
            ref = _parse_int(attrs.get("ref"))
            if ref is None:
                element.bad_refs += 1
            else:
                element.members.append((attrs.get("type", ""), ref, attrs.get("role", "")))

    def _end(self, _name: str) -> None:
        if self.depth == 2:
            self.current = None
        self.depth -= 1

    # -- driver --------------------------------------------------------------------------

    def read(self) -> _OsmData:
        try:
            with open(self.path, "rb") as handle:
                if not handle.read(1):
                    raise MapError(self.path, "", "the file is empty (no <osm> element)")
                handle.seek(0)
                self.parser.ParseFile(handle)
        except expat.ExpatError as exc:
            raise MapError(
                self.path,
                f"line {exc.lineno}",
                f"malformed XML: {expat.ErrorString(exc.code)} (column {exc.offset + 1})",
            ) from None
        except IsADirectoryError:
            raise MapError(self.path, "", "is a folder, not a file (a lanelet2 .osm map)") from None
        except OSError as exc:
            raise MapError(self.path, "", f"cannot read map: {exc.strerror or exc}") from None
        if not self.seen_root:  # pragma: no cover - expat reports "no element found" first
            raise MapError(self.path, "", "no <osm> root element")
        return self.data


# --------------------------------------------------------------------------------------------
# Map model
# --------------------------------------------------------------------------------------------


def _frozen(arr: NDArray[np.float64]) -> NDArray[np.float64]:
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Lanelet:
    """One lanelet, re-oriented so that both bounds run in the driving direction.

    Attributes:
        lanelet_id: the OSM relation id.
        left_xy: ``(L, 2)`` left bound in metres, in driving direction, on the driver's left.
        right_xy: ``(R, 2)`` right bound in metres, in driving direction, on the driver's right.
        centerline_xy: ``(K, 2)`` centreline in metres, in driving direction: both bounds
            resampled to ``K`` points equally spaced in arc length and averaged; vertices at
            most :data:`CENTERLINE_SPACING_M` apart.
        polygon_xy: ``(L + R, 2)`` outline in metres: the left bound, then the right bound
            backwards (closed implicitly, clockwise).
        length_m: centreline length in metres.
        subtype: the ``subtype`` tag (``"road"`` when absent).
        one_way: the ``one_way`` tag (True unless it says ``no``). For two-way lanelets the
            stored driving direction is one of the two, chosen by the left-on-left rule.
        reoriented: True when the stored bounds differ from the file's way order (either
            bound reversed).
    """

    lanelet_id: int
    left_xy: NDArray[np.float64]
    right_xy: NDArray[np.float64]
    centerline_xy: NDArray[np.float64]
    polygon_xy: NDArray[np.float64]
    length_m: float
    subtype: str
    one_way: bool
    reoriented: bool = False

    @cached_property
    def segment_heading_rad(self) -> NDArray[np.float64]:
        """``(K - 1,)`` direction of each centreline segment, radians."""
        d = np.diff(self.centerline_xy, axis=0)
        return _frozen(np.arctan2(d[:, 1], d[:, 0]))

    @cached_property
    def bbox(self) -> tuple[float, float, float, float]:
        """``(xmin, ymin, xmax, ymax)`` of the outline, metres."""
        lo = self.polygon_xy.min(axis=0)
        hi = self.polygon_xy.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


@dataclass(frozen=True, eq=False)
class LaneletMap:
    """A loaded lanelet2 map.

    Attributes:
        source_path: the ``.osm`` file it was read from.
        lanelets: the usable lanelets, in file order.
        successors: lanelet id -> ids of lanelets that start where it ends (both bound end
            points within 0.5 m of the other's start points), in driving direction.
        warnings: one message per skipped element, naming the file, the element and why.
        self_intersecting: ids of the lanelets whose outline crosses itself (a bound that
            crosses the other, or itself): kept, counted and noted in the ingest report (a
            point inside a crossing may match a neighbouring lanelet instead).
    """

    source_path: str
    lanelets: tuple[Lanelet, ...]
    successors: dict[int, tuple[int, ...]]
    warnings: tuple[str, ...] = ()
    self_intersecting: tuple[int, ...] = ()

    @cached_property
    def raster(self) -> LaneletRaster:
        """The map's :class:`LaneletRaster` (built on first use, then kept with the map)."""
        return LaneletRaster.of(self.lanelets)

    @cached_property
    def _index_by_id(self) -> dict[int, int]:
        return {ll.lanelet_id: i for i, ll in enumerate(self.lanelets)}

    @cached_property
    def predecessors(self) -> dict[int, tuple[int, ...]]:
        """Lanelet id -> ids of lanelets that end where it starts (inverse of successors)."""
        out: dict[int, list[int]] = {ll.lanelet_id: [] for ll in self.lanelets}
        for a, followers in self.successors.items():
            for b in followers:
                out.setdefault(b, []).append(a)
        return {k: tuple(v) for k, v in out.items()}

    def index_of(self, lanelet_id: int) -> int:
        """Position of a lanelet in :attr:`lanelets`; ``KeyError`` when absent."""
        try:
            return self._index_by_id[lanelet_id]
        except KeyError:
            raise KeyError(f"lanelet {lanelet_id} is not in {self.source_path}") from None

    def lanelet(self, lanelet_id: int) -> Lanelet:
        """The lanelet with this relation id; ``KeyError`` when absent."""
        return self.lanelets[self.index_of(lanelet_id)]


def _orient_bounds(
    left: NDArray[np.float64], right: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """Make both bounds run the same way, in the direction that puts ``left`` on the left.

    Returns ``(left, right, changed)``.
    """
    changed = False
    same = np.hypot(*(left[0] - right[0])) + np.hypot(*(left[-1] - right[-1]))
    crossed = np.hypot(*(left[0] - right[-1])) + np.hypot(*(left[-1] - right[0]))
    if crossed < same:
        right = right[::-1]
        changed = True
    # Walking forward along the left bound and back along the right bound goes clockwise
    # (negative area) exactly when the left bound is on the left of the direction of travel.
    if polygon_signed_area(np.vstack([left, right[::-1]])) > 0.0:
        left = left[::-1]
        right = right[::-1]
        changed = True
    return left, right, changed


def _build_lanelet(
    relation_id: int,
    left: NDArray[np.float64],
    right: NDArray[np.float64],
    tags: dict[str, str],
) -> Lanelet:
    left_o, right_o, changed = _orient_bounds(left, right)
    n_points = max(
        len(left_o),
        len(right_o),
        math.ceil(
            max(polyline_arc_length(left_o)[-1], polyline_arc_length(right_o)[-1])
            / CENTERLINE_SPACING_M
        )
        + 1,
        2,
    )
    centre = 0.5 * (
        resample_polyline_to_count(left_o, n_points) + resample_polyline_to_count(right_o, n_points)
    )
    polygon = np.vstack([left_o, right_o[::-1]])
    return Lanelet(
        lanelet_id=relation_id,
        left_xy=_frozen(left_o),
        right_xy=_frozen(right_o),
        centerline_xy=_frozen(centre),
        polygon_xy=_frozen(polygon),
        length_m=float(polyline_arc_length(centre)[-1]),
        subtype=tags.get("subtype", "road"),
        one_way=tags.get("one_way", "yes").strip().lower() not in ("no", "false", "0"),
        reoriented=changed,
    )


def _successors(lanelets: Sequence[Lanelet]) -> dict[int, tuple[int, ...]]:
    if not lanelets:
        return {}
    starts_l = np.array([ll.left_xy[0] for ll in lanelets])
    starts_r = np.array([ll.right_xy[0] for ll in lanelets])
    out: dict[int, tuple[int, ...]] = {}
    for i, ll in enumerate(lanelets):
        near_l = np.hypot(*(starts_l - ll.left_xy[-1]).T) <= _SUCCESSOR_TOLERANCE_M
        near_r = np.hypot(*(starts_r - ll.right_xy[-1]).T) <= _SUCCESSOR_TOLERANCE_M
        hits = np.flatnonzero(near_l & near_r)
        out[ll.lanelet_id] = tuple(lanelets[j].lanelet_id for j in hits if j != i)
    return out


def load_lanelet_map(
    path: str | Path, origin_lat_deg: float = 0.0, origin_lon_deg: float = 0.0
) -> LaneletMap:
    """Read a lanelet2 ``.osm`` map into local metres, re-orienting every lanelet.

    Broken elements are skipped one at a time with a warning each (a way referring to a
    missing node, a lanelet referring to a missing or skipped way, a lanelet without a left or
    right bound, a bound with fewer than two distinct points, a lanelet of no width: its left
    bound equal to its right); the rest of the map is kept. A lanelet whose outline crosses
    itself is kept and listed (:attr:`LaneletMap.self_intersecting`).

    Args:
        path: the ``.osm`` file.
        origin_lat_deg, origin_lon_deg: projection origin in degrees (0, 0 for INTERACTION).

    Returns:
        The :class:`LaneletMap`.

    Raises:
        MapError: the file cannot be read, is not well-formed XML, declares or references an
            entity, is not an ``<osm>`` document, has an element id outside int64, or has no
            usable lanelet.
    """
    path_str = str(path)
    data = _OsmReader(path_str).read()
    warnings = data.warnings

    if data.node_ids:
        xs, ys = project_latlon_to_local(
            np.array(data.node_lat), np.array(data.node_lon), origin_lat_deg, origin_lon_deg
        )
        xy = np.column_stack([xs, ys])
    else:
        xy = np.zeros((0, 2))
    node_row = {node_id: i for i, node_id in enumerate(data.node_ids)}

    way_xy: dict[int, NDArray[np.float64]] = {}
    for way_id, way in data.ways.items():
        missing = [ref for ref in way.node_refs if ref not in node_row]
        if missing or way.bad_refs:
            problem = (
                f"refers to missing node {missing[0]}"
                + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else "")
                if missing
                else f"has {way.bad_refs} node reference(s) without an integer ref"
            )
            warnings.append(f"{path_str}: way {way_id} (line {way.line}): {problem}; skipped")
            continue
        way_xy[way_id] = xy[[node_row[ref] for ref in way.node_refs]]

    lanelets: list[Lanelet] = []
    for rel_id, rel in data.relations.items():
        if rel.tags.get("type") != "lanelet":
            continue
        label = f"{path_str}: relation {rel_id} (line {rel.line})"
        bounds: dict[str, list[int]] = {"left": [], "right": []}
        for member_type, ref, role in rel.members:
            if member_type == "way" and role in bounds:
                bounds[role].append(ref)
        problem = None
        for role in ("left", "right"):
            refs = bounds[role]
            if not refs:
                problem = f"lanelet has no {role} bound"
            elif len(refs) > 1:
                problem = f"lanelet has {len(refs)} {role} bounds"
            elif refs[0] not in way_xy:
                why = "skipped" if refs[0] in data.ways else "missing"
                problem = f"{role} bound refers to {why} way {refs[0]}"
            else:
                pts = way_xy[refs[0]]
                if len(pts) < 2 or not np.any(np.ptp(pts, axis=0) > 0):
                    problem = f"{role} bound way {refs[0]} has fewer than two distinct points"
            if problem:
                break
        if not problem and _zero_width(way_xy[bounds["left"][0]], way_xy[bounds["right"][0]]):
            problem = (
                f"left bound (way {bounds['left'][0]}) and right bound (way "
                f"{bounds['right'][0]}) coincide: the lanelet has no width"
            )
        if problem:
            warnings.append(f"{label}: {problem}; lanelet skipped")
            continue
        lanelets.append(
            _build_lanelet(rel_id, way_xy[bounds["left"][0]], way_xy[bounds["right"][0]], rel.tags)
        )

    if not lanelets:
        detail = f" ({len(warnings)} element(s) skipped)" if warnings else ""
        raise MapError(path_str, "", f"no usable lanelet in the map{detail}")
    return LaneletMap(
        source_path=path_str,
        lanelets=tuple(lanelets),
        successors=_successors(lanelets),
        warnings=tuple(warnings),
        self_intersecting=tuple(
            ll.lanelet_id for ll in lanelets if polygon_self_intersects(ll.polygon_xy)
        ),
    )


def _zero_width(left: NDArray[np.float64], right: NDArray[np.float64]) -> bool:
    """Whether every vertex of each bound lies within :data:`_ZERO_WIDTH_M` of the other."""
    return all(
        float(np.max(np.abs(project_onto_polyline(a, b)[1]))) <= _ZERO_WIDTH_M
        for a, b in ((left, right), (right, left))
    )


# --------------------------------------------------------------------------------------------
# Raster index of the lanelet outlines
# --------------------------------------------------------------------------------------------

#: Side of a :class:`LaneletRaster` cell, metres (lanes are ~3.5 m wide: most points then lie
#: in cells that a lanelet covers entirely).
RASTER_CELL_M = 0.25
#: A cell counts as crossed by an outline when an edge comes this close (m) to the cell
#: itself: far above the rounding of the point-in-polygon test (~1e-13 m at map scale).
_RASTER_MARGIN_M = 1e-6


def _segment_distance2(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    x1: NDArray[np.float64],
    y1: NDArray[np.float64],
    x2: NDArray[np.float64],
    y2: NDArray[np.float64],
) -> NDArray[np.float64]:
    """``(C, E)`` squared distances (m^2) from ``(C,)`` points to ``(E,)`` segments."""
    dx, dy = x2 - x1, y2 - y1
    len2 = dx * dx + dy * dy
    rx = px[:, None] - x1[None, :]
    ry = py[:, None] - y1[None, :]
    t = np.clip((rx * dx + ry * dy) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
    rx -= t * dx
    ry -= t * dy
    return rx * rx + ry * ry


@dataclass(frozen=True, eq=False)
class LaneletRaster:
    """Which lanelets' outlines cover each cell of a uniform grid over a map.

    A map is matched by every recording of its scenario, so the index is built once (a few
    tens of ms) and kept with the map (:attr:`LaneletMap.raster`). Each cell lists, in
    lanelet order, the lanelets whose outline covers the whole cell (no edge within the
    cell, its centre inside: every point in it is inside too, whatever the rounding) and
    those whose outline crosses it ("boundary": those points get the exact
    :func:`~bayesbrt_cli.interaction.geometry.points_in_polygon` test, same arithmetic).
    Cells without an entry hold no point of any outline.

    Attributes:
        x0_m, y0_m, cell_m: the grid's lower-left corner and cell side, metres; cell
            ``(i, j)`` spans ``[x0 + i cell, x0 + (i + 1) cell]`` in x, likewise in y.
        nx, ny: cells per row and per column; cell id ``i * ny + j``.
        cell_first: ``(nx * ny + 1,)`` int64, entries of cell ``c`` are
            ``cell_first[c] : cell_first[c + 1]``.
        entry_lanelet: ``(E,)`` intp lanelet index; entry_boundary ``(E,)`` bool.
        entry_seg_first: ``(E + 1,)`` int64, the centreline segments that can be nearest
            to a point of the entry's cell are ``entry_seg[entry_seg_first[e] :
            entry_seg_first[e + 1]]`` (global segment indices into ``centerlines``,
            increasing): those within ``d_min + 2 r`` of the cell centre, ``r`` its half
            diagonal, hold every nearest segment of every point in the cell.
        bbox: ``(L, 4)`` each lanelet's ``(xmin, ymin, xmax, ymax)``, m.
        edge_first: ``(L + 1,)`` int64, the non-horizontal outline edges of lanelet ``k``
            are ``edge_first[k] : edge_first[k + 1]``; per edge ``(G,)``: ``ex1, ey1, ey2``
            (m, relative to the outline's vertex mean, as in ``points_in_polygon``) and
            ``slope`` (dx / dy); ``poly_origin`` ``(L, 2)`` m.
        centerlines: the centrelines, prepared for projection (``centerlines.seg0``
            ``(L,)``: first segment of each); ``segment_heading_rad`` ``(S,)`` rad;
            ``one_way`` ``(L,)``.
    """

    x0_m: float
    y0_m: float
    cell_m: float
    nx: int
    ny: int
    cell_first: NDArray[np.int64]
    entry_lanelet: NDArray[np.intp]
    entry_boundary: NDArray[np.bool_]
    entry_seg_first: NDArray[np.int64]
    entry_seg: NDArray[np.int64]
    bbox: NDArray[np.float64]
    edge_first: NDArray[np.int64]
    ex1: NDArray[np.float64]
    ey1: NDArray[np.float64]
    ey2: NDArray[np.float64]
    slope: NDArray[np.float64]
    poly_origin: NDArray[np.float64]
    centerlines: PreparedPolylines
    segment_heading_rad: NDArray[np.float64]
    one_way: NDArray[np.bool_]

    @classmethod
    def of(cls, lanelets: Sequence[Lanelet], cell_m: float = RASTER_CELL_M) -> LaneletRaster:
        """Build the index of ``lanelets`` (metres) on cells of side ``cell_m``."""
        bbox = np.array([ll.bbox for ll in lanelets], dtype=np.float64).reshape(-1, 4)
        x0 = float(bbox[:, 0].min()) - cell_m
        y0 = float(bbox[:, 1].min()) - cell_m
        nx = int(math.floor((float(bbox[:, 2].max()) - x0) / cell_m)) + 2
        ny = int(math.floor((float(bbox[:, 3].max()) - y0) / cell_m)) + 2
        half_diag = cell_m * math.sqrt(0.5)
        near2 = (half_diag + _RASTER_MARGIN_M) ** 2
        cells, owners, boundary, seg_counts, segs = [], [], [], [], []
        centre = [ll.centerline_xy for ll in lanelets]
        n_seg = np.array([len(c) - 1 for c in centre], dtype=np.int64)
        seg0 = np.cumsum(n_seg) - n_seg
        edge_parts: list[tuple[NDArray[np.float64], ...]] = []
        origins = np.zeros((len(lanelets), 2))
        for k, ll in enumerate(lanelets):
            poly = ll.polygon_xy
            # the outline's edges, as points_in_polygon sees them
            origin = poly.mean(axis=0)
            origins[k] = origin
            vx, vy = poly[:, 0] - origin[0], poly[:, 1] - origin[1]
            x2, y2 = np.roll(vx, -1), np.roll(vy, -1)
            slanted = vy != y2
            with np.errstate(divide="ignore", invalid="ignore"):
                slope = (x2 - vx) / (y2 - vy)
            edge_parts.append((vx[slanted], vy[slanted], y2[slanted], slope[slanted]))
            if len(poly) < 3:
                continue  # points_in_polygon: never inside
            # cells meeting the bounding box (one cell more each side against rounding)
            i0 = max(int(math.floor((bbox[k, 0] - x0) / cell_m)) - 1, 0)
            i1 = min(int(math.floor((bbox[k, 2] - x0) / cell_m)) + 1, nx - 1)
            j0 = max(int(math.floor((bbox[k, 1] - y0) / cell_m)) - 1, 0)
            j1 = min(int(math.floor((bbox[k, 3] - y0) / cell_m)) + 1, ny - 1)
            ii, jj = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
            ii, jj = ii.ravel(), jj.ravel()
            cx = x0 + (ii + 0.5) * cell_m
            cy = y0 + (jj + 0.5) * cell_m
            px, py = poly[:, 0], poly[:, 1]
            qx, qy = np.roll(px, -1), np.roll(py, -1)
            crossed = (_segment_distance2(cx, cy, px, py, qx, qy) <= near2).any(axis=1)
            covered = ~crossed & points_in_polygon(np.stack([cx, cy], axis=1), poly)
            keep = crossed | covered
            cells.append(ii[keep] * ny + jj[keep])
            owners.append(np.full(int(keep.sum()), k, dtype=np.intp))
            boundary.append(crossed[keep])
            c = ll.centerline_xy
            dist = np.sqrt(
                _segment_distance2(cx[keep], cy[keep], c[:-1, 0], c[:-1, 1], c[1:, 0], c[1:, 1])
            )
            near = dist <= dist.min(axis=1, initial=np.inf)[:, None] + (
                2 * half_diag + _RASTER_MARGIN_M
            )
            seg_counts.append(near.sum(axis=1))
            segs.append(seg0[k] + np.nonzero(near)[1])  # row-major: cell, then segment order
        cell = np.concatenate(cells) if cells else np.zeros(0, np.int64)
        owner = np.concatenate(owners) if owners else np.zeros(0, np.intp)
        flag = np.concatenate(boundary) if boundary else np.zeros(0, bool)
        order = np.lexsort((owner, cell))  # by cell, then lanelet order
        cell, owner, flag = cell[order], owner[order], flag[order]
        seg_count = np.concatenate(seg_counts) if seg_counts else np.zeros(0, np.int64)
        seg_flat = np.concatenate(segs) if segs else np.zeros(0, np.int64)
        seg_start = np.cumsum(seg_count) - seg_count
        seg_count = seg_count[order]
        entry_seg = seg_flat[concat_ranges(seg_start[order], seg_count)]
        entry_seg_first = np.concatenate([[0], np.cumsum(seg_count)]).astype(np.int64)
        cell_first = np.searchsorted(cell, np.arange(nx * ny + 1)).astype(np.int64)
        n_edges = np.array([len(part[0]) for part in edge_parts], dtype=np.int64)
        edge_first = np.concatenate([[0], np.cumsum(n_edges)]).astype(np.int64)
        ex1, ey1, ey2, slope = (np.concatenate([part[i] for part in edge_parts]) for i in range(4))
        return cls(
            x0_m=x0,
            y0_m=y0,
            cell_m=float(cell_m),
            nx=nx,
            ny=ny,
            cell_first=cell_first,
            entry_lanelet=owner,
            entry_boundary=flag,
            entry_seg_first=entry_seg_first,
            entry_seg=entry_seg.astype(np.int64),
            bbox=bbox,
            edge_first=edge_first,
            ex1=ex1,
            ey1=ey1,
            ey2=ey2,
            slope=slope,
            poly_origin=origins,
            centerlines=PreparedPolylines.of(centre),
            segment_heading_rad=np.concatenate([ll.segment_heading_rad for ll in lanelets]),
            one_way=np.array([ll.one_way for ll in lanelets], dtype=bool),
        )

    def containing(
        self, points_xy: NDArray[np.float64]
    ) -> tuple[NDArray[np.intp], NDArray[np.int64]]:
        """Every (point, lanelet) with the point inside the lanelet's outline: the
        bounding-box test and then :func:`points_in_polygon`, as one lanelet at a time
        would give.

        Args:
            points_xy: ``(N, 2)`` float64 points, m (NaN rows are in no lanelet).

        Returns:
            ``(point (Q,), entry (Q,))``: the point's row and its cell's entry (lanelet
            ``entry_lanelet[entry]``), sorted by point, then lanelet index.
        """
        x, y = points_xy[:, 0], points_xy[:, 1]
        with np.errstate(invalid="ignore"):
            fi = np.floor((x - self.x0_m) / self.cell_m)
            fj = np.floor((y - self.y0_m) / self.cell_m)
            on_grid = (fi >= 0) & (fi < self.nx) & (fj >= 0) & (fj < self.ny)  # False for NaN
        where = np.flatnonzero(on_grid)
        cell = fi[where].astype(np.int64) * self.ny + fj[where].astype(np.int64)
        first = self.cell_first[cell]
        count = self.cell_first[cell + 1] - first
        point = np.repeat(where, count)
        entry = concat_ranges(first, count)
        test = np.flatnonzero(self.entry_boundary[entry])
        if test.size:
            keep = np.ones(point.shape[0], dtype=bool)
            keep[test] = self._inside(
                x[point[test]], y[point[test]], self.entry_lanelet[entry[test]]
            )
            point, entry = point[keep], entry[keep]
        return point, entry

    def project(
        self, points_xy: NDArray[np.float64], entry: NDArray[np.int64]
    ) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
        """Signed offset (m) from, and nearest segment of, the centreline of each point's
        entry: what :func:`project_onto_polyline_segments` gives onto that lanelet's
        centreline (same arithmetic, earliest segment among equals), over the entry's
        candidate segments only.

        Args:
            points_xy: ``(Q, 2)`` float64 points, m, each in its entry's cell.
            entry: ``(Q,)`` entries (from :meth:`containing`).

        Returns:
            ``(offset_m (Q,), segment (Q,))``, the segment index within the centreline.
        """
        first = self.entry_seg_first[entry]
        count = self.entry_seg_first[entry + 1] - first
        candidates = self.entry_seg[concat_ranges(first, count)]
        _, offset, seg = project_onto_candidates(
            points_xy, self.entry_lanelet[entry], self.centerlines, candidates, count
        )
        return offset, seg

    def _inside(
        self, x: NDArray[np.float64], y: NDArray[np.float64], lanelet: NDArray[np.intp]
    ) -> NDArray[np.bool_]:
        """``(Q,)`` bounding-box test and even-odd rule of each point and its lanelet,
        with the arithmetic of :func:`points_in_polygon` (so also its edge cases)."""
        b = self.bbox[lanelet]
        out = (x >= b[:, 0]) & (x <= b[:, 2]) & (y >= b[:, 1]) & (y <= b[:, 3])
        q = np.flatnonzero(out)
        lanelet = lanelet[q]
        px = x[q] - self.poly_origin[lanelet, 0]
        py = y[q] - self.poly_origin[lanelet, 1]
        first = self.edge_first[lanelet]
        n = self.edge_first[lanelet + 1] - first
        pair = np.repeat(np.arange(q.shape[0]), n)
        edge = concat_ranges(first, n)
        qy = py[pair]
        ya, yb = self.ey1[edge], self.ey2[edge]
        straddles = (ya > qy) != (yb > qy)
        x_cross = self.ex1[edge] + (qy - ya) * self.slope[edge]
        crossings = np.bincount(pair[straddles & (px[pair] < x_cross)], minlength=q.shape[0])
        out[q] = (crossings & 1).astype(bool)
        return out


# --------------------------------------------------------------------------------------------
# Route matching
# --------------------------------------------------------------------------------------------

#: Weight (rad per metre) of the distance to the centreline when choosing between overlapping
#: lanelets; small, so it only breaks near-ties in direction.
_OFFSET_TIE_BREAK = 1e-3


def match_points_to_lanelets(
    lmap: LaneletMap, points_xy: ArrayLike, heading_rad: ArrayLike
) -> NDArray[np.intp]:
    """Which lanelet each point drives in.

    Among the lanelets whose outline contains the point, pick the one whose local centreline
    direction (at the point's projection) is closest to the heading; a lanelet within 90
    degrees therefore always beats one beyond. Two-way lanelets count the nearer of their two
    directions. Where the heading is NaN, the lanelet with the nearest centreline wins.

    Args:
        lmap: the map.
        points_xy: ``(N, 2)`` positions in local metres.
        heading_rad: ``(N,)`` headings in radians (e.g. ``psi_rad``).

    Returns:
        ``(N,)`` indices into ``lmap.lanelets``; -1 where no lanelet contains the point.
    """
    return match_with_heading(lmap, points_xy, heading_rad)[0]


def match_points(
    lmap: LaneletMap, points_xy: ArrayLike, heading_rad: ArrayLike, n_threads: int = 1
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`match_points_to_lanelets` on ``n_threads`` threads, with each point's heading
    difference to its lanelet: ``(N,)`` indices into ``lmap.lanelets`` (-1: none) and
    ``(N,)`` radians in ``[0, pi]`` (NaN where unmatched or the heading is NaN). Each point
    is matched alone: a subset of points gets the same answers."""
    return match_with_heading(lmap, points_xy, heading_rad, n_threads)


_MATCHED_ONCE: weakref.WeakSet = weakref.WeakSet()
#: Points from which a first match builds the raster right away (it costs about as much
#: as a brute-force match of this many points).
_RASTER_AFTER_POINTS = 50_000


def match_with_heading(
    lmap: LaneletMap, points_xy: ArrayLike, heading_rad: ArrayLike, n_threads: int = 1
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`match_points_to_lanelets` plus the ``(N,)`` heading difference in radians
    (absolute, in ``[0, pi]``; NaN where unmatched or the heading is NaN).

    Candidates come from the map's :class:`LaneletRaster`; the result is the same as the
    brute force over every lanelet (:func:`match_brute_force`), bit for bit. A first call
    on a map with few points is the brute force (the raster costs a few such calls to
    build: it pays off when the map is matched again, as for every recording of a
    scenario, or on many points). The raster's passes run on ``n_threads`` threads."""
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points_xy must have shape (N, 2), got {pts.shape}")
    heading = np.broadcast_to(np.asarray(heading_rad, dtype=np.float64), (len(pts),))
    best = np.full(len(pts), -1, dtype=np.intp)
    best_diff = np.full(len(pts), np.nan)
    if len(pts) == 0:
        return best, best_diff
    if "raster" not in lmap.__dict__ and lmap not in _MATCHED_ONCE:
        _MATCHED_ONCE.add(lmap)
        if len(pts) < _RASTER_AFTER_POINTS:
            return match_brute_force(lmap, pts, heading)
    raster = lmap.raster  # built here, before any thread reads it

    def match_pass(sl: slice) -> None:  # each pass writes its own points
        best[sl], best_diff[sl] = _match_raster(raster, pts[sl], heading[sl])

    passes = [
        slice(lo, lo + _MATCH_POINTS_PER_PASS) for lo in range(0, len(pts), _MATCH_POINTS_PER_PASS)
    ]
    map_on_threads(match_pass, passes, n_threads)
    return best, best_diff


#: Points per pass of the raster match: bounds its (point, lanelet, segment) temporaries.
_MATCH_POINTS_PER_PASS = 1 << 16


def _match_raster(
    raster: LaneletRaster, pts: NDArray[np.float64], heading: NDArray[np.float64]
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`match_with_heading` of ``(N, 2)`` points over the raster's candidates."""
    best = np.full(len(pts), -1, dtype=np.intp)
    best_diff = np.full(len(pts), np.nan)
    point, entry = raster.containing(pts)
    if point.size == 0:
        return best, best_diff
    lanelet = raster.entry_lanelet[entry]
    offset, seg = raster.project(pts[point], entry)
    diff = np.abs(
        wrap_angle(
            heading[point] - raster.segment_heading_rad[raster.centerlines.seg0[lanelet] + seg]
        )
    )
    diff = np.where(raster.one_way[lanelet], diff, np.minimum(diff, np.pi - diff))
    cost = np.where(np.isfinite(diff), diff, 0.0) + _OFFSET_TIE_BREAK * np.abs(offset)
    # the cheapest lanelet of each point, the lowest index among equals (as a strict "<"
    # over the lanelets in order would keep)
    first = np.flatnonzero(np.concatenate([[True], point[1:] != point[:-1]]))
    _, pick = first_min_per_run(cost, first, np.diff(np.append(first, point.shape[0])))
    best[point[pick]] = lanelet[pick]
    best_diff[point[pick]] = diff[pick]
    return best, best_diff


def match_brute_force(
    lmap: LaneletMap, points_xy: ArrayLike, heading_rad: ArrayLike
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`match_with_heading` by one bounding-box and point-in-polygon test per lanelet over all
    points (the reference the raster index is tested against)."""
    pts = np.asarray(points_xy, dtype=np.float64)
    heading = np.broadcast_to(np.asarray(heading_rad, dtype=np.float64), (len(pts),))
    best = np.full(len(pts), -1, dtype=np.intp)
    best_cost = np.full(len(pts), np.inf)
    best_diff = np.full(len(pts), np.nan)
    if len(pts) == 0:
        return best, best_diff
    x, y = pts[:, 0], pts[:, 1]
    for index, ll in enumerate(lmap.lanelets):
        xmin, ymin, xmax, ymax = ll.bbox
        cand = np.flatnonzero((x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax))
        if len(cand) == 0:
            continue
        cand = cand[points_in_polygon(pts[cand], ll.polygon_xy)]
        if len(cand) == 0:
            continue
        _, offset, seg = project_onto_polyline_segments(pts[cand], ll.centerline_xy)
        diff = np.abs(wrap_angle(heading[cand] - ll.segment_heading_rad[seg]))
        if not ll.one_way:
            diff = np.minimum(diff, np.pi - diff)
        cost = np.where(np.isfinite(diff), diff, 0.0) + _OFFSET_TIE_BREAK * np.abs(offset)
        better = cost < best_cost[cand]
        won = cand[better]
        best[won] = index
        best_cost[won] = cost[better]
        best_diff[won] = diff[better]
    return best, best_diff


def route_of_track(
    lmap: LaneletMap,
    points_xy: ArrayLike,
    heading_rad: ArrayLike,
    moving_mask: ArrayLike,
    min_run_points: int = 3,
    repair: bool = True,
    max_heading_diff_rad: float = math.pi / 2,
) -> tuple[int, ...]:
    """Lanelet ids one track drives through, in driving order.

    The moving points (``moving_mask``) are matched with :func:`match_points_to_lanelets`;
    points outside every lanelet, or whose best lanelet runs more than
    ``max_heading_diff_rad`` away from their heading (crossing another lane's lanelet inside
    an intersection, say), are ignored; runs of the same lanelet shorter than
    ``min_run_points`` are dropped as noise, and neighbouring runs of the same lanelet merge.
    With ``repair`` (the default) the sequence is then reconciled with the successor graph
    where the map makes the answer plain (see :func:`_repair_route`): a sibling matched only
    because split or merging lanelets overlap is dropped, and one short lanelet skipped
    between two connected ones is put back. Genuine lane changes are kept.

    Args:
        lmap: the map.
        points_xy: ``(N, 2)`` track positions in local metres, in time order.
        heading_rad: ``(N,)`` headings in radians.
        moving_mask: ``(N,)`` booleans, True where the vehicle moves (e.g. speed > 1 m/s).
        min_run_points: shortest run of consecutive matched points that counts.
        repair: reconcile the sequence with the successor graph (see above).
        max_heading_diff_rad: largest heading difference, radians, for a point to count.

    Returns:
        Lanelet ids; an empty tuple when nothing matched (the caller then falls back to the
        recorded path).
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    n = len(pts)
    return routes_of_tracks(
        lmap,
        pts,
        heading_rad,
        moving_mask,
        np.zeros(1, np.int64),
        np.array([n], np.int64),
        min_run_points=min_run_points,
        repair=repair,
        max_heading_diff_rad=max_heading_diff_rad,
    )[0]


def routes_of_tracks(
    lmap: LaneletMap,
    points_xy: ArrayLike,
    heading_rad: ArrayLike,
    moving_mask: ArrayLike,
    starts: ArrayLike,
    lengths: ArrayLike,
    min_run_points: int = 3,
    repair: bool = True,
    max_heading_diff_rad: float = math.pi / 2,
    n_threads: int = 1,
) -> list[tuple[int, ...]]:
    """:func:`route_of_track` for many tracks stored back to back, matching all points in one
    pass over the lanelets (much faster than one track at a time), on ``n_threads``
    threads (the same routes).

    Args:
        points_xy: ``(N, 2)``; heading_rad, moving_mask: ``(N,)``, all tracks back to back.
        starts, lengths: ``(K,)`` each track's first row and number of rows.

    Returns:
        One route (tuple of lanelet ids, possibly empty) per track.
    """
    pts = np.asarray(points_xy, dtype=np.float64)
    mask = np.asarray(moving_mask, dtype=bool)
    heading = np.broadcast_to(np.asarray(heading_rad, dtype=np.float64), (len(pts),))
    idx = np.full(len(pts), -1, dtype=np.intp)
    diff = np.full(len(pts), np.nan)
    if mask.any():
        idx[mask], diff[mask] = match_with_heading(lmap, pts[mask], heading[mask], n_threads)
    return routes_from_matches(
        lmap, idx, diff, mask, starts, lengths, min_run_points, repair, max_heading_diff_rad
    )


def routes_from_matches(
    lmap: LaneletMap,
    lanelet_index: NDArray[np.intp],
    heading_diff_rad: NDArray[np.float64],
    moving_mask: ArrayLike,
    starts: ArrayLike,
    lengths: ArrayLike,
    min_run_points: int = 3,
    repair: bool = True,
    max_heading_diff_rad: float = math.pi / 2,
) -> list[tuple[int, ...]]:
    """The second half of :func:`routes_of_tracks`: the routes from points already matched
    (:func:`match_points`; ``(N,)`` each, only the moving points' entries are read), for a
    caller that needs the per-point matches as well."""
    mask = np.asarray(moving_mask, dtype=bool)
    idx, diff = np.asarray(lanelet_index), np.asarray(heading_diff_rad)
    starts = np.asarray(starts, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    usable = mask & (idx >= 0) & ~(diff > max_heading_diff_rad)
    # runs of one lanelet in each track's usable points, all tracks at once
    rows = concat_ranges(starts, lengths)
    track = np.repeat(np.arange(starts.shape[0]), lengths)
    use = usable[rows]
    idx, track = idx[rows[use]], track[use]
    new_run = np.ones(idx.shape[0], dtype=bool)
    new_run[1:] = (idx[1:] != idx[:-1]) | (track[1:] != track[:-1])
    run0 = np.flatnonzero(new_run)
    run_len = np.diff(np.append(run0, idx.shape[0]))
    kept = run0[run_len >= min_run_points]
    run_idx, run_track = idx[kept], track[kept]
    # neighbouring kept runs of the same lanelet in a track merge
    fresh = np.ones(run_idx.shape[0], dtype=bool)
    fresh[1:] = (run_idx[1:] != run_idx[:-1]) | (run_track[1:] != run_track[:-1])
    run_idx, run_track = run_idx[fresh], run_track[fresh]
    ids = np.array([ll.lanelet_id for ll in lmap.lanelets], dtype=np.int64)[run_idx].tolist()
    bounds = np.searchsorted(run_track, np.arange(starts.shape[0] + 1)).tolist()
    repaired = _REPAIRED.setdefault(lmap, {})
    if len(repaired) > _REPAIRED_MAX:
        repaired.clear()
    routes = []
    for k in range(starts.shape[0]):
        route = tuple(ids[bounds[k] : bounds[k + 1]])
        if repair and route:
            # the same matched sequences recur in every recording of a scenario
            fixed = repaired.get(route)
            if fixed is None:
                fixed = repaired[route] = tuple(_repair_route(lmap, list(route)))
            route = fixed
        routes.append(route)
    return routes


#: Repaired routes by matched sequence, per map (:func:`_repair_route` is a pure function
#: of the map and the sequence); emptied past ``_REPAIRED_MAX`` sequences.
_REPAIRED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_REPAIRED_MAX = 100_000


def _dedupe_neighbours(route: list[int]) -> list[int]:
    out: list[int] = []
    for lanelet_id in route:
        if not out or out[-1] != lanelet_id:
            out.append(lanelet_id)
    return out


def _repair_route(lmap: LaneletMap, route: list[int]) -> list[int]:
    """Make a matched lanelet sequence follow the successor graph where it plainly should.

    1. Overlapping siblings: lanelets that split from a common predecessor overlap at their
       start, so the sibling matched first is an artefact of that overlap and is dropped (the
       later one is where the vehicle went). Lanelets that merge into a common successor
       overlap at their end, so the sibling matched second is dropped.
    2. A single lanelet skipped between two matched ones (too short to give a run of
       ``min_run_points``) is put back when it is the only kind of link: ``a -> x -> b``.
    """
    succ = lmap.successors
    pred = lmap.predecessors
    changed = True
    while changed and len(route) > 1:
        changed = False
        for k in range(len(route) - 1):
            a, b = route[k], route[k + 1]
            if b in succ.get(a, ()) or a in succ.get(b, ()):
                continue
            if set(pred.get(a, ())) & set(pred.get(b, ())):
                del route[k]
            elif set(succ.get(a, ())) & set(succ.get(b, ())):
                del route[k + 1]
            else:
                continue
            route = _dedupe_neighbours(route)
            changed = True
            break
    out: list[int] = route[:1]
    for a, b in zip(route, route[1:], strict=False):
        if b not in succ.get(a, ()):
            links = [x for x in succ.get(a, ()) if b in succ.get(x, ())]
            if links:
                out.append(min(links, key=lambda x: lmap.lanelet(x).length_m))
        out.append(b)
    return out


def reference_path_xy(lmap: LaneletMap, route: Sequence[int]) -> NDArray[np.float64]:
    """The centrelines of a route's lanelets joined into one ``(M, 2)`` path in metres.

    A junction vertex repeated at the end of one centreline and the start of the next
    (within 1 cm) appears once. An empty route gives an empty ``(0, 2)`` array.

    Raises:
        KeyError: a route id that is not in the map.
    """
    pieces: list[NDArray[np.float64]] = []
    last: NDArray[np.float64] | None = None
    for lanelet_id in route:
        centre = lmap.lanelet(lanelet_id).centerline_xy
        if last is not None and np.hypot(*(centre[0] - last)) <= _JUNCTION_DUPLICATE_M:
            centre = centre[1:]
        if len(centre):
            pieces.append(centre)
            last = centre[-1]
    if not pieces:
        return np.zeros((0, 2), dtype=np.float64)
    return np.vstack(pieces)


def successor_chains(
    lmap: LaneletMap, lanelet_id: int, ahead_m: float, max_chains: int = 4
) -> list[tuple[int, ...]]:
    """The routes the map allows from a lanelet: ``lanelet_id`` followed by successors,
    branching at every fork, each chain ending once its successors cover ``ahead_m``
    metres or where the map has no successor (or would revisit a lanelet). Depth first, in
    order of lanelet id, at most ``max_chains`` chains (the first ones found). Uses only
    the map, never a track: a monitor can compute it online from the lanelet it is in.

    Returns:
        Chains of lanelet ids, each starting with ``lanelet_id``; ``[(lanelet_id,)]`` for a
        lanelet without successors.
    """
    chains: list[tuple[int, ...]] = []

    def walk(chain: tuple[int, ...], covered_m: float) -> None:
        if len(chains) >= max_chains:
            return
        nexts = [n for n in sorted(lmap.successors.get(chain[-1], ())) if n not in chain]
        if covered_m >= ahead_m or not nexts:
            chains.append(chain)
            return
        for n in nexts:
            walk((*chain, n), covered_m + lmap.lanelet(n).length_m)

    walk((int(lanelet_id),), 0.0)
    return chains
