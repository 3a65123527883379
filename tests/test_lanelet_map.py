"""Behaviour of the lanelet2 map reader, its projection, re-orientation and route matching."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pyproj import Geod, Proj

from bayesbrt_cli.errors import MapError
from bayesbrt_cli.interaction.geometry import (
    project_onto_polyline,
    project_onto_polyline_segments,
    wrap_angle,
)
from bayesbrt_cli.interaction.lanelet_map import (
    LaneletMap,
    load_lanelet_map,
    local_to_latlon,
    match_points_to_lanelets,
    project_latlon_to_local,
    reference_path_xy,
    route_of_track,
    utm_zone_for_longitude,
)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "interaction"
RECORDINGS = {
    "DR_USA_Roundabout_FT": "vehicle_tracks_000.csv",
    "DR_USA_Intersection_EP0": "vehicle_tracks_001.csv",
}

# ---------------------------------------------------------------------------- helpers


def _osm(
    nodes: dict[int, tuple[float, float]],
    ways: dict[int, list[int]],
    lanelets: dict[int, dict[str, int]],
    extra: str = "",
) -> str:
    """An OSM document from nodes in local metres, ways (node ids) and lanelets (role -> way)."""
    lines = ['<?xml version="1.0"?>', '<osm version="0.6" generator="test">']
    for node_id, (x, y) in nodes.items():
        lat, lon = local_to_latlon(x, y)
        lines.append(f'  <node id="{node_id}" lat="{float(lat):.12f}" lon="{float(lon):.12f}" />')
    for way_id, refs in ways.items():
        lines.append(f'  <way id="{way_id}">')
        lines.extend(f'    <nd ref="{ref}" />' for ref in refs)
        lines.append('    <tag k="type" v="line_thin" />')
        lines.append("  </way>")
    for rel_id, members in lanelets.items():
        lines.append(f'  <relation id="{rel_id}">')
        lines.extend(
            f'    <member type="way" ref="{ref}" role="{role}" />' for role, ref in members.items()
        )
        lines.append('    <tag k="type" v="lanelet" />')
        lines.append('    <tag k="subtype" v="road" />')
        lines.append('    <tag k="one_way" v="yes" />')
        lines.append("  </relation>")
    lines.append(extra)
    lines.append("</osm>")
    return "\n".join(lines) + "\n"


def _write(tmp_path: Path, text: str, name: str = "map.osm") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _two_lane_road(tmp_path: Path) -> Path:
    """Two 20 m lanelets driving east along y = 0 (x 0-20 and 20-40), 4 m wide.

    Lanelet 100 is stored the right way round. Lanelet 101 has both of its ways stored
    backwards (west-going) and its roles say left = the north way; so its driving direction is
    east as well (left bound on the left).
    """
    nodes = {}
    for i, x in enumerate(range(0, 45, 5)):
        nodes[1 + i] = (float(x), 2.0)  # north edge, ids 1..9
        nodes[21 + i] = (float(x), -2.0)  # south edge, ids 21..29
    ways = {
        200: [1, 2, 3, 4, 5],  # north, x 0->20
        201: [21, 22, 23, 24, 25],  # south, x 0->20
        202: [9, 8, 7, 6, 5],  # north, x 40->20 (backwards)
        203: [29, 28, 27, 26, 25],  # south, x 40->20 (backwards)
    }
    lanelets = {100: {"left": 200, "right": 201}, 101: {"left": 202, "right": 203}}
    return _write(tmp_path, _osm(nodes, ways, lanelets))


# ---------------------------------------------------------------------------- projection


def test_the_origin_projects_to_local_zero() -> None:
    x, y = project_latlon_to_local(0.0, 0.0)
    assert float(x) == pytest.approx(0.0, abs=1e-9)
    assert float(y) == pytest.approx(0.0, abs=1e-9)


def test_longitude_zero_uses_utm_zone_31() -> None:
    assert utm_zone_for_longitude(0.0) == 31
    assert utm_zone_for_longitude(-0.001) == 30
    assert utm_zone_for_longitude(179.99) == 60


def test_a_known_point_matches_pyproj_utm_minus_the_projected_origin() -> None:
    utm31 = Proj(proj="utm", zone=31, ellps="WGS84")
    ox, oy = utm31(0.0, 0.0)
    assert ox == pytest.approx(166021.443, abs=1e-3)
    assert oy == pytest.approx(0.0, abs=1e-6)
    lat, lon = 0.00911042581, 0.00903120257  # node 1000 of DR_USA_Roundabout_FT
    ex, ey = utm31(lon, lat)
    x, y = project_latlon_to_local(lat, lon)
    assert float(x) == pytest.approx(ex - ox, abs=1e-6)
    assert float(y) == pytest.approx(ey - oy, abs=1e-6)
    assert 900.0 < float(x) < 1100.0 and 900.0 < float(y) < 1100.0  # the tracks' range


def test_local_to_latlon_inverts_the_projection() -> None:
    rng = np.random.default_rng(5)
    lat = rng.uniform(0.0, 0.01, 50)
    lon = rng.uniform(0.0, 0.01, 50)
    x, y = project_latlon_to_local(lat, lon)
    lat2, lon2 = local_to_latlon(x, y)
    np.testing.assert_allclose(lat2, lat, atol=1e-12)
    np.testing.assert_allclose(lon2, lon, atol=1e-12)


def test_a_flat_earth_conversion_is_metres_off_at_the_maps_extent() -> None:
    lat, lon = 0.009, 0.009  # about 1 km from the origin, like the maps' nodes
    x, y = project_latlon_to_local(lat, lon)
    r_equator = 6378137.0
    flat_x = r_equator * math.radians(lon)
    flat_y = r_equator * math.radians(lat)
    error = math.hypot(float(x) - flat_x, float(y) - flat_y)
    assert error > 1.0  # metres: enough to put a vehicle in the wrong lane
    # Part of it is the UTM scale factor 3 degrees off the central meridian (about 1.00097):
    # local distances are longer than true ground distances by about 1 m per km.
    geod = Geod(ellps="WGS84")
    _, _, ground = geod.inv(0.0, 0.0, 0.009, 0.0)
    local_x, _ = project_latlon_to_local(0.0, 0.009)
    scale = float(local_x) / ground
    assert scale == pytest.approx(1.00097, abs=2e-5)
    assert (scale - 1.0) * 1000.0 > 0.9  # metres per kilometre


# ---------------------------------------------------------------------------- synthetic maps


def test_a_small_map_loads_with_its_lanelets_in_local_metres(tmp_path: Path) -> None:
    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    assert isinstance(lmap, LaneletMap)
    assert [ll.lanelet_id for ll in lmap.lanelets] == [100, 101]
    assert lmap.warnings == ()
    first = lmap.lanelet(100)
    np.testing.assert_allclose(first.centerline_xy[[0, -1]], [[0.0, 0.0], [20.0, 0.0]], atol=1e-6)
    assert first.length_m == pytest.approx(20.0, abs=1e-6)
    assert first.subtype == "road" and first.one_way


def test_bounds_stored_backwards_are_turned_into_the_driving_direction(tmp_path: Path) -> None:
    second = load_lanelet_map(_two_lane_road(tmp_path)).lanelet(101)
    assert second.reoriented
    # Both bounds and the centreline now run east, and the left bound is the north one.
    assert second.left_xy[-1, 0] > second.left_xy[0, 0]
    assert second.right_xy[-1, 0] > second.right_xy[0, 0]
    np.testing.assert_allclose(second.centerline_xy[[0, -1]], [[20.0, 0.0], [40.0, 0.0]], atol=1e-6)
    assert np.all(second.left_xy[:, 1] > second.right_xy[:, 1])


def test_a_right_bound_running_against_the_left_one_is_reversed(tmp_path: Path) -> None:
    nodes = {1: (0.0, 2.0), 2: (10.0, 2.0), 3: (0.0, -2.0), 4: (10.0, -2.0)}
    ways = {10: [1, 2], 11: [4, 3]}  # left runs east, right runs west
    lmap = load_lanelet_map(_write(tmp_path, _osm(nodes, ways, {7: {"left": 10, "right": 11}})))
    ll = lmap.lanelet(7)
    np.testing.assert_allclose(ll.right_xy[:, 0], [0.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(ll.centerline_xy[[0, -1]], [[0.0, 0.0], [10.0, 0.0]], atol=1e-6)


def test_roles_that_put_the_left_way_on_the_south_side_mean_driving_west(tmp_path: Path) -> None:
    nodes = {1: (0.0, 2.0), 2: (10.0, 2.0), 3: (0.0, -2.0), 4: (10.0, -2.0)}
    ways = {10: [1, 2], 11: [3, 4]}
    lmap = load_lanelet_map(_write(tmp_path, _osm(nodes, ways, {7: {"left": 11, "right": 10}})))
    centre = lmap.lanelet(7).centerline_xy
    assert centre[-1, 0] < centre[0, 0]  # westwards: the south way is then on the left


def test_a_lanelet_that_starts_where_another_ends_is_its_successor(tmp_path: Path) -> None:
    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    assert lmap.successors == {100: (101,), 101: ()}
    assert lmap.predecessors[101] == (100,)


def test_points_match_the_lanelet_they_are_in(tmp_path: Path) -> None:
    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    pts = np.array([[5.0, 0.5], [30.0, -1.0], [30.0, 5.0], [-3.0, 0.0]])
    idx = match_points_to_lanelets(lmap, pts, np.zeros(4))
    assert [lmap.lanelets[i].lanelet_id if i >= 0 else None for i in idx] == [100, 101, None, None]


def test_overlapping_lanelets_are_told_apart_by_heading(tmp_path: Path) -> None:
    # One strip of road mapped twice: eastbound (left = north) and westbound (left = south).
    nodes = {1: (0.0, 2.0), 2: (10.0, 2.0), 3: (0.0, -2.0), 4: (10.0, -2.0)}
    ways = {10: [1, 2], 11: [3, 4]}
    text = _osm(nodes, ways, {7: {"left": 10, "right": 11}, 8: {"left": 11, "right": 10}})
    lmap = load_lanelet_map(_write(tmp_path, text))
    pts = np.array([[5.0, 0.0], [5.0, 0.0], [5.0, 0.0]])
    heading = np.array([0.1, np.pi - 0.2, -np.pi / 2 + 0.3])
    ids = [lmap.lanelets[i].lanelet_id for i in match_points_to_lanelets(lmap, pts, heading)]
    assert ids == [7, 8, 7]


def test_a_track_along_the_road_gives_its_route_and_a_reference_path(tmp_path: Path) -> None:
    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    x = np.linspace(1.0, 39.0, 60)
    pts = np.column_stack([x, 0.4 * np.sin(x / 5.0)])
    route = route_of_track(lmap, pts, np.zeros(60), np.ones(60, dtype=bool))
    assert route == (100, 101)
    path = reference_path_xy(lmap, route)
    assert len(np.unique(path.round(6), axis=0)) == len(path)  # the junction point only once
    np.testing.assert_allclose(path[[0, -1]], [[0.0, 0.0], [40.0, 0.0]], atol=1e-6)
    _, offset = project_onto_polyline(pts, path)
    assert np.abs(offset).max() < 0.5


def test_a_short_visit_is_noise_and_a_parked_track_has_no_route(tmp_path: Path) -> None:
    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    pts = np.array([[5.0, 0.0]] * 10 + [[25.0, 0.0]] * 2 + [[6.0, 0.0]] * 10)
    moving = np.ones(len(pts), dtype=bool)
    assert route_of_track(lmap, pts, np.zeros(len(pts)), moving) == (100,)
    assert route_of_track(lmap, pts, np.zeros(len(pts)), ~moving) == ()
    far = pts + 100.0
    assert route_of_track(lmap, far, np.zeros(len(pts)), moving) == ()
    assert reference_path_xy(lmap, ()).shape == (0, 2)


def test_a_lanelet_skipped_because_it_is_short_is_put_back_into_the_route(
    tmp_path: Path,
) -> None:
    # Three lanelets 0-20, 20-21, 21-41: the 1 m one is crossed in fewer than 3 points.
    xs = [0.0, 20.0, 21.0, 41.0]
    nodes = {}
    for i, x in enumerate(xs):
        nodes[1 + i] = (x, 2.0)
        nodes[11 + i] = (x, -2.0)
    ways = {20 + i: [1 + i, 2 + i] for i in range(3)} | {30 + i: [11 + i, 12 + i] for i in range(3)}
    lanelets = {100 + i: {"left": 20 + i, "right": 30 + i} for i in range(3)}
    lmap = load_lanelet_map(_write(tmp_path, _osm(nodes, ways, lanelets)))
    x = np.arange(1.0, 41.0, 2.0)
    pts = np.column_stack([x, np.zeros_like(x)])
    moving = np.ones(len(x), dtype=bool)
    assert route_of_track(lmap, pts, np.zeros(len(x)), moving, repair=False) == (100, 102)
    assert route_of_track(lmap, pts, np.zeros(len(x)), moving) == (100, 101, 102)


def test_points_over_a_grid_of_100_lanelets_match_the_cell_they_are_in(tmp_path: Path) -> None:
    # (speed is benchmarked in benchmarks/bench_ingest.py --maps, not timed here)
    # A 10 x 10 grid of 20 m lanelets, all eastbound, covering 200 m x 40 m.
    nodes: dict[int, tuple[float, float]] = {}
    ways: dict[int, list[int]] = {}
    lanelets: dict[int, dict[str, int]] = {}
    for row in range(11):
        for col in range(11):
            nodes[1000 + row * 100 + col] = (20.0 * col, 4.0 * row)
    for row in range(11):
        for col in range(10):
            way = 10_000 + row * 100 + col
            ways[way] = [1000 + row * 100 + col, 1000 + row * 100 + col + 1]
    for row in range(10):
        for col in range(10):
            lanelets[50_000 + row * 100 + col] = {
                "left": 10_000 + (row + 1) * 100 + col,
                "right": 10_000 + row * 100 + col,
            }
    lmap = load_lanelet_map(_write(tmp_path, _osm(nodes, ways, lanelets)))
    assert len(lmap.lanelets) == 100
    rng = np.random.default_rng(2)
    pts = np.column_stack([rng.uniform(-5, 205, 200_000), rng.uniform(-2, 42, 200_000)])
    idx = match_points_to_lanelets(lmap, pts, rng.uniform(-0.5, 0.5, 200_000))
    inside = (pts[:, 0] > 0) & (pts[:, 0] < 200) & (pts[:, 1] > 0) & (pts[:, 1] < 40)
    np.testing.assert_array_equal(idx >= 0, inside)
    # The matched lanelet is the grid cell the point is in.
    cell = (pts[inside, 1] // 4).astype(int) * 100 + (pts[inside, 0] // 20).astype(int)
    got = np.array([lmap.lanelets[i].lanelet_id - 50_000 for i in idx[inside]])
    assert np.mean(got == cell) > 0.999  # points on a shared edge may go either way


# ---------------------------------------------------------------------------- broken maps


def test_an_entity_expansion_bomb_is_refused_at_once(tmp_path: Path) -> None:
    entities = ['<!ENTITY lol0 "lol">'] + [
        f'<!ENTITY lol{i} "{("&lol" + str(i - 1) + ";") * 10}">' for i in range(1, 10)
    ]
    text = (
        '<?xml version="1.0"?>\n<!DOCTYPE osm [\n'
        + "\n".join(entities)
        + '\n]>\n<osm version="0.6"><node id="1" lat="0" lon="0"><tag k="x" v="&lol9;"/></node>'
        "</osm>\n"
    )
    path = _write(tmp_path, text)
    # refused at the first declaration (line 3), before any entity is expanded (lol9 would
    # be 3 GB of text): the place proves it without timing the refusal
    with pytest.raises(MapError) as info:
        load_lanelet_map(path)
    assert "entity" in str(info.value)
    assert info.value.place == "line 3"
    assert info.value.path == str(path)


def test_an_external_entity_is_refused(tmp_path: Path) -> None:
    text = (
        '<?xml version="1.0"?>\n<!DOCTYPE osm [<!ENTITY xxe SYSTEM "file:///etc/passwd">]>\n'
        '<osm version="0.6"><node id="1" lat="0" lon="0"><tag k="x" v="&xxe;"/></node></osm>\n'
    )
    with pytest.raises(MapError, match="entity"):
        load_lanelet_map(_write(tmp_path, text))


def test_a_parameter_entity_is_refused(tmp_path: Path) -> None:
    text = (
        '<?xml version="1.0"?>\n<!DOCTYPE osm [<!ENTITY % ext SYSTEM "http://example.com/x">'
        ' %ext;]>\n<osm version="0.6"></osm>\n'
    )
    with pytest.raises(MapError, match="entity"):
        load_lanelet_map(_write(tmp_path, text))


def test_an_entity_left_undefined_behind_an_external_dtd_is_refused(tmp_path: Path) -> None:
    text = (
        '<?xml version="1.0"?>\n<!DOCTYPE osm SYSTEM "http://example.com/osm.dtd">\n'
        '<osm version="0.6">&ext;</osm>\n'
    )
    with pytest.raises(MapError, match="entity"):
        load_lanelet_map(_write(tmp_path, text))


def test_malformed_xml_names_the_line(tmp_path: Path) -> None:
    text = '<?xml version="1.0"?>\n<osm version="0.6">\n  <node id="1" lat="0" lon="0">\n</osm>\n'
    with pytest.raises(MapError) as info:
        load_lanelet_map(_write(tmp_path, text))
    assert info.value.place == "line 4"
    assert "malformed XML" in info.value.problem and "mismatched tag" in info.value.problem


def test_an_empty_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="empty"):
        load_lanelet_map(_write(tmp_path, ""))


def test_a_missing_file_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="cannot read"):
        load_lanelet_map(tmp_path / "nope.osm")


def test_an_xml_file_that_is_not_osm_is_refused(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="expected <osm>"):
        load_lanelet_map(_write(tmp_path, '<?xml version="1.0"?>\n<svg></svg>\n'))


def test_a_map_without_lanelets_is_refused(tmp_path: Path) -> None:
    text = _osm({1: (0.0, 0.0), 2: (1.0, 0.0)}, {10: [1, 2]}, {})
    with pytest.raises(MapError, match="no usable lanelet"):
        load_lanelet_map(_write(tmp_path, text))


def test_a_way_with_a_missing_node_is_skipped_with_a_warning(tmp_path: Path) -> None:
    text = _two_lane_road(tmp_path).read_text().replace('<nd ref="27" />', '<nd ref="999" />')
    path = _write(tmp_path, text, "dangling_node.osm")
    lmap = load_lanelet_map(path)
    # Way 203 is dropped, so lanelet 101 (which uses it) goes too; lanelet 100 stays.
    assert [ll.lanelet_id for ll in lmap.lanelets] == [100]
    way_warnings = [w for w in lmap.warnings if ": way 203" in w]
    assert len(way_warnings) == 1
    assert str(path) in way_warnings[0] and "missing node 999" in way_warnings[0]
    assert any("relation 101" in w and "way 203" in w for w in lmap.warnings)


def test_a_lanelet_with_a_missing_way_is_skipped_with_a_warning(tmp_path: Path) -> None:
    text = (
        _two_lane_road(tmp_path)
        .read_text()
        .replace('ref="200" role="left"', 'ref="777" role="left"')
    )
    path = _write(tmp_path, text, "dangling_way.osm")
    lmap = load_lanelet_map(path)
    assert [ll.lanelet_id for ll in lmap.lanelets] == [101]
    assert len(lmap.warnings) == 1
    assert str(path) in lmap.warnings[0]
    assert "relation 100" in lmap.warnings[0] and "missing way 777" in lmap.warnings[0]


def test_a_lanelet_without_a_right_bound_is_skipped_with_a_warning(tmp_path: Path) -> None:
    text = _two_lane_road(tmp_path).read_text()
    text = text.replace('    <member type="way" ref="203" role="right" />\n', "")
    lmap = load_lanelet_map(_write(tmp_path, text, "no_right.osm"))
    assert [ll.lanelet_id for ll in lmap.lanelets] == [100]
    assert len(lmap.warnings) == 1
    assert "relation 101" in lmap.warnings[0] and "no right bound" in lmap.warnings[0]


# ---------------------------------------------------------------------------- real maps


def _real_paths(name: str) -> tuple[Path, Path]:
    osm = DATA / "maps" / f"{name}.osm"
    csv = DATA / "recorded_trackfiles" / name / RECORDINGS[name]
    if not osm.is_file() or not csv.is_file():
        pytest.skip(f"INTERACTION sample data not found under {DATA} (needs {osm.name})")
    return osm, csv


def _moving_points(csv: Path):
    pd = pytest.importorskip("pandas")
    df = pd.read_csv(csv)
    df = df[np.hypot(df["vx"], df["vy"]) > 1.0]
    return df


@pytest.fixture(scope="module", params=sorted(RECORDINGS))
def real(request: pytest.FixtureRequest):
    osm, csv = _real_paths(request.param)
    return request.param, load_lanelet_map(osm), _moving_points(csv)


@pytest.mark.real_data
def test_real_maps_load_without_warnings(real) -> None:
    name, lmap, _ = real
    assert len(lmap.lanelets) > 40, name
    assert lmap.warnings == ()
    assert any(ll.reoriented for ll in lmap.lanelets)
    assert sum(len(v) for v in lmap.successors.values()) >= len(lmap.lanelets) // 2


@pytest.mark.real_data
def test_real_maps_have_the_left_bound_on_the_left_of_every_centreline(real) -> None:
    _, lmap, _ = real
    for ll in lmap.lanelets:
        _, left = project_onto_polyline(ll.left_xy, ll.centerline_xy)
        _, right = project_onto_polyline(ll.right_xy, ll.centerline_xy)
        # Bounds may touch the centreline at a tapered end; elsewhere they keep their side.
        assert np.all(left >= -1e-6) and np.median(left) > 0.3, ll.lanelet_id
        assert np.all(right <= 1e-6) and np.median(right) < -0.3, ll.lanelet_id


@pytest.mark.real_data
def test_real_tracks_drive_inside_lanelets_and_along_them(real) -> None:
    name, lmap, df = real
    pts = df[["x", "y"]].to_numpy()
    heading = df["psi_rad"].to_numpy()
    idx = match_points_to_lanelets(lmap, pts, heading)
    inside = idx >= 0
    assert inside.mean() >= 0.90, name
    along = np.zeros(len(pts), dtype=bool)
    for i, ll in enumerate(lmap.lanelets):
        sel = np.flatnonzero(idx == i)
        if len(sel):
            _, _, seg = project_onto_polyline_segments(pts[sel], ll.centerline_xy)
            diff = np.abs(wrap_angle(heading[sel] - ll.segment_heading_rad[seg]))
            along[sel] = diff < np.radians(45.0)
    assert along[inside].mean() >= 0.90, name


@pytest.mark.real_data
def test_real_track_routes_follow_the_tracks(real) -> None:
    name, lmap, df = real
    # The roundabout's lanelets are up to 18 m wide (the ring and the flared entries are one
    # lanelet each), so vehicles legitimately drive several metres off the centreline there;
    # at the intersection some turning vehicles cut into the oncoming lane.
    per_track, pooled = {
        "DR_USA_Roundabout_FT": (0.5, 0.7),
        "DR_USA_Intersection_EP0": (0.8, 0.95),
    }[name]
    within: list[np.ndarray] = []
    for number, (track_id, g) in enumerate(df.groupby("track_id")):
        pts = g[["x", "y"]].to_numpy()
        moving = np.ones(len(g), dtype=bool)
        route = route_of_track(lmap, pts, g["psi_rad"].to_numpy(), moving)
        if number < 8:
            assert route, (name, track_id)
            assert len(set(route)) == len(route), (name, track_id)  # no lanelet twice
        if not route:
            continue
        _, offset = project_onto_polyline(pts, reference_path_xy(lmap, route))
        near = np.abs(offset) < 2.0
        if number < 8 and len(g) >= 20:
            assert near.mean() >= per_track, (name, track_id)
        within.append(near)
    assert np.concatenate(within).mean() >= pooled, name


def test_projection_onto_many_route_centrelines_equals_one_at_a_time() -> None:
    """The batched projection ingest uses gives the one-polyline results bit for bit, on the
    FT map's routes (with repeated vertices and points on vertices)."""
    from bayesbrt_cli.interaction.geometry import project_onto_polylines

    path = DATA / "maps" / "DR_USA_Roundabout_FT.osm"
    if not path.is_file():
        pytest.skip("FT map not available")
    lmap = load_lanelet_map(path)
    rng = np.random.default_rng(0)
    lines = []
    for ll in lmap.lanelets[:30]:
        route = [ll.lanelet_id, *lmap.successors.get(ll.lanelet_id, ())[:1]]
        lines.append(reference_path_xy(lmap, route))
    lines.append(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))  # a zero-length segment
    which = rng.integers(0, len(lines), 4000)
    on = np.array([lines[w][rng.integers(len(lines[w]))] for w in which])
    pts = on + rng.normal(0, 3, on.shape) * (rng.random((len(on), 1)) < 0.8)
    arc, lateral, seg = project_onto_polylines(pts, which, lines)
    for w, line in enumerate(lines):
        m = which == w
        want = project_onto_polyline_segments(pts[m], line)
        np.testing.assert_array_equal(arc[m], want[0])
        np.testing.assert_array_equal(lateral[m], want[1])
        np.testing.assert_array_equal(seg[m], want[2])


