"""The simulated robot: a receding-horizon planner over game-theoretic predictions of a
follower human, and the least-restrictive safety filter (Tian et al. 2022, Sec. VI "Robot
planner", "Safety controller"; Bansal et al. 2017). Pure numpy/JAX.

Planner. Over the robot's choice set (the human model's robot profiles, anchored at the
control it is applying) the robot maximises its expected reward

    J(uR) = R_R^own(x0, uR) - w_safety^R sum_k P(uH_k | x0, uR; beta) S(uH_k, uR),
    P(uH_k | x0, uR; beta) ~ exp(beta [R_H^own(uH_k) - w_safety^H S(uH_k, uR)]),

the expectation taken over the human's choice set with the follower model at the fixed
rationality ``simulation.planner_beta`` (S: the soft footprint barrier of
:func:`bayesbrt_cli.human.reward.pairwise_safety`). It applies the plan's first control and
replans at the next step; the human is always a follower in its eyes (the paper's planner
assumption, a modelling error on purpose).

Safety filter. With V the monitor's BRT value at the relative state, the planner's
control is replaced by the bank's optimal safe control (:func:`bayesbrt_cli.reach.query.
safe_control`) whenever V(x) <= level + band: on the BRT's boundary layer and inside it.
The band (``simulation.safety_band_m``, default 0.5 m of value) makes the discrete-time
switch act one step early: at 0.1 s steps the state moves by up to a few decimetres of
value between two checks. With ``simulation.filter_lookahead`` (the default) the planned
control also stands only if one step of it, against each corner of the monitor's human
box, leads outside the boundary layer: at the worst closing speeds one held step of the
planner's control crosses the band (scripts/filter_corner_check.py measures it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.human.choice import bicycle_rollout, circle_cover
from bayesbrt_cli.human.game import Frame, Model, robot_candidates
from bayesbrt_cli.human.reward import SAFETY, own_rewards, pairwise_penalties
from bayesbrt_cli.reach.query import interpolate, safe_control
from bayesbrt_cli.simulate.humans import human_candidate_rewards

__all__ = ["box_corners", "plan", "safety_filter"]


def plan(frame: Frame, model: Model, beta, n_steps: int, n_circles: int, stride: int):
    """The planner's choice at one frame (``frame.robot_plan`` and the observed fields are
    not used).

    Returns:
      (index of the best robot candidate, its (H, 2) controls: acceleration m/s^2 and
      front steering rad, the (Kr,) expected rewards J).
    """
    dt, hp, rp = model.dt, model.human_reward, model.robot_reward
    h_cover = circle_cover(frame.human_size[0], frame.human_size[1], n_circles)
    r_cover = circle_cover(frame.robot_size[0], frame.robot_size[1], n_circles)
    ur = robot_candidates(frame, model, n_steps)
    xr, wr = jax.vmap(bicycle_rollout, in_axes=(None, 0, None, None, None, None))(
        frame.robot_state, ur, dt, model.v_max, model.lr, model.lf
    )
    own_r = own_rewards(
        frame.robot_state[:2], xr, ur[..., 0], wr, frame.robot_control[0], frame.robot_path, rp, dt
    )
    _, xh, own_h = human_candidate_rewards(frame, model, n_steps)
    # (K, Kr) each, from one distance pass: the human's (for its response), the robot's own
    pen_h, pen_r = pairwise_penalties(xh, h_cover, xr, r_cover, (hp, rp), dt, stride)
    follower = jax.nn.softmax(beta * (own_h[:, None] - hp.weights[SAFETY] * pen_h), axis=0)
    expected = own_r - rp.weights[SAFETY] * jnp.sum(follower * pen_r, axis=0)
    best = jnp.argmax(expected)
    return best, ur[best], expected


def box_corners(human_box) -> list[tuple[float, float]]:
    """The four corners (a, w) of a human box (a_lo, a_hi, w_lo, w_hi): the controls the
    filter's look-ahead holds for one decision."""
    return [(float(a), float(w)) for a in human_box[:2] for w in human_box[2:]]


def safety_filter(
    values,
    grid,
    dyn,
    state,
    level: float,
    band: float,
    planned,
    predicted=None,
    predicted_levels=None,
):
    """The least-restrictive switch at one relative state.

    Args:
      values: the monitor's BRT value array (the bank entry of its human box).
      grid, dyn: the bank's grid and relative dynamics.
      state: (5,) px, py, psi_rel, vR, vH.
      level: the BRT is {V <= level} (at the state).
      band: width of the boundary layer (m of value) where the filter already acts.
      planned: (2,) the planner's acceleration (m/s^2) and steering (rad).
      predicted: optional (K, 5) relative states one decision later under ``planned``
        (the one-step look-ahead: one per corner of the human's box), with
        ``predicted_levels`` (K,) the level at each; the planned control stands only if
        every one of them is outside the boundary layer as well.
    Returns:
      ((2,) the applied control, whether the safety controller is active, V at the state).
    """

    value = float(interpolate(values, grid, np.asarray(state, dtype=np.float64)[None])[0])
    act = value <= level + band
    if not act and predicted is not None and len(predicted):
        ahead = interpolate(values, grid, np.asarray(predicted, dtype=np.float64))
        act = bool(np.any(ahead <= np.asarray(predicted_levels, dtype=np.float64) + band))
    if act:
        return np.array(safe_control(values, grid, state, dyn)), True, value
    return np.asarray(planned, dtype=np.float64), False, value
