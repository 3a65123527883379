"""Planar polyline and polygon geometry, pure numpy (no I/O, no pandas).

All coordinates are local Cartesian metres (x east, y north for the INTERACTION maps);
angles are radians, counter-clockwise from +x. Arrays of points have shape ``(N, 2)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "world_to_relative",
    "concat_ranges",
    "map_on_threads",
    "first_min_per_run",
    "project_onto_candidates",
    "polyline_arc_length",
    "resample_polyline",
    "resample_polyline_to_count",
    "project_onto_polyline",
    "project_onto_polyline_segments",
    "project_onto_polylines",
    "project_onto_prepared",
    "PolylineGrid",
    "PreparedPolylines",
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


def world_to_relative(
    robot_x_m,
    robot_y_m,
    robot_psi_rad,
    robot_v_mps,
    human_x_m,
    human_y_m,
    human_psi_rad,
    human_v_mps,
) -> tuple[NDArray[np.float64], ...]:
    """The reach bank's relative state from the cars' world states (arrays of one shape, or
    scalars): (px, py) the human's centre in the robot's frame, m; psi_rel = psi_h - psi_r
    wrapped to [-pi, pi), rad; vR, vH, m/s (DESIGN.md section 4). Ingest's frames and the
    closed loop both read it here."""
    dx, dy = np.subtract(human_x_m, robot_x_m), np.subtract(human_y_m, robot_y_m)
    c, s = np.cos(robot_psi_rad), np.sin(robot_psi_rad)
    psi_rel = wrap_angle(np.subtract(human_psi_rad, robot_psi_rad))
    return c * dx + s * dy, -s * dx + c * dy, psi_rel, robot_v_mps, human_v_mps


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


#: Segments per block in :func:`project_onto_polylines`: a block's bounding box bounds the
#: distance to all its segments from below, so most blocks are never evaluated.
_BLOCK_SEGMENTS = 8
#: Points per pass of :func:`project_onto_polylines` (bounds its temporaries).
_POINTS_PER_PASS = 65_536


_T = TypeVar("_T")
_R = TypeVar("_R")


def map_on_threads(fn: Callable[[_T], _R], items: Sequence[_T], n_threads: int = 1) -> list[_R]:
    """``[fn(item) for item in items]``, on ``n_threads`` threads when there is more than one
    item: for passes over disjoint parts of large arrays, whose big numpy steps release the
    GIL. Results in the order of ``items``; an exception propagates."""
    if n_threads > 1 and len(items) > 1:
        with ThreadPoolExecutor(max_workers=n_threads) as pool:
            return list(pool.map(fn, items))
    return [fn(item) for item in items]


def concat_ranges(starts: ArrayLike, lengths: ArrayLike) -> NDArray[np.int64]:
    """Concatenation of ``arange(s, s + l)`` for every pair (vectorised), int64.

    One output-sized array (steps of 1, a jump where a range starts, summed in place): a
    gather of every row of a 5 M-row file costs 40 MB, not three times that."""
    lengths = np.maximum(np.asarray(lengths, dtype=np.int64), 0)
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, np.int64)
    starts = np.broadcast_to(np.asarray(starts, dtype=np.int64), lengths.shape)
    some = lengths > 0
    s, n = starts[some], lengths[some]
    out = np.ones(total, dtype=np.int64)
    out[0] = s[0]
    out[(np.cumsum(n) - n)[1:]] = s[1:] - (s[:-1] + n[:-1] - 1)
    return np.cumsum(out, out=out)


def first_min_per_run(
    values: NDArray[np.float64], starts: NDArray[np.int64], sizes: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Per run ``starts[i] : starts[i] + sizes[i]`` (consecutive, non-empty, covering the
    ``(K,)`` array): the smallest value and the index (into ``values``) of its first
    occurrence, which is what a strict ``<`` scan over the run in order keeps."""
    low = np.minimum.reduceat(values, starts)
    k = values.shape[0]
    pick = np.minimum.reduceat(np.where(values == np.repeat(low, sizes), np.arange(k), k), starts)
    return low, pick


