"""Upwind derivative approximations on grids with ghost cells. Pure JAX.

Every function works on an array whose trailing ``grid.ndim`` axes are the grid (leading
axes, such as a batch of bank members, are carried along). Boundaries: periodic axes wrap;
the others extrapolate linearly (ghost = edge + k * (edge - inner)), which keeps the
gradient at the domain's edge instead of inventing a flat value there.

How it is computed (for speed on XLA:CPU; the formulas are the textbook ones): the values
are copied once per call into a flat, zero-padded buffer, and every neighbour
``V[..., i_k + o, ...]`` is a contiguous slice of that buffer at the flat offset
``o * stride_k``. Beyond a non-periodic end such a slice holds a wrong (but finite)
value; the boundary rules are applied with selects on the node index, never by padding
inside the expression. XLA then emits one vectorised loop for all axes and the stage.
Padding each shifted view separately (``lax.pad``, ``jnp.roll``) made XLA materialise a
copy per view and emit scalar code for the pads it fused into the loop: on the 21x21x15x
9x9 grid an ENO2 stage took 4x longer, a WENO5 stage 6x (benchmarks/bench_reach.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp
from jax import lax

from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.vocab import SCHEMES, Scheme

__all__ = [
    "SCHEMES",
    "SCHEME_TABLE",
    "SpatialScheme",
    "flat_pad_width",
    "natural_groups",
    "storage_groups",
    "storage_shape",
    "upwind_derivatives",
    "weno5_reconstruction",
]


def storage_groups(grid: Grid, min_inner: int = 32) -> tuple[tuple[int, ...], ...]:
    """Grid axes grouped into the axes of the stored array: each axis alone, except the
    trailing axes, merged until the innermost (contiguous) stored axis has at least
    ``min_inner`` nodes. XLA:CPU vectorises a loop nest along its innermost axis only; on
    the 21x21x15x9x9 grid an innermost axis of 9 left one 8-wide vector and a scalar
    remainder per row, and merging it with the next one (81 nodes) made an ENO2 stage
    1.5-1.7x faster. Row-major order is kept, so this is a reshape, not a copy.
    """
    inner: list[int] = []
    for k in reversed(range(grid.ndim)):
        if inner and math.prod(grid.shape[j] for j in inner) >= min_inner:
            break
        inner.insert(0, k)
    return tuple((k,) for k in range(inner[0])) + (tuple(inner),)


def storage_shape(grid: Grid, groups) -> tuple[int, ...]:
    """Shape of the grid axes as stored: one size per group."""
    return tuple(math.prod(grid.shape[k] for k in group) for group in groups)


def natural_groups(grid: Grid) -> tuple[tuple[int, ...], ...]:
    """Every grid axis stored as its own array axis (the public layout)."""
    return tuple((k,) for k in range(grid.ndim))


def flat_pad_width(grid: Grid, scheme: str) -> int:
    """Zeros on each side of the flat padded buffer :func:`upwind_derivatives` reads: at
    least the largest flat offset it reads (``reach`` nodes times an axis's stride on an
    open axis, up to ``n - 1`` nodes, the wrap, on a periodic one), rounded up to whole
    rows of grid axis 0, so that the buffer is also the values padded along axis 0 alone
    (the solver's loop carries it in that shape)."""
    reach = SCHEME_TABLE[scheme].reach_nodes
    strides = tuple(math.prod(grid.shape[k + 1 :]) for k in range(grid.ndim))
    widest = max(
        (max(n - 1, reach) if p else reach) * s
        for n, s, p in zip(grid.shape, strides, grid.periodic, strict=True)
    )
    return -(-widest // strides[0]) * strides[0]


class _Neighbours:
    """Shifted views of ``values`` along the grid axes, from one flat padded copy.

    ``values`` has shape (*lead, *storage_shape(grid, groups)): row-major over the grid
    axes in any grouping, so a step along grid axis k is the same flat offset (the
    stride of k) in every layout. ``at(k, o)`` is ``values`` at node ``i_k + o`` along
    grid axis ``k``: wrapped on a periodic axis; beyond the ends of a non-periodic axis an
    unspecified finite value, which the caller must replace (see ``index``).
    """

    def __init__(self, values: jnp.ndarray, grid: Grid, scheme: str, groups, padded=None):
        self.values = values
        self.grid = grid
        self.groups = groups
        self.lead = values.ndim - len(groups)
        self.strides = tuple(math.prod(grid.shape[k + 1 :]) for k in range(grid.ndim))
        self.pad = flat_pad_width(grid, scheme)
        if padded is None:
            flat = values.reshape(values.shape[: self.lead] + (grid.size,))
            config = [(0, 0, 0)] * self.lead + [(self.pad, self.pad, 0)]
            padded = lax.pad(flat, jnp.zeros((), values.dtype), config)
        self.padded = padded
        self._cache: dict[tuple[int, int], jnp.ndarray] = {}

    def _flat_shift(self, offset: int) -> jnp.ndarray:
        if offset == 0:
            return self.values
        start = self.pad + offset
        view = lax.slice_in_dim(self.padded, start, start + self.grid.size, axis=self.lead)
        return view.reshape(self.values.shape)

    def index(self, k: int) -> jnp.ndarray:
        """Node index along grid axis k, int32, broadcastable to ``values`` (an iota over
        the stored axis holding k, divided down inside a merged group: no memory)."""
        a = next(j for j, group in enumerate(self.groups) if k in group)
        group = self.groups[a]
        shape = [1] * self.values.ndim
        shape[self.lead + a] = math.prod(self.grid.shape[j] for j in group)
        idx = lax.broadcasted_iota(jnp.int32, tuple(shape), self.lead + a)
        inner = math.prod(self.grid.shape[j] for j in group[group.index(k) + 1 :])
        if inner > 1:
            idx = idx // inner
        if k != group[0]:
            idx = idx % self.grid.shape[k]
        return idx

    def at(self, k: int, o: int) -> jnp.ndarray:
        if (k, o) not in self._cache:
            n, s = self.grid.shape[k], self.strides[k]
            view = self._flat_shift(o * s)
            if self.grid.periodic[k] and o != 0:
                i = self.index(k)
                wrapped = self._flat_shift((o - n) * s if o > 0 else (o + n) * s)
                view = jnp.where((i + o >= n) if o > 0 else (i + o < 0), wrapped, view)
            self._cache[(k, o)] = view
        return self._cache[(k, o)]


def weno5_reconstruction(v1, v2, v3, v4, v5):
    """Fifth-order WENO reconstruction of a derivative from five one-sided differences
    (Jiang and Peng 2000; Osher and Fedkiw, Level Set Methods, sec. 3.4)."""
    phi1 = v1 / 3.0 - 7.0 * v2 / 6.0 + 11.0 * v3 / 6.0
    phi2 = -v2 / 6.0 + 5.0 * v3 / 6.0 + v4 / 3.0
    phi3 = v3 / 3.0 + 5.0 * v4 / 6.0 - v5 / 6.0
    s1 = 13.0 / 12.0 * (v1 - 2 * v2 + v3) ** 2 + 0.25 * (v1 - 4 * v2 + 3 * v3) ** 2
    s2 = 13.0 / 12.0 * (v2 - 2 * v3 + v4) ** 2 + 0.25 * (v2 - v4) ** 2
    s3 = 13.0 / 12.0 * (v3 - 2 * v4 + v5) ** 2 + 0.25 * (3 * v3 - 4 * v4 + v5) ** 2
    eps = (
        1e-6
        * jnp.maximum(
            jnp.maximum(jnp.maximum(v1 * v1, v2 * v2), jnp.maximum(v3 * v3, v4 * v4)), v5 * v5
        )
        + 1e-12
    )  # squared below: stays a normal float32
    a1, a2, a3 = 0.1 / (eps + s1) ** 2, 0.6 / (eps + s2) ** 2, 0.3 / (eps + s3) ** 2
    return (a1 * phi1 + a2 * phi2 + a3 * phi3) / (a1 + a2 + a3)


def _smaller(a, b):
    """The argument of smaller magnitude (a on ties)."""
    return jnp.where(jnp.abs(a) <= jnp.abs(b), a, b)


def _weno5(nb: _Neighbours, k: int):
    """(left, right) fifth-order WENO derivatives along grid axis k."""
    grid = nb.grid
    n, h, periodic = grid.shape[k], grid.spacing[k], grid.periodic[k]
    i = nb.index(k)

    def back(o):
        """Backward difference (V_j - V_{j-1}) / h at node j = i + o, unclamped."""
        return (nb.at(k, o) - nb.at(k, o - 1)) / h

    # d_m = backward difference at node i + m, the nodes clamped to [0, n - 1] and the
    # one at node 0 replaced by the forward one there (linear extrapolation of V), so
    # d_m = D[clamp(i + m - 1, 0, n - 2)] with D[j] = (V_{j+1} - V_j) / h
    if periodic:
        d = {m: back(m) for m in range(-2, 4)}
    else:
        d = {1: jnp.where(i == n - 1, back(0), back(1))}  # D at clamp(i)
        for m in range(2, 4):
            d[m] = jnp.where(i + m - 1 > n - 2, d[m - 1], back(m))
        for m in range(0, -3, -1):
            d[m] = jnp.where(i + m - 1 < 0, d[m + 1], back(m))
    left = weno5_reconstruction(d[-2], d[-1], d[0], d[1], d[2])
    right = weno5_reconstruction(d[3], d[2], d[1], d[0], d[-1])
    return left, right


def _first_order(nb: _Neighbours, k: int):
    """(left, right) one-sided first differences along grid axis k."""
    grid = nb.grid
    n, h, periodic = grid.shape[k], grid.spacing[k], grid.periodic[k]
    v = nb.values
    i = nb.index(k)
    up, down = nb.at(k, 1), nb.at(k, -1)
    right = (up - v) / h
    left = (v - down) / h
    if not periodic:
        right = jnp.where(i == n - 1, left, right)
        left = jnp.where(i == 0, right, left)
    return left, right


def _eno2(nb: _Neighbours, k: int):
    """(left, right) second-order ENO derivatives along grid axis k: the first differences
    corrected with the smaller of the two adjacent second differences."""
    grid = nb.grid
    n, h, periodic = grid.shape[k], grid.spacing[k], grid.periodic[k]
    i = nb.index(k)
    left, right = _first_order(nb, k)

    def second(o):
        """(V_{j+1} - 2 V_j + V_{j-1}) / h^2 at node j = i + o; 0 at and beyond the ends
        of an open axis (the linear extrapolation has no curvature)."""
        a, b, c = nb.at(k, o + 1), nb.at(k, o), nb.at(k, o - 1)
        dd = (a - 2.0 * b + c) / (h * h)
        if periodic:
            return dd
        return jnp.where((i + o >= 1) & (i + o <= n - 2), dd, 0.0)

    dd_down, dd, dd_up = second(-1), second(0), second(1)
    left = left + 0.5 * h * _smaller(dd_down, dd)
    right = right - 0.5 * h * _smaller(dd, dd_up)
    return left, right


@dataclass(frozen=True)
class SpatialScheme:
    """One spatial scheme: the nodes it reaches on each side of a node, and its
    ``axis_derivatives(neighbours, k) -> (left, right)`` along grid axis k."""

    reach_nodes: int
    axis_derivatives: Callable


# Scheme -> its derivatives: adding a scheme is a member of vocab.Scheme and a row here
SCHEME_TABLE = {
    Scheme.FIRST_ORDER: SpatialScheme(1, _first_order),
    Scheme.ENO2: SpatialScheme(2, _eno2),
    Scheme.WENO5: SpatialScheme(3, _weno5),
}


def upwind_derivatives(
    values: jnp.ndarray, grid: Grid, scheme: str, groups=None, padded=None
) -> tuple[tuple[jnp.ndarray, jnp.ndarray], ...]:
    """Left and right one-sided derivatives along every grid axis.

    Args:
      values: (..., *grid.shape) values.
      scheme: "first_order" (one-sided differences, first order), "eno2" (second-order
        essentially non-oscillatory: the one-sided difference corrected with the smaller
        of the two adjacent second differences) or "weno5" (fifth-order weighted ENO, the
        accuracy reference).
      groups: the storage layout of ``values`` (:func:`storage_groups`); default every
        grid axis its own array axis, ``values`` of shape (..., *grid.shape).
      padded: ``values`` already in the flat padded buffer, (..., grid.size + 2 *
        flat_pad_width(grid, scheme)) with zeros in the pads (a solver's loop carries it,
        saving a copy per call); default: made here.
    Returns:
      One (left, right) pair per grid axis, each of the shape of ``values``, in units of
      values per unit of that axis.

    Non-periodic ends use linear extrapolation: a ghost node continues the edge slope, so
    there the one-sided differences equal the inner one and second differences vanish.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; known: {SCHEMES}")
    nb = _Neighbours(values, grid, scheme, groups or natural_groups(grid), padded)
    derivatives = SCHEME_TABLE[scheme].axis_derivatives
    return tuple(derivatives(nb, k) for k in range(grid.ndim))
