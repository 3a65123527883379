"""The per-file transform of ``ingest``: one recording (and its map) -> validated rows
(its dataset layout's reader: :mod:`bayesbrt_cli.datasets`), cleaned tracks (frame gaps, heading flips), controls
(:mod:`.kinematics`), robot/human pairs (:mod:`.pairs`), every paired car's reference
path (its lanelet route's centreline with a map, else its own smoothed recorded path)
and the human's route hypotheses, tabulated as Arrow tables (schemas:
:mod:`bayesbrt_cli.formats.ingest`). No file is written here: the stage
(:mod:`bayesbrt_cli.stages.ingest`) caches, combines and publishes.
"""

from __future__ import annotations

import math
import weakref
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from functools import lru_cache, partial
from pathlib import Path

import numpy as np
import pyarrow as pa

from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import InputError, MapError
from bayesbrt_cli.formats.ingest import (
    FRAMES_SCHEMA,
    INTERACTIONS_SCHEMA,
    PATHS_SCHEMA,
    ROUTES_SCHEMA,
)
from bayesbrt_cli.interaction import kinematics as kin
from bayesbrt_cli.interaction.geometry import (
    PolylineGrid,
    map_on_threads,
    project_onto_polylines,
    world_to_relative,
)
from bayesbrt_cli.interaction.lanelet_map import (
    LaneletMap,
    load_lanelet_map,
    match_points,
    reference_path_xy,
    routes_from_matches,
    successor_chains,
)
from bayesbrt_cli.interaction.pairs import (
    classify_path_pairs,
    find_interactions,
    resample_tracks_flat,
)
from bayesbrt_cli.interaction.tracks import FileReadResult, TrackTable
from bayesbrt_cli.processes import thread_pool
from bayesbrt_cli.vocab import PATH_CLASSES, PairRule

__all__ = ["FileOutcome", "cached_map", "process_file"]


PATH_SPACING_M = 1.0  # resampling of recorded paths for the path relation


# route hypotheses: successor chains covering this far beyond the human's lanelet (the
# human model's 40 m of path ahead plus 2 s at 14 m/s), at most this many per lanelet
ROUTE_AHEAD_M = 70.0


MAX_ROUTE_HYPOTHESES = 4


MIN_TRACK_FRAMES = 3


#: A row's recorded velocity (vx, vy) disagrees with its position's change (the central
#: difference of x, y over the neighbouring frames; one-sided at a track's ends) when
#: they differ by more than this many m/s plus this share of the larger of the two speeds
#: (a stop's vx = vy = 0 while the car moves at 8 m/s does; the recordings' own noise,
#: ~0.1 m/s, does not). Such rows are kept and flagged: speed, acceleration and steering
#: come from (vx, vy) as recorded.
VELOCITY_TOLERANCE_MPS = 1.0
VELOCITY_TOLERANCE_SHARE = 0.25

#: Map fit: moving rows (at most this many, evenly spread) are matched to the map; a map
#: with fewer than MIN_MAP_FIT of them on a lanelet, or of those fewer than MIN_MAP_FIT in
#: the lanelet's direction, does not fit the tracks (another scenario's map, a shifted
#: one, swapped bounds) and is warned about.
MAP_FIT_SAMPLE_ROWS = 4096
MIN_MAP_FIT = 0.5


@dataclass
class FileOutcome:
    """Per-file result: tables and the file's part of the ingest report. ``frames`` is an
    iterator of row-group-sized tables, so a large file never holds all its frames at once."""

    report: dict
    interactions: pa.Table | Future | None = None  # a Future while still being computed
    frames: Iterator[pa.Table | Callable[[], pa.Table]] | None = None
    paths: pa.Table | None = None
    n_interactions: int = 0
    routes: pa.Table | None = None


def _file_report(result: FileReadResult) -> dict:
    return {
        "recording": "",
        "path": result.path,
        "layout": result.layout,
        "scenario": result.scenario,
        "status": "ok",
        "rows_read": result.rows_read,
        "rows_kept": 0,
        "rows_rejected": dict(result.rejected_row_counts),
        "tracks_read": 0,
        "tracks_kept": 0,
        "tracks_rejected": {},
        "tracks_corrected": {},
        "tracks_flagged": {},
        "rows_flagged": {},
        "pedestrian_tracks": result.pedestrian_tracks,
        "interactions": 0,
        "map": None,
        "warnings": [],
        "notes": list(result.notes),
        "rejections": [r.to_dict() for r in result.rejections],
    }