def project_onto_polylines(
    points_xy: ArrayLike,
    line_of_point: ArrayLike,
    polylines: list[NDArray[np.float64]],
    grids: list[PolylineGrid | None] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """:func:`project_onto_polyline_segments` of many points, each onto its own polyline
    out of several, in one vectorised pass; the results are the same, bit for bit.

    The distance to a block of consecutive segments is at least the distance to the block's
    bounding box, and the nearest distance is at most the distance to any vertex; only
    blocks whose box is that close are evaluated (with the same arithmetic per point and
    segment, and the earliest segment among equals). With ``grids`` (one
    :class:`PolylineGrid` or None per polyline, all of one cell size), a point in a cell of
    its polyline's grid is evaluated on that cell's few candidate segments only (same
    results).

    Args:
        points_xy: ``(N, 2)`` points in metres.
        line_of_point: ``(N,)`` index into ``polylines`` of each point's polyline.
        polylines: ``(M_j, 2)`` vertices in metres, each with ``M_j >= 2``.
        grids: optional, ``grids[j]`` built from ``polylines[j]`` (or None: no grid).

    Returns:
        ``(arc_length_m (N,), lateral_offset_m (N,), segment_index (N,))`` as
        :func:`project_onto_polyline_segments` gives for each point and its polyline.
    """
    pts = _as_points(points_xy, "points_xy")
    which = np.asarray(line_of_point, dtype=np.int64)
    if pts.shape[0] == 0:
        return np.empty(0), np.empty(0), np.zeros(0, dtype=np.intp)
    prep = PreparedPolylines.of(polylines)
    have = [(j, g) for j, g in enumerate(grids or []) if g is not None]
    if not have:
        return project_onto_prepared(pts, which, prep)
    cell_m = have[0][1].cell_m
    if any(g.cell_m != cell_m for _, g in have) or len(grids) != len(polylines):
        raise ValueError("one grid (or None) per polyline, all of the same cell size")
    # (polyline, cell) keys of every grid cell, sorted: polyline j's keys are below j + 1's
    keys = np.concatenate([(j << _LINE_SHIFT) | g.keys for j, g in have])
    lo = np.concatenate([g.seg_lo + int(prep.seg0[j]) for j, g in have])
    count = np.concatenate([g.seg_n for _, g in have])
    if keys.shape[0] == 0:
        return project_onto_prepared(pts, which, prep)
    key, valid = _grid_keys(pts, cell_m)
    key |= which << _LINE_SHIFT
    pos = np.minimum(np.searchsorted(keys, key), keys.shape[0] - 1)
    hit = valid & (keys[pos] == key)
    arc, offset = np.empty(pts.shape[0]), np.empty(pts.shape[0])
    seg_index = np.zeros(pts.shape[0], dtype=np.intp)
    miss = np.flatnonzero(~hit)
    if miss.size:
        arc[miss], offset[miss], seg_index[miss] = project_onto_prepared(
            pts[miss], which[miss], prep
        )
    got = np.flatnonzero(hit)
    for start in range(0, got.shape[0], _POINTS_PER_PASS):  # bounds the temporaries
        g = got[start : start + _POINTS_PER_PASS]
        n = count[pos[g]]
        arc[g], offset[g], seg_index[g] = project_onto_candidates(
            pts[g], which[g], prep, concat_ranges(lo[pos[g]], n), n
        )
    return arc, offset, seg_index


#: Bits of a :class:`PolylineGrid` cell coordinate (offset to be non-negative) in a key.
_GRID_BITS = 21
_GRID_OFFSET = 1 << (_GRID_BITS - 1)
_LINE_SHIFT = 2 * _GRID_BITS


def _grid_keys(
    points_xy: NDArray[np.float64], cell_m: float
) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    """``(N,)`` cell key ``cx << 21 | cy`` (offset cell indices) of each point, and whether
    the point is on the grid at all (finite, within +-2^20 cells)."""
    with np.errstate(invalid="ignore"):
        c = np.floor(points_xy / cell_m)
        valid = (np.abs(c) < _GRID_OFFSET - 1).all(axis=1)  # False for NaN
    c = np.where(valid[:, None], c, 0.0).astype(np.int64) + _GRID_OFFSET
    return (c[:, 0] << _GRID_BITS) | c[:, 1], valid


@dataclass(frozen=True, eq=False)
class PolylineGrid:
    """Candidate segments of one polyline per cell of a square grid, in a corridor.

    For a cell of centre ``c`` and half diagonal ``r``, every segment nearest to some point
    of the cell is within ``d(c) + 2 r`` of ``c`` (``d(c)``: the distance from ``c`` to the
    polyline); the cell stores the range of segment indices holding all of those. Only
    cells within ``corridor_m`` of the polyline whose range is at most ``max_run`` segments
    are stored; points elsewhere fall back to the block search. Built once per polyline
    (a route's, reused by every recording of the scenario).

    Attributes:
        cell_m: cell side, m; cells are ``floor(x / cell_m), floor(y / cell_m)`` in the
            polyline's own (absolute) coordinates.
        keys: ``(C,)`` int64 sorted cell keys (see :func:`_grid_keys`).
        seg_lo: ``(C,)`` int64 first candidate segment; seg_n ``(C,)`` int64 how many.
    """

    cell_m: float
    keys: NDArray[np.int64]
    seg_lo: NDArray[np.int64]
    seg_n: NDArray[np.int64]

    @classmethod
    def of(
        cls,
        polyline_xy: ArrayLike,
        cell_m: float = 1.0,
        corridor_m: float = 5.0,
        max_run: int = 16,
    ) -> PolylineGrid:
        """Grid of an ``(M, 2)`` polyline in metres, ``M >= 2``."""
        line = _as_points(polyline_xy, "polyline_xy")
        if len(line) < 2:
            raise ValueError("a polyline grid needs at least two vertices")
        half_diag = cell_m * math.sqrt(0.5)
        reach = corridor_m + 3 * half_diag + 1e-6
        x1, y1, x2, y2 = line[:-1, 0], line[:-1, 1], line[1:, 0], line[1:, 1]
        # every (segment, cell) with the cell centre within `reach` of the segment's box
        i0 = np.floor((np.minimum(x1, x2) - reach) / cell_m).astype(np.int64)
        i1 = np.floor((np.maximum(x1, x2) + reach) / cell_m).astype(np.int64)
        j0 = np.floor((np.minimum(y1, y2) - reach) / cell_m).astype(np.int64)
        j1 = np.floor((np.maximum(y1, y2) + reach) / cell_m).astype(np.int64)
        ni, nj = i1 - i0 + 1, j1 - j0 + 1
        seg = np.repeat(np.arange(x1.shape[0]), ni * nj)
        k = concat_ranges(np.zeros_like(ni), ni * nj)
        ci = i0[seg] + k // nj[seg]
        cj = j0[seg] + k % nj[seg]
        cx, cy = (ci + 0.5) * cell_m, (cj + 0.5) * cell_m
        ex, ey = x2[seg] - x1[seg], y2[seg] - y1[seg]
        len2 = ex * ex + ey * ey
        rx, ry = cx - x1[seg], cy - y1[seg]
        t = np.clip((rx * ex + ry * ey) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)
        dist = np.hypot(rx - t * ex, ry - t * ey)
        key = ((ci + _GRID_OFFSET) << _GRID_BITS) | (cj + _GRID_OFFSET)
        order = np.lexsort((seg, key))
        key, seg, dist = key[order], seg[order], dist[order]
        first = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
        size = np.diff(np.append(first, key.shape[0]))
        d_min = np.minimum.reduceat(dist, first)
        cand = dist <= np.repeat(d_min + 2 * half_diag + 1e-6, size)
        big = np.iinfo(np.int64).max
        lo = np.minimum.reduceat(np.where(cand, seg, big), first)
        hi = np.maximum.reduceat(np.where(cand, seg, -1), first)
        keep = (d_min <= corridor_m) & (hi - lo < max_run)
        return cls(float(cell_m), key[first][keep], lo[keep], (hi - lo + 1)[keep])


def _clamped_to_segments(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    cp: NDArray[np.int64],
    seg: NDArray[np.int64],
    prep: PreparedPolylines,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """For each candidate (point ``cp[k]``, segment ``seg[k]``, global index): the clamped
    segment parameter t in [0, 1] and the squared distance (m^2) from the point to the
    segment. One in-place sequence of operations, shared by both projection paths so that
    they agree bit for bit."""
    ax, ay, dx, dy = prep.ax, prep.ay, prep.dx, prep.dy
    rx = px[cp] - ax[seg]
    ry = py[cp] - ay[seg]
    t = rx * dx[seg]
    t += ry * dy[seg]
    t *= prep.inv_len2[seg]
    np.clip(t, 0.0, 1.0, out=t)
    rx -= t * dx[seg]
    ry -= t * dy[seg]
    rx *= rx
    ry *= ry
    rx += ry
    return t, rx


def project_onto_candidates(
    points_xy: NDArray[np.float64],
    line_of_point: NDArray[np.int64],
    prep: PreparedPolylines,
    candidates: NDArray[np.int64],
    count: NDArray[np.int64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """:func:`project_onto_prepared` over given candidate segments only: point ``i``'s are
    the next ``count[i] >= 1`` of ``candidates`` (global segment indices into ``prep``,
    increasing, a superset of the point's nearest segments). Same arithmetic, so the same
    results, earliest segment among equals.

    Args:
        points_xy: ``(N, 2)`` float64 points in metres.
        line_of_point: ``(N,)`` int64 index of each point's polyline in ``prep``.
        candidates: ``(K,)`` int64, ``K = count.sum()``; count ``(N,)`` int64.

    Returns:
        ``(arc_length_m (N,), lateral_offset_m (N,), segment_index (N,))``.
    """
    which = line_of_point
    px = points_xy[:, 0] - prep.origins[which, 0]
    py = points_xy[:, 1] - prep.origins[which, 1]
    cp = np.repeat(np.arange(points_xy.shape[0]), count)
    t, d2_each = _clamped_to_segments(px, py, cp, candidates, prep)
    d2, pick = first_min_per_run(d2_each, np.cumsum(count) - count, count)
    return _arc_and_offset(px, py, which, candidates[pick], t[pick], d2, prep)


def _arc_and_offset(
    px: NDArray[np.float64],
    py: NDArray[np.float64],
    which: NDArray[np.int64],
    best: NDArray[np.int64],
    tb: NDArray[np.float64],
    d2: NDArray[np.float64],
    prep: PreparedPolylines,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Arc length (m), signed lateral offset (m, left positive) and segment index within
    its polyline of points (relative coordinates) given their nearest segments."""
    dist = np.sqrt(d2)
    cross = prep.dx[best] * (py - prep.ay[best]) - prep.dy[best] * (px - prep.ax[best])
    arc = prep.cum[best] + tb * prep.seg_len[best]
    return arc, np.where(cross < 0.0, -dist, dist), best - prep.seg0[which]


@dataclass(frozen=True, eq=False)
class PreparedPolylines:
    """Several polylines' segments back to back, with their 8-segment blocks, for
    :func:`project_onto_prepared` (build once with :meth:`of`, reuse for many queries).

    Segment arrays are ``(S,)``: start ``ax, ay`` relative to its polyline's first vertex
    (m), direction ``dx, dy`` (m), ``inv_len2`` (1/m^2, 0 for zero-length segments),
    ``seg_len`` (m) and ``cum`` (arc length at the segment's start, m). Per polyline
    ``(M,)``: ``seg0``, ``n_seg``, ``origins`` ``(M, 2)`` m. Per block ``(B,)``: first
    block of each polyline ``blk0`` and ``n_blk`` ``(M,)``, ``blk_first``, ``blk_count``
    and the bounding ``box`` ``(B, 4)`` (xmin, xmax, ymin, ymax, relative m).
    """

    seg0: NDArray[np.int64]
    n_seg: NDArray[np.int64]
    origins: NDArray[np.float64]
    ax: NDArray[np.float64]
    ay: NDArray[np.float64]
    dx: NDArray[np.float64]
    dy: NDArray[np.float64]
    inv_len2: NDArray[np.float64]
    seg_len: NDArray[np.float64]
    cum: NDArray[np.float64]
    n_blk: NDArray[np.int64]
    blk0: NDArray[np.int64]
    blk_first: NDArray[np.int64]
    blk_count: NDArray[np.int64]
    box: NDArray[np.float64]

    @classmethod
    def of(cls, polylines: list[NDArray[np.float64]]) -> PreparedPolylines:
        """Prepare ``(M_j, 2)`` polylines in metres, each with ``M_j >= 2``."""
        if any(len(line) < 2 for line in polylines):
            raise ValueError("every polyline needs at least two vertices")
        # segments of all polylines back to back, each polyline relative to its first vertex
        # (as in the one-polyline version: the same rounding)
        n_seg = np.array([len(line) - 1 for line in polylines], dtype=np.int64)
        seg0 = np.cumsum(n_seg) - n_seg
        origins = np.array([line[0] for line in polylines], dtype=np.float64).reshape(-1, 2)
        rel = [np.asarray(line, dtype=np.float64) - line[0] for line in polylines]
        ax = np.concatenate([r[:-1, 0] for r in rel])
        ay = np.concatenate([r[:-1, 1] for r in rel])
        dx = np.concatenate([np.diff(r[:, 0]) for r in rel])
        dy = np.concatenate([np.diff(r[:, 1]) for r in rel])
        seg_len2 = dx * dx + dy * dy
        inv_len2 = np.divide(1.0, seg_len2, out=np.zeros_like(seg_len2), where=seg_len2 > 1e-24)
        seg_len = np.sqrt(seg_len2)
        # arc length at each segment's start, summed along its own polyline
        cum = np.concatenate(
            [
                np.concatenate([[0.0], np.cumsum(seg_len[s : s + m])[:-1]])
                for s, m in zip(seg0.tolist(), n_seg.tolist(), strict=True)
            ]
        )
        # blocks of up to _BLOCK_SEGMENTS consecutive segments and their bounding boxes
        n_blk = -(-n_seg // _BLOCK_SEGMENTS)
        blk0 = np.cumsum(n_blk) - n_blk
        blk_line = np.repeat(np.arange(len(polylines)), n_blk)
        blk_first = (
            seg0[blk_line] + (np.arange(blk_line.shape[0]) - blk0[blk_line]) * _BLOCK_SEGMENTS
        )
        blk_count = np.minimum(_BLOCK_SEGMENTS, seg0[blk_line] + n_seg[blk_line] - blk_first)
        box = np.stack(
            [
                np.minimum.reduceat(np.minimum(ax, ax + dx), blk_first),
                np.maximum.reduceat(np.maximum(ax, ax + dx), blk_first),
                np.minimum.reduceat(np.minimum(ay, ay + dy), blk_first),
                np.maximum.reduceat(np.maximum(ay, ay + dy), blk_first),
            ],
            axis=1,
        )
        return cls(
            seg0, n_seg, origins, ax, ay, dx, dy, inv_len2, seg_len, cum,
            n_blk, blk0, blk_first, blk_count, box,
        )  # fmt: skip


def project_onto_prepared(
    points_xy: NDArray[np.float64], line_of_point: NDArray[np.int64], prep: PreparedPolylines
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """:func:`project_onto_polylines` onto polylines prepared once (same results).

    Args:
        points_xy: ``(N, 2)`` float64 points in metres.
        line_of_point: ``(N,)`` int64 index of each point's polyline in ``prep``.

    Returns:
        ``(arc_length_m (N,), lateral_offset_m (N,), segment_index (N,))``.
    """
    pts, which = points_xy, line_of_point
    n = pts.shape[0]
    arc, offset = np.empty(n), np.empty(n)
    seg_index = np.zeros(n, dtype=np.intp)
    for lo in range(0, n, _POINTS_PER_PASS):
        sl = slice(lo, min(n, lo + _POINTS_PER_PASS))
        w = which[sl]
        px = pts[sl, 0] - prep.origins[w, 0]
        py = pts[sl, 1] - prep.origins[w, 1]
        best, tb, d2 = _nearest_segments(px, py, w, prep)
        arc[sl], offset[sl], seg_index[sl] = _arc_and_offset(px, py, w, best, tb, d2, prep)
    return arc, offset, seg_index


def _nearest_segments(
    px: NDArray[np.float64], py: NDArray[np.float64], which: NDArray[np.int64], prep
) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
    """Nearest segment (global index), its clamped parameter t and the squared distance of
    each point (coordinates relative to its polyline's first vertex)."""
    ax, ay = prep.ax, prep.ay
    n_blk, blk0, blk_first, blk_count, box = (
        prep.n_blk, prep.blk0, prep.blk_first, prep.blk_count, prep.box
    )  # fmt: skip
    n = px.shape[0]
    per_point = n_blk[which]
    pb = concat_ranges(blk0[which], per_point)  # every (point, block) of its polyline
    ppt = np.repeat(np.arange(n), per_point)
    qx, qy = px[ppt], py[ppt]
    gap_x = np.maximum(np.maximum(box[pb, 0] - qx, qx - box[pb, 1]), 0.0)
    gap_y = np.maximum(np.maximum(box[pb, 2] - qy, qy - box[pb, 3]), 0.0)
    lower = np.hypot(gap_x, gap_y)
    first_seg = blk_first[pb]
    upper = np.minimum.reduceat(
        np.hypot(qx - ax[first_seg], qy - ay[first_seg]), np.cumsum(per_point) - per_point
    )
    # a margin far above rounding: a block is skipped only when plainly farther
    use = lower <= np.repeat(upper, per_point) * (1 + 1e-9) + 1e-6
    pb, ppt = pb[use], ppt[use]
    count = blk_count[pb]
    seg = concat_ranges(blk_first[pb], count)
    cp = np.repeat(ppt, count)  # candidates in point order, then segment order
    t, d2_each = _clamped_to_segments(px, py, cp, seg, prep)
    starts = np.flatnonzero(np.concatenate([[True], cp[1:] != cp[:-1]]))
    d2, pick = first_min_per_run(d2_each, starts, np.diff(np.append(starts, cp.shape[0])))
    return seg[pick], t[pick], d2


#: Cross products (m^2) this close to zero count as collinear in
#: :func:`polygon_self_intersects`: a touch, not a crossing (about a micrometre over a metre).
_CROSSING_TOLERANCE_M2 = 1e-6


def polygon_self_intersects(polygon_xy: ArrayLike, block: int = 256) -> bool:
    """Whether two edges of a closed polygon cross that do not share a vertex: a proper
    crossing, each edge's end points strictly on both sides of the other (a touch or a
    collinear overlap does not count). All pairs of edges, ``block`` edges at a time.

    Args:
        polygon_xy: ``(P, 2)`` vertices in metres, closed implicitly.
    """
    poly = _drop_repeated_vertices(_as_points(polygon_xy, "polygon_xy"))
    if len(poly) > 1 and np.array_equal(poly[0], poly[-1]):
        poly = poly[:-1]
    n = len(poly)
    if n < 4:
        return False
    poly = poly - poly.mean(axis=0)  # small numbers: the cross products' rounding with them
    a, d = poly, np.roll(poly, -1, axis=0) - poly  # edge k: a[k] -> a[k] + d[k]
    tol = _CROSSING_TOLERANCE_M2

    def side(edge: np.ndarray, point: np.ndarray) -> np.ndarray:  # sign of cross(d, p - a)
        c = d[edge][:, 0] * (point[:, 1] - a[edge][:, 1])
        c -= d[edge][:, 1] * (point[:, 0] - a[edge][:, 0])
        return np.where(c > tol, 1, np.where(c < -tol, -1, 0))

    for lo in range(0, n, block):
        i, j = np.meshgrid(np.arange(lo, min(lo + block, n)), np.arange(n), indexing="ij")
        keep = (j > i + 1) & ~((i == 0) & (j == n - 1))  # not itself, not a neighbour
        i, j = i[keep], j[keep]
        if i.size == 0:
            continue
        s1 = side(i, a[j]) * side(i, a[j] + d[j])
        s2 = side(j, a[i]) * side(j, a[i] + d[i])
        if np.any((s1 < 0) & (s2 < 0)):
            return True
    return False
