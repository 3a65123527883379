"""Maximum-entropy inverse reinforcement learning of the human's reward weights over the
finite choice sets (Ziebart et al. 2008; Tian et al. 2022 take their weights from IRL on
INTERACTION data). Pure numpy/JAX, no I/O.

The human's reward is linear in its weights (``reward.py``): R_w(u) = w . phi(u), phi the
(F,) per-feature sums over the horizon with their signs (penalties negative, progress
positive), so the features of every candidate are computed once and the fit only
re-weights them.

**Game model: the follower.** phi comes from the follower game with the robot's recorded
future (``game.py``'s FOLLOWER row: the safety feature against the robot's recorded
controls over the same window). The leader model's rewards depend on the robot's best
response, which depends on the robot's weights, not on the human's, so it would be linear
in w too; the follower is the natural choice because it scores the human against what the
robot actually did, with no second reward in the loop.

**A window.** At frame i the human's recorded controls over [i, i + H) are the
observation; they are scored as the belief scores an observed window (``belief.py``): the
observation's own reward joins the K candidates of the choice set at i, and

    log P(obs | w) = w . phi_obs - log(exp(w . phi_obs) + sum_k exp(w . phi_k)),

beta absorbed into the scale of w (beta = 1). The fit maximises

    J(w) = (1 / N) sum_n log P(obs_n | w) - (l2 / 2) |w - w0|^2,   w >= 0,

which is concave (linear minus a log-sum-exp of linear functions, minus a quadratic): ``fit_weights``
solves it by projected Newton steps with the exact F x F Hessian (JAX autodiff) and a
backtracking line search, in float64. Deterministic: no randomness, fixed iteration order.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.human.choice import bicycle_rollout, circle_cover, unicycle_rollout
from bayesbrt_cli.human.game import Frame, Model, human_candidates
from bayesbrt_cli.human.reward import SAFETY, own_rewards, pairwise_safety
from bayesbrt_cli.vocab import FEATURES

__all__ = [
    "FEATURES",
    "Fit",
    "batch_features",
    "fit_scale",
    "fit_weights",
    "log_likelihoods",
    "mean_log_likelihood",
    "objective",
    "window_features",
]

GAME_BATCH = 4  # frames evaluated together inside lax.map (bounds memory)


def window_features(frame: Frame, model: Model, n_steps: int, n_circles: int, stride: int):
    """(K + 1, F) the signed feature sums of every human candidate at ``frame`` and, in the
    last row, of the observed window, under the follower model (module docstring), in
    ``FEATURES`` order: ``features @ weights`` is the follower row of ``game.game``'s
    rewards (candidates) and observed reward (last row), for any weights.

    ``n_steps`` (H), ``n_circles`` and the safety ``stride`` are static, as in ``game``.
    """
    dt, hp = model.dt, model.human_reward
    uh = human_candidates(frame, model, n_steps)  # (K, H, 2)
    xh = jax.vmap(unicycle_rollout, in_axes=(None, 0, None, None))(
        frame.human_state, uh, dt, model.v_max
    )
    xo, uo = frame.observed_states, frame.observed_controls
    states = jnp.concatenate([xh, xo[None]], axis=0)  # (K + 1, H, 4)
    controls = jnp.concatenate([uh, uo[None]], axis=0)
    n_features = len(FEATURES)

    def own(unit):  # one feature at unit weight; the path projections do not depend on it
        params = hp._replace(weights=unit)
        return own_rewards(
            frame.human_state[:2],
            states,
            controls[..., 0],
            controls[..., 1],
            frame.human_control[0],
            frame.human_path,
            params,
            dt,
        )

    basis = jnp.eye(n_features, dtype=hp.weights.dtype)
    phi = jax.vmap(own)(basis).T  # (K + 1, F); the safety column is 0 here
    xp, _ = bicycle_rollout(
        frame.robot_state, frame.robot_plan, dt, model.v_max, model.lr, model.lf
    )
    h_cover = circle_cover(frame.human_size[0], frame.human_size[1], n_circles)
    r_cover = circle_cover(frame.robot_size[0], frame.robot_size[1], n_circles)
    pen = pairwise_safety(states, h_cover, xp[None], r_cover, hp, dt, stride)[:, 0]
    return phi.at[:, SAFETY].set(-pen)


@partial(jax.jit, static_argnames=("n_steps", "n_circles", "stride"))
def batch_features(frames: Frame, model: Model, n_steps: int, n_circles: int, stride: int):
    """(G, K + 1, F) :func:`window_features` of a batch of G frames (leading axis of every
    field of ``frames``); one compiled program per (G, shapes)."""
    return jax.lax.map(
        lambda f: window_features(f, model, n_steps, n_circles, stride),
        frames,
        batch_size=GAME_BATCH,
    )


# ------------------------------------------------------------------------ the likelihood


def log_likelihoods(weights, features):
    """(N,) log P(obs_n | w) of each window: ``features`` (N, K + 1, F), the observation in
    the last row; ``weights`` (F,). Any dtype; exact at any scale (log-sum-exp)."""
    rewards = features @ weights  # (N, K + 1)
    return rewards[:, -1] - jax.scipy.special.logsumexp(rewards, axis=-1)


def objective(weights, features, window_weights, prior, l2):
    """J(w): the weighted mean log-likelihood of the windows minus (l2 / 2) |w - prior|^2.

    Args:
      weights, prior: (F,).
      features: (N, K + 1, F).
      window_weights: (N,) >= 0, summing to > 0 (0 masks a padded window).
      l2: >= 0.
    """
    ll = log_likelihoods(weights, features)
    mean = jnp.sum(window_weights * ll) / jnp.sum(window_weights)
    return mean - 0.5 * l2 * jnp.sum((weights - prior) ** 2)


@jax.jit
def _value_grad_hess(weights, features, window_weights, prior, l2):
    f = lambda w: objective(w, features, window_weights, prior, l2)  # noqa: E731
    value, grad = jax.value_and_grad(f)(weights)
    return value, grad, jax.hessian(f)(weights)


_value = jax.jit(objective)


class Fit(NamedTuple):
    """The result of :func:`fit_weights`."""

    weights: np.ndarray  # (F,) >= 0
    objective: float  # J at the weights
    mean_log_likelihood: float  # the windows' weighted mean log P (no penalty)
    iterations: int
    converged: bool  # the projected gradient fell below the tolerance
    projected_gradient: float  # its max norm at the end


def _projected_gradient(w, g):
    """The gradient with the components that push a zero weight below zero removed."""
    return np.where((w <= 0.0) & (g < 0.0), 0.0, g)


def _line_search(w, value, grad, directions, args):
    """The first of ``directions`` along which a halved, projected step raises J by at
    least 1e-4 of its first-order gain: the new weights, or None."""
    for direction in directions:
        t = 1.0
        for _ in range(40):
            cand = np.maximum(w + t * direction, 0.0)
            v = float(_value(jnp.asarray(cand), *args))
            if np.isfinite(v) and v > value and v >= value + 1e-4 * float(grad @ (cand - w)):
                return cand
            t *= 0.5
    return None


def fit_weights(
    features,
    prior,
    l2: float = 1e-2,
    window_weights=None,
    max_iterations: int = 100,
    tolerance: float = 1e-7,
) -> Fit:
    """argmax over w >= 0 of J(w) (module docstring), started from ``prior``.

    Projected Newton (Bertsekas 1982): the weights at zero whose gradient points below zero
    are held there; a Newton step on the others (the exact Hessian, negative definite for
    l2 > 0), projected onto w >= 0, halved until J rises by at least 1e-4 of the predicted
    gain; a projected-gradient step if no halving does. Stops when the max norm of the
    projected gradient is below ``tolerance`` or J stops rising. All in float64.

    Args:
      features: (N, K + 1, F) from :func:`window_features`, finite.
      prior: (F,) w0 >= 0, the start and the centre of the penalty.
      l2: the penalty's weight (>= 0), per window (J is a mean over windows).
      window_weights: (N,) >= 0 or None (all 1).
    """
    with jax.enable_x64(True):
        phi, ww = _as_float64(features, window_weights)
        w0 = np.asarray(prior, dtype=np.float64)
        lam = jnp.float64(l2)
        args = (phi, ww, jnp.asarray(w0), lam)
        w = np.maximum(w0, 0.0)
        value, grad, hess = (np.asarray(a) for a in _value_grad_hess(jnp.asarray(w), *args))
        iterations = 0
        while iterations < max_iterations:
            pg = _projected_gradient(w, grad)
            if np.max(np.abs(pg)) < tolerance:
                break
            free = (w > 0.0) | (grad >= 0.0)
            step = pg.copy()
            try:
                h_free = -hess[np.ix_(free, free)] + 1e-12 * np.eye(int(free.sum()))
                step[free] = np.linalg.solve(h_free, grad[free])
            except np.linalg.LinAlgError:
                pass
            if not np.all(np.isfinite(step)) or grad @ step <= 0.0:
                step = pg
            cand = _line_search(w, value, grad, (step, pg), args)
            if cand is None:  # no step raises J: at the optimum up to rounding
                break
            w = cand
            value, grad, hess = (np.asarray(a) for a in _value_grad_hess(jnp.asarray(w), *args))
            iterations += 1
        pg_norm = float(np.max(np.abs(_projected_gradient(w, grad))))
        mean_ll = float(_value(jnp.asarray(w), phi, ww, jnp.asarray(w0), jnp.float64(0.0)))
        return Fit(
            weights=w,
            objective=float(value),
            mean_log_likelihood=mean_ll,
            iterations=iterations,
            converged=pg_norm < tolerance,
            projected_gradient=pg_norm,
        )


def _as_float64(features, window_weights):
    phi = jnp.asarray(np.asarray(features, dtype=np.float64))
    n = phi.shape[0]
    ww = jnp.ones(n) if window_weights is None else jnp.asarray(window_weights, jnp.float64)
    return phi, ww


def mean_log_likelihood(weights, features, window_weights=None) -> float:
    """The (weighted) mean log P(obs | w) over the windows, float64."""
    with jax.enable_x64(True):
        phi, ww = _as_float64(features, window_weights)
        w = jnp.asarray(np.asarray(weights, dtype=np.float64))
        return float(_value(w, phi, ww, w, jnp.float64(0.0)))


def fit_scale(weights, features, window_weights=None, max_scale: float = 1e3) -> float:
    """The beta >= 0 maximising the mean log-likelihood of ``beta * weights`` (the
    configured weights' best rationality): golden-section search on log10 beta in
    [-3, log10 max_scale] (the likelihood is concave in beta, so unimodal in log beta),
    float64, deterministic."""
    w = np.asarray(weights, dtype=np.float64)
    with jax.enable_x64(True):
        phi, ww = _as_float64(features, window_weights)
        zero = jnp.float64(0.0)

        def f(log_beta: float) -> float:
            scaled = jnp.asarray(10.0**log_beta * w)
            return float(_value(scaled, phi, ww, scaled, zero))

        return _golden_max(f, -3.0, float(np.log10(max_scale)))


def _golden_max(f, lo: float, hi: float) -> float:
    """10 ** argmax of a unimodal ``f`` on [lo, hi] by 60 golden-section steps."""
    r = (np.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - r * (hi - lo), lo + r * (hi - lo)
    fa, fb = f(a), f(b)
    for _ in range(60):
        if fa >= fb:  # maximum in [lo, b]
            hi, b, fb = b, a, fa
            a = hi - r * (hi - lo)
            fa = f(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + r * (hi - lo)
            fb = f(b)
    return float(10.0 ** ((lo + hi) / 2.0))