def process_file(
    path: Path,
    cfg: Config,
    map_path: Path | None,
    threads: bool = True,
    recording: str | None = None,
    *,
    read: Callable[[Path, Config], FileReadResult],
) -> FileOutcome:
    """Read, clean, pair and tabulate one recording file (no writing). ``read`` is the
    dataset layout's reader (:class:`bayesbrt_cli.datasets.DatasetLayout`, chosen by the
    stage from ``cfg.ingest.layout``). With ``threads``
    the path relations and the interactions table are computed in a thread meanwhile;
    without, in the calling thread (see :func:`thread_pool`). ``recording`` starts the
    interaction ids (``<scenario>/<file stem>`` when ``None``; the stage makes it unique
    over its inputs)."""
    try:
        result = read(path, cfg)
    except InputError as err:
        report = _file_report(FileReadResult(path=str(path), layout="unknown", scenario=""))
        report["recording"] = recording or ""
        report["status"] = "rejected"
        report["rejections"] = [
            {"place": err.place, "reason": "file rejected", "message": err.problem}
        ]
        report["error"] = str(err)
        return FileOutcome(report)
    recording = recording or f"{result.scenario}/{path.stem}"
    report = _file_report(result)
    report["recording"] = recording
    if result.layout == "pedestrian":
        report["status"] = "not_paired"
        return FileOutcome(report)
    table, result.table = result.table, None  # one reference: cleaning may drop columns
    if table is None or len(table) == 0:
        report["status"] = "rejected"
        reasons = ", ".join(f"{k} {v}" for k, v in result.rejected_row_counts.most_common(3))
        report["error"] = (
            f"{path}: no usable rows ({result.rejected_row_count} rejected: {reasons})"
        )
        return FileOutcome(report)
    ic = cfg.ingest
    table, tracks, track_status = _clean_tracks(result, table, ic)
    report["rows_rejected"] = dict(result.rejected_row_counts)
    report["rejections"] = [r.to_dict() for r in result.rejections]
    report["tracks_read"] = int(track_status["read"])
    report["tracks_rejected"] = {k: int(v) for k, v in track_status["rejected"].items()}
    report["tracks_corrected"] = {k: int(v) for k, v in track_status["corrected"].items()}
    report["tracks_flagged"] = {k: int(v) for k, v in track_status["flagged"].items()}
    report["rows_flagged"] = {k: int(v) for k, v in track_status["flagged_rows"].items()}
    for reason, n_rows in report["rows_flagged"].items():
        report["warnings"].append(
            f"{n_rows} row(s) of {report['tracks_flagged'][reason]} track(s): {reason} "
            f"by more than {VELOCITY_TOLERANCE_MPS:g} m/s + {VELOCITY_TOLERANCE_SHARE:.0%} "
            "(kept: their speed, acceleration and steering come from vx, vy as recorded)"
        )
    report["notes"] = list(result.notes)
    if table is None:
        report["status"] = "rejected"
        report["error"] = f"{path}: no usable tracks"
        return FileOutcome(report)
    report["rows_kept"] = len(table)
    report["tracks_kept"] = int(tracks["starts"].shape[0])
    lmap = None
    if map_path is not None:
        try:
            lmap = cached_map(str(map_path), map_path.stat().st_mtime_ns)
            report["map"] = {
                "path": str(map_path),
                "lanelets": len(lmap.lanelets),
                "warnings": list(lmap.warnings),
                "self_intersecting_lanelets": list(lmap.self_intersecting),
                **_map_fit(lmap, table, tracks, ic),
            }
            report["warnings"].extend(_map_fit_warnings(report["map"]))
            if lmap.self_intersecting:
                listed = ", ".join(map(str, lmap.self_intersecting[:10]))
                report["notes"].append(
                    f"{len(lmap.self_intersecting)} lanelet(s) of {map_path} have an outline "
                    f"that crosses itself ({listed}): kept; a point inside a crossing may "
                    "match a neighbouring lanelet"
                )
        except MapError as err:
            report["map"] = {"path": str(map_path), "error": str(err)}
            report["warnings"].append(f"map unusable, using recorded paths: {err}")
    outcome = _pair_and_tabulate(
        path, recording, result.scenario, table, tracks, cfg, lmap, threads
    )
    report["interactions"] = outcome.n_interactions
    outcome.report = report
    return outcome


