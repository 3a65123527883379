"""The calibrated safety level: one number, or a field over (px, py, vR, vH).

A coarse solve shrinks the BRT, and not evenly: the misses against the finer reference
concentrate far from the robot with a fast human (benchmarks/RESULTS.md). One scalar delta
must cover the worst region, so it inflates the near field too (+86 to +120 % of volume on
the paper grid). A level that varies with the state, constant per ring of
max(|px|, |py|) ``ring_m`` wide and per (vR, vH) node pair, fits each region its own
margin; it does not depend on psi_rel, so it adds no dissipation in the axis that matters
most. Pure numpy (no I/O).

The field is fitted to the sampled entries so that each of them still contains its
reference BRT at ``coverage`` of the reference's nodes (as the scalar delta does), while the
volume the margin adds, summed over the samples, is as small as the allocation below finds:
per bin, the level minimising ``false nodes + lam * missed nodes``, with the multiplier
``lam`` the smallest (bisection) at which every sample reaches its coverage, and never
below the level at which the bin itself holds ``bin_coverage`` of its reference nodes. Levels are
multiples of ``quantum_m`` (the uint8 storage step). Since every entry of a bank reads the
same field and a wider box has a smaller V everywhere, {V <= level} stays nested.
"""

from __future__ import annotations

import hashlib
import itertools
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.query import interpolate, multilinear_stencil

__all__ = [
    "Level",
    "field_shape",
    "fit_level_field",
    "reference_grid",
    "ring_speed_bins",
    "target_floor",
]

LEVEL_QUANTUM_M = 1.0 / 16.0


@dataclass(frozen=True, eq=False)
class Level:
    """The level that {V <= level} is read at: a constant, or a field on the bank grid's
    (px, py, vR, vH) nodes, ``nodes_m`` (n_px, n_py, n_vR, n_vH) float32, metres,
    interpolated multilinearly like V (speeds clamped; psi does not enter)."""

    constant_m: float = 0.0
    nodes_m: np.ndarray | None = None

    @classmethod
    def constant(cls, level_m: float) -> Level:
        return cls(constant_m=float(level_m))

    @property
    def is_field(self) -> bool:
        return self.nodes_m is not None

    def _check(self, grid: Grid) -> None:
        if self.nodes_m.shape != field_shape(grid):
            raise ValueError(
                f"level field of shape {self.nodes_m.shape} for a grid of {grid.shape}"
            )

    def at(self, grid: Grid, states) -> np.ndarray:
        """(N,) float64 level at states (N, 5), multilinear in (px, py, vR, vH) as
        :func:`~bayesbrt_cli.reach.query.interpolate` is in V; states beyond the px, py
        extent (outside every BRT) get 0."""
        states = np.asarray(states, dtype=np.float64).reshape(-1, grid.ndim)
        if not self.is_field:
            return np.full(states.shape[0], self.constant_m)
        self._check(grid)
        idx, wts, outside = multilinear_stencil(grid, states)
        out = np.zeros(states.shape[0])
        for c in itertools.product((0, 1), repeat=4):  # the 16 corners; psi does not enter
            w = wts[:, 0, c[0]] * wts[:, 1, c[1]] * wts[:, 3, c[2]] * wts[:, 4, c[3]]
            out += (
                w * self.nodes_m[idx[:, 0, c[0]], idx[:, 1, c[1]], idx[:, 3, c[2]], idx[:, 4, c[3]]]
            )
        out[outside] = 0.0
        return out

    def planes(self, grid: Grid, v_r, v_h) -> np.ndarray | float:
        """The level on the (px, py) nodes at each of N speed pairs ``v_r``, ``v_h`` (N,)
        m/s: (n_px, n_py, N), or the constant."""
        if not self.is_field:
            return self.constant_m
        self._check(grid)
        v_r, v_h = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (v_r, v_h))
        states = np.zeros((v_r.shape[0], grid.ndim))
        states[:, 0], states[:, 1], states[:, 3], states[:, 4] = grid.lo[0], grid.lo[1], v_r, v_h
        idx, wts, _ = multilinear_stencil(grid, states)
        planes = np.zeros((*grid.shape[:2], v_r.shape[0]))
        for a, b in itertools.product((0, 1), repeat=2):
            w = wts[:, 3, a] * wts[:, 4, b]
            planes += w * self.nodes_m[:, :, idx[:, 3, a], idx[:, 4, b]]
        return planes

    def plane(self, grid: Grid, v_r: float, v_h: float) -> np.ndarray | float:
        """The level on the (px, py) nodes at (vR, vH): (n_px, n_py), or the constant."""
        planes = self.planes(grid, v_r, v_h)
        return planes if not self.is_field else planes[:, :, 0]

    @property
    def max_m(self) -> float:
        return float(self.nodes_m.max()) if self.is_field else self.constant_m

    @property
    def min_m(self) -> float:
        return float(self.nodes_m.min()) if self.is_field else self.constant_m

    @cached_property
    def key(self) -> str:
        """What identifies the level in run keys: the constant, or the field's checksum."""
        if not self.is_field:
            return repr(float(self.constant_m))
        data = np.ascontiguousarray(self.nodes_m, dtype=np.float32)
        return "field:" + hashlib.sha256(data.tobytes()).hexdigest()[:16]

    def describe(self) -> str:
        if not self.is_field:
            return f"{self.constant_m:.3g} m"
        return f"calibrated field {self.min_m:.3g}-{self.max_m:.3g} m"


