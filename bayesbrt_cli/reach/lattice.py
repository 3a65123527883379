"""The lattice of human boxes as arrays: which boxes are one level narrower, which are
mirror images of others (w -> -w), the monotone closure that makes their tubes nest and
the check that they do. Pure numpy, no I/O: the closure and the check read entries
through a loader (entry index -> its values as stored) and hand what they lower to a
writer, which the bank's format supplies.

Every function takes boxes (E, 4) (one box over the whole horizon) or schedules (E, J, 4)
(one box per sub-horizon, the nearest first; :func:`~bayesbrt_cli.reach.query.schedule_boxes`),
with the levels as one list (boxes) or one list per sub-horizon (schedules). A schedule is
one level narrower than another where exactly one sub-horizon's box is one level narrower
on exactly one side, the others equal: the lattice is the product of the sub-horizons'
lattices, and the tubes nest along every one of its axes."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.reach.query import lattice_boxes, schedule_boxes
from bayesbrt_cli.reach.storage import decode, mirror_psi_index

Levels = tuple[tuple[float, ...], tuple[float, ...]]  # (a levels m/s^2, w levels rad/s)


@dataclass(frozen=True)
class Lattice:
    """The boxes of human control bounds a bank holds: one (a levels, w levels) pair per
    sub-horizon, the nearest first; the look-ahead boundaries (J + 1,) 0 = b_0 < ... <
    b_J = horizon, s; and whether mirror images (w -> -w) are read from one stored
    entry."""

    levels: tuple[Levels, ...]
    boundaries_s: tuple[float, ...]
    mirror: bool

    @property
    def n_sub(self) -> int:
        """J, the sub-horizons (1: one box over the whole horizon)."""
        return len(self.levels)

    @property
    def horizon_s(self) -> float:
        return self.boundaries_s[-1]

    @property
    def counts(self) -> list[int]:
        """Boxes of each sub-horizon's lattice, the nearest first."""
        return [lattice_count(a, w)[0] for a, w in self.levels]


def lattice_count(a_levels, w_levels) -> tuple[int, int]:
    """(boxes, boxes that are their own mirror images: w_lo = -w_hi) of one lattice."""
    w = np.asarray(w_levels, dtype=np.float64)
    own = int(sum(abs(w[i] + w[j]) <= 1e-9 for i in range(len(w)) for j in range(i + 1, len(w))))
    pairs_a = math.comb(len(a_levels), 2)
    return pairs_a * math.comb(len(w), 2), pairs_a * own


def stored_count(lattice: Lattice) -> tuple[int, int]:
    """(boxes of the lattice, boxes stored) by counting, without listing them (a lattice
    of many levels is refused before it is built). J > 1 sub-horizons: schedules, the
    product of the sub-horizons' lattices; with ``mirror`` one of each mirror pair is
    stored, (E + the schedules that are their own images) / 2."""
    if lattice.n_sub > 1:
        counts = [lattice_count(a, w) for a, w in lattice.levels]
        n_schedules = math.prod(n for n, _ in counts)
        if not lattice.mirror:
            return n_schedules, n_schedules
        return n_schedules, (n_schedules + math.prod(own for _, own in counts)) // 2
    a_levels, w_levels = lattice.levels[0]
    n_a, n_w = len(a_levels), len(w_levels)
    n_boxes = math.comb(n_a, 2) * math.comb(n_w, 2)
    if not lattice.mirror:
        return n_boxes, n_boxes
    w = np.asarray(w_levels)
    first = np.maximum(np.arange(n_w) + 1, np.searchsorted(w, -w - 1e-9, side="left"))
    w_pairs = int(np.maximum(n_w - first, 0).sum())  # pairs i < j with w_i + w_j >= 0
    return n_boxes, math.comb(n_a, 2) * w_pairs


def lattice_entries(lattice: Lattice) -> tuple[np.ndarray, list, list]:
    """(boxes, a levels, w levels) of the bank's entries. One sub-horizon: the lattice's
    boxes (E, 4) and its two level lists. J > 1: the schedules (E, J, 4)
    (:func:`~bayesbrt_cli.reach.query.schedule_boxes`, far-major, the all-full schedule
    first) and one level list per sub-horizon, the nearest first."""
    if lattice.n_sub == 1:
        a, w = lattice.levels[0]
        return lattice_boxes(a, w), a, w
    levels = lattice.levels
    return schedule_boxes(levels), [a for a, _ in levels], [w for _, w in levels]


def distinct_levels(boxes: np.ndarray) -> tuple:
    """(a levels, w levels) as the boxes' distinct bounds: two arrays for boxes (E, 4),
    one array per sub-horizon for schedules (E, J, 4)."""
    if np.ndim(boxes) == 2:
        return np.unique(boxes[:, :2]), np.unique(boxes[:, 2:])
    return (
        [np.unique(boxes[:, k, :2]) for k in range(boxes.shape[1])],
        [np.unique(boxes[:, k, 2:]) for k in range(boxes.shape[1])],
    )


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