# ---------------------------------------------------------------------------- raster index


def _raster_and_brute_force(lmap: LaneletMap, pts: np.ndarray, heading: np.ndarray):
    from bayesbrt_cli.interaction.lanelet_map import match_brute_force, match_with_heading

    assert lmap.raster is not None  # built now: match_with_heading uses it, even on its first call
    return match_with_heading(lmap, pts, heading), match_brute_force(lmap, pts, heading)


def _probe_points(lmap: LaneletMap, rng: np.random.Generator, n: int) -> np.ndarray:
    """Random points over the map and 5 m around it, every outline vertex, random points
    on every outline edge, points a rounding error off edges, NaN and far away points."""
    polys = [ll.polygon_xy for ll in lmap.lanelets]
    lo = np.min([p.min(axis=0) for p in polys], axis=0) - 5.0
    hi = np.max([p.max(axis=0) for p in polys], axis=0) + 5.0
    uniform = rng.uniform(lo, hi, (n, 2))
    verts = np.concatenate(polys)
    on_edges = []
    for p in polys:
        q = np.roll(p, -1, axis=0)
        for t in (rng.uniform(0, 1, (len(p), 1)), np.full((len(p), 1), 0.5)):
            on_edges.append(p + t * (q - p))
    on_edges = np.concatenate(on_edges)
    nudged = on_edges + rng.choice([-1e-12, 0.0, 1e-12], on_edges.shape)
    special = np.array([[np.nan, 0.0], [0.0, np.nan], [1e9, 1e9], [-1e9, 3.0]])
    return np.concatenate([uniform, verts, on_edges, nudged, special])