def field_shape(grid: Grid) -> tuple[int, int, int, int]:
    """(n_px, n_py, n_vR, n_vH): a level field's nodes on ``grid`` (psi does not enter)."""
    n_px, n_py, _, n_vr, n_vh = grid.shape
    return n_px, n_py, n_vr, n_vh


def ring_speed_bins(grid: Grid, ring_m: float) -> tuple[np.ndarray, int]:
    """Bin of every (px, py, vR, vH) node, (n_px, n_py, n_vR, n_vH) int64: the ring
    floor(max(|px|, |py|) / ring_m) times the speed node pairs, plus the speed pair; and
    the number of bins."""
    px, py, _, vr, vh = (grid.axis(i) for i in range(5))
    reach_m = np.maximum(np.abs(px)[:, None], np.abs(py)[None, :])
    ring = np.floor(reach_m / ring_m + 1e-9).astype(np.int64)
    n_ring = int(ring.max()) + 1
    n_speed = len(vr) * len(vh)
    speed = np.arange(n_speed, dtype=np.int64).reshape(len(vr), len(vh))
    return ring[:, :, None, None] * n_speed + speed[None, None], n_ring * n_speed


def target_floor(values: np.ndarray, grid: Grid, points: np.ndarray, ring_m: float) -> np.ndarray:
    """(n_bins,) float64 m: the least level each bin of :func:`ring_speed_bins` must take
    so that the target points ``points`` (M, 5) (states inside the collision set) are in
    {V <= level} for every entry whose V on ``grid`` is at most ``values`` at every node
    (pass the nodewise maximum of the narrowest entries: a wider box's V is lower; the
    interpolation's weights are non-negative, so it bounds theirs). A point's level is
    interpolated from the bins of its stencil's (px, py, vR, vH) nodes, so every one of
    them takes the point's V: then any convex combination of them does too. 0 where no
    point asks for more."""

    node_bins, n_bins = ring_speed_bins(grid, ring_m)
    floor = np.zeros(n_bins)
    if points.shape[0] == 0:
        return floor
    need = interpolate(values, grid, points)
    ok = np.isfinite(need) & (need > 0)
    idx, _, _ = multilinear_stencil(grid, points[ok])
    for c in itertools.product((0, 1), repeat=4):
        b = node_bins[idx[:, 0, c[0]], idx[:, 1, c[1]], idx[:, 3, c[2]], idx[:, 4, c[3]]]
        np.maximum.at(floor, b, need[ok])
    return floor


def reference_grid(grid: Grid, psi_factor: int, pxy_factor: int = 1) -> Grid:
    """The calibration reference's grid: ``grid`` with psi refined ``psi_factor`` times
    and px, py ``pxy_factor`` times (every bank node is a reference node; the speed axes
    and the extent are the bank's)."""
    shape = list(grid.shape)
    shape[0] = (shape[0] - 1) * pxy_factor + 1
    shape[1] = (shape[1] - 1) * pxy_factor + 1
    shape[2] *= psi_factor
    return Grid(grid.lo, grid.hi, tuple(shape), grid.periodic)


def _pxy_factor(reference: Grid, grid: Grid) -> int:
    """The integer factor by which ``reference`` refines px and py of ``grid``; ValueError
    if it is not a refinement :func:`fit_level_field` can read."""
    same = (
        reference.shape[3:] == grid.shape[3:]
        and np.allclose(reference.lo[:2], grid.lo[:2])
        and np.allclose(reference.hi[:2], grid.hi[:2])
        and np.allclose(reference.lo[3:], grid.lo[3:])
        and np.allclose(reference.hi[3:], grid.hi[3:])
    )
    factors = {(reference.shape[i] - 1) / (grid.shape[i] - 1) for i in (0, 1)}
    factor = factors.pop() if len(factors) == 1 else 0.0
    if not same or factor < 1 or factor != int(factor):
        raise ValueError(
            f"reference grid {reference.shape} does not refine {grid.shape} by one integer "
            "factor in (px, py) on the same extent and speed axes"
        )
    return int(factor)