def _map_fit(lmap: LaneletMap, table: TrackTable, tracks: dict, ic) -> dict:
    """How well the map fits the file's tracks: of up to MAP_FIT_SAMPLE_ROWS moving rows
    (evenly spread over the file), how many lie on a lanelet, and how many of those in its
    direction (within 90 degrees of a one-way lanelet's heading)."""
    moving = np.flatnonzero(tracks["speed"] > ic.moving_speed_mps)
    sample = moving[:: max(1, -(-moving.shape[0] // MAP_FIT_SAMPLE_ROWS))]
    idx, diff = match_points(
        lmap, np.stack([table.x_m[sample], table.y_m[sample]], axis=1), tracks["psi"][sample]
    )
    on = idx >= 0
    return {
        "rows_tested": int(sample.shape[0]),
        "rows_on_lanelet": int(on.sum()),
        "rows_along_lanelet": int((on & (diff <= math.pi / 2)).sum()),
    }


def _map_fit_warnings(fit: dict) -> list[str]:
    """A warning where the map does not fit the tracks (see :func:`_map_fit`)."""
    tested, on, along = fit["rows_tested"], fit["rows_on_lanelet"], fit["rows_along_lanelet"]
    if tested and on < MIN_MAP_FIT * tested:
        return [
            f"the map does not fit the tracks: {on} of {tested} moving rows tested "
            f"({on / tested:.0%}) lie on one of its lanelets (another scenario's map, or "
            f"shifted?); cars off the map keep their recorded paths: {fit['path']}"
        ]
    if on and along < MIN_MAP_FIT * on:
        return [
            f"the map's lanelets run against the traffic: of {on} moving rows on a "
            f"lanelet only {along} ({along / on:.0%}) drive in its direction (left and "
            f"right bounds swapped?): {fit['path']}"
        ]
    return []


@lru_cache(maxsize=16)
def cached_map(path: str, mtime_ns: int) -> LaneletMap:
    """A map parsed once per process (each worker handles many recordings of a scenario)."""
    del mtime_ns  # part of the cache key only
    return load_lanelet_map(path)


def _longest_runs(table: TrackTable, breaks: np.ndarray) -> tuple[np.ndarray, int]:
    """Rows of each track's longest run between ``breaks`` (earliest among equals).

    ``breaks`` (N,) marks rows that start a new run inside their track (rows are sorted by
    (case, track)). Returns the rows kept (bool, (N,)) and how many tracks lost rows."""
    new_track = np.ones(len(table), dtype=bool)
    new_track[1:] = (np.diff(table.case_id) != 0) | (np.diff(table.track_id) != 0)
    seg_starts = np.flatnonzero(new_track | breaks)
    seg_lengths = np.diff(np.append(seg_starts, len(table)))
    track_of_seg = np.cumsum(new_track[seg_starts]) - 1
    order = np.lexsort((seg_starts, -seg_lengths, track_of_seg))
    first = np.concatenate([[True], track_of_seg[order][1:] != track_of_seg[order][:-1]])
    keep_seg = np.zeros(seg_starts.shape[0], dtype=bool)
    keep_seg[order[first]] = True
    return np.repeat(keep_seg, seg_lengths), int(np.unique(track_of_seg[~keep_seg]).size)


def _clean_tracks(
    result: FileReadResult, table: TrackTable, ic
) -> tuple[TrackTable | None, dict, dict]:
    """Frame gaps, position jumps, too-short tracks, heading flips; then controls.
    Rejections are counted."""
    status: dict = {
        "read": 0,
        "rejected": Counter(),
        "corrected": Counter(),
        "flagged": Counter(),
        "flagged_rows": Counter(),
    }
    same_track = (np.diff(table.case_id) == 0) & (np.diff(table.track_id) == 0)
    status["read"] = int(len(table) - same_track.sum()) if len(table) else 0
    # a frame gap: keep each track's longest contiguous run of frames
    row_keep, gap_tracks = _longest_runs(
        table, np.concatenate([[False], same_track & (np.diff(table.frame_id) != 1)])
    )
    if gap_tracks:
        result.reject_rows(
            table.line[~row_keep],
            "frame gap",
            "row after a frame gap in its track; kept the track's longest contiguous run of frames",
        )
        result.notes.append(f"{gap_tracks} track(s) had frame gaps")
        table = table.take(np.flatnonzero(row_keep))
        same_track = (np.diff(table.case_id) == 0) & (np.diff(table.track_id) == 0)
    # a jump farther than any car drives in a frame (a glued track, a bad row the reader's
    # bounds let through): cut there, keep the longest run (positions are bounded: no overflow)
    max_step_m = ic.max_speed_mps * ic.frame_period_s + ic.position_jump_slack_m
    step2 = np.diff(table.x_m) ** 2  # squares: hypot is 5x slower
    step2 += np.diff(table.y_m) ** 2
    jump = same_track & (step2 > max_step_m**2)
    del step2
    if jump.any():
        row_keep, jump_tracks = _longest_runs(table, np.concatenate([[False], jump]))
        result.reject_rows(
            table.line[~row_keep],
            "position jump",
            f"row after a jump of more than {max_step_m:g} m in one frame (faster than "
            f"{ic.max_speed_mps:g} m/s); kept the track's longest run without jumps",
        )
        status["corrected"]["cut at a position jump"] += jump_tracks
        table = table.take(np.flatnonzero(row_keep))
    starts, lengths = kin.contiguous_segments((table.case_id, table.track_id), table.frame_id)
    short = lengths < MIN_TRACK_FRAMES
    if short.any():
        status["rejected"]["shorter than 3 frames"] += int(short.sum())
        short_rows = np.repeat(short, lengths)
        result.reject_rows(
            table.line[short_rows],
            "track too short",
            f"track has fewer than {MIN_TRACK_FRAMES} frames",
        )
        table = table.take(np.flatnonzero(~short_rows))
        if len(table) == 0:
            return None, {}, status
        starts, lengths = kin.contiguous_segments((table.case_id, table.track_id), table.frame_id)
    flips = kin.correct_heading_flips(
        table.psi_rad,
        table.vx_mps,
        table.vy_mps,
        starts,
        lengths,
        min_speed_mps=ic.flip_min_speed_mps,
        track_fraction=ic.flip_track_fraction,
        jump_rad=ic.flip_jump_rad,
    )
    bad = flips.status == "rejected_heading_opposite_velocity"
    for s in ("corrected_full_flip", "corrected_partial_flip"):
        n = int((flips.status == s).sum())
        if n:
            status["corrected"][s.removeprefix("corrected_").replace("_", " ")] += n
    table.psi_rad = flips.psi_rad
    if bad.any():
        status["rejected"]["heading opposite to velocity while moving"] += int(bad.sum())
        bad_rows = np.repeat(bad, lengths)
        result.reject_rows(
            table.line[bad_rows],
            "track rejected: heading opposite to velocity",
            "psi_rad points against the velocity while moving and is not a correctable annotation flip",
        )
        table = table.take(np.flatnonzero(~bad_rows))
        if len(table) == 0:
            return None, {}, status
        starts, lengths = kin.contiguous_segments((table.case_id, table.track_id), table.frame_id)
    odd = _velocity_disagrees(table, starts, lengths, ic.frame_period_s)
    if odd.any():
        reason = "recorded velocity differs from the positions' change"
        status["flagged_rows"][reason] += int(odd.sum())
        status["flagged"][reason] += int(np.count_nonzero(np.add.reduceat(odd, starts)))
    tracks = _track_kinematics(table, starts, lengths, ic)
    tracks["length_med"] = _per_track_median(table.length_m, starts, lengths)
    tracks["width_med"] = _per_track_median(table.width_m, starts, lengths)
    # free the columns no later step reads (8 bytes a row each: 250 MB on 5 M rows)
    for name in ("vx_mps", "vy_mps", "psi_rad", "length_m", "width_m", "line"):
        setattr(table, name, None)
    return table, tracks, status


def _velocity_disagrees(
    table: TrackTable, starts: np.ndarray, lengths: np.ndarray, dt_s: float
) -> np.ndarray:
    """(N,) bool: rows whose recorded velocity differs from their position's change (see
    :data:`VELOCITY_TOLERANCE_MPS`). Tracks have at least 3 rows, sorted by frame;
    positions and speeds are bounded (no overflow)."""
    x, y = table.x_m, table.y_m
    vx, vy = np.empty_like(x), np.empty_like(y)
    vx[1:-1] = (x[2:] - x[:-2]) / (2 * dt_s)
    vy[1:-1] = (y[2:] - y[:-2]) / (2 * dt_s)
    ends = starts + lengths - 1
    vx[starts], vy[starts] = (x[starts + 1] - x[starts]) / dt_s, (y[starts + 1] - y[starts]) / dt_s
    vx[ends], vy[ends] = (x[ends] - x[ends - 1]) / dt_s, (y[ends] - y[ends - 1]) / dt_s
    error = np.hypot(table.vx_mps - vx, table.vy_mps - vy)
    speed = np.maximum(np.hypot(table.vx_mps, table.vy_mps), np.hypot(vx, vy))
    return error > VELOCITY_TOLERANCE_MPS + VELOCITY_TOLERANCE_SHARE * speed


def _track_kinematics(table: TrackTable, starts: np.ndarray, lengths: np.ndarray, ic) -> dict:
    dt = ic.frame_period_s
    w, p = ic.smoothing_window_frames, ic.smoothing_polyorder
    psi = kin.unwrap_per_track(table.psi_rad, starts, lengths)
    # a flip correction switching on mid-track jumps psi by pi: a flip, not a turn
    turning = kin.fold_half_turns(psi, starts, lengths)
    speed = np.hypot(table.vx_mps, table.vy_mps)
    return {
        "starts": starts,
        "lengths": lengths,
        "psi": psi,
        "speed": speed,
        "accel": kin.savgol_per_track(speed, starts, lengths, w, p, deriv=1, dt_s=dt),
        "yaw_rate": kin.savgol_per_track(turning, starts, lengths, w, p, deriv=1, dt_s=dt),
        "accel_causal": kin.causal_savgol_per_track(speed, starts, lengths, w, p, 1, dt),
        "yaw_rate_causal": kin.causal_savgol_per_track(turning, starts, lengths, w, p, 1, dt),
    }


def _per_track_median(values: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """(K,) median of each track's values. Box sizes are constant along most tracks, so only
    the tracks whose values vary are sorted."""
    low = np.minimum.reduceat(values, starts)
    varies = np.flatnonzero(np.maximum.reduceat(values, starts) != low)
    out = low.copy()
    for k in varies.tolist():
        out[k] = np.median(values[starts[k] : starts[k] + lengths[k]])
    return out


_ROUTE_LINES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


#: Tracks on a route before its projection grid is built: a grid costs ~3 ms, the block
#: search ~0.3 ms per track, so it pays off only on a route that recurs.
_GRID_AFTER_TRACKS = 8


@dataclass
class _RouteLine:
    """A route's reference path (M, 2) m, read-only, its projection grid (once the route
    has had ``_GRID_AFTER_TRACKS`` tracks in this process) and that count."""

    line: np.ndarray
    grid: PolylineGrid | None = None
    tracks: int = 0

    def use(self, n_tracks: int) -> _RouteLine:
        self.tracks += n_tracks
        if self.grid is None and self.tracks >= _GRID_AFTER_TRACKS and self.line.shape[0] >= 2:
            self.grid = PolylineGrid.of(self.line)
        return self


def _route_line(lmap: LaneletMap, route: tuple[int, ...], n_tracks: int = 1) -> _RouteLine:
    """A route's reference path: built once per map and route in a process (the same
    routes recur in every recording of a scenario); counts ``n_tracks`` more tracks on it."""
    cache = _ROUTE_LINES.setdefault(lmap, {})
    entry = cache.get(route)
    if entry is None:
        line = reference_path_xy(lmap, route)
        line.setflags(write=False)
        entry = cache[route] = _RouteLine(line)
    return entry.use(n_tracks)


#: Rows projected onto route centrelines per pass (:func:`_reference_paths`).
PROJECTED_ROWS_PER_PASS = 500_000


def _reference_paths(
    lmap: LaneletMap | None,
    table: TrackTable,
    tracks: dict,
    paired: np.ndarray,
    moving: np.ndarray,
    in_frames: np.ndarray,
    ic,
    threads: bool = False,
) -> tuple[np.ndarray, np.ndarray, list[str], list[tuple[int, ...]], list[np.ndarray], np.ndarray]:
    """Reference path of every paired track and each row's coordinates on it.

    A track's reference path is the concatenated centreline of its lanelet route when a map
    is given and the route is non-empty; otherwise its own Savitzky-Golay-smoothed recorded
    path, on which a row's arc length is the smoothed distance travelled and its lateral
    offset the raw position's distance left of the smoothed one, across the heading.

    Returns (arc (N,), lateral (N,), NaN outside ``in_frames`` for map paths and for unpaired
    rows; per paired track: source, route, polyline (M, 2); and each row's lanelet as
    matched for the routes, (N,) indices into ``lmap.lanelets``: -1 none, -2 not matched
    (no map, not paired or not moving)). With ``threads`` the map projection runs its
    passes on two threads.
    """
    starts, lengths = tracks["starts"], tracks["lengths"]
    n = len(table)
    arc = np.full(n, np.nan)
    lateral = np.full(n, np.nan)
    sub_lengths = lengths[paired]
    rows = kin.concat_ranges(starts[paired], sub_lengths)
    sub_starts = np.cumsum(sub_lengths) - sub_lengths
    # positions are gathered (rows) where used, a bounded number at a time without a map:
    # all paired rows at once are 3 x 8 bytes a row of the file
    x, y, psi = table.x_m, table.y_m, tracks["psi"]
    routes: list[tuple[int, ...]] = [()] * paired.shape[0]
    row_lanelet = np.full(n, -2, dtype=np.intp)
    if lmap is not None:
        use = moving[rows]
        idx = np.full(rows.shape[0], -1, dtype=np.intp)
        diff = np.full(rows.shape[0], np.nan)
        at = rows[use]
        if at.size:
            idx[use], diff[use] = match_points(
                lmap, np.stack([x[at], y[at]], axis=1), psi[at], n_threads=2 if threads else 1
            )
        row_lanelet[at] = idx[use]
        routes = routes_from_matches(lmap, idx, diff, use, sub_starts, sub_lengths)
        del idx, diff, at, use
    lines: list[np.ndarray | None] = [None] * paired.shape[0]
    entries = {
        route: _route_line(lmap, route, n_tracks)
        for route, n_tracks in Counter(routes).items()
        if route
    }
    for j, route in enumerate(routes):
        entry = entries.get(route)
        if entry is not None and entry.line.shape[0] >= 2:
            lines[j] = entry.line
        else:
            routes[j] = ()
    on_map = np.flatnonzero([line is not None for line in lines])
    if on_map.size:
        # the rows frames.parquet keeps of every map-path track, each onto its route's
        # centreline: the tracks of one route share its line, prepared once (not once per
        # track: on 5 M rows that was 0.8 GB of segment arrays), in bounded passes
        distinct: dict[tuple[int, ...], int] = {}
        route_of = np.array([distinct.setdefault(routes[j], len(distinct)) for j in on_map])
        route_lines = [entries[route].line for route in distinct]
        route_grids = [entries[route].grid for route in distinct]
        local = kin.concat_ranges(sub_starts[on_map], sub_lengths[on_map])
        line_of = np.repeat(route_of, sub_lengths[on_map])
        use = in_frames[rows[local]]
        target, line_of = rows[local[use]], line_of[use]
        del local, use

        def project(part: slice) -> None:
            at = target[part]
            arc[at], lateral[at], _ = project_onto_polylines(
                np.stack([x[at], y[at]], axis=1), line_of[part], route_lines, route_grids
            )

        passes = range(0, target.shape[0], PROJECTED_ROWS_PER_PASS)
        map_on_threads(  # each pass writes rows of its own
            lambda a: project(slice(a, a + PROJECTED_ROWS_PER_PASS)), passes, 2 if threads else 1
        )
    fallback = np.array([line is None for line in lines], dtype=bool)
    fb = np.flatnonzero(fallback)
    # the smoothed recorded path of every fallback track, a bounded number of rows at a time
    bounds = np.searchsorted(
        np.cumsum(sub_lengths[fb]), np.arange(1, 1 + sub_lengths[fb].sum() // 250_000) * 250_000
    )
    for group in np.split(fb, np.unique(bounds)):
        if group.size:
            _recorded_paths(
                group, sub_starts, sub_lengths, rows, x, y, psi, arc, lateral, lines, ic
            )
    sources = ["recorded" if f else "map" for f in fallback.tolist()]
    return arc, lateral, sources, routes, lines, row_lanelet


def _recorded_paths(
    group: np.ndarray,
    sub_starts: np.ndarray,
    sub_lengths: np.ndarray,
    rows: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    psi: np.ndarray,
    arc: np.ndarray,
    lateral: np.ndarray,
    lines: list,
    ic,
) -> None:
    """Fill arc, lateral and lines for tracks ``group`` (indices into the paired tracks)
    from their own Savitzky-Golay-smoothed recorded paths (vectorised over the group).
    ``x``, ``y``, ``psi`` are (N,) over the file; ``rows`` the paired tracks' rows in it."""
    local = rows[kin.concat_ranges(sub_starts[group], sub_lengths[group])]
    lengths = sub_lengths[group]
    starts = np.cumsum(lengths) - lengths
    fx, fy, fpsi = x[local], y[local], psi[local]
    w, p = ic.smoothing_window_frames, ic.smoothing_polyorder
    xs = kin.savgol_per_track(fx, starts, lengths, w, p)
    ys = kin.savgol_per_track(fy, starts, lengths, w, p)
    step = np.zeros(fx.shape[0])
    step[1:] = np.hypot(np.diff(xs), np.diff(ys))
    step[starts] = 0.0
    travelled = np.cumsum(step)
    travelled -= np.repeat(travelled[starts], lengths)
    c, sn = np.cos(fpsi), np.sin(fpsi)
    arc[local] = travelled
    lateral[local] = -sn * (fx - xs) + c * (fy - ys)
    keep = step > 0.01  # the polyline: smoothed positions, standstill repeats dropped
    keep[starts] = True
    track = np.repeat(np.arange(group.shape[0]), lengths)
    counts = np.bincount(track[keep], minlength=group.shape[0])
    pieces = np.split(np.stack([xs[keep], ys[keep]], axis=1), np.cumsum(counts)[:-1])
    for j, piece, cos0, sin0 in zip(group.tolist(), pieces, c[starts], sn[starts], strict=True):
        # a car that never moved: a 1 m stub along its heading
        lines[j] = piece if piece.shape[0] >= 2 else np.array([piece[0], piece[0] + [cos0, sin0]])


def _path_relations(
    table: TrackTable,
    time_s: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    r: np.ndarray,
    h: np.ndarray,
    ic,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Path class and PET of every interaction's two recorded paths, once per unordered
    pair (all pairs at once, :func:`classify_path_pairs`).

    Args:
      r, h: (P,) robot and human track indices. Returns path class (P,) str (object),
      PET per unordered pair (U,) s and (P,) index of each interaction's unordered pair.
    """
    k = starts.shape[0]
    lo, hi = np.minimum(r, h), np.maximum(r, h)
    pair_keys, pair_of = np.unique(lo * k + hi, return_inverse=True)
    first, second = pair_keys // k, pair_keys % k
    needed = np.unique(np.concatenate([first, second]))
    if needed.shape[0] == k:  # every track is paired: its rows are the whole table
        x_needed, y_needed = table.x_m, table.y_m
    else:
        needed_rows = kin.concat_ranges(starts[needed], lengths[needed])
        x_needed, y_needed = table.x_m[needed_rows], table.y_m[needed_rows]
        del needed_rows
    paths = resample_tracks_flat(
        x_needed,
        y_needed,
        np.cumsum(lengths[needed]) - lengths[needed],
        lengths[needed],
        PATH_SPACING_M,
        ic.path_conflict_distance_m,
    )
    del x_needed, y_needed
    codes, pets, _ = classify_path_pairs(
        paths,
        np.searchsorted(needed, first),
        np.searchsorted(needed, second),
        table.x_m,
        table.y_m,
        time_s,
        starts[needed],
        lengths[needed],
        ic.path_conflict_distance_m,
        ic.path_parallel_angle_rad,
        ic.path_shared_length_m,
        spacing_m=PATH_SPACING_M,
    )
    classes = np.array(PATH_CLASSES, dtype=object)[codes]
    return classes, pets, pair_of


#: Rows per pass of :func:`_steering` (whole tracks): bounds its half-dozen temporaries.
_STEER_ROWS_PER_PASS = 1 << 20


def _steering(tracks: dict, veh, ic) -> np.ndarray:
    """(N,) kinematic-bicycle steering, rad, held over the rows where it is unobservable
    (:func:`kin.bicycle_steering_from_yaw_rate`, :func:`kin.forward_fill_per_track`), in
    passes of whole tracks (same values: both work element- or track-wise)."""
    starts, lengths = tracks["starts"], tracks["lengths"]
    ends = starts + lengths
    steer = np.empty(tracks["speed"].shape[0])
    k = 0
    while k < starts.shape[0]:
        stop = max(int(np.searchsorted(ends, starts[k] + _STEER_ROWS_PER_PASS, "right")), k + 1)
        rows = slice(int(starts[k]), int(ends[stop - 1]))
        part, valid = kin.bicycle_steering_from_yaw_rate(
            tracks["speed"][rows],
            tracks["yaw_rate"][rows],
            veh.lr_m,
            veh.lf_m,
            veh.max_steer_rad,
            ic.min_steer_speed_mps,
        )
        steer[rows] = kin.forward_fill_per_track(
            part, valid, starts[k:stop] - rows.start, lengths[k:stop], fill=0.0
        )
        k = stop
    return steer


def _pair_and_tabulate(
    path: Path,
    recording: str,
    scenario: str,
    table: TrackTable,
    tracks: dict,
    cfg: Config,
    lmap: LaneletMap | None,
    threads: bool = True,
) -> FileOutcome:
    ic, veh = cfg.ingest, cfg.vehicle
    dt = ic.frame_period_s
    starts, lengths = tracks["starts"], tracks["lengths"]
    first_frame = table.frame_id[starts]
    frames_needed = lambda seconds: int(math.ceil(seconds / dt - 1e-9))  # noqa: E731
    windows = find_interactions(
        table.case_id[starts],
        starts,
        lengths,
        first_frame,
        table.x_m,
        table.y_m,
        tracks["psi"],
        min_overlap_frames=frames_needed(ic.min_overlap_s),
        half_x_m=ic.domain_half_extent_x_m,
        half_y_m=ic.domain_half_extent_y_m,
        min_in_domain_frames=frames_needed(ic.min_in_domain_s),
        max_closest_m=ic.max_closest_distance_m,
        n_threads=2 if threads else 1,
    )
    if len(windows) and ic.pair_rule == PairRule.LOWER_ID_ROBOT:
        keep = table.track_id[starts[windows.robot]] < table.track_id[starts[windows.human]]
        windows = type(windows)(*(getattr(windows, f)[keep] for f in windows.__dataclass_fields__))
    if len(windows) == 0:
        return FileOutcome({})
    time_s = table.timestamp_ms / 1000.0
    table.timestamp_ms = None  # time_s from here on
    # path relations in a thread from here on (with threads): numpy releases the GIL in
    # their big steps, so they overlap the reference paths and the frames
    pool = thread_pool(threads, 1)
    relations = pool.submit(
        _path_relations, table, time_s, starts, lengths, windows.robot, windows.human, ic
    )
    steer = _steering(tracks, veh, ic)
    moving = tracks["speed"] > ic.moving_speed_mps
    r, h = windows.robot, windows.human
    paired = np.unique(np.concatenate([r, h]))
    # rows of frames.parquet: the window and up to frames_context_s either side
    row_of = lambda k, frame: starts[k] + (frame - first_frame[k])  # noqa: E731
    context = int(round(ic.frames_context_s / dt))
    frames_first = np.maximum(windows.overlap_first_frame, windows.first_frame - context)
    frames_last = np.minimum(windows.overlap_last_frame, windows.last_frame + context)
    n_frames = frames_last - frames_first + 1
    rows_r = kin.concat_ranges(row_of(r, frames_first), n_frames)
    rows_h = kin.concat_ranges(row_of(h, frames_first), n_frames)
    in_frames = np.zeros(len(table), dtype=bool)
    in_frames[rows_r] = True
    in_frames[rows_h] = True
    arc, lateral, sources, routes, lines, row_lanelet = _reference_paths(
        lmap, table, tracks, paired, moving, in_frames, ic, threads
    )
    source_of = np.full(starts.shape[0], "", dtype=object)
    source_of[paired] = sources
    case = table.case_id[starts[r]]
    rid, hid = table.track_id[starts[r]], table.track_id[starts[h]]
    ids = [
        f"{recording}/{c}/{a}-{b}"
        for c, a, b in zip(case.tolist(), rid.tolist(), hid.tolist(), strict=True)
    ]

    def interactions_table() -> pa.Table:
        """The interactions table, column by column (path relations from the thread)."""
        classes, pets, pair_of = relations.result()
        length_med, width_med = tracks["length_med"], tracks["width_med"]
        pet = pets[pair_of]
        columns = {
            "interaction_id": ids,
            "scenario": [scenario] * len(ids),
            "source_file": [str(path)] * len(ids),
            "case_id": case,
            "robot_track_id": rid,
            "human_track_id": hid,
            "start_time_s": time_s[row_of(r, windows.first_frame)],
            "end_time_s": time_s[row_of(r, windows.last_frame)],
            "duration_s": (windows.last_frame - windows.first_frame + 1) * dt,
            "overlap_start_time_s": time_s[row_of(r, windows.overlap_first_frame)],
            "overlap_end_time_s": time_s[row_of(r, windows.overlap_last_frame)],
            "min_distance_m": windows.min_distance_m,
            "min_distance_time_s": time_s[row_of(r, windows.min_distance_frame)],
            "path_class": classes[pair_of].tolist(),
            "pet_s": pa.array(pet, mask=np.isnan(pet)),
            "robot_length_m": length_med[r],
            "robot_width_m": width_med[r],
            "human_length_m": length_med[h],
            "human_width_m": width_med[h],
            "robot_path_source": source_of[r].tolist(),
            "human_path_source": source_of[h].tolist(),
            "n_frames": n_frames,
        }
        return pa.Table.from_pydict(columns, schema=INTERACTIONS_SCHEMA)

    interactions = pool.submit(interactions_table)  # after the relations (one worker, FIFO)
    pool.shutdown(wait=False)
    # per-frame table: the window and up to frames_context_s either side within the overlap
    which = np.repeat(np.arange(len(ids), dtype=np.int32), n_frames)
    frame_ids = table.frame_id[rows_r]
    in_window = (frame_ids >= windows.first_frame[which]) & (frame_ids <= windows.last_frame[which])
    car = {
        "x_m": table.x_m,
        "y_m": table.y_m,
        "psi_rad": tracks["psi"],
        "speed_mps": tracks["speed"],
        "accel_mps2": tracks["accel"],
        "yaw_rate_radps": tracks["yaw_rate"],
        "accel_causal_mps2": tracks["accel_causal"],
        "yaw_rate_causal_radps": tracks["yaw_rate_causal"],
        "steer_rad": steer,
        "arc_length_m": arc,
        "lateral_offset_m": lateral,
    }
    human_lanelet, routes_table = _human_lanelets(
        lmap, table, tracks["psi"], rows_h, n_frames, row_lanelet, scenario, str(path)
    )
    del row_lanelet
    frames = _frames_chunks(
        ids, n_frames, rows_r, rows_h, frame_ids, in_window, car, time_s, human_lanelet
    )
    lens = np.array([line.shape[0] for line in lines], dtype=np.int32)
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int32)
    flat = np.concatenate(lines) if lines else np.zeros((0, 2))
    route_flat = np.array([x for route in routes for x in route], dtype=np.int64)
    route_offsets = np.concatenate([[0], np.cumsum([len(x) for x in routes])]).astype(np.int32)
    paths = pa.Table.from_pydict(
        {
            "scenario": [scenario] * paired.shape[0],
            "source_file": [str(path)] * paired.shape[0],
            "case_id": table.case_id[starts[paired]],
            "track_id": table.track_id[starts[paired]],
            "path_source": sources,
            "route_lanelet_ids": pa.ListArray.from_arrays(
                pa.array(route_offsets), pa.array(route_flat)
            ),
            "x_m": pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat[:, 0])),
            "y_m": pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat[:, 1])),
        },
        schema=PATHS_SCHEMA,
    )
    return FileOutcome(
        {}, interactions, frames, paths, n_interactions=len(ids), routes=routes_table
    )


def _human_lanelets(
    lmap: LaneletMap | None,
    table: TrackTable,
    psi: np.ndarray,
    rows_h: np.ndarray,
    n_frames: np.ndarray,
    row_lanelet: np.ndarray,
    scenario: str,
    source_file: str,
) -> tuple[np.ndarray, pa.Table]:
    """The human's lanelet at every frame row (aligned with ``rows_h``) and the route
    hypotheses from each of them. A row is matched from its own position and heading
    alone (``row_lanelet``: the rows matched already, -2 elsewhere); where it matches
    none, the last match earlier in the same interaction holds (-1 before any, or without
    a map). Nothing later than the row is used, so a monitor could do the same online."""
    out = np.full(rows_h.shape[0], -1, dtype=np.int64)
    if lmap is None or rows_h.size == 0:
        return out, ROUTES_SCHEMA.empty_table()
    unique, inverse = np.unique(rows_h, return_inverse=True)
    idx = row_lanelet[unique]
    todo = np.flatnonzero(idx == -2)  # rows the route match skipped (standing still)
    if todo.size:
        at = unique[todo]
        idx[todo] = match_points(lmap, np.stack([table.x_m[at], table.y_m[at]], axis=1), psi[at])[0]
    ids = np.array([ll.lanelet_id for ll in lmap.lanelets], dtype=np.int64)
    matched = np.where(idx >= 0, ids[np.maximum(idx, 0)], -1)[inverse]
    # hold the last match within each interaction (its rows are consecutive, in frame order):
    # the running maximum of matched row positions, unless it lies in an earlier interaction
    n = matched.shape[0]
    start_of = np.repeat(np.cumsum(n_frames) - n_frames, n_frames)
    last = np.maximum.accumulate(np.where(matched >= 0, np.arange(n), -1))
    out = np.where(last >= start_of, matched[np.maximum(last, 0)], -1)
    cols: dict[str, list] = {n: [] for n in ROUTES_SCHEMA.names}
    for lanelet_id in sorted(set(out[out >= 0].tolist())):
        chains = successor_chains(lmap, lanelet_id, ROUTE_AHEAD_M, MAX_ROUTE_HYPOTHESES)
        before = sorted(lmap.predecessors.get(lanelet_id, ()))[:1]  # a stretch behind the car
        for k, chain in enumerate(chains):
            line = reference_path_xy(lmap, (*before, *chain))
            cols["scenario"].append(scenario)
            cols["source_file"].append(source_file)
            cols["lanelet_id"].append(lanelet_id)
            cols["hypothesis"].append(k)
            cols["lanelet_ids"].append(list(chain))
            cols["x_m"].append(line[:, 0].tolist())
            cols["y_m"].append(line[:, 1].tolist())
    return out, pa.Table.from_pydict(cols, schema=ROUTES_SCHEMA)


FRAME_ROWS_PER_GROUP = 250_000


def _frames_chunks(
    ids: list[str],
    n_over: np.ndarray,
    rows_r: np.ndarray,
    rows_h: np.ndarray,
    frame_ids: np.ndarray,
    in_window: np.ndarray,
    car: dict,
    time_s: np.ndarray,
    human_lanelet: np.ndarray,
) -> Iterator[Callable[[], pa.Table]]:
    """The frames table in whole-interaction chunks of about FRAME_ROWS_PER_GROUP rows, each
    as a function that builds it (called in the encoding threads)."""
    ends = np.cumsum(n_over)
    first = 0
    while first < len(ids):
        last = int(
            np.searchsorted(ends, ends[first] - n_over[first] + FRAME_ROWS_PER_GROUP, side="right")
        )
        last = max(last, first + 1)
        sl = slice(int(ends[first] - n_over[first]), int(ends[last - 1]))
        which = np.repeat(np.arange(last - first, dtype=np.int32), n_over[first:last])
        yield partial(
            _frames_table,
            ids[first:last],
            which,
            rows_r[sl],
            rows_h[sl],
            frame_ids[sl],
            in_window[sl],
            car,
            time_s,
            human_lanelet[sl],
        )
        first = last


def _frames_table(
    ids: list[str],
    which: np.ndarray,
    rows_r: np.ndarray,
    rows_h: np.ndarray,
    frame_ids: np.ndarray,
    in_window: np.ndarray,
    car: dict,
    time_s: np.ndarray,
    human_lanelet: np.ndarray,
) -> pa.Table:
    cols: dict[str, pa.Array | np.ndarray] = {
        "interaction_id": pa.DictionaryArray.from_arrays(
            pa.array(which), pa.array(ids, pa.string())
        ).cast(pa.string()),
        "frame_id": frame_ids,
        "time_s": time_s[rows_r],
        "in_window": in_window,
    }
    for role, rows in (("robot", rows_r), ("human", rows_h)):
        for name, values in car.items():
            cols[f"{role}_{name}"] = values[rows]
    robot = [car[c][rows_r] for c in ("x_m", "y_m", "psi_rad", "speed_mps")]
    human = [car[c][rows_h] for c in ("x_m", "y_m", "psi_rad", "speed_mps")]
    relative = world_to_relative(*robot, *human)
    for name, values in zip(
        ("px_m", "py_m", "psi_rel_rad", "v_r_mps", "v_h_mps"), relative, strict=True
    ):
        cols[name] = values
    cols["distance_m"] = np.hypot(human[0] - robot[0], human[1] - robot[1])
    cols["human_lanelet_id"] = human_lanelet
    return pa.Table.from_pydict(cols, schema=FRAMES_SCHEMA)
