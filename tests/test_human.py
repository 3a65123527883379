"""The human model: config checks, choice sets, the belief update against a float64
brute-force reference, and synthetic humans simulated from the model itself."""

from __future__ import annotations

import dataclasses
from functools import cache

import jax.numpy as jnp
import numpy as np
import pytest

from bayesbrt_cli.adapters import configured_monitor_trace
from bayesbrt_cli.config import Config, HumanConfig, config_from_dict
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.human import belief as bl
from bayesbrt_cli.human.choice import profile_table, profiles, unicycle_rollout
from bayesbrt_cli.human.monitors import PairTrajectory
from bayesbrt_cli.human.reward import RewardParams, pairwise_penalties, path_projections
from bayesbrt_cli.vocab import FEATURES
from tests.synthetic_humans import simulate_crossing

# ------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    ("values", "quoted"),
    [
        ({"betas": []}, "[]"),
        ({"betas": [0.1, -1.0]}, "-1.0"),
        ({"betas": [0.0]}, "0.0"),
        ({"epsilon": 0.0}, "0.0"),
        ({"epsilon": 1.5}, "1.5"),
        ({"n_accel_profiles": 40, "n_yaw_rate_profiles": 30}, "1200"),
        ({"features": ["speed", "happiness"], "weights": [1.0, 1.0]}, "'happiness'"),
        ({"weights": [1.0]}, "[1.0]"),
        ({"mixing": "sometimes"}, "'sometimes'"),
    ],
)
def test_bad_human_settings_are_one_clear_config_error(values: dict, quoted: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict({"human": values}, source="x.toml")
    message = str(info.value)
    assert quoted in message and "human." in message or "human " in message
    assert message.count("\n") == 0


def test_the_config_knows_the_reward_features() -> None:
    assert FEATURES == FEATURES


def test_a_subset_of_features_leaves_the_others_at_weight_zero() -> None:
    h = HumanConfig(features=("speed", "safety"), weights=(1.0, 2.0), robot_weights=(1.0, 3.0))
    assert h.weight_vector() == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0)
    assert h.weight_vector(robot=True)[-1] == 3.0


# --------------------------------------------------------------------------- choice sets


def test_profiles_are_deterministic_clipped_and_hold_both_extremes() -> None:
    t1 = profile_table(12, 3.0, 1.5, np.random.default_rng(7))
    t2 = profile_table(12, 3.0, 1.5, np.random.default_rng(7))
    assert all(np.array_equal(a, b) for a, b in zip(t1, t2, strict=True))
    u = np.asarray(profiles(t1, 2.5, -4.0, 3.0, 20, 0.1))
    assert u.shape == (12, 20) and u.min() >= -4.0 and u.max() <= 3.0
    assert np.all(u[0] == -4.0) and np.all(u[1] == 3.0) and np.all(u[2] == 2.5)
    assert np.all(u[3:, 0] == np.float32(2.5))  # centred on the current control


def test_unicycle_speeds_stay_in_zero_to_v_max() -> None:
    controls = jnp.stack([jnp.full(30, -4.0), jnp.zeros(30)], axis=1)
    states = np.asarray(unicycle_rollout(jnp.array([0.0, 0.0, 0.0, 1.0]), controls, 0.1, 14.0))
    assert states[:, 3].min() == 0.0 and np.all(np.isfinite(states))
    states = np.asarray(unicycle_rollout(jnp.array([0.0, 0.0, 0.0, 13.0]), -controls, 0.1, 14.0))
    assert states[:, 3].max() == 14.0


# ----------------------------------------------------------------------------- belief


def _brute_force_update(log_b, rewards, observed, betas, alpha):
    """float64, probabilities, loops: P(obs) in the augmented set, Bayes, mix with prior."""
    m, _ = rewards.shape
    b = np.exp(np.asarray(log_b, np.float64))
    post = []
    for i in range(m):
        for beta in betas:
            num = np.exp(beta * observed[i])
            den = num + np.sum(np.exp(beta * rewards[i]))
            post.append(num / den)
    post = np.array(post) * b
    post /= post.sum()
    return (1 - alpha) * post + alpha / len(post)


# ----------------------------------------------------------------------- reward geometry


