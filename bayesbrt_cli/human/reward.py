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
    "pairwise_penalties",
    "pairwise_safety",
    "path_projections",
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
    lengths (m, from path[0]) of the closest points, both (N,); of segments equally
    close, the last one's (the largest arc length). One pass over the segments keeps
    each point's closest so far: every point's work stays in one fused loop, where a
    (N, P - 1) block of candidates would be stored and read again."""
    a = path[:-1]
    seg = path[1:] - a
    length2 = jnp.sum(seg * seg, axis=-1)
    length2_safe = jnp.maximum(length2, 1e-12)
    seg_len = jnp.sqrt(length2)
    start = jnp.concatenate([jnp.zeros(1, seg_len.dtype), jnp.cumsum(seg_len)])[:-1]
    px, py = points[:, 0], points[:, 1]

    def closer(carry, i):
        best, arc = carry
        rx, ry = px - a[i, 0], py - a[i, 1]
        t = jnp.clip((rx * seg[i, 0] + ry * seg[i, 1]) / length2_safe[i], 0.0, 1.0)
        dx, dy = rx - t * seg[i, 0], ry - t * seg[i, 1]
        dist2 = dx * dx + dy * dy
        take = dist2 <= best
        return (jnp.where(take, dist2, best), jnp.where(take, start[i] + t * seg_len[i], arc)), None

    # a loop, not unrolled: as fast, and it compiles in seconds less
    init = (jnp.full(px.shape, jnp.inf, px.dtype), jnp.zeros(px.shape, px.dtype))
    (best, arc), _ = jax.lax.scan(closer, init, jnp.arange(seg.shape[0]))
    return jnp.sqrt(best), arc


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
    """x, y (n, K) of the covering circles' centres of ``states`` (K, 4) at one step.

    Written as a contraction ([x, cos psi] . [1, offset]): XLA computes a dot on its own,
    so the centres are stored once; as elementwise arithmetic they would be fused into
    every circle pair's distance and each heading's cos and sin recomputed there, for
    every pair of candidates (2-3 times the cost of the pairwise distances)."""
    psi = states[:, 2]
    basis = jnp.stack([jnp.ones_like(offsets), offsets], axis=-1)  # (n, 2)
    x = jnp.einsum("kc,nc->nk", jnp.stack([states[:, 0], jnp.cos(psi)], -1), basis)
    y = jnp.einsum("kc,nc->nk", jnp.stack([states[:, 1], jnp.sin(psi)], -1), basis)
    return x, y


def _step_distances(ax, ay, bx, by, radii):
    """(Kb, Ka) footprint distances at one step from the circle centres ``ax``, ``ay``
    (n, Ka) and ``bx``, ``by`` (m, Kb): the smallest centre distance over circle pairs
    minus both ``radii``. ``Ka`` is the minor axis: the larger choice set there keeps the
    vector lanes full."""
    dist2 = None
    for i in range(ax.shape[0]):
        for j in range(bx.shape[0]):
            dx = ax[i, None, :] - bx[j, :, None]
            dy = ay[i, None, :] - by[j, :, None]
            d2 = dx * dx + dy * dy
            dist2 = d2 if dist2 is None else jnp.minimum(dist2, d2)
    return jnp.sqrt(dist2) - radii[0] - radii[1]


def pairwise_penalties(states_a, cover_a, states_b, cover_b, params_seq, dt, stride: int):
    """One (Ka, Kb) soft-barrier penalty matrix per ``RewardParams`` of ``params_seq``,
    between every trajectory of ``states_a`` (Ka, H, 4) and every one of ``states_b``
    (Kb, H, 4):

        stride dt sum_j sigmoid((m - D_j) / s_m),  j = stride - 1, 2 stride - 1, ...

    with D_j the footprint distance at step j (the smallest centre distance over circle
    pairs minus both radii, negative when the covers overlap; ``cover_*`` = (offsets (n,),
    radius)) and m, s_m each params' margin and scale. ``stride`` (static) samples the
    steps: the pair distances are the costliest part of the leader model. A loop over the
    sampled steps adds each step's barriers to the sums, so that a step's distances,
    barriers and sums fuse into one pass (the whole (H', Ka, Kb) block and a reduction
    over its leading axis cost twice as much on a CPU, and an unrolled loop three times
    the compile time); the distances are computed once for every params.
    """
    radii = cover_a[1], cover_b[1]
    steps_a = jnp.moveaxis(states_a[:, stride - 1 :: stride], 1, 0)  # (H', Ka, 4)
    steps_b = jnp.moveaxis(states_b[:, stride - 1 :: stride], 1, 0)

    def add_step(totals, step):
        ax, ay = _circles(step[0], cover_a[0])
        bx, by = _circles(step[1], cover_b[0])
        dist = _step_distances(ax, ay, bx, by, radii)
        return tuple(
            total + jax.nn.sigmoid((p.safety_margin - dist) / p.safety_scale)
            for total, p in zip(totals, params_seq, strict=True)
        ), None

    zeros = jnp.zeros((states_b.shape[0], states_a.shape[0]), states_a.dtype)
    totals, _ = jax.lax.scan(add_step, (zeros,) * len(params_seq), (steps_a, steps_b))
    return tuple((stride * dt * total).T for total in totals)


def pairwise_safety(states_a, cover_a, states_b, cover_b, params: RewardParams, dt, stride: int):
    """(Ka, Kb) soft-barrier penalties of one ``params``: :func:`pairwise_penalties`."""
    return pairwise_penalties(states_a, cover_a, states_b, cover_b, (params,), dt, stride)[0]