def test_the_raster_index_matches_exactly_like_the_brute_force(tmp_path: Path) -> None:
    # overlapping lanelets (the same strip both ways, one two-way), a grid of lanelets with
    # shared edges, a slanted and a concave one
    nodes = {1: (0.0, 2.0), 2: (10.0, 2.0), 3: (0.0, -2.0), 4: (10.0, -2.0)}
    nodes |= {5: (10.0, 2.0 + 1e-9), 6: (23.3, 7.1), 7: (10.0, -2.0), 8: (25.1, 1.7)}
    nodes |= {9: (25.1, 1.7), 10: (30.0, 9.0), 11: (35.0, 1.0), 12: (25.1, -3.0), 13: (35.0, -3)}
    ways = {10: [1, 2], 11: [3, 4], 12: [5, 6], 13: [7, 8], 14: [6, 10, 11], 15: [8, 12, 13]}
    lanelets = {
        7: {"left": 10, "right": 11},
        8: {"left": 11, "right": 10},
        9: {"left": 12, "right": 13},
        10: {"left": 14, "right": 15},
    }
    text = _osm(nodes, ways, lanelets).replace(
        '<relation id="8">', '<relation id="8">\n    <tag k="one_way" v="no" />', 1
    )
    lmap = load_lanelet_map(_write(tmp_path, text))
    rng = np.random.default_rng(5)
    pts = _probe_points(lmap, rng, 20_000)
    heading = rng.uniform(-4, 4, len(pts))
    heading[::5] = np.nan
    (idx, diff), (want_idx, want_diff) = _raster_and_brute_force(lmap, pts, heading)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(diff, want_diff)
    assert (idx >= 0).mean() > 0.15 and (idx < 0).any()


