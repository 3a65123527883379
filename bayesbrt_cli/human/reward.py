"""Rewards: bounded per-step features summed over the horizon, vectorised in JAX. Pure.

For a trajectory of ``H`` steps (states after each step, the controls of each step):

    R = dt * sum_j [ - w_speed    rho((v_j - v_limit) / s_v)
                     - w_accel    rho(a_j / s_a)
                     - w_yaw_rate rho(omega_j / s_w)
                     - w_jerk     rho((a_j - a_{j-1}) / dt / s_jerk)
                     - w_deviation rho(d_j / s_d)
                     + w_progress (s_j - s_{j-1}) / (v_limit dt)
                     - w_safety   sigmoid((m - D_j) / s_m) ]

with rho(x) = x^2 / (1 + x^2) (quadratic near 0, bounded by 1), d_j the distance to the
reference path, s_j the arc length of the projection on it, D_j the distance between the
two footprints (circle covers, sampled every ``stride`` steps) and a_{-1} the current acceleration. Every penalty is in
[0, 1] per second, so the spread of R over any choice set is bounded by
dt H (sum of penalty weights + w_progress * progress range); that bound is what makes a
low-beta distribution flat (docs/method.md). Weights are >= 0 and dimensionless.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from bayesbrt_cli.vocab import FEATURES

__all__ = [
    "FEATURES",
    "RewardParams",
    "own_rewards",
    "pairwise_distances",
    "pairwise_safety",
    "path_projections",
    "soft_barrier",
]

SAFETY = FEATURES.index("safety")


class RewardParams(NamedTuple):
    """Reward weights and scales (traced scalars / arrays: sweeping them does not recompile)."""

    weights: jnp.ndarray  # (7,) in FEATURES order
    speed_limit: jnp.ndarray  # m/s
    speed_scale: jnp.ndarray  # m/s
    accel_scale: jnp.ndarray  # m/s^2
    yaw_rate_scale: jnp.ndarray  # rad/s
    jerk_scale: jnp.ndarray  # m/s^3
    deviation_scale: jnp.ndarray  # m
    safety_margin: jnp.ndarray  # m
    safety_scale: jnp.ndarray  # m


def _rho(x):
    x2 = x * x
    return x2 / (1.0 + x2)


def path_projections(points, path):
    """Distances (m) from ``points`` (N, 2) to the polyline ``path`` (P, 2) and the arc
    lengths (m, from path[0]) of the closest points, both (N,). Broadcast over points x
    segments (no gather: the arc length is taken where the distance is smallest)."""
    a = path[:-1]
    seg = path[1:] - a
    length2 = jnp.sum(seg * seg, axis=-1)
    rx = points[:, 0, None] - a[None, :, 0]
    ry = points[:, 1, None] - a[None, :, 1]
    t = jnp.clip((rx * seg[:, 0] + ry * seg[:, 1]) / jnp.maximum(length2, 1e-12), 0.0, 1.0)
    dx, dy = rx - t * seg[:, 0], ry - t * seg[:, 1]
    dist2 = dx * dx + dy * dy
    nearest = jnp.min(dist2, axis=1, keepdims=True)
    seg_len = jnp.sqrt(length2)
    arc = jnp.concatenate([jnp.zeros(1, seg_len.dtype), jnp.cumsum(seg_len)])[:-1] + t * seg_len
    return jnp.sqrt(nearest[:, 0]), jnp.max(jnp.where(dist2 <= nearest, arc, -jnp.inf), axis=1)


def own_rewards(start_xy, states, accels, yaw_rates, accel_prev, path, params: RewardParams, dt):
    """The terms of R that involve one car only (all but safety), for a batch.

    Args:
      start_xy: (2,) position before the first step, m.
      states: (K, H, 4) x, y, psi, v after each step.
      accels, yaw_rates: (K, H) the controls of each step (m/s^2, rad/s).
      accel_prev: the acceleration before the first step (jerk), m/s^2.
      path: (P, 2) reference polyline, m.
    Returns:
      (K,) rewards (dimensionless, per second summed over the horizon).
    """
    k, h = accels.shape
    w = params.weights
    dev, arc = path_projections(states[..., :2].reshape(-1, 2), path)
    dev, arc = dev.reshape(k, h), arc.reshape(k, h)
    _, arc0 = path_projections(start_xy[None], path)
    progress = (arc - jnp.concatenate([jnp.broadcast_to(arc0, (k, 1)), arc[:, :-1]], 1)) / (
        params.speed_limit * dt
    )
    prev = jnp.concatenate([jnp.full((k, 1), accel_prev, accels.dtype), accels[:, :-1]], 1)
    jerk = (accels - prev) / dt
    per_step = (
        -w[0] * _rho((states[..., 3] - params.speed_limit) / params.speed_scale)
        - w[1] * _rho(accels / params.accel_scale)
        - w[2] * _rho(yaw_rates / params.yaw_rate_scale)
        - w[3] * _rho(jerk / params.jerk_scale)
        - w[4] * _rho(dev / params.deviation_scale)
        + w[5] * progress
    )
    return dt * jnp.sum(per_step, axis=1)


def _circles(states, offsets):
    """x, y (H, n, K) of the covering circles' centres of ``states`` (K, H, 4)."""
    c, s = jnp.cos(states[..., 2]), jnp.sin(states[..., 2])
    x = states[..., 0, None] + offsets * c[..., None]
    y = states[..., 1, None] + offsets * s[..., None]
    return jnp.transpose(x, (1, 2, 0)), jnp.transpose(y, (1, 2, 0))


