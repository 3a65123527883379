"""The confidence-aware game-theoretic human model (Tian et al. 2022, Sec. III-IV): choice
sets, reward features, the Stackelberg leader/follower and in-isolation models, the
(role, beta) belief and the human control bounds. Pure numerics (JAX and numpy), no I/O."""

from bayesbrt_cli.human.belief import (
    bounds_of,
    candidate_log_probs,
    log_likelihoods,
    log_marginal,
    prune,
    update,
)
from bayesbrt_cli.human.game import (
    FOLLOWER,
    ISOLATED,
    LEADER,
    Frame,
    Game,
    Model,
    game,
    robot_steer_limit,
)
from bayesbrt_cli.human.reward import RewardParams
from bayesbrt_cli.vocab import FEATURES

__all__ = [
    "FEATURES",
    "FOLLOWER",
    "ISOLATED",
    "LEADER",
    "Frame",
    "Game",
    "Model",
    "RewardParams",
    "bounds_of",
    "candidate_log_probs",
    "game",
    "log_likelihoods",
    "log_marginal",
    "robot_steer_limit",
    "prune",
    "update",
]
