"""Planar polyline and polygon geometry, pure numpy (no I/O, no pandas).

All coordinates are local Cartesian metres (x east, y north for the INTERACTION maps);
angles are radians, counter-clockwise from +x. Arrays of points have shape ``(N, 2)``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "polyline_arc_length",
    "resample_polyline",
    "resample_polyline_to_count",
    "project_onto_polyline",
    "project_onto_polyline_segments",
    "points_in_polygon",
    "polygon_signed_area",
    "wrap_angle",
]

# Upper bound on the number of (point, segment) pairs evaluated at once by the projection.
# Each pair costs a handful of float64 temporaries; 32k pairs keeps each of them at 256 kB,
# small enough to stay in the CPU cache (measured faster than large chunks) and far below
# any memory concern.
_PAIRS_PER_CHUNK = 32_768


def _as_points(values: ArrayLike, name: str) -> NDArray[np.float64]:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    return arr


def polyline_arc_length(polyline_xy: ArrayLike) -> NDArray[np.float64]:
    """Cumulative arc length along a polyline.

    Args:
        polyline_xy: ``(M, 2)`` vertices in metres, in travel order.

    Returns:
        ``(M,)`` arc length in metres from the first vertex to each vertex; ``[0]`` is 0 and
        ``[-1]`` is the total length. Empty input gives an empty array.
    """
    pts = _as_points(polyline_xy, "polyline_xy")
    out = np.zeros(len(pts), dtype=np.float64)
    if len(pts) > 1:
        seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        np.cumsum(seg, out=out[1:])
    return out


def _drop_repeated_vertices(pts: NDArray[np.float64]) -> NDArray[np.float64]:
    """Remove consecutive duplicate vertices (zero-length segments)."""
    if len(pts) < 2:
        return pts
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.any(pts[1:] != pts[:-1], axis=1)
    return pts[keep]


def resample_polyline_to_count(polyline_xy: ArrayLike, n_points: int) -> NDArray[np.float64]:
    """Resample a polyline to ``n_points`` vertices equally spaced in arc length.

    The first and last vertices are kept exactly. A polyline of zero length (or a single
    vertex) gives ``n_points`` copies of its first vertex.

    Args:
        polyline_xy: ``(M, 2)`` vertices in metres, ``M >= 1``.
        n_points: number of output vertices, ``>= 2``.

    Returns:
        ``(n_points, 2)`` vertices in metres.
    """
    pts = _drop_repeated_vertices(_as_points(polyline_xy, "polyline_xy"))
    if len(pts) == 0:
        raise ValueError("cannot resample an empty polyline")
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    if len(pts) == 1:
        return np.repeat(pts, n_points, axis=0)
    s = polyline_arc_length(pts)
    targets = np.linspace(0.0, s[-1], n_points)
    out = np.column_stack([np.interp(targets, s, pts[:, 0]), np.interp(targets, s, pts[:, 1])])
    out[0] = pts[0]
    out[-1] = pts[-1]
    return out


def resample_polyline(polyline_xy: ArrayLike, spacing_m: float) -> NDArray[np.float64]:
    """Resample a polyline to vertices equally spaced in arc length, at most ``spacing_m`` apart.

    The spacing actually used is ``length / (K - 1)`` with ``K = max(2, ceil(length /
    spacing_m) + 1)``, so both ends are kept exactly and no gap exceeds ``spacing_m``.

    Args:
        polyline_xy: ``(M, 2)`` vertices in metres, ``M >= 1``.
        spacing_m: largest allowed distance between consecutive output vertices, metres, > 0.

    Returns:
        ``(K, 2)`` vertices in metres.
    """
    if not spacing_m > 0 or not math.isfinite(spacing_m):
        raise ValueError(f"spacing_m must be a positive finite number, got {spacing_m}")
    pts = _as_points(polyline_xy, "polyline_xy")
    length = float(polyline_arc_length(pts)[-1]) if len(pts) else 0.0
    n_points = max(2, math.ceil(length / spacing_m - 1e-9) + 1)
    return resample_polyline_to_count(pts, n_points)


def project_onto_polyline_segments(
    points_xy: ArrayLike, polyline_xy: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Like :func:`project_onto_polyline`, and also returns the index of the nearest segment.

    Returns:
        ``(arc_length_m (N,), lateral_offset_m (N,), segment_index (N,))``; segment ``j`` runs
        from vertex ``j`` to vertex ``j + 1`` (always 0 for a single-vertex polyline).
    """
    pts = _as_points(points_xy, "points_xy")
    line = _as_points(polyline_xy, "polyline_xy")
    n = len(pts)
    if len(line) == 0:
        raise ValueError("cannot project onto an empty polyline")
    arc = np.empty(n, dtype=np.float64)
    offset = np.empty(n, dtype=np.float64)
    seg_index = np.zeros(n, dtype=np.intp)
    if n == 0:
        return arc, offset, seg_index
    if len(line) == 1:
        arc[:] = 0.0
        offset[:] = np.hypot(pts[:, 0] - line[0, 0], pts[:, 1] - line[0, 1])
        return arc, offset, seg_index

    # Work relative to the polyline's first vertex: keeps the numbers small (better rounding).
    origin = line[0].copy()
    line = line - origin
    pts = pts - origin
    ax, ay = line[:-1, 0], line[:-1, 1]
    dx, dy = np.diff(line[:, 0]), np.diff(line[:, 1])
    seg_len2 = dx * dx + dy * dy
    # segments shorter than a picometre are points (1 / len^2 would overflow to inf)
    inv_len2 = np.divide(1.0, seg_len2, out=np.zeros_like(seg_len2), where=seg_len2 > 1e-24)
    seg_len = np.sqrt(seg_len2)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    n_seg = len(dx)
    chunk = max(1, _PAIRS_PER_CHUNK // n_seg)

    for lo in range(0, n, chunk):
        hi = min(n, lo + chunk)
        px = pts[lo:hi, 0:1]
        py = pts[lo:hi, 1:2]
        rx = px - ax  # (C, S) vector from segment start to the point
        ry = py - ay
        t = rx * dx
        t += ry * dy
        t *= inv_len2
        np.clip(t, 0.0, 1.0, out=t)
        # residual = r - t * d, reuse the buffers
        rx -= t * dx
        ry -= t * dy
        rx *= rx
        ry *= ry
        rx += ry  # squared distance
        best = np.argmin(rx, axis=1)
        rows = np.arange(hi - lo)
        dist = np.sqrt(rx[rows, best])
        tb = t[rows, best]
        sx = px[:, 0] - ax[best]
        sy = py[:, 0] - ay[best]
        cross = dx[best] * sy - dy[best] * sx
        arc[lo:hi] = cum[best] + tb * seg_len[best]
        offset[lo:hi] = np.where(cross < 0.0, -dist, dist)
        seg_index[lo:hi] = best
    return arc, offset, seg_index


def project_onto_polyline(
    points_xy: ArrayLike, polyline_xy: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project points onto the nearest point of a polyline (its segments, not only its vertices).

    Each point goes to the closest point on any segment. Segments are *not* extended beyond
    the polyline's ends: a point before the start or after the end projects onto the end
    vertex itself, so its arc length is clamped to ``[0, total length]`` and the magnitude of
    its offset is its Euclidean distance to that end vertex.

    The offset is signed: positive when the point lies to the LEFT of the direction of travel
    of the nearest segment (counter-clockwise side), negative to the right, and equal to the
    distance in magnitude. Points exactly on the segment's line get a non-negative offset.

    Vectorised over points and segments, evaluated in chunks of about 32k (point, segment)
    pairs so temporary arrays stay around a megabyte whatever ``N`` and ``M`` are.

    Args:
        points_xy: ``(N, 2)`` points in metres.
        polyline_xy: ``(M, 2)`` polyline vertices in metres, ``M >= 1``, in travel order.

    Returns:
        ``(arc_length_m, lateral_offset_m)``, each ``(N,)`` in metres; the arc length is
        measured along the polyline from its first vertex to the foot point.
    """
    arc, offset, _ = project_onto_polyline_segments(points_xy, polyline_xy)
    return arc, offset


def points_in_polygon(points_xy: ArrayLike, polygon_xy: ArrayLike) -> NDArray[np.bool_]:
    """Which points lie inside a polygon, by the even-odd (crossing number) rule.

    The polygon is closed implicitly (last vertex joins the first; a repeated closing vertex
    is harmless). Self-intersecting polygons follow the even-odd rule. Points exactly on an
    edge may fall either way.

    Args:
        points_xy: ``(N, 2)`` points in metres.
        polygon_xy: ``(P, 2)`` polygon vertices in metres.

    Returns:
        ``(N,)`` boolean, True for points inside.
    """
    pts = _as_points(points_xy, "points_xy")
    poly = _as_points(polygon_xy, "polygon_xy")
    inside = np.zeros(len(pts), dtype=bool)
    if len(poly) < 3 or len(pts) == 0:
        return inside
    origin = poly.mean(axis=0)
    px = pts[:, 0] - origin[0]
    py = pts[:, 1] - origin[1]
    vx = poly[:, 0] - origin[0]
    vy = poly[:, 1] - origin[1]
    x1, y1 = vx, vy
    x2, y2 = np.roll(vx, -1), np.roll(vy, -1)
    for i in range(len(poly)):
        ya, yb = y1[i], y2[i]
        if ya == yb:
            continue  # horizontal edges never cross a horizontal ray (half-open rule)
        straddles = (ya > py) != (yb > py)
        x_cross = x1[i] + (py - ya) * ((x2[i] - x1[i]) / (yb - ya))
        inside ^= straddles & (px < x_cross)
    return inside


def polygon_signed_area(polygon_xy: ArrayLike) -> float:
    """Signed area (shoelace) of a closed polygon, m^2: positive when counter-clockwise.

    Args:
        polygon_xy: ``(P, 2)`` vertices in metres, closed implicitly.
    """
    poly = _as_points(polygon_xy, "polygon_xy")
    if len(poly) < 3:
        return 0.0
    x = poly[:, 0] - poly[:, 0].mean()
    y = poly[:, 1] - poly[:, 1].mean()
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def wrap_angle(angle_rad: ArrayLike) -> NDArray[np.float64] | float:
    """Wrap angles to ``[-pi, pi)`` radians.

    Args:
        angle_rad: scalar or array of angles in radians (NaN stays NaN).

    Returns:
        Same shape as the input (a Python float for scalar input).
    """
    arr = np.asarray(angle_rad, dtype=np.float64)
    two_pi = 2.0 * np.pi
    out = np.mod(arr + np.pi, two_pi) - np.pi
    # np.mod can round up to exactly 2*pi for tiny negative inputs; fold that back.
    out = np.where(out >= np.pi, out - two_pi, out)
    out = np.where(out < -np.pi, -np.pi, out)
    if out.ndim == 0:
        return float(out)
    return out