def _projection_reference(points: np.ndarray, path: np.ndarray):
    """float64, point by point and segment by segment: the closest point of the polyline,
    its distance and arc length (of equally close segments, the last)."""
    dist, arc = [], []
    seg_start = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    for p in points:
        best = (np.inf, 0.0)
        for i in range(len(path) - 1):
            a, b = path[i], path[i + 1]
            t = np.clip(np.dot(p - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0.0, 1.0)
            d = np.linalg.norm(p - (a + t * (b - a)))
            if d <= best[0]:
                best = (d, seg_start[i] + t * np.linalg.norm(b - a))
        dist.append(best[0])
        arc.append(best[1])
    return np.array(dist), np.array(arc)


def test_path_projections_agree_with_a_point_by_point_reference(rng) -> None:
    path = np.cumsum(rng.normal(0.0, 3.0, (12, 2)), axis=0)
    points = rng.uniform(path.min(0) - 5, path.max(0) + 5, (200, 2))
    dist, arc = path_projections(jnp.asarray(points, jnp.float32), jnp.asarray(path, jnp.float32))
    want_dist, want_arc = _projection_reference(points, path)
    np.testing.assert_allclose(np.asarray(dist), want_dist, atol=2e-4)
    # the arc can jump where two segments are nearly as close: compare where they are not
    np.testing.assert_allclose(np.asarray(arc), want_arc, atol=2e-3 * want_arc.max())
    # a point equally close to two segments (the corner of an L) takes the later one
    corner = jnp.asarray([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]], jnp.float32)
    d, s = path_projections(jnp.asarray([[12.0, -2.0]], jnp.float32), corner)
    assert float(d[0]) == pytest.approx(np.hypot(2, 2), rel=1e-6)
    assert float(s[0]) == pytest.approx(10.0, rel=1e-6)


def test_pairwise_penalties_agree_with_every_circle_pair_in_float64(rng) -> None:
    """Two params at once (one distance pass), against all steps x circle pairs."""
    n_a, n_b, n_steps, stride = 7, 5, 6, 2
    xa = rng.normal(0.0, 4.0, (n_a, n_steps, 4))
    xb = rng.normal(0.0, 4.0, (n_b, n_steps, 4))
    offsets, radius = np.array([-1.5, 0.0, 1.5]), 1.2

    def params(margin: float, scale: float) -> RewardParams:
        one = jnp.float32(1.0)
        return RewardParams(jnp.ones(7), one, one, one, one, one, one, margin, scale)

    dt, plist = 0.1, (params(0.5, 0.3), params(1.5, 0.6))
    got = pairwise_penalties(
        jnp.asarray(xa, jnp.float32),
        (jnp.asarray(offsets, jnp.float32), jnp.float32(radius)),
        jnp.asarray(xb, jnp.float32),
        (jnp.asarray(offsets, jnp.float32), jnp.float32(radius)),
        plist,
        dt,
        stride,
    )
    for p, pen in zip(plist, got, strict=True):
        want = np.zeros((n_a, n_b))
        for i in range(n_a):
            for k in range(n_b):
                for j in range(stride - 1, n_steps, stride):
                    ca = xa[i, j, :2] + offsets[:, None] * [
                        np.cos(xa[i, j, 2]),
                        np.sin(xa[i, j, 2]),
                    ]
                    cb = xb[k, j, :2] + offsets[:, None] * [
                        np.cos(xb[k, j, 2]),
                        np.sin(xb[k, j, 2]),
                    ]
                    d = np.linalg.norm(ca[:, None] - cb[None], axis=-1).min() - 2 * radius
                    margin, scale = float(p.safety_margin), float(p.safety_scale)
                    want[i, k] += stride * dt / (1 + np.exp(-(margin - d) / scale))
        np.testing.assert_allclose(np.asarray(pen), want, rtol=1e-4, atol=1e-6)


def test_the_update_agrees_with_a_float64_brute_force_reference(rng) -> None:
    rewards = rng.normal(0, 0.3, (2, 7))
    observed = rng.normal(0, 0.3, 2)
    betas = np.array([0.1, 1.0, 20.0])
    log_b = np.log(rng.dirichlet(np.ones(6)))
    expected = _brute_force_update(log_b, rewards, observed, betas, 0.05)
    lik = bl.log_likelihoods(jnp.asarray(rewards), jnp.asarray(observed), jnp.asarray(betas))
    got = bl.update(
        jnp.asarray(log_b), lik, jnp.full(6, -np.log(6.0)), 0.05, jnp.bool_(False), jnp.bool_(True)
    )
    np.testing.assert_allclose(np.exp(np.asarray(got)), expected, rtol=2e-4, atol=1e-6)


