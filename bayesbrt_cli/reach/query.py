"""Queries on a bank of BRTs: the box lattice, conservative lookup, values at states, slice
areas, the safe robot control. Pure numpy (no I/O): replay calls these per step.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np

from bayesbrt_cli.reach.dynamics import RelativeDynamics, optimal_robot_control
from bayesbrt_cli.reach.grid import Grid

__all__ = [
    "interpolate",
    "lattice_boxes",
    "multilinear_stencil",
    "outward_box",
    "outward_boxes",
    "outward_indices",
    "outward_schedules",
    "safe_control",
    "schedule_boxes",
    "slice_area",
    "slice_areas",
    "slice_plane",
    "slice_planes",
    "value_gradient",
]


def lattice_boxes(a_levels, w_levels) -> np.ndarray:
    """(E, 4) every box (a_lo, a_hi, w_lo, w_hi) with lo < hi on the levels; the full box
    (first and last levels) is entry 0."""
    a_pairs = [(lo, hi) for lo, hi in itertools.combinations(a_levels, 2)]
    w_pairs = [(lo, hi) for lo, hi in itertools.combinations(w_levels, 2)]
    boxes = [(a0, a1, w0, w1) for a0, a1 in a_pairs for w0, w1 in w_pairs]
    full = (a_levels[0], a_levels[-1], w_levels[0], w_levels[-1])
    boxes.remove(full)
    return np.array([full, *boxes], dtype=np.float64)


def schedule_boxes(levels) -> np.ndarray:
    """(E, J, 4) every schedule of boxes on the sub-horizons' lattices: ``levels`` holds
    (a levels, w levels) per sub-horizon, the nearest first; each sub-horizon's boxes in
    :func:`lattice_boxes` order. Far-major: the farthest sub-horizon's box varies
    slowest, so the schedules that share a far box (and a far solve) are contiguous;
    entry e = sum_k i_k * n_0 * ... * n_k-1 for box i_k of sub-horizon k's n_k. The
    all-full schedule is entry 0; with one sub-horizon this is ``lattice_boxes``
    (as (E, 1, 4))."""
    per = [lattice_boxes(a, w) for a, w in levels]
    digits = np.indices([len(p) for p in reversed(per)]).reshape(len(per), -1)[::-1]
    return np.stack([per[k][digits[k]] for k in range(len(per))], axis=1)


def outward_schedules(schedules, levels) -> np.ndarray:
    """(N, J, 4) level indices of the smallest lattice schedule containing each schedule
    of ``schedules`` (N, J, 4): every sub-horizon's box rounded outward on its own
    lattice (:func:`outward_boxes`; ``levels`` as in :func:`schedule_boxes`)."""
    schedules = np.asarray(schedules, dtype=np.float64).reshape(-1, len(levels), 4)
    return np.stack(
        [outward_boxes(schedules[:, k], a, w) for k, (a, w) in enumerate(levels)], axis=1
    )


def outward_indices(lo, hi, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) level indices of the smallest interval [levels[i], levels[j]] containing each
    [lo, hi] (arrays (N,)), cut to the outer levels; a degenerate request (on one level)
    widens to a real interval. Exact comparisons: a bound a hair beyond a level rounds out
    to the next one (the safe side)."""
    levels = np.asarray(levels, dtype=np.float64)
    last = levels.shape[0] - 1
    lo_i = np.maximum(np.searchsorted(levels, lo, side="right") - 1, 0)  # largest <= lo
    hi_i = np.minimum(np.searchsorted(levels, hi, side="left"), last)  # smallest >= hi
    flat = hi_i <= lo_i
    lo_i = np.where(flat & (hi_i == last), hi_i - 1, lo_i)
    hi_i = np.where(flat & (hi_i < last), lo_i + 1, hi_i)
    return lo_i, hi_i


