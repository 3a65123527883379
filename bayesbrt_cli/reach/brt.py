"""Backward reachable tubes of the relative robot/human system for batches of human boxes.

Pure JAX: builds the target, the shared dissipation and the batched box parameters on a
5-D grid (``grid.STATE_AXES``) and calls the solver once per batch. All boxes of a batch,
and all batches of the same size, share one compiled program.

Time-varying human bounds: the look-ahead [0, T] is cut at boundaries 0 = b_0 < b_1 <
... < b_K = T into sub-horizons, one box each. The human's control at look-ahead t acts
at time-to-go s = T - t, so sub-horizon k, look-ahead [b_k, b_k+1], is the backward-time
interval s in [T - b_k+1, T - b_k]: the solve starts from the target with the FAR
sub-horizon's box and ends with the nearest's. :func:`solve_relative_brts_schedule`
solves whole schedules; :func:`advance_relative_brts` solves any run of consecutive
sub-horizons from given values, so one far solve can be continued for every nearer box
that follows it (a tree of schedules, each far solve done once). Every box of every
sub-horizon is inside the full box, whose dissipation sets one CFL limit for all of
them; each sub-horizon's dt is that limit shortened so that a whole number of steps ends
exactly at its boundary. With one sub-horizon this is :func:`solve_relative_brts`, bit
for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.reach.dynamics import (
    HumanBox,
    RelativeDynamics,
    RelativeHamiltonian,
    dissipation_coefficients,
)
from bayesbrt_cli.reach.grid import STATE_AXES, Grid
from bayesbrt_cli.reach.solver import (
    SolverSettings,
    solve_tube,
    solve_tube_segments,
    time_step,
    time_steps,
)
from bayesbrt_cli.reach.target import box_signed_distance

__all__ = [
    "Footprints",
    "ReachProblem",
    "advance_relative_brts",
    "in_precision",
    "relative_target",
    "relative_time_step",
    "relative_time_steps",
    "solve_relative_brts",
    "solve_relative_brts_schedule",
    "sub_horizon_intervals",
]


@dataclass(frozen=True)
class Footprints:
    """Both cars' boxes, m (default 4.6 x 1.8 m each)."""

    length_r_m: float = 4.6
    width_r_m: float = 1.8
    length_h_m: float = 4.6
    width_h_m: float = 1.8


@dataclass(frozen=True)
class ReachProblem:
    """One reachability problem, as every solve of a bank takes it: the 5-D relative grid,
    the dynamics, both cars' footprints, the solver's method and the numpy dtype of the
    solve (float32, or float64 with JAX's 64-bit types on: :func:`in_precision`)."""

    grid: Grid
    dynamics: RelativeDynamics
    footprints: Footprints
    settings: SolverSettings
    dtype: np.dtype


def in_precision(dtype, fn, /, *args, **kwargs):
    """``fn(*args, **kwargs)`` with JAX's 64-bit types on for a float64 ``dtype`` and off
    otherwise, in this thread only: the process's own setting is left as it was. Call it
    where the solve runs (a helper thread does not inherit it)."""

    with jax.enable_x64(dtype == np.float64):
        return fn(*args, **kwargs)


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
    coords, alphas, target = _shared_problem(grid, dyn, full_box, footprints, dtype)
    batch = _box_batch(boxes, grid, dtype)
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


def _shared_problem(grid: Grid, dyn, full_box, footprints: Footprints, dtype):
    """(coords, alphas, target): the node coordinates, the full box's dissipation (shared
    by every box and sub-horizon) and the target."""
    coords = tuple(jnp.asarray(c, dtype) for c in grid.axes_broadcast(np.float64))
    full = HumanBox(*(jnp.asarray(v, dtype) for v in full_box))
    alphas = dissipation_coefficients(coords, full, dyn)
    return coords, alphas, relative_target(grid, footprints, dtype)


def _box_batch(boxes: np.ndarray, grid: Grid, dtype) -> HumanBox:
    """(B, 4) float64 boxes as a HumanBox of (B, 1, ..., 1) arrays (traced parameters)."""
    shape = (boxes.shape[0],) + (1,) * grid.ndim
    return HumanBox(*(jnp.asarray(boxes[:, k].reshape(shape), dtype) for k in range(4)))


