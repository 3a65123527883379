"""Behaviour of the planar geometry helpers (projection, resampling, polygons, angles)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrt_cli.interaction.geometry import (
    points_in_polygon,
    polygon_signed_area,
    polyline_arc_length,
    project_onto_polyline,
    project_onto_polyline_segments,
    resample_polyline,
    resample_polyline_to_count,
    wrap_angle,
)

# ---------------------------------------------------------------------------- arc length


def test_arc_length_accumulates_segment_lengths_from_zero() -> None:
    line = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0], [0.0, 10.0]])
    np.testing.assert_allclose(polyline_arc_length(line), [0.0, 5.0, 11.0, 14.0])


def test_arc_length_of_a_densely_sampled_circle_approaches_its_circumference() -> None:
    theta = np.linspace(0.0, 2 * np.pi, 4001)
    circle = 7.0 * np.column_stack([np.cos(theta), np.sin(theta)])
    assert polyline_arc_length(circle)[-1] == pytest.approx(2 * np.pi * 7.0, rel=1e-6)


# ---------------------------------------------------------------------------- resampling


def test_resampling_keeps_both_ends_and_never_exceeds_the_spacing() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.5]])
    out = resample_polyline(line, 1.0)
    np.testing.assert_allclose(out[0], line[0])
    np.testing.assert_allclose(out[-1], line[-1])
    along, _ = project_onto_polyline(out, line)
    steps = np.diff(along)
    assert steps.max() <= 1.0 + 1e-9
    np.testing.assert_allclose(steps, 13.5 / (len(out) - 1))  # equal steps along the polyline


def test_resampled_vertices_lie_on_the_original_polyline() -> None:
    line = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    out = resample_polyline(line, 0.3)
    _, offset = project_onto_polyline(out, line)
    np.testing.assert_allclose(offset, 0.0, atol=1e-9)


def test_resampling_to_a_count_ignores_repeated_vertices() -> None:
    line = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    out = resample_polyline_to_count(line, 5)
    np.testing.assert_allclose(out[:, 0], [0.0, 0.5, 1.0, 1.5, 2.0])


def test_resampling_rejects_a_non_positive_spacing() -> None:
    with pytest.raises(ValueError, match="spacing"):
        resample_polyline(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.0)


# ---------------------------------------------------------------------------- projection


def test_projection_onto_a_straight_line_gives_distance_along_and_signed_offset() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    arc, offset = project_onto_polyline(np.array([[3.0, 2.0], [7.5, -1.25]]), line)
    np.testing.assert_allclose(arc, [3.0, 7.5])
    np.testing.assert_allclose(offset, [2.0, -1.25])


def test_left_of_the_direction_of_travel_is_positive_whatever_the_direction() -> None:
    # Travelling north, the west side (x < 0) is on the left.
    north = np.array([[0.0, 0.0], [0.0, 10.0]])
    _, offset = project_onto_polyline(np.array([[-1.0, 5.0], [1.0, 5.0]]), north)
    np.testing.assert_allclose(offset, [1.0, -1.0])
    # The same points against the reversed polyline swap sides.
    _, offset_rev = project_onto_polyline(np.array([[-1.0, 5.0], [1.0, 5.0]]), north[::-1])
    np.testing.assert_allclose(offset_rev, [-1.0, 1.0])


def test_points_beyond_the_ends_are_clamped_to_the_end_vertices() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    arc, offset = project_onto_polyline(np.array([[13.0, 4.0], [-6.0, -8.0]]), line)
    np.testing.assert_allclose(arc, [10.0, 0.0])
    np.testing.assert_allclose(np.abs(offset), [5.0, 10.0])
    np.testing.assert_allclose(np.sign(offset), [1.0, -1.0])


def test_projection_finds_the_nearest_point_on_a_segment_not_just_a_vertex() -> None:
    # Vertices far from the point; the closest point is mid-segment.
    line = np.array([[-100.0, 0.0], [100.0, 0.0], [100.0, 50.0]])
    arc, offset = project_onto_polyline(np.array([[0.0, 1.0]]), line)
    assert arc[0] == pytest.approx(100.0)
    assert offset[0] == pytest.approx(1.0)


def test_projection_onto_a_circular_arc_matches_the_analytic_arc_length_and_offset() -> None:
    radius = 30.0
    theta = np.linspace(0.0, np.pi / 2, 5001)  # counter-clockwise quarter circle
    arc_line = radius * np.column_stack([np.cos(theta), np.sin(theta)])
    rng = np.random.default_rng(1)
    angles = rng.uniform(0.05, np.pi / 2 - 0.05, 200)
    radii = rng.uniform(20.0, 40.0, 200)
    points = radii[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    arc, offset = project_onto_polyline(points, arc_line)
    # Travelling counter-clockwise, the centre of the circle is on the left.
    np.testing.assert_allclose(offset, radius - radii, atol=1e-3)
    # Off the circle, the foot on a chord (9.4 mm long) drifts from the radial foot by up to
    # half a chord times |r - R| / r, i.e. below 2.4 mm here.
    np.testing.assert_allclose(arc, radius * angles, atol=2.5e-3)


def test_projection_reports_the_segment_holding_the_foot_point() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    _, _, seg = project_onto_polyline_segments(np.array([[5.0, 1.0], [9.0, 6.0]]), line)
    assert seg.tolist() == [0, 1]


def test_projection_onto_a_single_vertex_gives_the_distance_to_it() -> None:
    arc, offset = project_onto_polyline(np.array([[3.0, 4.0]]), np.array([[0.0, 0.0]]))
    assert arc[0] == 0.0
    assert offset[0] == pytest.approx(5.0)


def test_projection_of_no_points_is_empty() -> None:
    arc, offset = project_onto_polyline(np.zeros((0, 2)), np.array([[0.0, 0.0], [1.0, 0.0]]))
    assert arc.size == 0 and offset.size == 0


_coord = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
_point = st.tuples(_coord, _coord)


def _densify(line: np.ndarray, per_segment: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, per_segment + 1)[:, None]
    pieces = [a + t * (b - a) for a, b in zip(line[:-1], line[1:], strict=True)]
    return np.vstack(pieces)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(_point, min_size=2, max_size=8),
    st.lists(_point, min_size=1, max_size=20),
)
def test_offset_magnitude_equals_the_brute_force_distance_to_the_polyline(
    vertices: list[tuple[float, float]], points: list[tuple[float, float]]
) -> None:
    line = np.array(vertices)
    pts = np.array(points)
    per_segment = 400
    dense = _densify(line, per_segment)
    brute = np.sqrt(((pts[:, None, :] - dense[None, :, :]) ** 2).sum(-1)).min(axis=1)
    _, offset = project_onto_polyline(pts, line)
    longest = np.hypot(*np.diff(line, axis=0).T).max()
    # The densified vertices are at most longest/per_segment apart, so the brute-force
    # distance overestimates by at most half of that.
    assert np.all(np.abs(offset) <= brute + 1e-9)
    assert np.all(brute - np.abs(offset) <= longest / per_segment / 2 + 1e-9)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(_point, min_size=2, max_size=8),
    st.lists(_point, min_size=1, max_size=20),
)
def test_the_foot_point_at_the_returned_arc_length_is_as_far_away_as_the_offset(
    vertices: list[tuple[float, float]], points: list[tuple[float, float]]
) -> None:
    line = np.array(vertices)
    pts = np.array(points)
    arc, offset = project_onto_polyline(pts, line)
    s = polyline_arc_length(line)
    assert np.all((arc >= 0.0) & (arc <= s[-1] + 1e-9))
    _, _, seg = project_onto_polyline_segments(pts, line)
    seg_len = np.diff(s)[seg]
    t = np.divide(arc - s[seg], seg_len, out=np.zeros_like(arc), where=seg_len > 0)
    foot = line[seg] + t[:, None] * (line[seg + 1] - line[seg])
    np.testing.assert_allclose(np.hypot(*(pts - foot).T), np.abs(offset), atol=1e-7)


# ---------------------------------------------------------------------------- polygons


def test_points_in_a_square_are_inside_and_points_outside_are_not() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    pts = np.array([[1.0, 1.0], [0.1, 1.9], [2.1, 1.0], [-0.1, 1.0], [1.0, 2.5], [1.0, -3.0]])
    assert points_in_polygon(pts, square).tolist() == [True, True, False, False, False, False]


def test_points_in_a_concave_polygon_respect_its_notch() -> None:
    # An L shape: the square [0,2]x[0,2] without its top-right quarter.
    ell = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [1.0, 1.0], [1.0, 2.0], [0.0, 2.0]])
    pts = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5]])
    assert points_in_polygon(pts, ell).tolist() == [True, True, True, False]


def test_points_in_a_regular_polygon_match_the_disc_it_approximates() -> None:
    radius = 10.0
    theta = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    disc = np.column_stack([5 + radius * np.cos(theta), -3 + radius * np.sin(theta)])
    rng = np.random.default_rng(7)
    pts = rng.uniform(-15.0, 25.0, (20_000, 2))
    r = np.hypot(pts[:, 0] - 5, pts[:, 1] + 3)
    clear = np.abs(r - radius) > 1e-3  # the 2000-gon is within 1.3e-4 m of the circle
    inside = points_in_polygon(pts, disc)
    np.testing.assert_array_equal(inside[clear], (r < radius)[clear])


def test_the_even_odd_rule_leaves_the_hole_of_a_doubly_wound_outline_empty() -> None:
    # Outer square then inner square traversed as one ring: the inner part is a hole.
    ring = np.array(
        [[0, 0], [10, 0], [10, 10], [0, 10], [0, 0], [3, 3], [3, 7], [7, 7], [7, 3], [3, 3]],
        dtype=float,
    )
    pts = np.array([[1.0, 5.0], [5.0, 5.0]])
    assert points_in_polygon(pts, ring).tolist() == [True, False]


def test_a_closing_vertex_repeated_at_the_end_changes_nothing() -> None:
    tri = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])
    pts = np.random.default_rng(3).uniform(-1.0, 5.0, (500, 2))
    closed = np.vstack([tri, tri[:1]])
    np.testing.assert_array_equal(points_in_polygon(pts, tri), points_in_polygon(pts, closed))


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-100, 100),
    st.floats(-100, 100),
    st.floats(0.5, 50),
    st.floats(0.5, 50),
    st.lists(_point, min_size=1, max_size=30),
)
def test_points_in_an_axis_aligned_rectangle_match_the_coordinate_test(
    x0: float, y0: float, w: float, h: float, points: list[tuple[float, float]]
) -> None:
    rect = np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]])
    pts = np.array(points)
    expected = (pts[:, 0] > x0) & (pts[:, 0] < x0 + w) & (pts[:, 1] > y0) & (pts[:, 1] < y0 + h)
    on_edge = (
        np.isclose(pts[:, 0], x0)
        | np.isclose(pts[:, 0], x0 + w)
        | np.isclose(pts[:, 1], y0)
        | np.isclose(pts[:, 1], y0 + h)
    )
    got = points_in_polygon(pts, rect)
    np.testing.assert_array_equal(got[~on_edge], expected[~on_edge])


def test_signed_area_is_positive_counter_clockwise_and_negative_clockwise() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0], [0.0, 3.0]])
    assert polygon_signed_area(square) == pytest.approx(6.0)
    assert polygon_signed_area(square[::-1]) == pytest.approx(-6.0)


# ---------------------------------------------------------------------------- angles


def test_wrap_angle_maps_pi_to_minus_pi_and_keeps_small_angles() -> None:
    assert wrap_angle(np.pi) == pytest.approx(-np.pi)
    assert wrap_angle(0.25) == pytest.approx(0.25)
    assert wrap_angle(-0.25) == pytest.approx(-0.25)
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    np.testing.assert_allclose(wrap_angle(np.array([7.0, -7.0])), [7 - 2 * np.pi, 2 * np.pi - 7])


def test_wrap_angle_keeps_nan() -> None:
    assert math.isnan(wrap_angle(float("nan")))


@settings(deadline=None)  # like the others here: no wall-clock limit on a busy CI host
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrapped_angles_lie_in_the_half_open_interval_and_point_the_same_way(a: float) -> None:
    w = wrap_angle(a)
    assert -np.pi <= w < np.pi
    assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-9)
    assert math.sin(w) == pytest.approx(math.sin(a), abs=1e-9)


# ---------------------------------------------------------------------------- polyline grids


def _loop_and_wiggle_lines(rng: np.random.Generator) -> list[np.ndarray]:
    """Polylines a grid must get right: a 1 m-spaced arc that comes back near its start
    (long candidate ranges), a noisy zig-zag, a line with repeated vertices and a
    zero-length segment, a two-vertex line, a line far from the origin."""
    a = np.linspace(0.0, 1.9 * np.pi, 120)
    arc = np.column_stack([20 * np.cos(a), 20 * np.sin(a)])
    zig = np.cumsum(rng.normal(0, 1.0, (80, 2)) + [0.8, 0.0], axis=0)
    rep = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    two = np.array([[-5.0, 7.0], [5.0, 9.0]])
    far = arc + [1000.0, -950.0]
    return [arc, zig, rep, two, far]


@pytest.mark.parametrize("cell_m, corridor_m", [(1.0, 5.0), (0.5, 2.0), (2.0, 1.0)])
def test_projection_through_polyline_grids_equals_the_block_search(
    cell_m: float, corridor_m: float
) -> None:
    from bayesbrt_cli.interaction.geometry import PolylineGrid, project_onto_polylines

    rng = np.random.default_rng(int(10 * cell_m))
    lines = _loop_and_wiggle_lines(rng)
    grids = [PolylineGrid.of(line, cell_m, corridor_m) for line in lines]
    grids[3] = None  # a polyline without a grid
    which = rng.integers(0, len(lines), 30_000)
    on = np.array([lines[w][rng.integers(len(lines[w]))] for w in which])
    spread = rng.choice([0.0, 0.5, 2.0, 8.0], (len(on), 1))  # on vertices, near, far
    pts = on + rng.normal(0, 1, on.shape) * spread
    got = project_onto_polylines(pts, which, lines, grids)
    want = project_onto_polylines(pts, which, lines)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    for w, line in enumerate(lines):
        m = which == w
        one = project_onto_polyline_segments(pts[m], line)
        for g, o in zip(got, one, strict=True):
            np.testing.assert_array_equal(g[m], o)


def test_a_polyline_grid_keeps_only_its_corridor() -> None:
    from bayesbrt_cli.interaction.geometry import PolylineGrid

    line = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    grid = PolylineGrid.of(line, cell_m=1.0, corridor_m=2.0)
    cy = (grid.keys & ((1 << 21) - 1)) - (1 << 20)
    assert grid.keys.size and np.all(np.abs(cy + 0.5) <= 2.0 + 1e-9)
    assert np.all(np.diff(grid.keys) > 0)
    assert np.all((grid.seg_lo >= 0) & (grid.seg_lo + grid.seg_n <= 2))


def test_world_to_relative_puts_the_human_in_the_robot_frame() -> None:
    """Analytic cases: ahead, to the left, behind; the relative heading wraps; arrays and
    scalars give the same numbers (ingest's frames and the closed loop read this one)."""
    from bayesbrt_cli.interaction.geometry import world_to_relative

    # robot at (1, 2) facing +y; human 5 m ahead of it, 3 m to its left, heading -x
    px, py, psi, v_r, v_h = world_to_relative(1.0, 2.0, math.pi / 2, 6.0, -2.0, 7.0, math.pi, 4.0)
    assert px == pytest.approx(5.0, abs=1e-12) and py == pytest.approx(3.0, abs=1e-12)
    assert psi == pytest.approx(math.pi / 2) and (v_r, v_h) == (6.0, 4.0)
    # a heading difference past pi wraps into [-pi, pi)
    assert world_to_relative(0, 0, -3.0, 0, 1, 0, 3.0, 0)[2] == pytest.approx(6.0 - 2 * math.pi)
    rng = np.random.default_rng(0)
    states = rng.uniform(-10, 10, (8, 50))
    many = world_to_relative(*states)
    for k in range(50):
        one = world_to_relative(*states[:, k])
        np.testing.assert_array_equal([m[k] for m in many], one)