def outward_boxes(boxes, a_levels, w_levels) -> np.ndarray:
    """(N, 4) level indices (a_lo, a_hi, w_lo, w_hi) of the smallest lattice box containing
    each box of ``boxes`` (N, 4) (a_lo, a_hi, w_lo, w_hi): :func:`outward_indices` per
    axis; parts beyond the full box are cut to it (the most any monitor guards against)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    a_lo, a_hi = outward_indices(boxes[:, 0], boxes[:, 1], a_levels)
    w_lo, w_hi = outward_indices(boxes[:, 2], boxes[:, 3], w_levels)
    return np.stack([a_lo, a_hi, w_lo, w_hi], axis=1)


def outward_box(box, a_levels, w_levels) -> tuple[float, float, float, float]:
    """The smallest lattice box containing ``box`` (a_lo, a_hi, w_lo, w_hi), in its units
    (:func:`outward_boxes` of one box)."""
    a = np.asarray(a_levels, dtype=np.float64)
    w = np.asarray(w_levels, dtype=np.float64)
    i = outward_boxes(box, a, w)[0]
    return float(a[i[0]]), float(a[i[1]]), float(w[i[2]]), float(w[i[3]])


def multilinear_stencil(grid: Grid, states: np.ndarray):
    """Indices (N, 5, 2) and weights (N, 5, 2) of the multilinear stencil; ``outside``
    (N,) marks states beyond the px, py extent."""
    states = np.asarray(states, dtype=np.float64).reshape(-1, grid.ndim)
    idx = np.empty((states.shape[0], grid.ndim, 2), dtype=np.int64)
    wts = np.empty((states.shape[0], grid.ndim, 2))
    outside = np.zeros(states.shape[0], dtype=bool)
    for i in range(grid.ndim):
        h, n, lo = grid.spacing[i], grid.shape[i], grid.lo[i]
        u = (states[:, i] - lo) / h
        if grid.periodic[i]:
            k = np.floor(u)
            f = u - k
            k0 = k.astype(np.int64) % n
            idx[:, i] = np.stack([k0, (k0 + 1) % n], 1)
        else:
            if i < 2:
                outside |= (u < -1e-9) | (u > n - 1 + 1e-9)
            u = np.clip(u, 0.0, n - 1)  # speeds saturate at the grid's limits
            k0 = np.minimum(np.floor(u).astype(np.int64), n - 2)
            f = u - k0
            idx[:, i] = np.stack([k0, k0 + 1], 1)
        wts[:, i] = np.stack([1.0 - f, f], 1)
    return idx, wts, outside


@functools.cache
def _corner_bits(ndim: int) -> np.ndarray:
    """(2^ndim, ndim) 0/1: which end of its cell each stencil corner takes per axis."""
    return np.array(list(itertools.product((0, 1), repeat=ndim)))


def interpolate(values: np.ndarray, grid: Grid, states: np.ndarray) -> np.ndarray:
    """V at states (N, 5) by multilinear interpolation (periodic in psi, speeds clamped to
    the grid). States beyond the px, py extent are outside every BRT: +inf.

    ``values`` is any array-like with numpy indexing (a strided view of a stored entry, an
    :class:`~bayesbrt_cli.reach.storage.EntryView`): the 2^5 corners of every state are
    read in one gather, without copying the entry."""
    idx, wts, outside = multilinear_stencil(grid, states)
    corners = _corner_bits(grid.ndim)
    axes = np.arange(grid.ndim)
    at = tuple(idx[:, i, corners[:, i]] for i in axes)  # each (N, 2^d)
    w = np.prod(wts[:, axes[None, :], corners], axis=2)  # (N, 2^d)
    out = (w * np.asarray(values[at], dtype=np.float64)).sum(axis=1)
    out[outside] = np.inf
    return out


def slice_planes(values: np.ndarray, grid: Grid, psi_v_r_v_h: np.ndarray) -> np.ndarray:
    """(n_px, n_py, N) float64: V on the (px, py) nodes at each of N (psi rad, vR m/s,
    vH m/s) rows of ``psi_v_r_v_h`` (N, 3), interpolated multilinearly in (psi, vR, vH)
    (periodic in psi, speeds clamped to the grid). The 8 corner planes of all N slices are
    read in one gather per corner."""
    rows = np.asarray(psi_v_r_v_h, dtype=np.float64).reshape(-1, 3)
    states = np.empty((rows.shape[0], grid.ndim))
    states[:, 0], states[:, 1], states[:, 2:] = grid.lo[0], grid.lo[1], rows
    idx, wts, _ = multilinear_stencil(grid, states)
    planes = np.zeros((*grid.shape[:2], rows.shape[0]))
    for c in itertools.product((0, 1), repeat=3):
        w = wts[:, 2, c[0]] * wts[:, 3, c[1]] * wts[:, 4, c[2]]
        corner = values[:, :, idx[:, 2, c[0]], idx[:, 3, c[1]], idx[:, 4, c[2]]]
        planes += w * np.asarray(corner, dtype=np.float64)
    return planes


def slice_plane(
    values: np.ndarray, grid: Grid, psi_rad: float, v_r: float, v_h: float
) -> np.ndarray:
    """(n_px, n_py) float64: V on the (px, py) nodes at (psi, vR, vH) (:func:`slice_planes`
    of one slice)."""
    return slice_planes(values, grid, np.array([[psi_rad, v_r, v_h]]))[:, :, 0]


def slice_areas(
    values: np.ndarray, grid: Grid, psi_v_r_v_h: np.ndarray, level: float | np.ndarray = 0.0
) -> np.ndarray:
    """(N,) m^2: the area of {V <= level} in each (px, py) slice of :func:`slice_planes`,
    each node counting one cell. ``level``: a number, or (n_px, n_py, N) per node and
    slice (a level field's planes)."""
    planes = slice_planes(values, grid, psi_v_r_v_h)
    cells = (planes <= level).sum(axis=(0, 1))
    return cells * grid.spacing[0] * grid.spacing[1]


def slice_area(
    values: np.ndarray,
    grid: Grid,
    psi_rad: float,
    v_r: float,
    v_h: float,
    level: float | np.ndarray = 0.0,
) -> float:
    """Area (m^2) of {V <= level} in the (px, py) plane at (psi, vR, vH) (:func:`slice_areas`
    of one slice). ``level``: a number, or (n_px, n_py) per node (a level field's plane)."""
    level = np.asarray(level, dtype=np.float64)
    level = level[:, :, None] if level.ndim == 2 else level
    return float(slice_areas(values, grid, np.array([[psi_rad, v_r, v_h]]), level)[0])


def value_gradient(values: np.ndarray, grid: Grid, state) -> np.ndarray:
    """(5,) gradient of the interpolated value at a state: central differences one grid
    spacing wide, one-sided at the px, py extent (0 where no neighbour is inside)."""
    state = np.asarray(state, dtype=np.float64).reshape(grid.ndim)
    grads = np.zeros(grid.ndim)
    for i in range(grid.ndim):
        e = np.zeros(grid.ndim)
        e[i] = grid.spacing[i]
        hi_v, lo_v, mid = interpolate(values, grid, np.stack([state + e, state - e, state]))
        if np.isfinite(hi_v) and np.isfinite(lo_v):
            grads[i] = (hi_v - lo_v) / (2 * grid.spacing[i])
        elif np.isfinite(mid) and np.isfinite(hi_v):
            grads[i] = (hi_v - mid) / grid.spacing[i]
        elif np.isfinite(mid) and np.isfinite(lo_v):
            grads[i] = (mid - lo_v) / grid.spacing[i]
    return grads


def safe_control(
    values: np.ndarray, grid: Grid, state, dyn: RelativeDynamics
) -> tuple[float, float]:
    """The robot's safest control (aR m/s^2, delta_f rad) at a state: the maximiser of the
    Hamiltonian for the value's gradient (:func:`value_gradient`)."""
    state = np.asarray(state, dtype=np.float64).reshape(grid.ndim)
    accel, steer = optimal_robot_control(
        tuple(state), tuple(value_gradient(values, grid, state)), dyn
    )
    return float(accel), float(steer)