def nested_minimum(
    stored: np.ndarray, narrower: Iterable, mirror_self: bool, mirror_psi
) -> np.ndarray:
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


@dataclass(frozen=True)
class Lowering:
    """What the closure changed in one entry: the points whose stored value it lowered,
    the points it moved into the BRT (the scheme's nesting violations), the largest
    lowering (m), and the lowered entry's least value (m) and BRT share."""

    points_lowered: int
    nesting_fixed: int
    max_lowering: float
    v_min: float
    brt_fraction: float


def monotone_closure(
    boxes: np.ndarray,
    a_levels,
    w_levels,
    load: Callable[[int], np.ndarray],
    rewrite: Callable[[int, np.ndarray, Lowering], None],
    storage: str = "float16",
    sources: np.ndarray | None = None,
    check: Callable[[], None] | None = None,
) -> int:
    """Make the stored tubes nested: V_B <- min(V_B, V_b) for every box b inside B (for
    schedules, (E, J, 4) with one level list per sub-horizon: every schedule b with each
    sub-horizon's box inside B's, one sub-horizon narrowed one level at a time). Returns
    the entries rewritten.

    ``load(k)``: entry k as stored (a mirror image read from its source); ``rewrite(k,
    lowest, lowering)``: store the lowered values of stored entry k. The exact value
    function is monotone in the human box (more human controls, a larger BRT), but a
    non-monotone scheme (ENO2, WENO5) can break it by a few points near the zero level.
    Taking the minimum over the narrower boxes only grows a wider box's BRT (the safe
    side) and restores what the outward lookup relies on. Boxes are processed from narrow
    to wide, one level step at a time, so the closure is transitive; it is idempotent, so
    a resumed build simply runs it again. Only stored entries are rewritten; on a
    mirror-symmetric lattice the closure of a mirror image is the mirror image of its
    source's closure, once the boxes that are their own mirror images are made exactly
    symmetric (also the lower of the two). Both codecs are monotone, so the minimum of
    stored values (or codes) is the stored minimum. ``check`` is called before each entry
    (an interrupt's poll)."""
    if sources is None:
        sources = mirror_sources(boxes, False)
    kids = children(boxes, a_levels, w_levels)
    changed = 0
    # a box that is its own mirror image (w_lo = -w_hi) is made exactly symmetric, the
    # lower of V and its mirror image: the scheme is symmetric only up to rounding, and a
    # mirrored wider box is compared with it, not with its mirror image
    self_mirror = self_mirrored(boxes, sources)
    for k in narrow_to_wide(boxes, a_levels, w_levels):
        if check is not None:
            check()
        if (not kids[k] and not self_mirror[k]) or sources[k] >= 0:
            continue
        values = np.asarray(load(k))
        lowest = nested_minimum(
            values,
            (load(c) for c in kids[k]),
            bool(self_mirror[k]),
            mirror_psi_index(values.shape[0]),
        )
        lowered = lowest < values
        if not lowered.any():
            continue
        low_m, values_m = decode(lowest, storage), decode(values, storage)
        lowering = Lowering(
            points_lowered=int(lowered.sum()),
            nesting_fixed=int(((low_m <= 0) & (values_m > 0)).sum()),
            max_lowering=float((values_m.astype(np.float32) - low_m.astype(np.float32)).max()),
            v_min=float(low_m.min()),
            brt_fraction=float((low_m <= 0).mean()),
        )
        rewrite(k, lowest, lowering)
        changed += 1
    return changed


def check_monotonicity(
    boxes: np.ndarray,
    tolerance: float,
    load: Callable[[int], np.ndarray],
    a_levels=None,
    w_levels=None,
    storage: str = "float16",
    check: Callable[[], None] | None = None,
) -> dict:
    """Nesting of the zero sets and values for every box and each box one level narrower
    on one side (nesting is transitive, so these pairs cover the whole lattice), entries
    read through ``load`` (entry index -> values as stored). For schedules (``boxes`` (E,
    J, 4), the levels one list per sub-horizon): every schedule and each with one
    sub-horizon's box one level narrower on one side, along every axis of every
    sub-horizon's lattice. ``check`` is called before each box (an interrupt's poll)."""
    if a_levels is None or w_levels is None:  # the levels are the boxes' distinct bounds
        a_levels, w_levels = distinct_levels(boxes)
    kids = children(boxes, a_levels, w_levels)
    pairs = 0
    nesting_violations = 0
    worst = 0.0
    for i, narrower in enumerate(kids):
        if check is not None:
            check()
        if not narrower:
            continue
        vi = decode(load(i), storage).astype(np.float32)
        wide_out = vi > 0
        for j in narrower:
            vj = decode(load(j), storage)
            nesting_violations += int(np.count_nonzero((vj <= 0) & wide_out))
            worst = max(worst, float(np.max(vi - vj)))
            pairs += 1
    return {
        "pairs_checked": pairs,
        "nesting_violations": nesting_violations,
        "max_value_increase": worst,
        "tolerance": tolerance,
        "ok": nesting_violations == 0 and worst <= tolerance,
    }