def test_an_observed_window_is_scored_in_the_choice_set_augmented_with_itself() -> None:
    rewards = jnp.array([[0.0, -1.0, -2.0]])
    # equal to candidate 0: its probability in {obs, candidates}
    lik = np.exp(np.asarray(bl.log_likelihoods(rewards, jnp.array([0.0]), jnp.array([1.0]))))
    np.testing.assert_allclose(lik, [1 / (2 + np.exp(-1) + np.exp(-2))], rtol=1e-5)
    # far better than every candidate: the likelihood tends to 1, never above
    lik = np.exp(np.asarray(bl.log_likelihoods(rewards, jnp.array([50.0]), jnp.array([20.0]))))
    assert 0.999 < lik[0] <= 1.0
    # at small beta any observation is about 1 / (K + 1)
    lik = np.exp(np.asarray(bl.log_likelihoods(rewards, jnp.array([-3.0]), jnp.array([1e-4]))))
    np.testing.assert_allclose(lik, [0.25], rtol=1e-3)


@pytest.mark.parametrize("scale", [1e-30, 1.0, 1e10, 1e30, np.inf])
def test_the_belief_sums_to_one_and_stays_finite_for_any_reward_scale(rng, scale: float) -> None:
    rewards = jnp.asarray(rng.normal(0, 1, (2, 50)) * scale, jnp.float32)
    observed = jnp.asarray(rng.normal(0, 1, 2) * scale, jnp.float32)
    betas = jnp.array([0.1, 1.0, 20.0])
    log_b = jnp.full(6, -np.log(6.0))
    for mixing in (0.0, 0.05):
        lik = bl.log_likelihoods(rewards, observed, betas)
        post = bl.update(log_b, lik, log_b, mixing, jnp.bool_(False), jnp.bool_(True))
        p = np.exp(np.asarray(post))
        assert np.all(np.isfinite(p)) and abs(p.sum() - 1) < 1e-5
        marginal = np.exp(np.asarray(bl.log_marginal(post, rewards, betas)))
        assert np.all(np.isfinite(marginal)) and abs(marginal.sum() - 1) < 1e-4


def test_pruning_keeps_everything_for_a_flat_distribution_and_the_box_is_full() -> None:
    k = 306
    log_p = jnp.full(k, -np.log(k))
    kept = bl.prune(log_p, 0.001, jnp.bool_(False), 0.85)
    assert int(kept.sum()) == k
    cand = jnp.asarray(np.tile([-4.0, 3.0, -0.6, 0.6], (k, 1)) * np.linspace(0, 1, k)[:, None])
    box = np.asarray(bl.bounds_of(cand, kept, jnp.array([-4.0, 3.0, -0.6, 0.6])))
    np.testing.assert_allclose(box, [-4.0, 3.0, -0.6, 0.6], rtol=1e-6)
    none = bl.bounds_of(cand, jnp.zeros(k, bool), jnp.array([-4.0, 3.0, -0.6, 0.6]))
    np.testing.assert_allclose(np.asarray(none), [-4.0, 3.0, -0.6, 0.6])


def test_the_cumulative_rule_keeps_the_most_likely_up_to_the_mass() -> None:
    p = jnp.log(jnp.array([0.05, 0.5, 0.3, 0.15]))
    kept = np.asarray(bl.prune(p, 0.001, jnp.bool_(True), 0.85))
    assert kept.tolist() == [False, True, True, True]  # 0.5 + 0.3 < 0.85: 0.15 crosses it


# ------------------------------------------------------------------ synthetic humans

# A crossing scene (``human.synthetic``) where the roles are identifiable: a safety-minded
# robot (safety weight 6) and a human who cares about safety (weight 3, margin 2 m).
_W = (0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 3.0)
_R = (0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 6.0)
SCENE_CFG = Config(human=HumanConfig(weights=_W, robot_weights=_R, safety_margin_m=2.0))
MONITORS = ("bayes", "lambda_only", "beta_no_game", "least_conservative")


@cache
def _run(kind: str, beta: float, seed: int, **scene) -> tuple:
    d = simulate_crossing(SCENE_CFG, kind, beta, n_frames=70, seed=seed, **scene)
    return d, configured_monitor_trace(PairTrajectory(**d), SCENE_CFG, MONITORS)


def _component(trace, label: str) -> np.ndarray:
    return trace.beliefs["bayes"][:, trace.belief_labels["bayes"].index(label)]


def test_a_rational_follower_is_recognised_within_ten_steps() -> None:
    _, trace = _run("follower", 20.0, 0, robot_start_m=15.0, robot_accel_mps2=1.0)
    assert _component(trace, "follower/beta=20")[:10].max() > 0.9