def test_the_raster_passes_on_two_threads_match_the_same(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.interaction import lanelet_map

    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    rng = np.random.default_rng(7)
    pts = _probe_points(lmap, rng, 20_000)
    heading = rng.uniform(-4, 4, len(pts))
    (want_idx, want_diff), _ = _raster_and_brute_force(lmap, pts, heading)
    monkeypatch.setattr(lanelet_map, "_MATCH_POINTS_PER_PASS", 1_000)  # many passes
    idx, diff = lanelet_map.match_with_heading(lmap, pts, heading, n_threads=2)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(diff, want_diff)


@pytest.mark.parametrize("cell_m", [0.1, 0.25, 1.0, 3.0])
def test_the_raster_index_is_exact_at_any_cell_size(tmp_path: Path, cell_m: float) -> None:
    from bayesbrt_cli.interaction.lanelet_map import LaneletRaster

    lmap = load_lanelet_map(_two_lane_road(tmp_path))
    lmap.__dict__["raster"] = LaneletRaster.of(lmap.lanelets, cell_m)  # the cached property
    rng = np.random.default_rng(int(cell_m * 10))
    pts = _probe_points(lmap, rng, 5_000)
    heading = rng.uniform(-4, 4, len(pts))
    (idx, diff), (want_idx, want_diff) = _raster_and_brute_force(lmap, pts, heading)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(diff, want_diff)


@pytest.mark.real_data
def test_the_raster_index_matches_exactly_like_the_brute_force_on_real_maps(real) -> None:
    _, lmap, df = real
    rng = np.random.default_rng(11)
    pts = np.concatenate([df[["x", "y"]].to_numpy(), _probe_points(lmap, rng, 100_000)])
    heading = np.concatenate([df["psi_rad"].to_numpy(), rng.uniform(-4, 4, len(pts) - len(df))])
    (idx, diff), (want_idx, want_diff) = _raster_and_brute_force(lmap, pts, heading)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(diff, want_diff)