def _top_speed_alphas(grid: Grid, dyn: RelativeDynamics, full_box, dtype):
    """The dissipation on the top-speed nodes only (:func:`relative_time_step`)."""
    coords = list(grid.axes_broadcast(np.float64))
    coords[3], coords[4] = coords[3][..., -1:, :], coords[4][..., -1:]  # the top speeds
    coords = tuple(jnp.asarray(c, dtype) for c in coords)
    full = HumanBox(*(jnp.asarray(v, dtype) for v in full_box))
    return dissipation_coefficients(coords, full, dyn)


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
    alphas = _top_speed_alphas(grid, dyn, full_box, dtype)
    return time_step(alphas, grid, horizon_s, cfl)


def relative_time_steps(
    grid: Grid,
    dyn: RelativeDynamics,
    full_box: tuple[float, float, float, float],
    boundaries_s,
    cfl: float,
    dtype=jnp.float32,
) -> list[tuple[float, int]]:
    """(dt s, n_steps) of each sub-horizon (look-ahead order, near first) that
    :func:`solve_relative_brts_schedule` takes, without solving (as
    :func:`relative_time_step`). Their total step count is at most K - 1 above the
    one-box solve's."""
    _check_grid(grid)
    alphas = _top_speed_alphas(grid, dyn, full_box, dtype)
    return time_steps(alphas, grid, sub_horizon_intervals(boundaries_s), cfl)


def sub_horizon_intervals(boundaries_s) -> tuple[tuple[float, float], ...]:
    """The backward-time interval (s0, s1), s, of each sub-horizon, in look-ahead order.

    Args:
      boundaries_s: (K + 1,) look-ahead boundaries 0 = b_0 < ... < b_K = T, s (e.g.
        [0, 0.5, 1, 2]: sub-horizons [0, 0.5], [0.5, 1], [1, 2] s of look-ahead).
    Returns:
      K pairs; sub-horizon k is s in [T - b_k+1, T - b_k] (the last one starts at s = 0,
      the first ends at s = T).
    """
    b = [float(x) for x in np.asarray(boundaries_s, dtype=np.float64).reshape(-1)]
    if (
        len(b) < 2
        or b[0] != 0.0
        or not all(np.isfinite(b))
        or any(hi <= lo for lo, hi in zip(b, b[1:], strict=False))
    ):
        raise ValueError(
            f"sub-horizon boundaries must be 0 = b_0 < b_1 < ... < b_K = T (s), got {b!r}"
        )
    horizon = b[-1]
    return tuple((horizon - hi, horizon - lo) for lo, hi in zip(b, b[1:], strict=False))


