"""The path relation of one pair, computed pair by pair: the reference that the
package's vectorised pass (``interaction.pairs.classify_path_pairs``) is checked against,
bit for bit (tests/test_pairs.py). Kept here, not in the package, because only tests use it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.interaction.kinematics import wrap_angle
from bayesbrt_cli.interaction.pairs import CELL_BITS, ResampledTracks, resample_tracks_flat


@dataclass(frozen=True)
class PathRelation:
    """How two recorded paths relate. ``pet_s`` is NaN where the paths never meet."""

    path_class: str  # one of PATH_CLASSES
    pet_s: float  # post-encroachment time at the conflict point, s
    conflict_xy: tuple[float, float]  # (nan, nan) for "none"


@dataclass(frozen=True)
class ResampledPath:
    """A recorded path resampled about every ``spacing`` metres of travel.

    ``xy`` (M, 2) m; ``heading_rad`` (M,) direction of travel; ``arc_m`` (M,) arc length;
    ``row`` (M,) the recorded row (within the track) each point was taken from; ``cell``
    (M,) id of the square grid cell (side ``cell_m``) holding each point; ``cells_sorted``
    the same ids sorted (for binary search). A place within ``cell_m`` of the path lies in
    a cell next to (or on) one of the path's cells.
    """

    xy: np.ndarray
    heading_rad: np.ndarray
    arc_m: np.ndarray
    row: np.ndarray
    cell: np.ndarray
    cells_sorted: np.ndarray


def track_path(flat: ResampledTracks, j: int) -> ResampledPath:
    """Track ``j`` of ``flat`` as a :class:`ResampledPath`."""
    sl = slice(int(flat.first[j]), int(flat.first[j] + flat.count[j]))
    cell = flat.cell[sl]
    return ResampledPath(
        flat.xy[sl], flat.heading_rad[sl], flat.arc_m[sl], flat.row[sl], cell, np.sort(cell)
    )


def resample_tracks(
    x_m: np.ndarray,
    y_m: np.ndarray,
    starts: np.ndarray,
    lengths: np.ndarray,
    spacing_m: float,
    cell_m: float,
) -> list[ResampledPath]:
    """:func:`resample_tracks_flat`, one :class:`ResampledPath` per track."""
    flat = resample_tracks_flat(x_m, y_m, starts, lengths, spacing_m, cell_m)
    return [track_path(flat, j) for j in range(starts.shape[0])]


# the 3 x 3 neighbourhood of a cell id (cx << BITS | cy): the id plus these offsets
_NEIGHBOURS = np.array(
    [(dx << CELL_BITS) + dy for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64
)


def _next_to(path: ResampledPath, other: ResampledPath) -> np.ndarray:
    """(M,) bool: points of ``path`` in a cell next to a cell of ``other``."""
    around = (path.cell[:, None] + _NEIGHBOURS[None, :]).ravel()
    return _in_sorted(around, other.cells_sorted).reshape(-1, _NEIGHBOURS.shape[0]).any(1)


def resample_path(xy: np.ndarray, spacing_m: float = 1.0, cell_m: float = 1.5) -> ResampledPath:
    """:func:`resample_tracks` for one (N, 2) path."""
    n = np.array([xy.shape[0]])
    return resample_tracks(xy[:, 0], xy[:, 1], np.zeros(1, np.int64), n, spacing_m, cell_m)[0]


def classify_paths(
    xy_a: np.ndarray,
    t_a: np.ndarray,
    xy_b: np.ndarray,
    t_b: np.ndarray,
    conflict_m: float,
    parallel_rad: float,
    shared_m: float,
    spacing_m: float = 1.0,
    resampled: tuple[ResampledPath, ResampledPath] | None = None,
) -> PathRelation:
    """Classify the spatial relation of two recorded paths and its post-encroachment time.

    Both paths are resampled every ``spacing_m`` of travel. Points of A within ``conflict_m``
    of B's path *meet* B; a meeting point is *parallel* where the two directions differ by
    less than ``parallel_rad``.

    * none: the paths never meet;
    * following: a parallel shared stretch of at least ``shared_m`` that one of the paths
      starts on (they travel the same road one behind the other);
    * merging: such a stretch that both paths join from elsewhere;
    * crossing: they meet, but not along a shared parallel stretch that long.

    The conflict point is the start of the shared stretch (following, merging) or the
    closest meeting point (crossing). PET = time the second car enters a ``conflict_m``
    disc around it minus the time the first car left it (s; negative if both were inside
    at once), from the full-rate recording.

    Args:
      xy_a, xy_b: (N, 2) positions in m; t_a, t_b: (N,) times in s.
      resampled: both paths from :func:`resample_tracks` with ``cell_m = conflict_m``.
    """
    if resampled is None:
        resampled = (
            resample_path(xy_a, spacing_m, conflict_m),
            resample_path(xy_b, spacing_m, conflict_m),
        )
    pa, pb = resampled
    nan = float("nan")
    none = PathRelation("none", nan, (nan, nan))
    if pa.xy.shape[0] < 2 or pb.xy.shape[0] < 2:
        return none
    # grid cells: only points in cells next to the other path's cells can meet it
    ia = np.flatnonzero(_next_to(pa, pb))
    if ia.size == 0:
        return none
    ib = np.flatnonzero(_next_to(pb, pa))
    d2 = ((pa.xy[ia, None, :] - pb.xy[None, ib, :]) ** 2).sum(-1)
    pick = d2.argmin(1)
    nearest_b = ib[pick]
    d_ab = np.sqrt(d2[np.arange(ia.size), pick])
    meet = d_ab <= conflict_m
    if not meet.any():
        return none
    ang = np.abs(wrap_angle(pa.heading_rad[ia] - pb.heading_rad[nearest_b]))
    shared = meet & (ang < parallel_rad)
    if shared.sum() * spacing_m >= shared_m:
        k = int(np.flatnonzero(shared)[0])
        # the stretch starts where a path starts: one follows the other along one road
        starts_on = pa.arc_m[ia[k]] <= 2 * conflict_m or pb.arc_m[nearest_b[k]] <= 2 * conflict_m
        path_class = "following" if starts_on else "merging"
    else:
        k = int(np.argmin(np.where(meet, d_ab, np.inf)))
        path_class = "crossing"
    conflict = pa.xy[ia[k]]
    pet = _post_encroachment_time(xy_a, t_a, pa, xy_b, t_b, pb, conflict, conflict_m, spacing_m)
    return PathRelation(path_class, pet, (float(conflict[0]), float(conflict[1])))


def _in_sorted(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """``np.isin`` for a sorted reference array (a binary search, no sorting)."""
    pos = np.searchsorted(sorted_set, values).clip(max=sorted_set.shape[0] - 1)
    return sorted_set[pos] == values


def _time_in_disc(
    xy: np.ndarray,
    t: np.ndarray,
    path: ResampledPath,
    point: np.ndarray,
    radius_m: float,
    spacing_m: float,
) -> tuple[float, float] | None:
    """(enter, leave) time of a car in a disc, from the recorded rows near it only."""
    close = np.flatnonzero(np.hypot(*(path.xy - point).T) <= radius_m + spacing_m)
    if close.size == 0:
        return None
    lo = max(int(path.row[close[0]]) - 1, 0)
    hi = int(path.row[close[-1] + 1]) + 1 if close[-1] + 1 < path.row.shape[0] else xy.shape[0]
    inside = np.flatnonzero(np.hypot(*(xy[lo:hi] - point).T) <= radius_m)
    if inside.size == 0:
        return None
    return float(t[lo + inside[0]]), float(t[lo + inside[-1]])


def _post_encroachment_time(
    xy_a: np.ndarray,
    t_a: np.ndarray,
    pa: ResampledPath,
    xy_b: np.ndarray,
    t_b: np.ndarray,
    pb: ResampledPath,
    point: np.ndarray,
    radius_m: float,
    spacing_m: float,
) -> float:
    a = _time_in_disc(xy_a, t_a, pa, point, radius_m, spacing_m)
    b = _time_in_disc(xy_b, t_b, pb, point, radius_m, spacing_m)
    if a is None or b is None:
        return float("nan")
    (enter_a, leave_a), (enter_b, leave_b) = a, b
    return enter_b - leave_a if enter_a <= enter_b else enter_a - leave_b
