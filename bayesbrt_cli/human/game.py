"""The game at one frame: both choice sets, the robot's best responses, and the human's
rewards under the leader, follower and in-isolation models, for the candidates and for an
observed window. Pure JAX (Tian et al. 2022, Sec. III-IV).

- Follower: R_H(x0, uH, uR) with the robot's plan uR (in replay: its recorded controls).
- Leader: R_H(x0, uH, uR*(uH)), uR*(uH) = argmax over the robot's choice set of
  R_R(x0, uR, uH), the robot's own reward (same features, its own path and weights).
- In isolation: R_H without the terms that involve the robot (no safety).

The observed window (the human's recorded states and controls from the window's start)
is scored with the same three rewards: follower against the robot's recorded controls,
leader against the robot's best response to the observed trajectory.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.human.choice import (
    ProfileTable,
    bicycle_rollout,
    circle_cover,
    product_controls,
    profiles,
    unicycle_rollout,
)
from bayesbrt_cli.human.reward import SAFETY, RewardParams, own_rewards, pairwise_safety

__all__ = [
    "LEADER",
    "FOLLOWER",
    "ISOLATED",
    "Frame",
    "Game",
    "Model",
    "game",
    "horizon_steps",
    "robot_steer_limit",
    "sub_horizon_steps",
]

LEADER, FOLLOWER, ISOLATED = 0, 1, 2  # rows of Game.rewards


def horizon_steps(horizon_s: float, dt_s: float) -> int:
    """H, the planning horizon in steps: round(T / dt), at least 1."""
    return max(1, int(round(horizon_s / dt_s)))


def sub_horizon_steps(boundaries_s, n_samples: int, dt_s: float) -> tuple[tuple[int, int], ...]:
    """Which samples of a control sequence each sub-horizon holds: (first, last) sample
    indices, both included, one pair per sub-horizon.

    Sample j is the control at look-ahead j dt (a candidate's step j, held over
    [j dt, (j + 1) dt]; the oracle's frame i + j). Sub-horizon k, look-ahead
    [b_k, b_k+1], holds the samples with j dt in [b_k, b_k+1] (both ends: a sample at a
    boundary is in both neighbours, as a continuous control's value at b_k must lie in
    both boxes) and the sample whose hold covers b_k (j = floor(b_k / dt): a sub-horizon
    shorter than dt still holds one); the first starts at sample 0 and the last runs to
    the sequence's end. So every sample is in some sub-horizon, the union of the
    sub-horizons' samples is the whole sequence (their boxes' hull is the box over T) and
    one sub-horizon holds every sample.

    Args:
      boundaries_s: (J + 1,) look-ahead boundaries [0, b_1, ..., T] s, increasing.
      n_samples: samples in the sequence (H for candidates, H + 1 for the oracle's frames).
      dt_s: the sample period s.
    """
    b = np.asarray(boundaries_s, dtype=np.float64)
    if b.ndim != 1 or b.size < 2 or not np.all(np.diff(b) > 0):
        raise ValueError(f"sub-horizon boundaries must increase, got {b.tolist()}")
    n_sub, last = b.size - 1, max(int(n_samples) - 1, 0)
    eps = 1e-9  # in samples: 0.5 / 0.1 is sample 5, not 4.999...
    out = []
    for k in range(n_sub):
        first = 0 if k == 0 else int(np.floor(b[k] / dt_s + eps))
        end = last if k == n_sub - 1 else int(np.floor(b[k + 1] / dt_s + eps))
        first = min(max(first, 0), last)
        out.append((first, min(max(end, first), last)))
    return tuple(out)


class Model(NamedTuple):
    """Everything the game needs besides the frame; arrays only (a pytree, traced)."""

    human_accel: ProfileTable
    human_yaw_rate: ProfileTable
    robot_accel: ProfileTable
    robot_steer: ProfileTable
    human_reward: RewardParams
    robot_reward: RewardParams
    human_box: jnp.ndarray  # (4,) a_lo, a_hi m/s^2, w_lo, w_hi rad/s: the full box
    robot_box: jnp.ndarray  # (4,) a_lo, a_hi m/s^2, steer_lo, steer_hi rad
    dt: jnp.ndarray  # s
    v_max: jnp.ndarray  # m/s, both cars' speeds in [0, v_max]
    lr: jnp.ndarray  # m, robot bicycle
    lf: jnp.ndarray


class Frame(NamedTuple):
    """One frame's inputs (dataset frame, m, rad, m/s). ``H`` = horizon steps."""

    human_state: jnp.ndarray  # (4,) x, y, psi, v
    human_control: jnp.ndarray  # (2,) current a m/s^2, w rad/s (choice set centre)
    human_path: jnp.ndarray  # (P, 2) local reference path, or (S, P, 2): S route hypotheses
    human_size: jnp.ndarray  # (2,) length, width m
    robot_state: jnp.ndarray  # (4,)
    robot_control: jnp.ndarray  # (2,) current a, steer
    robot_path: jnp.ndarray  # (P, 2)
    robot_size: jnp.ndarray  # (2,)
    robot_plan: jnp.ndarray  # (H, 2) the robot's recorded controls from this frame
    observed_states: jnp.ndarray  # (H, 4) the human's recorded states after each step
    observed_controls: jnp.ndarray  # (H, 2) the human's recorded a, w of each step


class Game(NamedTuple):
    """The game at a frame."""

    # (K, J, 4) each human candidate's min a, max a, min w, max w over the steps of each
    # sub-horizon (:func:`sub_horizon_steps`); J = 1: over all H steps
    bounds: jnp.ndarray
    rewards: jnp.ndarray  # (3, K) R_H of every candidate: leader, follower, isolated rows
    observed: jnp.ndarray  # (3,) R_H of the observed window under the same three models
    # with S route hypotheses (Frame.human_path (S, P, 2)): rewards (S, 3, K), observed (S, 3)
    best_response: jnp.ndarray  # (K,) int, the robot candidate best-responding to each


def robot_steer_limit(lr_m: float, lf_m: float, beta_max_rad: float) -> float:
    """|delta_f| (rad) reachable within the reach bank's slip-angle bound ``beta_max_rad``:
    atan((lr + lf) / lr tan(beta_max))."""
    return float(np.arctan((lr_m + lf_m) / lr_m * np.tan(beta_max_rad)))


def human_candidates(frame: Frame, model: Model, n_steps: int):
    """(K, H, 2) the human's candidate controls (acceleration, yaw rate)."""
    box = model.human_box
    a = profiles(model.human_accel, frame.human_control[0], box[0], box[1], n_steps, model.dt)
    w = profiles(model.human_yaw_rate, frame.human_control[1], box[2], box[3], n_steps, model.dt)
    return product_controls(a, w)


def robot_candidates(frame: Frame, model: Model, n_steps: int):
    """(Kr, H, 2) the robot's candidate controls (acceleration, front steering)."""
    box = model.robot_box
    a = profiles(model.robot_accel, frame.robot_control[0], box[0], box[1], n_steps, model.dt)
    s = profiles(model.robot_steer, frame.robot_control[1], box[2], box[3], n_steps, model.dt)
    return product_controls(a, s)


def game(
    frame: Frame,
    model: Model,
    n_steps: int,
    n_circles: int,
    stride: int,
    sub_steps: tuple[tuple[int, int], ...] | None = None,
) -> Game:
    """The three models' rewards at one frame (module docstring). ``n_steps`` (H),
    ``n_circles``, the safety ``stride`` and ``sub_steps`` (each sub-horizon's first and
    last step, :func:`sub_horizon_steps`; None: one sub-horizon of all H steps) are
    static. With S route hypotheses (``frame.human_path`` (S, P, 2)) the rewards are per
    hypothesis (see :class:`Game`)."""
    dt, hp, rp = model.dt, model.human_reward, model.robot_reward
    h_cover = circle_cover(frame.human_size[0], frame.human_size[1], n_circles)
    r_cover = circle_cover(frame.robot_size[0], frame.robot_size[1], n_circles)

    def safety(xa, xb):
        return pairwise_safety(xa, h_cover, xb, r_cover, hp, dt, stride)

    # human candidates: rollouts and own rewards
    uh = human_candidates(frame, model, n_steps)
    xh = jax.vmap(unicycle_rollout, in_axes=(None, 0, None, None))(
        frame.human_state, uh, dt, model.v_max
    )
    h_start = frame.human_state[:2]
    xo, uo = frame.observed_states, frame.observed_controls

    def human_own(path):
        """The human's own rewards along one reference path: the candidates' (K,) and the
        observed window's (). Only these depend on the path, so route hypotheses share the
        rollouts, the robot's side and every safety distance."""
        a0 = frame.human_control[0]
        own_h = own_rewards(h_start, xh, uh[..., 0], uh[..., 1], a0, path, hp, dt)
        own_o = own_rewards(h_start, xo[None], uo[None, :, 0], uo[None, :, 1], a0, path, hp, dt)
        return own_h, own_o[0]

    hypotheses = frame.human_path.ndim == 3  # static: a shape
    own_h, own_o = (jax.vmap(human_own) if hypotheses else human_own)(frame.human_path)

    # robot candidates: rollouts and own rewards
    ur = robot_candidates(frame, model, n_steps)
    xr, wr = jax.vmap(bicycle_rollout, in_axes=(None, 0, None, None, None, None))(
        frame.robot_state, ur, dt, model.v_max, model.lr, model.lf
    )
    own_r = own_rewards(
        frame.robot_state[:2], xr, ur[..., 0], wr, frame.robot_control[0], frame.robot_path, rp, dt
    )

    # the robot's recorded plan (follower model)
    xp, _ = bicycle_rollout(
        frame.robot_state, frame.robot_plan, dt, model.v_max, model.lr, model.lf
    )

    # leader: the robot best-responds to each human candidate; safety is symmetric, so one
    # penalty matrix serves both rewards
    ws, wrs = hp.weights[SAFETY], rp.weights[SAFETY]
    pen = safety(xh, xr)  # (K, Kr)
    best = jnp.argmax(own_r[None, :] - wrs * pen, axis=1)
    pen_leader = jnp.take_along_axis(pen, best[:, None], axis=1)[:, 0]
    pen_follower = safety(xh, xp[None])[:, 0]
    rewards = jnp.stack([own_h - ws * pen_leader, own_h - ws * pen_follower, own_h], axis=-2)

    # the observed window, scored by the same rewards
    pen_o = safety(xo[None], xr)[0]  # (Kr,)
    best_o = jnp.argmax(own_r - wrs * pen_o)
    pen_o_follower = safety(xo[None], xp[None])[0, 0]
    observed = jnp.stack([own_o - ws * pen_o[best_o], own_o - ws * pen_o_follower, own_o], axis=-1)

    bounds = jnp.stack(
        [
            jnp.stack(
                [
                    jnp.min(u[..., 0], axis=1),
                    jnp.max(u[..., 0], axis=1),
                    jnp.min(u[..., 1], axis=1),
                    jnp.max(u[..., 1], axis=1),
                ],
                axis=1,
            )
            for u in (uh[:, lo : hi + 1] for lo, hi in sub_steps or ((0, n_steps - 1),))
        ],
        axis=1,
    )  # (K, J, 4)
    return Game(bounds=bounds, rewards=rewards, observed=observed, best_response=best)