def pairwise_distances(states_a, cover_a, states_b, cover_b, stride: int):
    """(H', Ka, Kb) footprint distances D_j between every trajectory of ``states_a``
    (Ka, H, 4) and every one of ``states_b`` (Kb, H, 4) at steps j = stride - 1,
    2 stride - 1, ...: the smallest centre distance over circle pairs minus both radii
    (negative when the covers overlap); ``cover_*`` = (offsets (n,), radius). ``stride``
    (static) samples the steps: the pair distances are the costliest part of the leader
    model."""
    ax, ay = _circles(states_a[:, stride - 1 :: stride], cover_a[0])
    bx, by = _circles(states_b[:, stride - 1 :: stride], cover_b[0])
    dist2 = None
    for i in range(ax.shape[1]):
        for j in range(bx.shape[1]):
            dx = ax[:, i, :, None] - bx[:, j, None, :]
            dy = ay[:, i, :, None] - by[:, j, None, :]
            d2 = dx * dx + dy * dy
            dist2 = d2 if dist2 is None else jnp.minimum(dist2, d2)
    return jnp.sqrt(dist2) - cover_a[1] - cover_b[1]


def soft_barrier(dist, params: RewardParams, dt, stride: int):
    """(Ka, Kb) stride dt sum_j sigmoid((m - D_j) / s_m) of :func:`pairwise_distances`'
    (H', Ka, Kb) ``dist``, with the margin m and scale s_m of ``params``."""
    barrier = jax.nn.sigmoid((params.safety_margin - dist) / params.safety_scale)
    return stride * dt * jnp.sum(barrier, axis=0)


def pairwise_safety(states_a, cover_a, states_b, cover_b, params: RewardParams, dt, stride: int):
    """(Ka, Kb) soft-barrier penalties between every trajectory of ``states_a`` (Ka, H, 4)
    and every one of ``states_b`` (Kb, H, 4):

        stride dt sum_j sigmoid((m - D_j) / s_m),  j = stride - 1, 2 stride - 1, ...

    (:func:`soft_barrier` of :func:`pairwise_distances`).
    """
    dist = pairwise_distances(states_a, cover_a, states_b, cover_b, stride)
    return soft_barrier(dist, params, dt, stride)
