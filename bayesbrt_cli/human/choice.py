"""Choice sets: polynomial control profiles, their rollouts, footprint circle covers. Pure
numpy/JAX.

A profile family holds ``n`` one-dimensional control profiles over the horizon's ``H``
steps (t_j = j dt, j = 0..H-1):

- the two extremes of the box, held constant: u(t) = lo and u(t) = hi;
- holding the current control: u(t) = u0;
- ``n - 3`` second-order polynomials centred on the current control,
  u(t) = u0 + c1 t + c2 t^2, with (c1, c2) drawn uniformly from the configured ranges by a
  seeded generator (deterministic for a seed);

every profile clipped to [lo, hi]. A choice set is the product of an acceleration family
and a yaw-rate (robot: front steering) family: ``n_a * n_w`` candidates, candidate
``k = i * n_w + j`` pairing acceleration profile ``i`` with yaw-rate profile ``j``.
Because both extremes are in each family, the corners of the box (and every edge) are in
the product: a choice set spans the whole box.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "ProfileTable",
    "bicycle_rollout",
    "circle_cover",
    "product_controls",
    "profile_table",
    "profiles",
    "unicycle_rollout",
]


class ProfileTable(NamedTuple):
    """Coefficients of one profile family (each (n,)): u(t) = centred * u0 + offset + c1 t
    + c2 t^2, clipped to the box. Extremes have centred 0 and offset lo or hi (a 0/1 code
    ``extreme`` of -1 / +1 says which, since lo and hi are only known with the box)."""

    centred: np.ndarray  # 1.0 for polynomials around u0, 0.0 for the constant extremes
    extreme: np.ndarray  # -1.0 (lo), +1.0 (hi), 0.0 (not an extreme)
    c1: np.ndarray  # unit/s
    c2: np.ndarray  # unit/s^2


def profile_table(n: int, c1_max: float, c2_max: float, rng: np.random.Generator) -> ProfileTable:
    """``n >= 3`` profiles: lo, hi, hold, then ``n - 3`` polynomials with c1 ~ U(-c1_max,
    c1_max), c2 ~ U(-c2_max, c2_max)."""
    m = n - 3
    c1 = np.concatenate([np.zeros(3), rng.uniform(-c1_max, c1_max, m)])
    c2 = np.concatenate([np.zeros(3), rng.uniform(-c2_max, c2_max, m)])
    centred = np.concatenate([[0.0, 0.0, 1.0], np.ones(m)])
    extreme = np.concatenate([[-1.0, 1.0, 0.0], np.zeros(m)])
    return ProfileTable(centred, extreme, c1, c2)


def profiles(table: ProfileTable, u0, lo, hi, n_steps: int, dt):
    """(n, H) control values of a family around the current control ``u0`` (scalar), clipped
    to [lo, hi]."""
    t = jnp.arange(n_steps) * dt
    centred = jnp.asarray(table.centred)[:, None]
    extreme = jnp.asarray(table.extreme)[:, None]
    poly = u0 + jnp.asarray(table.c1)[:, None] * t + jnp.asarray(table.c2)[:, None] * t * t
    ends = jnp.where(extreme < 0, lo, hi)
    return jnp.clip(jnp.where(centred > 0, poly, ends), lo, hi)


def product_controls(first, second):
    """(n1 * n2, H, 2) candidates pairing every profile of ``first`` (n1, H) with every
    profile of ``second`` (n2, H); candidate i * n2 + j is (first[i], second[j])."""
    n1, h = first.shape
    n2 = second.shape[0]
    a = jnp.broadcast_to(first[:, None, :], (n1, n2, h))
    w = jnp.broadcast_to(second[None, :, :], (n1, n2, h))
    return jnp.stack([a, w], axis=-1).reshape(n1 * n2, h, 2)


def unicycle_rollout(state, controls, dt, v_max):
    """Extended unicycle, forward Euler at ``dt``: x' = v cos psi, y' = v sin psi, psi' = w,
    v' = a, the speed kept in [0, v_max].

    Args:
      state: (4,) x m, y m, psi rad, v m/s.
      controls: (H, 2) acceleration m/s^2 and yaw rate rad/s, step j applied over
        [j dt, (j + 1) dt].
    Returns:
      (H, 4) the states after each step (the initial state excluded).
    """

    def step(s, u):
        x, y, psi, v = s
        nxt = jnp.stack(
            [
                x + dt * v * jnp.cos(psi),
                y + dt * v * jnp.sin(psi),
                psi + dt * u[1],
                jnp.clip(v + dt * u[0], 0.0, v_max),
            ]
        )
        return nxt, nxt

    _, states = jax.lax.scan(step, state, controls)
    return states


def bicycle_rollout(state, controls, dt, v_max, lr, lf):
    """Kinematic bicycle about the centre of mass, forward Euler: slip angle
    beta = atan(lr / (lr + lf) tan(delta_f)), x' = v cos(psi + beta), y' = v sin(psi + beta),
    psi' = v / lr sin(beta), v' = a in [0, v_max] (the reach dynamics' robot model).

    Args:
      state: (4,) x m, y m, psi rad, v m/s.
      controls: (H, 2) acceleration m/s^2 and front steering delta_f rad.
    Returns:
      (states (H, 4) after each step, yaw rates (H,) rad/s during each step).
    """

    def step(s, u):
        x, y, psi, v = s
        beta = jnp.arctan(lr / (lr + lf) * jnp.tan(u[1]))
        yaw_rate = v / lr * jnp.sin(beta)
        nxt = jnp.stack(
            [
                x + dt * v * jnp.cos(psi + beta),
                y + dt * v * jnp.sin(psi + beta),
                psi + dt * yaw_rate,
                jnp.clip(v + dt * u[0], 0.0, v_max),
            ]
        )
        return nxt, (nxt, yaw_rate)

    _, (states, yaw_rates) = jax.lax.scan(step, state, controls)
    return states, yaw_rates


def circle_cover(length, width, n: int):
    """Offsets along the car's axis (n,) m and the common radius (m) of ``n`` equal circles
    whose union covers a ``length`` x ``width`` rectangle centred at the origin."""
    half = length / (2 * n)
    offsets = (jnp.arange(n) - (n - 1) / 2) * (2 * half)
    radius = jnp.sqrt(half * half + (width / 2) ** 2)
    return offsets, radius
