"""Accuracy of a bank against a finer reference, and the calibrated safety level delta.

Coarse grids and low-order schemes shrink the BRT (FACTS.md). Against a reference solution
(WENO5 + TVD-RK3 on a grid with psi refined), we measure, at the reference's nodes (the
bank's V interpolated there):

* sign agreement: share of nodes where both say inside (V <= 0) or both outside;
* volume error: (bank BRT volume - reference BRT volume) / reference BRT volume;
* false-safe share: share of the reference BRT's nodes that the bank calls safe (V > 0);

and calibrate the smallest level delta >= 0 such that {V_bank <= delta} contains the
reference BRT at ``coverage`` of its nodes, with the over-approximation that delta costs.
:func:`calibrate_entries` does it for a bank's sample of entries, with the level field
(:func:`~bayesbrt_cli.reach.levels.fit_level_field`) where one is asked for. No I/O:
entries and references come in as arrays or through a loader.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bayesbrt_cli.reach.brt import Footprints
from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.lattice import children, distinct_levels
from bayesbrt_cli.reach.levels import fit_level_field, reference_grid, target_floor
from bayesbrt_cli.reach.query import multilinear_stencil
from bayesbrt_cli.reach.target import target_boundary_points

__all__ = [
    "Calibration",
    "CalibrationSettings",
    "accuracy_against_reference",
    "accuracy_at_reference_nodes",
    "calibrate_entries",
    "calibrated_level",
    "calibration_sample",
    "leaves_target_floor",
    "reference_sample",
    "values_at_reference_nodes",
]


@dataclass(frozen=True)
class CalibrationSettings:
    """How a bank is calibrated: ``entries`` sampled, each against a reference on the
    grid refined ``psi_factor`` times in psi and ``pxy_factor`` in (px, py); the share of
    the reference BRT the level covers; the level field's ring width (m; 0: the scalar
    delta only) and least coverage per bin; the target's boundary layer (m) the field
    holds inside (0: none)."""

    entries: int
    psi_factor: int
    pxy_factor: int
    coverage: float
    ring_m: float
    bin_coverage: float
    target_floor_m: float


def values_at_reference_nodes(values: np.ndarray, grid: Grid, reference_grid: Grid) -> np.ndarray:
    """``values`` (on ``grid``, m) interpolated at every node of ``reference_grid``: a flat
    ``(N,)`` float64 array in the reference's C order (reshape to its shape for the axes).

    The same multilinear interpolation as :func:`~bayesbrt_cli.reach.query.interpolate`
    (the same per-axis indices and weights: periodic in psi, speeds clamped, +inf beyond
    the px, py extent), computed axis by axis: the reference's nodes form a tensor grid
    and the weights are a product over axes, so each axis is one pass of two slabs
    instead of a gather of 2^5 corners per node (14.5 s per paper-grid entry before; the
    sums differ only in their float64 rounding order).
    """
    out = np.asarray(values, dtype=np.float64)
    outside = np.zeros(reference_grid.shape[:2], dtype=bool)
    for i in range(grid.ndim):
        states = np.tile(np.asarray(grid.lo, dtype=np.float64), (reference_grid.shape[i], 1))
        states[:, i] = reference_grid.axis(i)
        idx, wts, beyond = multilinear_stencil(grid, states)
        shape = [1] * grid.ndim
        shape[i] = -1
        # in place: the previous pass and two slabs, at most 3 float64 arrays of N nodes
        low = np.take(out, idx[:, i, 0], axis=i)
        low *= wts[:, i, 0].reshape(shape)
        high = np.take(out, idx[:, i, 1], axis=i)
        high *= wts[:, i, 1].reshape(shape)
        low += high
        out = low
        del high
        if i < 2:
            outside |= beyond.reshape((-1, 1) if i == 0 else (1, -1))
    out[outside] = np.inf
    return out.ravel()


def accuracy_against_reference(
    values: np.ndarray,
    grid: Grid,
    reference: np.ndarray,
    reference_grid: Grid,
    coverage: float = 0.995,
) -> dict:
    """Raw accuracy of ``values`` (on ``grid``) against ``reference`` and the level delta.

    Returns a dict: sign_agreement, volume_error, false_safe_share (raw, level 0), delta,
    coverage, over_approximation (volume of {V <= delta} over the reference's, minus 1).
    """
    coarse = values_at_reference_nodes(values, grid, reference_grid)
    return accuracy_at_reference_nodes(coarse, reference, coverage)


def accuracy_at_reference_nodes(
    coarse: np.ndarray, reference: np.ndarray, coverage: float = 0.995
) -> dict:
    """:func:`accuracy_against_reference` from the bank's V already at the reference's
    nodes (``coarse``, (N,), :func:`values_at_reference_nodes`)."""
    ref_in = np.asarray(reference, dtype=np.float64).ravel() <= 0
    coarse_in = coarse <= 0
    n_ref = max(int(ref_in.sum()), 1)
    delta = calibrated_level(coarse, ref_in, coverage)
    return {
        "sign_agreement": float((ref_in == coarse_in).mean()),
        "volume_error": float((coarse_in.sum() - ref_in.sum()) / n_ref),
        "false_safe_share": float((~coarse_in[ref_in]).mean()) if ref_in.any() else 0.0,
        "delta": delta,
        "coverage": coverage,
        "over_approximation": float((coarse <= delta).sum() / n_ref - 1.0),
        "reference_brt_nodes": int(ref_in.sum()),
    }


def calibrated_level(
    coarse_at_reference: np.ndarray, reference_inside: np.ndarray, coverage: float
) -> float:
    """Smallest delta >= 0 with coarse <= delta on ``coverage`` of the reference BRT."""
    inside = coarse_at_reference[reference_inside]
    if inside.size == 0:
        return 0.0
    return max(0.0, float(np.quantile(inside, coverage, method="higher")))


def calibration_sample(n_entries: int, k: int) -> list[int]:
    """Deterministic sample: the full box (entry 0) and entries spread over the lattice."""
    if k <= 0:
        return []
    return sorted({0, *np.linspace(0, n_entries - 1, k).round().astype(int).tolist()})[:k]


def reference_sample(sources: np.ndarray, k: int) -> list[int]:
    """The stored entries (a mirror image has the accuracy of its source: ``sources``, the
    entries' stored sources or -1) of the calibration sample of ``k`` of them."""
    return sorted(
        {e if sources[e] < 0 else int(sources[e]) for e in calibration_sample(len(sources), k)}
    )


@dataclass(frozen=True)
class Calibration:
    """A bank's calibration against its references: per sampled entry its accuracy
    (``{"entry": k, ...}`` of :func:`accuracy_at_reference_nodes`, with ``level_field``
    its fit where a field was fitted), the scalar delta (m, the largest over them) and
    its worst over-approximation, the reference grid's shape; the level field (n_px,
    n_py, n_vR, n_vH) float32 m where it beats the scalar (else None) with its worst
    over-approximation (None where none was fitted), and the target floor's note."""

    entries: list[dict]
    delta: float
    worst_scalar: float
    reference_shape: tuple[int, ...]
    field: np.ndarray | None
    worst_field: float | None
    floor_note: dict | None


def leaves_target_floor(
    boxes: np.ndarray,
    load: Callable[[int], np.ndarray],
    grid: Grid,
    ref_grid: Grid,
    footprints: Footprints,
    depth_m: float,
    ring_m: float,
) -> tuple[np.ndarray, dict]:
    """The level field's least level per bin that holds the target's boundary layer
    (``depth_m``) inside {V <= level} for every entry (:func:`~bayesbrt_cli.reach.levels.target_floor`),
    from the narrowest entries (the lattice's leaves: every other box contains one, so
    its V is lower), read through ``load`` (entry -> V on ``grid``, m). Points: every 0.1
    m in (px, py) where the footprints' signed distance is in (-depth, 0], at the
    reference's psi nodes and the grid's (vR, vH) nodes. Returns (floor, a note)."""
    a_levels, w_levels = distinct_levels(boxes)
    leaves = [k for k, kids in enumerate(children(boxes, a_levels, w_levels)) if not kids]
    length_m, width_m = footprints.length_r_m, footprints.width_r_m
    sizes = (
        footprints.length_r_m,
        footprints.width_r_m,
        footprints.length_h_m,
        footprints.width_h_m,
    )
    reach_m = 0.5 * math.hypot(length_m, width_m)  # a footprint's circumradius
    planar = target_boundary_points(
        length_m / 2 + reach_m, width_m / 2 + reach_m, ref_grid.axis(2), sizes, depth_m
    )
    speeds = np.array(np.meshgrid(grid.axis(3), grid.axis(4), indexing="ij")).reshape(2, -1).T
    points = np.concatenate(
        [np.repeat(planar, len(speeds), 0), np.tile(speeds, (len(planar), 1))], axis=1
    )
    top = None  # the leaves' nodewise maximum, one entry in memory at a time
    for k in leaves:
        v_k = load(k)
        top = np.asarray(v_k, np.float32) if top is None else np.maximum(top, v_k)
    floor = target_floor(top, grid, points, ring_m)
    note = {
        "depth_m": depth_m,
        "points": int(points.shape[0]),
        "entries": len(leaves),
        "max_floor_m": float(floor.max()),
        "bins_raised": int((floor > 0).sum()),
    }
    return floor, note


def calibrate_entries(
    sample: list[int],
    references: dict[int, np.ndarray],
    load: Callable[[int], np.ndarray],
    boxes: np.ndarray,
    grid: Grid,
    footprints: Footprints,
    settings: CalibrationSettings,
    check: Callable[[], None] | None = None,
) -> Calibration:
    """Compare the sampled entries (``load``: entry -> its V on ``grid``, m, float32) with
    their ``references`` (on :func:`~bayesbrt_cli.reach.levels.reference_grid`, float32):
    the scalar delta is the largest delta over them, and with ``settings.ring_m`` > 0 a
    level field is fitted to them as well (:func:`~bayesbrt_cli.reach.levels.fit_level_field`;
    with ``settings.target_floor_m`` > 0 over :func:`leaves_target_floor` of ``boxes``),
    kept where it beats the scalar. ``check`` is called before each entry."""
    ref_grid = reference_grid(grid, settings.psi_factor, settings.pxy_factor)
    results, coarse_all, inside_all = [], [], []
    for k in sample:
        if check is not None:
            check()
        reference = references[k]
        coarse = values_at_reference_nodes(load(k), grid, ref_grid).astype(np.float32)
        acc = accuracy_at_reference_nodes(coarse, reference, settings.coverage)
        results.append({"entry": k, **acc})
        if settings.ring_m > 0:
            coarse_all.append(coarse)
            inside_all.append(np.asarray(reference).ravel() <= 0)
    delta = max(a["delta"] for a in results)
    worst_scalar = max(a["over_approximation"] for a in results)
    field, worst_field, floor_note = None, None, None
    if coarse_all:
        floor = None
        if settings.target_floor_m > 0:
            floor, floor_note = leaves_target_floor(
                boxes, load, grid, ref_grid, footprints, settings.target_floor_m, settings.ring_m
            )
        field, per_entry = fit_level_field(
            coarse_all,
            inside_all,
            ref_grid,
            grid,
            settings.ring_m,
            settings.coverage,
            settings.bin_coverage,
            floor_m=floor,
        )
        del coarse_all, inside_all
        for acc, fit in zip(results, per_entry, strict=True):
            acc["level_field"] = fit
        worst_field = max(f["over_approximation"] for f in per_entry)
        if worst_field >= worst_scalar:  # the scalar serves (a field is never worse)
            field = None
    return Calibration(
        results, delta, worst_scalar, tuple(ref_grid.shape), field, worst_field, floor_note
    )
