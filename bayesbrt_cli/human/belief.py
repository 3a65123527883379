"""The (role, beta) belief: likelihood of an observed window, Bayesian update with mixing,
the marginal over candidates, pruning and the human's control bounds (one box per
sub-horizon of the prediction horizon, from the same kept candidates). Pure JAX, log space.

Components are (model, beta) pairs flattened model-major: component ``m * B + b`` is model
``m`` (a row of the game's rewards, e.g. leader, follower) with ``betas[b]``.

Scoring an observed window against a finite choice set: the observed trajectory's own
reward R_obs joins the K candidates as candidate K + 1, and its likelihood under
(model, beta) is its probability in that augmented set,

    P(obs | m, beta) = exp(beta R_obs) / (exp(beta R_obs) + sum_k exp(beta R_k)),

so it never exceeds 1 however well the observation beats every candidate, and at small beta
it tends to 1 / (K + 1) for any observation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp

__all__ = [
    "bounds_of",
    "candidate_log_probs",
    "hull",
    "log_likelihoods",
    "log_marginal",
    "prune",
    "sanitize",
    "update",
]

BIG = 1e30  # rewards are clipped to +-BIG: beta * 2 BIG stays finite in float32


def sanitize(rewards):
    """Rewards with NaN as the worst value and everything clipped to [-BIG, BIG]."""
    return jnp.clip(jnp.nan_to_num(rewards, nan=-BIG, posinf=BIG, neginf=-BIG), -BIG, BIG)


def log_likelihoods(rewards, observed, betas):
    """(M * B,) log P(observed window | model, beta) in the augmented choice set.

    Args:
      rewards: (M, K) candidates' rewards under each model.
      observed: (M,) the observed window's reward under each model.
      betas: (B,) rationality levels.
    """
    rewards, observed = sanitize(rewards), sanitize(observed)
    diff = jnp.concatenate([rewards - observed[:, None], jnp.zeros_like(observed)[:, None]], 1)
    # log P = -log sum_k exp(beta (R_k - R_obs)), the observation's own term being exp(0)
    z = betas[None, :, None] * diff[:, None, :]  # (M, B, K + 1)
    return -logsumexp(z, axis=-1).reshape(-1)


def update(log_belief, log_lik, log_prior, mixing_weight, mix_previous, valid):
    """One Bayesian update b' ~ P(obs | c) b(c), then b <- (1 - alpha) b' + alpha target
    (target: the prior, or the previous belief when ``mix_previous``), all in log space.
    Where ``valid`` is False (the window has missing frames) the belief is kept as it is.

    Args:
      log_belief, log_lik, log_prior: (C,).
      mixing_weight: alpha in [0, 1).
      mix_previous, valid: boolean scalars (traced).
    """
    post = log_belief + log_lik
    post = post - logsumexp(post)
    target = jnp.where(mix_previous, log_belief, log_prior)
    mixed = jnp.logaddexp(jnp.log1p(-mixing_weight) + post, jnp.log(mixing_weight) + target)
    mixed = mixed - logsumexp(mixed)
    return jnp.where(valid, mixed, log_belief)


def candidate_log_probs(rewards, betas):
    """(M * B, K) log P(candidate | model, beta): a softmax of beta R over the choice set."""
    z = betas[None, :, None] * sanitize(rewards)[:, None, :]  # (M, B, K)
    # shift by the maximum first: at huge scales max + log(sum) would round away log(sum)
    z = z - jnp.max(z, axis=-1, keepdims=True)
    z = z - logsumexp(z, axis=-1, keepdims=True)
    return z.reshape(-1, rewards.shape[-1])


def log_marginal(log_belief, rewards, betas):
    """(K,) log P(candidate) = log sum_c b(c) P(candidate | c): the prediction."""
    return logsumexp(log_belief[:, None] + candidate_log_probs(rewards, betas), axis=0)


def prune(log_probs, epsilon, cumulative: bool, mass):
    """(K,) bool, the candidates kept: P > epsilon; or (``cumulative``) the most likely
    ones, in order, until their mass reaches ``mass`` (the one that crosses it included).
    A ``lax.cond``: the sort runs only for the cumulative rule."""

    def by_mass(log_p):
        probs = jnp.exp(log_p)
        order = jnp.argsort(-probs)
        sorted_p = probs[order]
        before = jnp.cumsum(sorted_p) - sorted_p
        keep_sorted = before < mass
        return jnp.zeros_like(keep_sorted).at[order].set(keep_sorted)

    def by_threshold(log_p):
        return log_p > jnp.log(epsilon)

    return jax.lax.cond(cumulative, by_mass, by_threshold, log_probs)


def bounds_of(candidate_bounds, kept, full_box):
    """a_lo, a_hi, w_lo, w_hi: min and max over the kept candidates of acceleration and yaw
    rate, per sub-horizon, inside ``full_box``; the full box if none is kept. The same
    kept candidates serve every sub-horizon.

    Args:
      candidate_bounds: (K, J, 4) per candidate and sub-horizon min a, max a, min w,
        max w over that sub-horizon's steps (:class:`~bayesbrt_cli.human.game.Game`), or
        (K, 4) over all its steps.
      kept: (K,) bool.
      full_box: (4,).
    Returns:
      (J, 4) one box per sub-horizon, or (4,) for (K, 4) bounds.
    """
    inf = jnp.inf
    mask = kept.reshape(kept.shape + (1,) * (candidate_bounds.ndim - 2))
    lo_a = jnp.min(jnp.where(mask, candidate_bounds[..., 0], inf), axis=0)
    hi_a = jnp.max(jnp.where(mask, candidate_bounds[..., 1], -inf), axis=0)
    lo_w = jnp.min(jnp.where(mask, candidate_bounds[..., 2], inf), axis=0)
    hi_w = jnp.max(jnp.where(mask, candidate_bounds[..., 3], -inf), axis=0)
    box = jnp.stack([lo_a, hi_a, lo_w, hi_w], axis=-1)
    box = jnp.where(jnp.any(kept), box, full_box)
    lo = jnp.stack([full_box[0], full_box[0], full_box[2], full_box[2]])
    hi = jnp.stack([full_box[1], full_box[1], full_box[3], full_box[3]])
    return jnp.clip(box, lo, hi)


def hull(boxes):
    """(..., 4) the smallest box containing every sub-horizon's box of ``boxes``
    (..., J, 4): the box over the whole horizon."""
    return jnp.stack(
        [
            boxes[..., 0].min(axis=-1),
            boxes[..., 1].max(axis=-1),
            boxes[..., 2].min(axis=-1),
            boxes[..., 3].max(axis=-1),
        ],
        axis=-1,
    )
