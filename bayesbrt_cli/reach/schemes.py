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

SCHEMES = ("first_order", "eno2", "weno5")


def _shift(values: jnp.ndarray, offset: int, axis: int, periodic: bool) -> jnp.ndarray:
    """values[i + offset] along ``axis``: wrapped if periodic, else 0 beyond the ends
    (``lax.pad`` with negative padding: no gather, no concatenation on the hot path)."""
    if periodic:
        return jnp.roll(values, -offset, axis=axis)
    config = [(0, 0, 0)] * values.ndim
    config[axis] = (-offset, offset, 0) if offset > 0 else (-offset, offset, 0)
    return lax.pad(values, jnp.zeros((), values.dtype), config)


def _shift_hold(values: jnp.ndarray, offset: int, axis: int, periodic: bool) -> jnp.ndarray:
    """values[i + offset], holding the edge value beyond the ends (non-periodic)."""
    if periodic:
        return jnp.roll(values, -offset, axis=axis)
    n = values.shape[axis]
    shifted = _shift(values, offset, axis, periodic)
    b = [1] * values.ndim
    b[axis] = n
    idx = jnp.arange(n).reshape(b) + offset
    edge = (
        lax.slice_in_dim(values, n - 1, n, axis=axis)
        if offset > 0
        else lax.slice_in_dim(values, 0, 1, axis=axis)
    )
    beyond = (idx > n - 1) if offset > 0 else (idx < 0)
    return jnp.where(beyond, edge, shifted)


def _weno5(v1, v2, v3, v4, v5):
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
      scheme: "first_order" (one-sided differences, first order), "eno2" (second-order
        essentially non-oscillatory: the one-sided difference corrected with the smaller
        of the two adjacent second differences) or "weno5" (fifth-order weighted ENO, the
        accuracy reference).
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
        if scheme == "weno5":
            # one-sided differences between nodes, held constant beyond the ends (linear
            # extrapolation of V): backward differences d[i] = (V_i - V_{i-1}) / h
            back = left
            d = {k: _shift_hold(back, k, axis, periodic) for k in (-2, -1, 1, 2, 3)}
            d[0] = back
            left = _weno5(d[-2], d[-1], d[0], d[1], d[2])
            right = _weno5(d[3], d[2], d[1], d[0], d[-1])
            out.append((left, right))
            continue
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
