"""The simulated humans (Tian et al. 2022, Sec. VI "Simulated humans"). Pure numpy/JAX.

- ``modeled``: a Stackelberg human in its configured role (``simulation.human_role``,
  follower by default) with high rationality (``simulation.modeled_beta``): every step it
  scores its whole choice set with the game's reward for that role (the follower's
  against the robot's current plan, the leader's against the robot's best responses),
  draws one candidate from the Boltzmann distribution P ~ exp(beta R_H), follows it
  for ``simulation.human_replan_steps`` steps (0.5 s, a reaction time) and replans. The follower responds to what the robot will do:
  its plan, or, on a step where the safety controller has taken over, the safe control
  held over the horizon.
- ``noisy``: the same human at low rationality (``simulation.noisy_beta``).
- ``unmodeled``: a distracted driver holding constant controls for the whole interaction:
  an acceleration ~ U(lo, hi) and the yaw rate that would keep it on its path at its start
  speed, off by +-U(0.5, 1) x ``unmodeled_yaw_rate_offset_radps`` (a random side): it
  neither yields nor follows its path.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from bayesbrt_cli.errors import UsageError
from bayesbrt_cli.human.choice import bicycle_rollout, circle_cover, unicycle_rollout
from bayesbrt_cli.human.game import FOLLOWER, LEADER, Frame, Model, human_candidates
from bayesbrt_cli.human.reward import SAFETY, own_rewards, pairwise_safety
from bayesbrt_cli.vocab import HUMAN_KINDS, HumanKind, Role

__all__ = [
    "HUMAN_KINDS",
    "HumanType",
    "boltzmann_choice",
    "follower_rewards",
    "human_choice",
    "human_type",
    "unmodeled_controls",
]


@dataclass(frozen=True)
class HumanType:
    """What drives the simulated human: a Boltzmann choice from the game's rewards (``row``:
    the game's LEADER or FOLLOWER row, at ``beta``), or constant controls (``row`` None)."""

    name: str
    row: int | None
    beta: float


def human_type(name: str, sim) -> HumanType:
    """The :class:`HumanType` called ``name`` under the simulation config ``sim``."""
    if name not in HUMAN_KINDS:
        raise UsageError(f"unknown human type {name!r} (known: {', '.join(HUMAN_KINDS)})")
    row = LEADER if sim.human_role == Role.LEADER else FOLLOWER
    if name == HumanKind.MODELED:
        return HumanType(name, row, float(sim.modeled_beta))
    if name == HumanKind.NOISY:
        return HumanType(name, row, float(sim.noisy_beta))
    return HumanType(name, None, 0.0)


def boltzmann_choice(key, rewards, beta):
    """Index of one candidate drawn with P(k) ~ exp(beta R_k) (``rewards`` (K,); NaN is the
    worst reward). Traced: usable under jit."""
    logits = beta * jnp.nan_to_num(rewards, nan=-1e30, posinf=1e30, neginf=-1e30)
    return jax.random.categorical(key, logits)


def unmodeled_controls(sim, path_yaw_rate: float, rng: np.random.Generator) -> np.ndarray:
    """(2,) the distracted driver's constant acceleration (m/s^2) and yaw rate (rad/s)."""
    accel = rng.uniform(sim.unmodeled_accel_lo_mps2, sim.unmodeled_accel_hi_mps2)
    side = rng.choice([-1.0, 1.0])
    yaw_rate = path_yaw_rate + side * rng.uniform(0.5, 1.0) * sim.unmodeled_yaw_rate_offset_radps
    return np.array([accel, yaw_rate])


def human_candidate_rewards(frame: Frame, model: Model, n_steps: int):
    """The human's candidates (K, H, 2), their unicycle rollouts (K, H + 1, 4) and their
    own rewards without the safety term (K,)."""
    dt, hp = model.dt, model.human_reward
    uh = human_candidates(frame, model, n_steps)
    xh = jax.vmap(unicycle_rollout, in_axes=(None, 0, None, None))(
        frame.human_state, uh, dt, model.v_max
    )
    own = own_rewards(
        frame.human_state[:2],
        xh,
        uh[..., 0],
        uh[..., 1],
        frame.human_control[0],
        frame.human_path,
        hp,
        dt,
    )
    return uh, xh, own


def follower_rewards(frame: Frame, model: Model, n_steps: int, n_circles: int, stride: int):
    """(K,) the follower's R_H of every human candidate against ``frame.robot_plan`` (the
    game's follower row, without the rest of the game)."""
    dt, hp = model.dt, model.human_reward
    _, xh, own = human_candidate_rewards(frame, model, n_steps)
    xp, _ = bicycle_rollout(
        frame.robot_state, frame.robot_plan, dt, model.v_max, model.lr, model.lf
    )
    h_cover = circle_cover(frame.human_size[0], frame.human_size[1], n_circles)
    r_cover = circle_cover(frame.robot_size[0], frame.robot_size[1], n_circles)
    pen = pairwise_safety(xh, h_cover, xp[None], r_cover, hp, dt, stride)[:, 0]
    return own - hp.weights[SAFETY] * pen


def human_choice(
    frame: Frame, leader_rewards, key, model: Model, row, beta, n_steps, n_circles, stride
):
    """(H, 2) the candidate the modeled / noisy human draws: Boltzmann at ``beta`` over the
    leader's rewards (``row`` == LEADER, given) or the follower's against the frame's
    robot plan."""
    follower = follower_rewards(frame, model, n_steps, n_circles, stride)
    rewards = jnp.where(row == LEADER, leader_rewards, follower)
    return human_candidates(frame, model, n_steps)[boltzmann_choice(key, rewards, beta)]
