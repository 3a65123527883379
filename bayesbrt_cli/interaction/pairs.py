"""Pair extraction: which (robot, human) car pairs form an interaction. Pure numpy.

Tracks are back to back in (N,) row arrays sorted by (group, track, frame) and indexed by
(K,) arrays ``group`` (file and case), ``starts``, ``lengths``, ``first_frame``; every track
is one contiguous run of frames.

An ordered pair (robot r, human h) is an interaction when, within one group,

1. both cars are present together for at least ``min_overlap_frames``;
2. the human stays inside the reachability domain, |px| <= half_x and |py| <= half_y in
   the robot's frame (origin at the robot's centre, x along its heading), for an unbroken
   run of at least ``min_in_domain_frames``;
3. the closest centre distance during that run is at most ``max_closest_m``.

The interaction window is the longest qualifying run (the earliest of equally long ones).
A run of n frames lasts n frame periods (a 40-frame case of the prediction split lasts 4 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.interaction.geometry import map_on_threads
from bayesbrt_cli.interaction.kinematics import concat_ranges, wrap_angle
from bayesbrt_cli.vocab import PATH_CLASSES, PathClass

__all__ = [
    "PairWindows",
    "ResampledTracks",
    "candidate_pairs",
    "classify_path_pairs",
    "find_interactions",
    "resample_tracks_flat",
]


@dataclass(frozen=True)
class PairWindows:
    """Interactions found, (P,) arrays. Frames are inclusive; distances in metres."""

    robot: np.ndarray  # track index (into the K tracks)
    human: np.ndarray
    overlap_first_frame: np.ndarray
    overlap_last_frame: np.ndarray
    first_frame: np.ndarray  # interaction window (the in-domain run)
    last_frame: np.ndarray
    min_distance_m: np.ndarray
    min_distance_frame: np.ndarray

    def __len__(self) -> int:
        return int(self.robot.shape[0])


def candidate_pairs(
    group: np.ndarray,
    first_frame: np.ndarray,
    lengths: np.ndarray,
    bbox: np.ndarray,
    min_overlap_frames: int,
    max_gap_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Unordered track pairs (i < j in sorted order) of one group that overlap in time for at
    least ``min_overlap_frames`` and whose bounding boxes (K, 4: xmin, ymin, xmax, ymax) come
    within ``max_gap_m``. Sweep over tracks sorted by start frame; (C,) index arrays."""
    k = group.shape[0]
    if k < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    last_frame = first_frame + lengths - 1
    order = np.lexsort((first_frame, group))
    g, f0, f1 = group[order], first_frame[order], last_frame[order]
    # for track at sorted position p, partners are later positions q with the same group and
    # f0[q] <= f1[p] - min_overlap + 1 (they start no later than that)
    key = g.astype(np.float64) * 1e9 + f0
    limit = g.astype(np.float64) * 1e9 + (f1 - min_overlap_frames + 1)
    hi = np.searchsorted(key, limit, side="right")
    counts = np.maximum(hi - (np.arange(k) + 1), 0)
    p = np.repeat(np.arange(k), counts)
    q = concat_ranges(np.arange(k) + 1, counts)
    overlap = np.minimum(f1[p], f1[q]) - np.maximum(f0[p], f0[q]) + 1
    keep = overlap >= min_overlap_frames
    p, q = order[p[keep]], order[q[keep]]
    gap_x = np.maximum(bbox[p, 0] - bbox[q, 2], bbox[q, 0] - bbox[p, 2])
    gap_y = np.maximum(bbox[p, 1] - bbox[q, 3], bbox[q, 1] - bbox[p, 3])
    near = np.hypot(np.maximum(gap_x, 0), np.maximum(gap_y, 0)) <= max_gap_m
    i, j = p[near], q[near]
    swap = i > j
    return np.where(swap, j, i), np.where(swap, i, j)


