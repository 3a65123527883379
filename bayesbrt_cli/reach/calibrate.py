"""Accuracy of a bank against a finer reference, and the calibrated safety level delta.

Coarse grids and low-order schemes shrink the BRT (FACTS.md). Against a reference solution
(WENO5 + TVD-RK3 on a grid with psi refined), we measure, at the reference's nodes (the
bank's V interpolated there):

* sign agreement: share of nodes where both say inside (V <= 0) or both outside;
* volume error: (bank BRT volume - reference BRT volume) / reference BRT volume;
* false-safe share: share of the reference BRT's nodes that the bank calls safe (V > 0);

and calibrate the smallest level delta >= 0 such that {V_bank <= delta} contains the
reference BRT at ``coverage`` of its nodes, with the over-approximation that delta costs.
Pure numpy.
"""

from __future__ import annotations

import numpy as np

from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.query import multilinear_stencil

__all__ = [
    "accuracy_against_reference",
    "accuracy_at_reference_nodes",
    "calibrated_level",
    "values_at_reference_nodes",
]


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
