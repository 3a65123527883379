"""The safety filter against a worst-case human, from states just outside the calibrated
set near the footprints (the grid-artefact check, docs/simulate.md). Pure numpy/JAX (no I/O).

A start is a relative state whose footprints are apart by at most ``max_distance_m`` and
whose V lies just above the level, level < V <= level + ``value_band_m``: the filter's
inside test says "safe, but on the boundary layer". From there a planner drives at the
human at full throttle, the least-restrictive filter (:func:`~bayesbrt_cli.simulate.robot.
safety_filter`) decides every ``decision_s`` and holds its control in between, and the human
plays the optimal disturbance for the bank's value gradient (re-chosen at every decision,
within the bank's full box). The relative dynamics (:func:`~bayesbrt_cli.reach.dynamics.
state_derivative`) are integrated by forward Euler in ``substep_s`` steps, and a collision
is the footprints' exact signed distance reaching 0 at any substep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np

from bayesbrt_cli.interaction.geometry import wrap_angle
from bayesbrt_cli.reach.dynamics import RelativeDynamics, state_derivative
from bayesbrt_cli.reach.grid import Grid
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.reach.query import interpolate, value_gradient
from bayesbrt_cli.reach.target import box_signed_distance
from bayesbrt_cli.simulate.robot import box_corners, safety_filter

__all__ = ["EscapeTrials", "corner_starts", "escape_trials"]


@dataclass(frozen=True, eq=False)
class EscapeTrials:
    """The trials' starts (n, 5) px, py, psi, vR, vH, whether each collided (n,) and the
    smallest footprint distance each reached (n,) m."""

    starts: np.ndarray
    collided: np.ndarray
    min_distance_m: np.ndarray

    @property
    def n_collided(self) -> int:
        return int(self.collided.sum())


def _distance_fn(sizes_m):
    return jax.jit(lambda px, py, psi: box_signed_distance(px, py, psi, *sizes_m))


def corner_starts(
    values: np.ndarray,
    grid: Grid,
    level: Level,
    sizes_m: tuple[float, float, float, float],
    n: int,
    rng: np.random.Generator,
    max_distance_m: float = 1.0,
    value_band_m: float = 0.25,
    v_max_mps: float | None = None,
) -> np.ndarray:
    """(n, 5) starts drawn uniformly within 5 m of a corner of the robot's footprint (any
    heading, speeds in [0, ``v_max_mps``], default the grid's top speed less 2 m/s) and
    kept if the footprints are 0 < distance <= ``max_distance_m`` apart and level < V <=
    level + ``value_band_m``. ``sizes_m``: length_r, width_r, length_h, width_h."""
    distance = _distance_fn(sizes_m)
    half_l, half_w = sizes_m[0] / 2, sizes_m[1] / 2
    v_top = grid.hi[3] - 2.0 if v_max_mps is None else v_max_mps
    out: list[np.ndarray] = []
    for _ in range(10_000 * n):
        if len(out) == n:
            break
        corner = rng.choice([-1, 1]) * half_l, rng.choice([-1, 1]) * half_w
        x = np.array(
            [
                corner[0] + rng.uniform(-5, 5),
                corner[1] + rng.uniform(-5, 5),
                rng.uniform(-math.pi, math.pi),
                rng.uniform(0, v_top),
                rng.uniform(0, v_top),
            ]
        )
        d = float(distance(x[0], x[1], x[2]))
        if not 0 < d <= max_distance_m:
            continue
        lev = float(level.at(grid, x[None])[0])
        if lev < float(interpolate(values, grid, x[None])[0]) <= lev + value_band_m:
            out.append(x)
    return np.array(out).reshape(-1, 5)


def escape_trials(
    values: np.ndarray,
    grid: Grid,
    level: Level,
    dyn: RelativeDynamics,
    sizes_m: tuple[float, float, float, float],
    human_box,
    starts: np.ndarray,
    band_m: float,
    decision_s: float = 0.1,
    duration_s: float = 2.0,
    lookahead: bool = True,
    substep_s: float = 0.01,
) -> EscapeTrials:
    """Run the filter from every start (module docstring).

    Args:
      values: the BRT of ``human_box`` (the bank entry the filter reads).
      level: the bank's calibrated level (:class:`~bayesbrt_cli.reach.levels.Level`).
      human_box: (a_lo, a_hi, w_lo, w_hi) m/s^2, rad/s: the worst-case human's bounds.
      band_m: the filter's boundary layer (simulation.safety_band_m).
      lookahead: the filter's one-step look-ahead (simulation.filter_lookahead): the
        planned control is predicted ``decision_s`` ahead against each corner of the box.
    """
    distance = _distance_fn(sizes_m)
    derivative = jax.jit(lambda x, a_r, b, a_h, w_h: state_derivative(x, a_r, b, a_h, w_h, dyn))
    box = np.asarray(human_box, dtype=np.float64)
    substeps = max(1, round(decision_s / substep_s))
    decisions = max(1, round(duration_s / (substep_s * substeps)))
    steer_max = float(dyn.steering_from_slip(dyn.beta_max_rad))
    corners = box_corners(box)

    def advance(x, a_r, steer, a_h, w_h, stop_at_contact):
        slip = float(dyn.slip_from_steering(steer))
        closest = math.inf
        for _ in range(substeps):
            x = x + substep_s * np.asarray(derivative(tuple(x), a_r, slip, a_h, w_h))
            x[2] = wrap_angle(x[2])
            x[3:] = np.clip(x[3:], dyn.v_min_mps, dyn.v_max_mps)
            if stop_at_contact:
                closest = min(closest, float(distance(x[0], x[1], x[2])))
                if closest <= 0:
                    break
        return x, closest

    collided = np.zeros(len(starts), dtype=bool)
    closest_m = np.full(len(starts), np.inf)
    for j, start in enumerate(np.asarray(starts, dtype=np.float64)):
        x = start.copy()
        for _ in range(decisions):
            planned = (dyn.a_r_hi, float(np.clip(math.atan2(x[1], x[0]), -steer_max, steer_max)))
            ahead = ahead_levels = None
            if lookahead:
                ahead = np.array([advance(x, *planned, a, w, False)[0] for a, w in corners])
                ahead_levels = level.at(grid, ahead)
            lev = float(level.at(grid, x[None])[0])
            control, _, _ = safety_filter(
                values, grid, dyn, x, lev, band_m, planned, ahead, ahead_levels
            )
            grad = value_gradient(values, grid, x)  # the human's best reply to the robot
            a_h = box[0] if grad[4] > 0 else box[1]
            w_h = box[2] if grad[2] > 0 else box[3]
            x, closest = advance(x, float(control[0]), float(control[1]), a_h, w_h, True)
            closest_m[j] = min(closest_m[j], closest)
            if closest <= 0:
                collided[j] = True
                break
    return EscapeTrials(np.asarray(starts), collided, closest_m)