def _coarse_filter(
    ci: np.ndarray,
    cj: np.ndarray,
    f0: np.ndarray,
    n_over: np.ndarray,
    starts: np.ndarray,
    first_frame: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    max_closest_m: float,
    max_samples_per_chunk: int,
    stride: int = 10,
) -> np.ndarray:
    """(C,) bool: candidate pairs that can come within ``max_closest_m``.

    Distances are sampled every ``stride`` frames of the overlap (and at its last frame).
    Between samples the distance changes by at most (fastest per-frame step of one car +
    of the other) * stride / 2, so a pair whose sampled distance never comes within
    ``max_closest_m`` plus that bound cannot qualify: the pruning is exact.
    """
    step = np.zeros(x_m.shape[0])
    step[1:] = np.hypot(np.diff(x_m), np.diff(y_m))
    step[starts] = 0.0
    max_step = np.maximum.reduceat(step, starts) if x_m.size else np.zeros(0)
    del step
    n_samples = (n_over - 1) // stride + 2  # every stride-th frame and the last one
    keep = np.zeros(ci.shape[0], dtype=bool)
    cut = np.searchsorted(
        np.cumsum(n_samples),
        np.arange(max_samples_per_chunk, n_samples.sum(), max_samples_per_chunk),
    )
    for sel in np.split(np.arange(ci.shape[0]), np.unique(cut)):
        if sel.size == 0:
            continue
        a, b, m = ci[sel], cj[sel], n_samples[sel]
        offsets = np.minimum(
            concat_ranges(np.zeros(sel.size, np.int64), m) * stride, np.repeat(n_over[sel] - 1, m)
        )
        ra = np.repeat(starts[a] + f0[sel] - first_frame[a], m) + offsets
        rb = np.repeat(starts[b] + f0[sel] - first_frame[b], m) + offsets
        sampled = np.hypot(x_m[rb] - x_m[ra], y_m[rb] - y_m[ra])
        closest = np.minimum.reduceat(sampled, np.cumsum(m) - m)
        keep[sel] = closest <= max_closest_m + (max_step[a] + max_step[b]) * (stride / 2) + 1e-9
    return keep