def _reference_bins(reference: Grid, grid: Grid, node_bins: np.ndarray):
    """Pairs of a reference node and the bin of each bank (px, py) node its level is
    interpolated from (weight > 0): (nodes (P,), bins (P,), the per-axis weights
    [(n_ref_px, n_px), (n_ref_py, n_py)]); (None, None, None) when the reference has the
    bank's (px, py) nodes (one bin per node)."""
    f = _pxy_factor(reference, grid)
    if f == 1:
        return None, None, None
    weights = []
    for i in (0, 1):
        j = np.arange(reference.shape[i])
        k0 = np.minimum(j // f, grid.shape[i] - 2)
        frac = (j - k0 * f) / f
        w = np.zeros((reference.shape[i], grid.shape[i]))
        w[j, k0] = 1.0 - frac
        w[j, k0 + 1] += frac
        weights.append(w)
    ref_x, ref_y, bank_x, bank_y = np.nonzero(np.einsum("ik,jl->ijkl", *weights) > 0)
    n_vr, n_vh = reference.shape[3:]
    rest = np.arange(int(np.prod(reference.shape[2:])))  # psi, vR, vH in C order
    vr, vh = (rest // n_vh) % n_vr, rest % n_vh
    plane_node = ref_x * reference.shape[1] + ref_y
    nodes = (plane_node[:, None] * rest.size + rest[None, :]).ravel()
    bins = node_bins[bank_x[:, None], bank_y[:, None], vr[None, :], vh[None, :]].ravel()
    return nodes, bins, weights


def _level_at_reference(field, weights, reference: Grid) -> np.ndarray:
    """(N,) the field (n_px, n_py, n_vR, n_vH) read at every reference node, C order:
    bilinear in px, py (``weights`` of :func:`_reference_bins`); psi does not enter."""
    level_plane = np.einsum("ik,jl,klab->ijab", *weights, np.asarray(field, np.float64))
    return np.broadcast_to(level_plane[:, :, None], reference.shape).ravel()


def _refined_report(field, weights, reference, coarse, inside, tables, rows, idx) -> list[dict]:
    """Per sample: coverage and over-approximation at the field as read at the reference's
    nodes (:func:`_level_at_reference`), and the smallest coverage over bins of the nodes
    counted in them."""
    level = _level_at_reference(field, weights, reference)
    out = []
    for c, i, t in zip(coarse, inside, tables, strict=True):
        n = max(int(i.sum()), 1)
        below = c <= level + 1e-9
        hit, n_in = t[0][rows, idx], t[2]
        counted = n_in > 0
        out.append(
            {
                "coverage": float(below[i].sum() / n),
                "worst_bin_coverage": float((hit[counted] / n_in[counted]).min())
                if counted.any()
                else 1.0,
                "over_approximation": float(below.sum() / n - 1),
            }
        )
    return out


def _level_tables(coarse, inside, bins, n_bins, levels_m):
    """Per bin and candidate level j: nodes of the reference BRT with coarse <= levels_m[j]
    (covered) and nodes outside it with coarse <= levels_m[j] (false), both (n_bins, L)."""
    n_lev = levels_m.size
    j = np.minimum(np.searchsorted(levels_m, coarse, side="left"), n_lev)  # coarse <= lev[j]
    flat = bins * (n_lev + 1) + j
    size = n_bins * (n_lev + 1)
    hit_in = np.bincount(flat[inside], minlength=size).reshape(n_bins, n_lev + 1)
    hit_out = np.bincount(flat[~inside], minlength=size).reshape(n_bins, n_lev + 1)
    return np.cumsum(hit_in, 1)[:, :n_lev], np.cumsum(hit_out, 1)[:, :n_lev], hit_in.sum(1)


def fit_level_field(
    coarse_at_reference: list[np.ndarray],
    reference_inside: list[np.ndarray],
    reference_grid: Grid,
    grid: Grid,
    ring_m: float,
    coverage: float,
    bin_coverage: float = 0.98,
    quantum_m: float = LEVEL_QUANTUM_M,
    floor_m: np.ndarray | None = None,
) -> tuple[np.ndarray, list[dict]]:
    """The level field (n_px, n_py, n_vR, n_vH) float32 for a bank on ``grid``.

    ``coarse_at_reference[e]`` (N,) is sample e's bank V at the reference's nodes (m) and
    ``reference_inside[e]`` (N,) bool its reference BRT, both in the reference grid's C
    order. The reference grid shares the bank's vR, vH axes and extent, refines psi, and
    may refine px, py by an integer factor (:func:`reference_grid`). A reference node
    between the bank's (px, py) nodes reads the field interpolated from up to four bins:
    it counts in each of them, so a level that covers it in every one covers it in their
    convex combination; the coverage and over-approximation reported are then measured at
    the interpolated field itself.
    Every bin also holds at least ``bin_coverage`` of each sample's reference BRT nodes in
    it: the overall share alone would let the allocation leave a whole region with few
    nodes uncovered. Returns the field and, per sample, its coverage, its smallest
    coverage in a bin and its over-approximation (volume of {V <= level} over the
    reference BRT's, minus 1) at the field. ``floor_m`` (n_bins,), if given, is a least
    level per bin (:func:`target_floor`), rounded up to the quantum.
    """
    node_bins, n_bins = ring_speed_bins(grid, ring_m)
    nodes, bins, plane_weights = _reference_bins(reference_grid, grid, node_bins)
    if nodes is None:  # one bin per reference node
        bins = np.broadcast_to(node_bins[:, :, None], reference_grid.shape).ravel()
    else:  # a node between the bank's (px, py) nodes counts in each of its bins
        coarse_full = [np.asarray(c) for c in coarse_at_reference]
        coarse_at_reference = [c[nodes] for c in coarse_full]
        full_inside = [np.asarray(i) for i in reference_inside]
        reference_inside = [i[nodes] for i in full_inside]
    top = max(
        (float(c[i].max()) for c, i in zip(coarse_at_reference, reference_inside, strict=True)
         if i.any()),
        default=0.0,
    )  # fmt: skip
    if floor_m is not None:  # and a level at or above the highest floor
        top = max(top, float(np.max(floor_m)) + quantum_m)
    levels_m = np.arange(0.0, max(top, 0.0) + quantum_m, quantum_m)
    tables = [
        _level_tables(c, i, bins, n_bins, levels_m)
        for c, i in zip(coarse_at_reference, reference_inside, strict=True)
    ]
    n_ref = [max(int(i.sum()), 1) for i in reference_inside]
    covered = sum(t[0] for t in tables)
    false = sum(t[1] for t in tables)
    missed = sum(t[2] for t in tables)[:, None] - covered
    rows = np.arange(n_bins)
    floor = np.zeros(n_bins, dtype=np.int64)  # the lowest level each bin may take
    for hit, _, n_in in tables:
        floor = np.maximum(floor, np.argmax(hit >= bin_coverage * n_in[:, None] - 1e-9, axis=1))
    if floor_m is not None:  # the smallest level index at or above each bin's floor
        least = np.searchsorted(levels_m, np.asarray(floor_m) - 1e-9, side="left")
        floor = np.maximum(floor, np.minimum(least, levels_m.size - 1))
    false = np.where(np.arange(levels_m.size)[None, :] < floor[:, None], np.inf, false)

    def pick(lam: float) -> np.ndarray:
        return np.argmin(false + lam * missed, axis=1)

    def covers(idx: np.ndarray) -> bool:
        if nodes is not None:  # the field as read at the reference's nodes
            level = _level_at_reference(levels_m[idx][node_bins], plane_weights, reference_grid)
            return all(
                (c[i] <= level[i] + 1e-9).sum() >= coverage * max(int(i.sum()), 1)
                for c, i in zip(coarse_full, full_inside, strict=True)
            )
        return all(
            t[0][rows, idx].sum() >= coverage * n for t, n in zip(tables, n_ref, strict=True)
        )

    lo, hi = 1e-6, 1e9  # at hi every bin covers all its reference nodes (so does the field)
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        if covers(pick(mid)):
            hi = mid
        else:
            lo = mid
    idx = pick(hi)
    field = levels_m[idx][node_bins].astype(np.float32)
    if nodes is not None:  # read the field where the reference's nodes are: exact figures
        return field, _refined_report(
            field, plane_weights, reference_grid, coarse_full, full_inside, tables, rows, idx
        )
    report = [
        {
            "coverage": float(t[0][rows, idx].sum() / n),
            "worst_bin_coverage": float(
                (t[0][rows, idx][t[2] > 0] / t[2][t[2] > 0]).min() if (t[2] > 0).any() else 1.0
            ),
            "over_approximation": float((t[0][rows, idx].sum() + t[1][rows, idx].sum()) / n - 1),
        }
        for t, n in zip(tables, n_ref, strict=True)
    ]
    return field, report
