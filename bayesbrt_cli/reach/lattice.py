"""The lattice of human boxes as arrays: which boxes are one level narrower, which are
mirror images of others (w -> -w), and the monotone closure that makes their tubes nest.
Pure numpy, no I/O: the stage reads and writes the entries.

Every function takes boxes (E, 4) (one box over the whole horizon) or schedules (E, J, 4)
(one box per sub-horizon, the nearest first; :func:`~bayesbrt_cli.reach.query.schedule_boxes`),
with the levels as one list (boxes) or one list per sub-horizon (schedules). A schedule is
one level narrower than another where exactly one sub-horizon's box is one level narrower
on exactly one side, the others equal: the lattice is the product of the sub-horizons'
lattices, and the tubes nest along every one of its axes."""

from __future__ import annotations

import numpy as np


def as_schedules(boxes: np.ndarray) -> np.ndarray:
    """(E, J, 4) float64: schedules as given, or boxes (E, 4) as one-sub-horizon schedules."""
    boxes = np.asarray(boxes, dtype=np.float64)
    return boxes[:, None] if boxes.ndim == 2 else boxes


def _per_sub_horizon(boxes: np.ndarray, a_levels, w_levels) -> tuple[list, list]:
    """The level lists of each sub-horizon: (a_levels,) for boxes (E, 4), else as given."""
    if np.asarray(boxes).ndim == 2:
        return [a_levels], [w_levels]
    return list(a_levels), list(w_levels)


def _key(schedule: np.ndarray) -> tuple:
    return tuple(np.round(np.asarray(schedule).reshape(-1), 9))


def mirror_sources(boxes: np.ndarray, mirror: bool) -> np.ndarray:
    """(E,) int: for each box (or schedule), the stored entry whose mirror image it is, or
    -1 where it is stored itself. Without ``mirror`` every entry is stored. A schedule's
    mirror image has every sub-horizon's box mirrored (w_lo, w_hi) -> (-w_hi, -w_lo); of
    each pair the one stored is decided by the farthest sub-horizon whose box is not its
    own mirror image: stored where its w_lo + w_hi > 0 (so a far solve is only needed for
    far boxes with w_lo + w_hi >= 0). For boxes: stored where w_lo + w_hi >= 0."""
    schedules = as_schedules(boxes)
    sources = np.full(len(schedules), -1, dtype=np.int64)
    if not mirror:
        return sources
    index = {_key(s): e for e, s in enumerate(schedules)}
    sums = schedules[..., 2] + schedules[..., 3]  # (E, J)
    for e, s in enumerate(schedules):
        tilted = np.flatnonzero(np.abs(sums[e]) > 1e-9)
        if tilted.size and sums[e, tilted[-1]] < 0:
            image = np.stack([s[:, 0], s[:, 1], -s[:, 3], -s[:, 2]], axis=1)
            sources[e] = index[_key(image)]
    return sources


def children(boxes: np.ndarray, a_levels, w_levels) -> list[list[int]]:
    """For each box, the boxes one level narrower on exactly one side (lo < hi kept); for
    each schedule (``boxes`` (E, J, 4), the levels one list per sub-horizon), the
    schedules with one sub-horizon's box so narrowed and the others the same."""
    schedules = as_schedules(boxes)
    a_all, w_all = _per_sub_horizon(boxes, a_levels, w_levels)
    index = {_key(s): e for e, s in enumerate(schedules)}
    a = [list(np.round(levels, 9)) for levels in a_all]
    w = [list(np.round(levels, 9)) for levels in w_all]
    out = []
    for s in np.round(schedules, 9):
        kids = []
        for k, b in enumerate(s):
            ak, wk = a[k], w[k]
            ia, ja, iw, jw = ak.index(b[0]), ak.index(b[1]), wk.index(b[2]), wk.index(b[3])
            for lo_a, hi_a, lo_w, hi_w in (
                (ia + 1, ja, iw, jw),
                (ia, ja - 1, iw, jw),
                (ia, ja, iw + 1, jw),
                (ia, ja, iw, jw - 1),
            ):
                if lo_a < hi_a and lo_w < hi_w:
                    narrowed = s.copy()
                    narrowed[k] = (ak[lo_a], ak[hi_a], wk[lo_w], wk[hi_w])
                    kids.append(index[_key(narrowed)])
        out.append(kids)
    return out


def narrow_to_wide(boxes: np.ndarray, a_levels, w_levels) -> list[int]:
    """The boxes' (or schedules') indices from narrow to wide (level steps between each
    box's bounds, summed over the sub-horizons, then index): the order in which a closure
    over :func:`children` is transitive."""
    schedules = as_schedules(boxes)
    a_all, w_all = _per_sub_horizon(boxes, a_levels, w_levels)
    width = np.zeros(len(schedules), dtype=np.int64)
    for k in range(schedules.shape[1]):
        a = list(np.round(a_all[k], 9))
        w = list(np.round(w_all[k], 9))
        width += np.array(
            [
                (a.index(round(b[1], 9)) - a.index(round(b[0], 9)))
                + (w.index(round(b[3], 9)) - w.index(round(b[2], 9)))
                for b in schedules[:, k]
            ],
            dtype=np.int64,
        )
    return sorted(range(len(schedules)), key=lambda i: (int(width[i]), i))


def self_mirrored(boxes: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(E,) bool: on a mirror-symmetric lattice (any ``sources`` >= 0), the boxes (or
    schedules: every sub-horizon's box) that are their own mirror images (w_lo = -w_hi)."""
    schedules = as_schedules(boxes)
    own = (np.abs(schedules[..., 2] + schedules[..., 3]) <= 1e-9).all(axis=1)
    return (sources >= 0).any() & own


def nested_minimum(stored: np.ndarray, narrower, mirror_self: bool, mirror_psi) -> np.ndarray:
    """One box's closed values: the minimum of its own stored values (disk order (psi, vR,
    vH, px, py)) and those of every narrower box in ``narrower`` (an iterable of arrays of
    the same shape); with ``mirror_self`` also its own mirror image (psi through
    ``mirror_psi``, an index array, and py reversed), so that it is exactly symmetric.
    Both codecs are monotone, so the minimum of codes is the code of the minimum."""
    lowest = np.array(stored, copy=True)
    for values in narrower:
        np.minimum(lowest, values, out=lowest)
    if mirror_self:
        np.minimum(lowest, lowest[mirror_psi][..., ::-1], out=lowest)
    return lowest
