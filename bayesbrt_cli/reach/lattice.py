"""The lattice of human boxes as arrays: which boxes are one level narrower, which are
mirror images of others (w -> -w), and the monotone closure that makes their tubes nest.
Pure numpy, no I/O: the stage reads and writes the entries."""

from __future__ import annotations

import numpy as np


def mirror_sources(boxes: np.ndarray, mirror: bool) -> np.ndarray:
    """(E,) int: for each box, the stored entry whose mirror image it is, or -1 where the
    box is stored itself (all boxes without ``mirror``; else those with w_lo + w_hi >= 0)."""
    sources = np.full(len(boxes), -1, dtype=np.int64)
    if not mirror:
        return sources
    index = {tuple(np.round(b, 9)): k for k, b in enumerate(boxes)}
    for k, (a_lo, a_hi, w_lo, w_hi) in enumerate(boxes):
        if w_lo + w_hi < -1e-9:
            sources[k] = index[tuple(np.round((a_lo, a_hi, -w_hi, -w_lo), 9))]
    return sources


def children(boxes: np.ndarray, a_levels, w_levels) -> list[list[int]]:
    """For each box, the boxes one level narrower on exactly one side (lo < hi kept)."""
    index = {tuple(np.round(b, 9)): k for k, b in enumerate(boxes)}
    a = list(np.round(a_levels, 9))
    w = list(np.round(w_levels, 9))
    out = []
    for b in np.round(boxes, 9):
        ia, ja, iw, jw = a.index(b[0]), a.index(b[1]), w.index(b[2]), w.index(b[3])
        kids = []
        for lo_a, hi_a, lo_w, hi_w in (
            (ia + 1, ja, iw, jw),
            (ia, ja - 1, iw, jw),
            (ia, ja, iw + 1, jw),
            (ia, ja, iw, jw - 1),
        ):
            if lo_a < hi_a and lo_w < hi_w:
                kids.append(index[(a[lo_a], a[hi_a], w[lo_w], w[hi_w])])
        out.append(kids)
    return out


def narrow_to_wide(boxes: np.ndarray, a_levels, w_levels) -> list[int]:
    """The boxes' indices from narrow to wide (level steps between each box's bounds, then
    index): the order in which a closure over :func:`children` is transitive."""
    a = list(np.round(a_levels, 9))
    w = list(np.round(w_levels, 9))
    width = [
        (a.index(round(b[1], 9)) - a.index(round(b[0], 9)))
        + (w.index(round(b[3], 9)) - w.index(round(b[2], 9)))
        for b in boxes
    ]
    return sorted(range(len(boxes)), key=lambda i: (width[i], i))


def self_mirrored(boxes: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(E,) bool: on a mirror-symmetric lattice (any ``sources`` >= 0), the boxes that are
    their own mirror images (w_lo = -w_hi)."""
    return (sources >= 0).any() & (np.abs(boxes[:, 2] + boxes[:, 3]) <= 1e-9)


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
