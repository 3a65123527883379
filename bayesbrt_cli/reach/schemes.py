"""Upwind derivative approximations on grids with ghost cells. Pure JAX.

Every function works on an array whose trailing ``grid.ndim`` axes are the grid (leading
axes, such as a batch of bank members, are carried along). Boundaries: periodic axes wrap;
the others extrapolate linearly (ghost = edge + k * (edge - inner)), which keeps the
gradient at the domain's edge instead of inventing a flat value there.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from bayesbrt_cli.reach.grid import Grid

__all__ = ["SCHEMES", "upwind_derivatives"]

SCHEMES = ("first_order", "eno2")


def _shift(values: jnp.ndarray, offset: int, axis: int, periodic: bool) -> jnp.ndarray:
    """values[i + offset] along ``axis``: wrapped if periodic, else 0 beyond the ends
    (``lax.pad`` with negative padding: no gather, no concatenation on the hot path)."""
    if periodic:
        return jnp.roll(values, -offset, axis=axis)
    config = [(0, 0, 0)] * values.ndim
    config[axis] = (-offset, offset, 0) if offset > 0 else (-offset, offset, 0)
    return lax.pad(values, jnp.zeros((), values.dtype), config)


def _edges(shape: tuple[int, ...], axis: int, n: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Boolean masks of the first and last node along ``axis``, broadcastable."""
    b = [1] * len(shape)
    b[axis] = n
    idx = jnp.arange(n).reshape(b)
    return idx == 0, idx == n - 1


def upwind_derivatives(
    values: jnp.ndarray, grid: Grid, scheme: str
) -> tuple[tuple[jnp.ndarray, jnp.ndarray], ...]:
    """Left and right one-sided derivatives along every grid axis.

    Args:
      values: (..., *grid.shape) values.
      scheme: "first_order" (one-sided differences, first order) or "eno2" (second-order
        essentially non-oscillatory: the one-sided difference corrected with the smaller
        of the two adjacent second differences).
    Returns:
      One (left, right) pair per grid axis, each of the shape of ``values``.

    Non-periodic ends use linear extrapolation: a ghost node continues the edge slope, so
    there the one-sided differences equal the inner one and second differences vanish.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"unknown scheme {scheme!r}; known: {SCHEMES}")
    lead = values.ndim - grid.ndim
    out = []
    for i in range(grid.ndim):
        axis = lead + i
        h = grid.spacing[i]
        periodic = grid.periodic[i]
        up = _shift(values, 1, axis, periodic)
        down = _shift(values, -1, axis, periodic)
        right = (up - values) / h
        left = (values - down) / h
        if not periodic:
            first, last = _edges(values.shape, axis, values.shape[axis])
            right = jnp.where(last, left, right)
            left = jnp.where(first, right, left)
        if scheme == "eno2":
            dd = (up - 2.0 * values + down) / (h * h)
            if not periodic:
                dd = jnp.where(first | last, 0.0, dd)
            dd_up = _shift(dd, 1, axis, periodic)
            dd_down = _shift(dd, -1, axis, periodic)
            smaller = lambda a, b: jnp.where(jnp.abs(a) <= jnp.abs(b), a, b)  # noqa: E731
            left = left + 0.5 * h * smaller(dd_down, dd)
            right = right - 0.5 * h * smaller(dd, dd_up)
        out.append((left, right))
    return tuple(out)