def _longest_runs(
    mask: np.ndarray,
    pair_of_row: np.ndarray,
    dist: np.ndarray,
    n_pairs: int,
    min_run: int,
    max_dist: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair: the longest run of ``mask`` with length >= min_run and min(dist) <= max_dist.

    Returns (pair, run_start_row, run_length, argmin_row) for the pairs that have one.
    """
    n = mask.shape[0]
    prev_same = np.zeros(n, dtype=bool)
    prev_same[1:] = mask[:-1] & (pair_of_row[1:] == pair_of_row[:-1])
    run_start = mask & ~prev_same
    if not run_start.any():
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, empty
    rows = np.flatnonzero(mask)
    label = np.cumsum(run_start)[rows] - 1  # run index of each in-mask row
    starts_rows = np.flatnonzero(run_start)
    run_len = np.bincount(label)
    # minimum distance inside each run (runs are contiguous in the compressed rows)
    compressed_starts = np.concatenate([[0], np.cumsum(run_len)[:-1]])
    run_min = np.minimum.reduceat(dist[rows], compressed_starts)
    # argmin row per run: first row in the run equal to the minimum
    is_min = dist[rows] == run_min[label]
    first_min = np.full(run_len.shape[0], -1, dtype=np.int64)
    hit_rows = rows[is_min]
    hit_label = label[is_min]
    first_min[hit_label[::-1]] = hit_rows[::-1]
    ok = (run_len >= min_run) & (run_min <= max_dist)
    run_pair = pair_of_row[starts_rows]
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty, empty
    # longest per pair; ties: earliest (sort by pair, -length, start)
    order = np.lexsort((starts_rows[idx], -run_len[idx], run_pair[idx]))
    idx = idx[order]
    first_of_pair = np.concatenate([[True], run_pair[idx][1:] != run_pair[idx][:-1]])
    idx = idx[first_of_pair]
    return run_pair[idx], starts_rows[idx], run_len[idx], first_min[idx]


def find_interactions(
    group: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    first_frame: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    psi_rad: np.ndarray,
    *,
    min_overlap_frames: int,
    half_x_m: float,
    half_y_m: float,
    min_in_domain_frames: int,
    max_closest_m: float,
    max_rows_per_chunk: int = 1_000_000,
    n_threads: int = 1,
) -> PairWindows:
    """Every ordered (robot, human) interaction; both role assignments are tested. The
    candidate pairs' frames are scanned in chunks of about ``max_rows_per_chunk`` rows, on
    ``n_threads`` threads; the result does not depend on either."""
    k = starts.shape[0]
    if k == 0:
        return _empty_windows()
    bbox = (
        np.stack(
            [
                np.minimum.reduceat(x_m, starts),
                np.minimum.reduceat(y_m, starts),
                np.maximum.reduceat(x_m, starts),
                np.maximum.reduceat(y_m, starts),
            ],
            axis=1,
        )
        if x_m.size
        else np.zeros((0, 4))
    )
    ci, cj = candidate_pairs(group, first_frame, lengths, bbox, min_overlap_frames, max_closest_m)
    last_frame = first_frame + lengths - 1
    f0 = np.maximum(first_frame[ci], first_frame[cj])
    f1 = np.minimum(last_frame[ci], last_frame[cj])
    n_over = f1 - f0 + 1
    keep = _coarse_filter(
        ci, cj, f0, n_over, starts, first_frame, x_m, y_m, max_closest_m, max_rows_per_chunk
    )
    ci, cj, f0, n_over = ci[keep], cj[keep], f0[keep], n_over[keep]
    reach_m = math.hypot(half_x_m, half_y_m)  # farther than this: outside the domain anyway
    # chunk candidate pairs so the per-row temporaries stay bounded
    cut = np.searchsorted(
        np.cumsum(n_over), np.arange(max_rows_per_chunk, n_over.sum(), max_rows_per_chunk)
    )
    chunks = [sel for sel in np.split(np.arange(ci.shape[0]), np.unique(cut)) if sel.size]

    def windows_of(sel: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        pieces: list[tuple[np.ndarray, ...]] = []
        a, b, fa, n = ci[sel], cj[sel], f0[sel], n_over[sel]
        rows_a = concat_ranges(starts[a] + (fa - first_frame[a]), n)
        rows_b = concat_ranges(starts[b] + (fa - first_frame[b]), n)
        pair_of_row = np.repeat(np.arange(sel.size), n)
        pair_first = np.cumsum(n) - n  # first row of each pair in this chunk
        dx = x_m[rows_b] - x_m[rows_a]
        dy = y_m[rows_b] - y_m[rows_a]
        dist = np.hypot(dx, dy)
        close = np.flatnonzero(dist <= reach_m)
        dxc, dyc = dx[close], dy[close]
        # the human's offset is (dx, dy) from a's side and (-dx, -dy) from b's: |px|, |py| alike
        for robot_rows, robot, human in ((rows_a, a, b), (rows_b, b, a)):
            heading = psi_rad[robot_rows[close]]
            c, s = np.cos(heading), np.sin(heading)
            inside = np.zeros(dist.shape[0], dtype=bool)
            inside[close] = (np.abs(c * dxc + s * dyc) <= half_x_m) & (
                np.abs(c * dyc - s * dxc) <= half_y_m
            )
            pair, run_row, run_len, min_row = _longest_runs(
                inside, pair_of_row, dist, sel.size, min_in_domain_frames, max_closest_m
            )
            if pair.size == 0:
                continue
            run_first = fa[pair] + (run_row - pair_first[pair])
            pieces.append(
                (
                    robot[pair],
                    human[pair],
                    fa[pair],
                    fa[pair] + n[pair] - 1,
                    run_first,
                    run_first + run_len - 1,
                    dist[min_row],
                    fa[pair] + (min_row - pair_first[pair]),
                )
            )
        return pieces

    per_chunk = map_on_threads(windows_of, chunks, n_threads)
    pieces = [piece for chunk in per_chunk for piece in chunk]
    if not pieces:
        return _empty_windows()
    cols = [np.concatenate(c) for c in zip(*pieces, strict=True)]
    order = np.lexsort((cols[1], cols[0]))
    return PairWindows(*(c[order] for c in cols))


def _empty_windows() -> PairWindows:
    e = np.zeros(0, np.int64)
    return PairWindows(e, e, e, e, e, e, np.zeros(0), e)


CELL_BITS = 22
_CELL_OFFSET = 1 << (CELL_BITS - 1)


def _cell_ids(xy: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    c = np.floor(xy / cell_m).astype(np.int64) + _CELL_OFFSET
    return c[:, 0], c[:, 1]


@dataclass(frozen=True)
class ResampledTracks:
    """Many recorded paths resampled by arc length (:func:`resample_tracks_flat`), back to
    back: the points of path ``j`` are ``first[j] : first[j] + count[j]``.

    ``xy`` (M, 2) m; ``heading_rad`` (M,) direction of travel; ``arc_m`` (M,) arc length
    along its own path, m; ``row`` (M,) the recorded row (within its track) each point was
    taken from; ``cell`` (M,) grid cell id (side ``cell_m``);
    ``first``, ``count`` (K,) int64.
    """

    xy: np.ndarray
    heading_rad: np.ndarray
    arc_m: np.ndarray
    row: np.ndarray
    cell: np.ndarray
    first: np.ndarray
    count: np.ndarray
    cell_m: float


def resample_tracks_flat(
    x_m: np.ndarray,
    y_m: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    spacing_m: float,
    cell_m: float,
) -> ResampledTracks:
    """Resample many tracks (back to back in (N,) arrays) by arc length, vectorised.

    Points are the first recorded rows reaching arc lengths 0, spacing, 2 spacing, ...;
    standstill collapses to one point; a track that never moves ``spacing_m`` is one point.
    """
    k = starts.shape[0]
    n_rows = x_m.shape[0]
    # row-sized arrays are what this costs (5 M rows: 40 MB each), so the steps are made in
    # place: two of them alive at a time, not five
    step = np.empty(n_rows)
    step[:1] = 0.0
    np.subtract(x_m[1:], x_m[:-1], out=step[1:])
    dy = np.diff(y_m)
    np.hypot(step[1:], dy, out=step[1:])
    del dy
    step[starts] = 0.0
    arc = np.cumsum(step, out=step)  # in place: one row-sized array fewer
    arc -= np.repeat(arc[starts], lengths)
    total = arc[starts + lengths - 1]
    big = float(total.max(initial=0.0)) + 10.0 * spacing_m
    key = np.repeat(np.arange(k) * big, lengths)  # + arc, in place: increasing across rows
    key += arc
    marks = (np.floor(total / spacing_m + 1e-9).astype(np.int64) + 1).clip(1)
    targets = (
        np.repeat(np.arange(k) * big, marks)
        + concat_ranges(np.zeros(k, np.int64), marks) * spacing_m
    )
    rows = np.searchsorted(key, targets - 1e-9, side="left")
    rows = np.minimum(rows, np.repeat(starts + lengths - 1, marks))
    track = np.repeat(np.arange(k), marks)
    fresh = np.concatenate([[True], (rows[1:] != rows[:-1]) | (track[1:] != track[:-1])])
    rows, track = rows[fresh], track[fresh]
    counts = np.bincount(track, minlength=k)
    first = np.cumsum(counts) - counts
    xy = np.stack([x_m[rows], y_m[rows]], axis=1)
    # direction of travel: central differences inside each track, one-sided at its ends
    pos = np.arange(rows.shape[0])
    prev = np.where(pos == np.repeat(first, counts), pos, pos - 1)
    nxt = np.where(pos == np.repeat(first + counts - 1, counts), pos, pos + 1)
    d = xy[nxt] - xy[prev]
    heading = np.arctan2(d[:, 1], d[:, 0])
    cx, cy = _cell_ids(xy, cell_m)
    cell = (cx << CELL_BITS) | cy
    return ResampledTracks(
        xy,
        heading,
        arc[rows],
        rows - np.repeat(starts, counts),
        cell,
        first.astype(np.int64),
        counts.astype(np.int64),
        float(cell_m),
    )


# ---------------------------------------------------------------------------------------
# path relations of many pairs at once
# ---------------------------------------------------------------------------------------

_PAIR_SHIFT = 2 * CELL_BITS  # key = local pair << _PAIR_SHIFT | cell id
_CELL_MASK = (1 << CELL_BITS) - 1
# cells (cx + dx, cy - 1 .. cy + 1) are consecutive ids: one key range per column dx
_COLUMNS = np.array([dx << CELL_BITS for dx in (-1, 0, 1)], dtype=np.int64)
_BIG = np.iinfo(np.int64).max
_POINTS_PER_CHUNK = 1 << 19
_CLASS_CODE = {name: np.int8(i) for i, name in enumerate(PATH_CLASSES)}


@dataclass(frozen=True)
class _PairInputs:
    """What every chunk of :func:`classify_path_pairs` reads: the K resampled paths, their
    cell boxes (K, 4) (cx min, cx max, cy min, cy max), the recorded rows (N,) in m and s
    with each path's rows ``starts``/``lengths`` (K,), and the thresholds (m, rad, m, m)."""

    paths: ResampledTracks
    box: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    t_s: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    conflict_m: float
    parallel_rad: float
    shared_m: float
    spacing_m: float


def classify_path_pairs(
    paths: ResampledTracks,
    a: np.ndarray,
    b: np.ndarray,
    x_m: np.ndarray,
    y_m: np.ndarray,
    t_s: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    conflict_m: float,
    parallel_rad: float,
    shared_m: float,
    spacing_m: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`classify_paths` for P pairs of paths at once, vectorised; same results.

    Args:
      paths: K resampled paths with ``cell_m >= conflict_m`` (every point within
        ``conflict_m`` of a point then lies in the 3 x 3 cells around it).
      a, b: (P,) int, the pairs' paths (indices into ``paths``); ``a`` plays ``xy_a``.
      x_m, y_m, t_s: (N,) recorded rows in m and s; ``starts``, ``lengths`` (K,) the rows
        of each path's track in them.
    Returns:
      path class (P,) int8 index into PATH_CLASSES, PET (P,) s (NaN where the paths never
      meet or a car never enters the disc), conflict point (P, 2) m (NaN for "none").
    """
    if paths.cell_m < conflict_m:
        raise ValueError(f"cell size {paths.cell_m} m is below conflict_m {conflict_m} m")
    p = a.shape[0]
    classes = np.full(p, _CLASS_CODE[PathClass.NONE], dtype=np.int8)
    pet = np.full(p, np.nan)
    conflict = np.full((p, 2), np.nan)
    if p == 0:
        return classes, pet, conflict
    # each path's cell bounding box: points of A outside B's (grown by a cell) meet nothing
    cx, cy = paths.cell >> CELL_BITS, paths.cell & _CELL_MASK
    nonempty = paths.count > 0
    box = np.zeros((paths.count.shape[0], 4), dtype=np.int64)
    if nonempty.any():
        f = paths.first[nonempty]
        box[nonempty] = np.stack(
            [
                np.minimum.reduceat(cx, f),
                np.maximum.reduceat(cx, f),
                np.minimum.reduceat(cy, f),
                np.maximum.reduceat(cy, f),
            ],
            axis=1,
        )
    inputs = _PairInputs(
        paths, box, x_m, y_m, t_s, starts, lengths, conflict_m, parallel_rad, shared_m, spacing_m
    )
    work = paths.count[a] + paths.count[b]
    cut = np.searchsorted(
        np.cumsum(work), np.arange(_POINTS_PER_CHUNK, work.sum(), _POINTS_PER_CHUNK)
    )
    for sel in np.split(np.arange(p), np.unique(cut)):
        if sel.size:
            classes[sel], pet[sel], conflict[sel] = _classify_chunk(inputs, a[sel], b[sel])
    return classes, pet, conflict


def _nearest_in_other(
    paths: ResampledTracks, box: np.ndarray, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the points of each path ``a[i]`` that have points of ``b[i]`` in the 3 x 3 cells
    around them: (pair, point of a, nearest point of b (the earliest among equals),
    squared distance m^2), in pair order and then path order."""
    p = a.shape[0]
    n_b = paths.count[b]
    gb = concat_ranges(paths.first[b], n_b)
    keys = (np.repeat(np.arange(p, dtype=np.int64), n_b) << _PAIR_SHIFT) | paths.cell[gb]
    order = np.argsort(keys, kind="stable")
    keys, gb = keys[order], gb[order]
    n_a = paths.count[a]
    ga = concat_ranges(paths.first[a], n_a)
    pair = np.repeat(np.arange(p, dtype=np.int64), n_a)
    cell = paths.cell[ga]
    cx, cy = cell >> CELL_BITS, cell & _CELL_MASK
    bb = box[b][pair]
    near = (cx >= bb[:, 0] - 1) & (cx <= bb[:, 1] + 1) & (cy >= bb[:, 2] - 1) & (cy <= bb[:, 3] + 1)
    q = np.flatnonzero(near)
    ga, pair = ga[q], pair[q]
    base = (pair << _PAIR_SHIFT) | cell[q]
    column = base[:, None] + _COLUMNS[None, :]
    lo = np.searchsorted(keys, (column - 1).ravel(), side="left")
    hi = np.searchsorted(keys, (column + 1).ravel(), side="right")
    per_q = (hi - lo).reshape(-1, 3).sum(axis=1)
    cb = gb[concat_ranges(lo, hi - lo)]
    cq = np.repeat(ga, per_q)
    d2 = (paths.xy[cq, 0] - paths.xy[cb, 0]) ** 2 + (paths.xy[cq, 1] - paths.xy[cb, 1]) ** 2
    has = np.flatnonzero(per_q > 0)
    if has.size == 0:
        e = np.zeros(0, np.int64)
        return e, e, e, np.zeros(0)
    seg = (np.cumsum(per_q) - per_q)[has]
    d2_min = np.minimum.reduceat(d2, seg)
    at_min = d2 == np.repeat(d2_min, per_q[has])
    nearest = np.minimum.reduceat(np.where(at_min, cb, _BIG), seg)
    return pair[has], ga[has], nearest, d2_min


def _classify_chunk(
    inputs: _PairInputs, a: np.ndarray, b: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`classify_path_pairs` of the pairs ``a``, ``b`` (P,) of one chunk."""
    paths, conflict_m = inputs.paths, inputs.conflict_m
    p = a.shape[0]
    classes = np.full(p, _CLASS_CODE[PathClass.NONE], dtype=np.int8)
    pet = np.full(p, np.nan)
    conflict = np.full((p, 2), np.nan)
    ok = np.flatnonzero((paths.count[a] >= 2) & (paths.count[b] >= 2))
    if ok.size == 0:
        return classes, pet, conflict
    pair, ga, gb, d2 = _nearest_in_other(paths, inputs.box, a[ok], b[ok])
    d = np.sqrt(d2)
    meet = d <= conflict_m
    pair, ga, gb, d = pair[meet], ga[meet], gb[meet], d[meet]
    if pair.size == 0:
        return classes, pet, conflict
    shared = np.abs(wrap_angle(paths.heading_rad[ga] - paths.heading_rad[gb])) < inputs.parallel_rad
    met_pairs, group_start, group_size = np.unique(pair, return_index=True, return_counts=True)
    n_shared = np.add.reduceat(shared.astype(np.int64), group_start)
    is_shared = n_shared * inputs.spacing_m >= inputs.shared_m
    # conflict point: the first shared meeting point, or else the closest meeting point
    idx = np.arange(pair.shape[0])
    first_shared = np.minimum.reduceat(np.where(shared, idx, _BIG), group_start)
    d_min = np.minimum.reduceat(d, group_start)
    closest = np.minimum.reduceat(
        np.where(d == np.repeat(d_min, group_size), idx, _BIG), group_start
    )
    k = np.where(is_shared, first_shared, closest)
    ka, kb = ga[k], gb[k]
    starts_on = (paths.arc_m[ka] <= 2 * conflict_m) | (paths.arc_m[kb] <= 2 * conflict_m)
    out = ok[met_pairs]
    classes[out] = np.where(
        is_shared,
        np.where(starts_on, _CLASS_CODE[PathClass.FOLLOWING], _CLASS_CODE[PathClass.MERGING]),
        _CLASS_CODE[PathClass.CROSSING],
    )
    point = paths.xy[ka]
    conflict[out] = point
    times = [_times_in_disc(inputs, side[out], point) for side in (a, b)]
    (enter_a, leave_a), (enter_b, leave_b) = times
    pet[out] = np.where(enter_a <= enter_b, enter_b - leave_a, enter_a - leave_b)
    return classes, pet, conflict


def _times_in_disc(
    inputs: _PairInputs, track: np.ndarray, point: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The time in a disc for Q (path, point (Q, 2) m) at once, the disc of radius
    ``conflict_m``: (enter, leave) times (Q,) in s, NaN where the car never enters the
    disc. Only recorded rows near it are tested."""
    paths, x_m, y_m, t_s = inputs.paths, inputs.x_m, inputs.y_m, inputs.t_s
    starts, lengths = inputs.starts, inputs.lengths
    radius_m, spacing_m = inputs.conflict_m, inputs.spacing_m
    q = track.shape[0]
    enter, leave = np.full(q, np.nan), np.full(q, np.nan)
    n = paths.count[track]  # >= 2 (pairs with shorter paths never meet)
    g = concat_ranges(paths.first[track], n)
    which = np.repeat(np.arange(q), n)
    close = (
        np.hypot(paths.xy[g, 0] - point[which, 0], paths.xy[g, 1] - point[which, 1])
        <= radius_m + spacing_m
    )
    seg = np.cumsum(n) - n
    local = g - np.repeat(paths.first[track], n)
    first_close = np.minimum.reduceat(np.where(close, local, _BIG), seg)
    last_close = np.maximum.reduceat(np.where(close, local, -1), seg)
    some = np.flatnonzero(last_close >= 0)
    if some.size == 0:
        return enter, leave
    base = paths.first[track[some]]
    lo = np.maximum(paths.row[base + first_close[some]] - 1, 0)
    after = last_close[some] + 1
    hi = np.where(
        after < n[some],
        paths.row[base + np.minimum(after, n[some] - 1)] + 1,
        lengths[track[some]],
    )
    rows = concat_ranges(starts[track[some]] + lo, hi - lo)
    which = np.repeat(np.arange(some.size), hi - lo)
    inside = (
        np.hypot(x_m[rows] - point[some][which, 0], y_m[rows] - point[some][which, 1]) <= radius_m
    )
    seg = np.cumsum(hi - lo) - (hi - lo)
    first_in = np.minimum.reduceat(np.where(inside, rows, _BIG), seg)
    last_in = np.maximum.reduceat(np.where(inside, rows, -1), seg)
    found = last_in >= 0
    enter[some[found]] = t_s[first_in[found]]
    leave[some[found]] = t_s[last_in[found]]
    return enter, leave