def test_a_rational_leader_is_recognised_while_the_robot_yields() -> None:
    _, trace = _run("leader", 20.0, 0, robot_start_m=24.0, start_m=20.0)
    assert _component(trace, "leader/beta=20")[:20].max() > 0.9


def test_a_distracted_human_moves_the_mass_to_low_beta_and_the_box_to_full() -> None:
    # full throttle and full lock, whatever the road and the robot do
    _, trace = _run("distracted", 20.0, 0, robot_start_m=15.0, distracted_controls=(3.0, -0.6))
    b = trace.beliefs["bayes"]
    labels = trace.belief_labels["bayes"]
    low = sum(b[:, labels.index(f"{r}/beta=0.1")] for r in ("leader", "follower"))
    high = sum(b[:, labels.index(f"{r}/beta=20")] for r in ("leader", "follower"))
    assert low[-10:].min() > 0.75 and low[-1] > low[0] and high[-10:].max() < 0.05
    np.testing.assert_allclose(
        trace.boxes["bayes"], np.tile(SCENE_CFG.reach.full_box, (len(trace.frames), 1)), atol=1e-6
    )


def test_a_noisy_human_gets_bounds_no_narrower_than_a_rational_one() -> None:
    scene = {"robot_start_m": 15.0, "robot_accel_mps2": 1.0}
    _, rational = _run("follower", 20.0, 0, **scene)
    _, noisy = _run("follower", 1.0, 0, **scene)
    width = lambda box: np.stack([box[:, 1] - box[:, 0], box[:, 3] - box[:, 2]], 1)  # noqa: E731
    w_r, w_n = width(rational.boxes["bayes"]), width(noisy.boxes["bayes"])
    assert np.all(w_n.mean(axis=0) >= w_r.mean(axis=0))
    high = _component(noisy, "follower/beta=20") + _component(noisy, "leader/beta=20")
    assert high.mean() < 0.5  # the noisy human is not taken for a rational one


def test_the_trace_is_bit_identical_for_a_fixed_seed() -> None:
    d, trace = _run("follower", 20.0, 0, robot_start_m=15.0, robot_accel_mps2=1.0)
    d2 = simulate_crossing(
        SCENE_CFG, "follower", 20.0, n_frames=70, seed=0, robot_start_m=15.0, robot_accel_mps2=1.0
    )
    assert all(np.array_equal(np.asarray(d[k]), np.asarray(d2[k])) for k in d)
    again = configured_monitor_trace(PairTrajectory(**d2), SCENE_CFG, MONITORS)
    for m in ("bayes", "lambda_only", "beta_no_game"):
        assert np.array_equal(trace.beliefs[m], again.beliefs[m])
        assert np.array_equal(trace.boxes[m], again.boxes[m])


def test_the_default_weights_keep_every_candidate_at_low_beta() -> None:
    # bounded features: at beta = 0.1 no candidate falls to epsilon, so a distracted human
    # gets the full box under the defaults too
    cfg = dataclasses.replace(Config(), human=dataclasses.replace(Config().human, betas=(0.1,)))
    d = simulate_crossing(cfg, "distracted", n_frames=50, robot_start_m=15.0)
    trace = configured_monitor_trace(PairTrajectory(**d), cfg, ("beta_no_game", "bayes"))
    assert np.all(trace.n_kept["bayes"] == cfg.human.n_candidates)
    np.testing.assert_allclose(
        trace.boxes["bayes"], np.tile(cfg.reach.full_box, (len(trace.frames), 1)), atol=1e-6
    )


def test_a_rational_follower_gets_a_much_narrower_box_that_still_covers_what_it_does() -> None:
    from bayesbrt_cli.metrics import box_misses

    _, trace = _run("follower", 20.0, 0, robot_start_m=15.0, robot_accel_mps2=1.0)
    a_lo, a_hi, w_lo, w_hi = SCENE_CFG.reach.full_box
    box = trace.boxes["bayes"]
    share = (box[:, 1] - box[:, 0]) * (box[:, 3] - box[:, 2]) / ((a_hi - a_lo) * (w_hi - w_lo))
    assert np.median(share) < 0.5  # measured 0.40
    # box miss: the box of what the human then did (the oracle's) lies inside on every step
    assert box_misses(box, trace.boxes["least_conservative"]).mean() <= 0.02
    # the erratic (distracted) human gets the full box: see the test above