def advance_relative_brts(
    grid: Grid,
    dyn: RelativeDynamics,
    boxes: np.ndarray,
    boundaries_s,
    full_box: tuple[float, float, float, float],
    values: jnp.ndarray | None = None,
    first: int = 0,
    footprints: Footprints = Footprints(),
    settings: SolverSettings | None = None,
    dtype=jnp.float32,
    between_chunks: Callable[[], None] | None = None,
) -> tuple[jnp.ndarray, dict]:
    """Advance tubes through the consecutive sub-horizons first, ..., first + n - 1.

    The far part of a schedule is solved once and continued for every nearer box that
    follows it: ``far, _ = advance_relative_brts(..., far_box[None, None], b, full,
    first=K - 1)`` then ``advance_relative_brts(..., near_boxes (B, K - 1, 4), b, full,
    values=far)`` gives, bit for bit, what solving each whole schedule would.

    Args:
      boxes: (B, n, 4) rows (a_lo, a_hi, w_lo, w_hi), m/s^2 and rad/s, each inside
        full_box: boxes[:, j] is sub-horizon first + j's box (look-ahead order, near
        first).
      boundaries_s: the whole schedule's look-ahead boundaries (:func:`sub_horizon_intervals`).
      values: V at the start of the far end of the run, s = T - b_first+n, broadcastable
        to (B, *grid.shape) (e.g. (*grid.shape) or (1, *grid.shape): one far solve shared
        by the batch); ``None``: the target (the run must then reach the far end, first +
        n == K).
      first: the nearest sub-horizon of the run.
      The rest as in :func:`solve_relative_brts`.
    Returns:
      (values (B, *grid.shape) at s = T - b_first, info: dt_s, n_steps and interval_s
      per sub-horizon of the run, as tuples in look-ahead order).
    """
    _check_grid(grid)
    settings = settings or SolverSettings()
    intervals = sub_horizon_intervals(boundaries_s)
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim == 2:
        boxes = boxes[:, None]
    n = boxes.shape[1] if boxes.ndim == 3 else 0
    if boxes.ndim != 3 or boxes.shape[2] != 4 or n < 1 or not 0 <= first <= len(intervals) - n:
        raise ValueError(
            f"boxes must be (B, n, 4) for sub-horizons first..first + n - 1 of "
            f"{len(intervals)}; got shape {boxes.shape} with first = {first}"
        )
    if values is None and first + n != len(intervals):
        raise ValueError("a run that starts from the target must include the far sub-horizon")
    _check_inside(boxes, full_box)
    coords, alphas, target = _shared_problem(grid, dyn, full_box, footprints, dtype)
    run = list(range(first + n - 1, first - 1, -1))  # solve order: far first
    out, info = solve_tube_segments(
        RelativeHamiltonian(dyn),
        target,
        grid,
        coords,
        [_box_batch(boxes[:, k - first], grid, dtype) for k in run],
        alphas,
        [intervals[k] for k in run],
        settings,
        batch_shape=(boxes.shape[0],),
        values=values,
        between_chunks=between_chunks,
    )
    return out, {
        "dt_s": info["dt_s"][::-1],
        "n_steps": info["n_steps"][::-1],
        "interval_s": tuple(intervals[first : first + n]),
    }


def solve_relative_brts_schedule(
    grid: Grid,
    dyn: RelativeDynamics,
    boxes: np.ndarray,
    boundaries_s,
    full_box: tuple[float, float, float, float],
    footprints: Footprints = Footprints(),
    settings: SolverSettings | None = None,
    dtype=jnp.float32,
    between_chunks: Callable[[], None] | None = None,
) -> tuple[jnp.ndarray, dict]:
    """Value functions at s = T for a batch of box schedules (one box per sub-horizon).

    Args:
      boxes: (B, K, 4): boxes[:, k] holds the human's bounds over look-ahead sub-horizon
        k, [b_k, b_k+1] (near first), each inside full_box.
      boundaries_s: (K + 1,) look-ahead boundaries 0 = b_0 < ... < b_K = T, s.
      The rest as in :func:`solve_relative_brts`.
    Returns:
      (values (B, *grid.shape), info: dt_s, n_steps, interval_s per sub-horizon, look-ahead
      order). With K = 1 the values are :func:`solve_relative_brts`'s over T, bit for bit.
    """
    return advance_relative_brts(
        grid, dyn, boxes, boundaries_s, full_box, None, 0, footprints, settings, dtype,
        between_chunks,
    )  # fmt: skip


def _check_inside(boxes: np.ndarray, full_box) -> None:
    """Every box inside the full box, lo <= hi: the full box's dissipation must bound
    every box's Hamiltonian (else the scheme is not monotone and nesting may fail)."""
    a_lo, a_hi, w_lo, w_hi = (boxes[..., k] for k in range(4))
    f = full_box
    tol = 1e-9
    ok = (
        (a_lo >= f[0] - tol) & (a_hi <= f[1] + tol) & (a_lo <= a_hi)
        & (w_lo >= f[2] - tol) & (w_hi <= f[3] + tol) & (w_lo <= w_hi)
    )  # fmt: skip
    if not ok.all():
        bad = np.argwhere(~ok)[0]
        raise ValueError(
            f"box {boxes[tuple(bad)].tolist()} at {bad.tolist()} is not inside the full box "
            f"{list(full_box)} (or has lo > hi)"
        )
