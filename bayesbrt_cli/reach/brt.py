"""Backward reachable tubes of the relative robot/human system for batches of human boxes.

Pure JAX: builds the target, the shared dissipation and the batched box parameters on a
5-D grid (``grid.STATE_AXES``) and calls the solver once per batch. All boxes of a batch,
and all batches of the same size, share one compiled program.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.reach.dynamics import (
    HumanBox,
    RelativeDynamics,
    RelativeHamiltonian,
    dissipation_coefficients,
)
from bayesbrt_cli.reach.grid import STATE_AXES, Grid
from bayesbrt_cli.reach.solver import SolverSettings, solve_tube, time_step
from bayesbrt_cli.reach.target import box_signed_distance

__all__ = ["Footprints", "relative_target", "relative_time_step", "solve_relative_brts"]


@dataclass(frozen=True)
class Footprints:
    """Both cars' boxes, m (default 4.6 x 1.8 m each)."""

    length_r_m: float = 4.6
    width_r_m: float = 1.8
    length_h_m: float = 4.6
    width_h_m: float = 1.8


def _check_grid(grid: Grid) -> None:
    if grid.ndim != len(STATE_AXES) or grid.periodic != (False, False, True, False, False):
        raise ValueError(
            f"the relative-dynamics grid is {STATE_AXES} with only psi periodic; got {grid!r}"
        )


def relative_target(grid: Grid, footprints: Footprints, dtype=jnp.float32) -> jnp.ndarray:
    """(*grid.shape) signed distance between the footprints at every node (m)."""
    _check_grid(grid)
    px, py, psi, _, _ = grid.axes_broadcast(np.float64)
    sdf = box_signed_distance(
        px[..., 0, 0], py[..., 0, 0], psi[..., 0, 0],
        footprints.length_r_m, footprints.width_r_m, footprints.length_h_m, footprints.width_h_m,
    )  # fmt: skip
    return jnp.broadcast_to(jnp.asarray(sdf, dtype)[..., None, None], grid.shape)


def solve_relative_brts(
    grid: Grid,
    dyn: RelativeDynamics,
    boxes: np.ndarray,
    full_box: tuple[float, float, float, float],
    horizon_s: float,
    footprints: Footprints = Footprints(),
    settings: SolverSettings | None = None,
    dtype=jnp.float32,
    between_chunks: Callable[[], None] | None = None,
) -> tuple[jnp.ndarray, dict]:
    """Value functions at s = horizon for a batch of human boxes.

    Args:
      boxes: (B, 4) rows (a_lo, a_hi, w_lo, w_hi), m/s^2 and rad/s, each inside full_box.
      full_box: the full human box; sets the shared dissipation (and so the time step).
      between_chunks: see :func:`~bayesbrt_cli.reach.solver.solve_tube` (runs the steps in
        chunks of about a second and calls it between them).
    Returns:
      (values (B, *grid.shape), info: dt_s, n_steps).
    """
    _check_grid(grid)
    settings = settings or SolverSettings()
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    coords = tuple(jnp.asarray(c, dtype) for c in grid.axes_broadcast(np.float64))
    shape = (boxes.shape[0],) + (1,) * grid.ndim
    batch = HumanBox(*(jnp.asarray(boxes[:, k].reshape(shape), dtype) for k in range(4)))
    full = HumanBox(*(jnp.asarray(v, dtype) for v in full_box))
    alphas = dissipation_coefficients(coords, full, dyn)
    target = relative_target(grid, footprints, dtype)
    return solve_tube(
        RelativeHamiltonian(dyn),
        target,
        grid,
        coords,
        batch,
        alphas,
        horizon_s,
        settings,
        batch_shape=(boxes.shape[0],),
        between_chunks=between_chunks,
    )


def relative_time_step(
    grid: Grid,
    dyn: RelativeDynamics,
    full_box: tuple[float, float, float, float],
    horizon_s: float,
    cfl: float,
    dtype=jnp.float32,
) -> tuple[float, int]:
    """(dt s, n_steps) that :func:`solve_relative_brts` takes on ``grid``, without solving.

    Every dissipation coefficient grows with both speeds (nonnegative multiples of vR and
    vH plus constants), so the CFL rate's maximum over the grid is on the top speed
    nodes: the coefficients are evaluated on the (px, py, psi) nodes there only, n_px x
    n_py x n_psi values instead of the whole grid (the same dt as the solver's)."""
    _check_grid(grid)
    coords = list(grid.axes_broadcast(np.float64))
    coords[3], coords[4] = coords[3][..., -1:, :], coords[4][..., -1:]  # the top speeds
    coords = tuple(jnp.asarray(c, dtype) for c in coords)
    full = HumanBox(*(jnp.asarray(v, dtype) for v in full_box))
    return time_step(dissipation_coefficients(coords, full, dyn), grid, horizon_s, cfl)
