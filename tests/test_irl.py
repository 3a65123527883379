"""Maximum-entropy IRL of the human's reward weights: the features reproduce the game's
follower rewards, the estimator recovers the weights of a chooser it describes exactly,
synthetic humans simulated from the model, the gradient against finite differences,
determinism, the fit-reward stage and command, its bad inputs and the real recordings."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from functools import cache
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.adapters import cached_human_model as cached_model
from bayesbrt_cli.adapters import horizon_steps, monitor_settings
from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Config, HumanConfig, config_from_dict, load_config
from bayesbrt_cli.errors import InputError, NothingUsableError, UsageError
from bayesbrt_cli.formats.fit import report_path
from bayesbrt_cli.human import belief as bl
from bayesbrt_cli.human import irl
from bayesbrt_cli.human.game import FOLLOWER
from bayesbrt_cli.human.monitors import PairTrajectory, frames_of
from bayesbrt_cli.stages.fit_reward import FitSummary, fit_reward, pair_key
from bayesbrt_cli.stages.ingest import ingest
from tests.conftest import real_data_path
from tests.synthetic_humans import one_game, simulate_crossing

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"

# small choice sets (8 x 7 human, 5 x 3 robot): the cost shrinks, not the logic. The
# crossing scene of test_human: a human who cares about safety (weight 3, margin 2 m).
_W = (0.5, 0.25, 0.25, 0.1, 0.5, 0.25, 3.0)
SMALL = dict(
    n_accel_profiles=8, n_yaw_rate_profiles=7, n_robot_accel_profiles=5, n_robot_steer_profiles=3
)
SCENE_CFG = Config(human=HumanConfig(weights=_W, safety_margin_m=2.0, **SMALL))
STAGE_CFG = dataclasses.replace(
    load_config(REPO / "configs" / "tiny.toml"),
    human=dataclasses.replace(load_config(REPO / "configs" / "tiny.toml").human, **SMALL),
)


def _features(cfg: Config, traj: PairTrajectory) -> np.ndarray:
    n_steps = horizon_steps(cfg, traj.frame_period_s)
    frames, ok = frames_of(traj, monitor_settings(cfg), n_steps)
    phi = irl.batch_features(
        frames, cached_model(cfg, traj.frame_period_s), n_steps, cfg.human.n_circles, 2
    )
    n = traj.n_frames - n_steps
    return np.asarray(phi)[:n][ok[:n]]


@cache
def _simulated(seed: int) -> PairTrajectory:
    """A simulated rational follower (beta = 20) in the crossing scene."""
    d = simulate_crossing(
        SCENE_CFG, "follower", 20.0, n_frames=50, seed=seed, robot_start_m=12.0 + (7.3 * seed) % 12
    )
    return PairTrajectory(**d)


@cache
def _crossing(seed: int) -> np.ndarray:
    """The windows' features of :func:`_simulated`."""
    return _features(SCENE_CFG, _simulated(seed))


# ----------------------------------------------------------------------------- features


def test_the_features_times_any_weights_are_the_games_follower_rewards() -> None:
    traj = _simulated(0)
    n_steps = horizon_steps(SCENE_CFG, 0.1)
    frames, _ = frames_of(traj, monitor_settings(SCENE_CFG), n_steps)
    model = cached_model(SCENE_CFG, 0.1)
    frame = jax.tree.map(lambda a: a[4], frames)
    phi = np.asarray(irl.batch_features(frames, model, n_steps, 3, 2))[4]
    assert phi.shape == (SCENE_CFG.human.n_candidates + 1, 7)
    rng = np.random.default_rng(0)
    for weights in (np.asarray(_W), rng.uniform(0, 3, 7)):
        m = model._replace(
            human_reward=model.human_reward._replace(weights=jnp.asarray(weights, jnp.float32))
        )
        g, _, _ = one_game(frame, m, n_steps, 3, 2)  # the simulation's compiled game
        np.testing.assert_allclose(phi[:-1] @ weights, g.rewards[FOLLOWER], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(phi[-1] @ weights, g.observed[FOLLOWER], rtol=1e-5, atol=1e-5)


def test_a_window_is_scored_as_the_belief_scores_it_at_beta_one(rng) -> None:
    phi = rng.normal(size=(5, 12, 7))
    w = rng.uniform(0, 2, 7)
    rewards = phi @ w
    ours = np.asarray(irl.log_likelihoods(jnp.asarray(w), jnp.asarray(phi)))
    theirs = [float(bl.log_likelihoods(r[None, :-1], r[-1:], jnp.ones(1))[0]) for r in rewards]
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-5)
    # beta -> 0: the uniform distribution over the K + 1 choices
    zero = irl.mean_log_likelihood(np.zeros(7), phi)
    assert zero == pytest.approx(-np.log(12), abs=1e-12)


# ------------------------------------------------------------------------------ the fit


def _softmax_chooser(rng, w_true, n: int, k: int):
    """Windows whose observation is drawn from the K + 1 choices by softmax(w . phi) and
    put last: the augmented-set likelihood is then the exact sampling distribution."""
    phi = rng.normal(size=(n, k + 1, len(w_true)))
    z = phi @ w_true
    p = np.exp(z - z.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    pick = np.array([rng.choice(k + 1, p=row) for row in p])
    rows = np.arange(n)
    last = phi[:, -1].copy()
    phi[:, -1] = phi[rows, pick]
    phi[rows, pick] = last
    return phi


def test_the_fit_recovers_the_weights_of_a_chooser_it_describes_exactly(rng) -> None:
    w_true = np.array([1.5, 0.0, 0.7, 2.0, 0.3, 1.0, 0.0])
    train = _softmax_chooser(rng, w_true, 3000, 30)
    test = _softmax_chooser(rng, w_true, 1000, 30)
    fit = irl.fit_weights(train, np.full(7, 0.5), l2=1e-4)
    assert fit.converged and np.all(fit.weights >= 0)
    np.testing.assert_allclose(fit.weights, w_true, atol=0.12)
    ll_fit = irl.mean_log_likelihood(fit.weights, test)
    assert ll_fit >= irl.mean_log_likelihood(w_true, test) - 0.01


def test_the_best_beta_of_a_direction_is_found_by_the_scale_search(rng) -> None:
    w_true = np.array([1.5, 0.0, 0.7, 2.0, 0.3, 1.0, 0.0])
    phi = _softmax_chooser(rng, w_true, 3000, 30)
    assert irl.fit_scale(w_true / 4, phi) == pytest.approx(4.0, rel=0.1)


def test_synthetic_followers_get_weights_at_least_as_likely_as_the_true_ones() -> None:
    train = np.concatenate([_crossing(s) for s in range(10)])
    test = np.concatenate([_crossing(s) for s in range(100, 104)])
    true = 20.0 * np.asarray(_W)  # simulated at beta = 20; the fit absorbs beta into w
    fit = irl.fit_weights(train, np.asarray(_W), l2=1e-3)
    assert fit.converged
    ll = {
        "fitted": irl.mean_log_likelihood(fit.weights, test),
        "true": irl.mean_log_likelihood(true, test),
        "wrong": irl.mean_log_likelihood(true[::-1], test),  # safety and speed swapped
        "uniform": irl.mean_log_likelihood(np.zeros(7), test),
    }
    assert ll["fitted"] >= ll["true"] - 0.05, ll
    assert ll["fitted"] > ll["wrong"] + 1.0 and ll["fitted"] > ll["uniform"] + 1.0, ll
    # safety is what the simulated human cares about most: the fit says so too
    assert int(np.argmax(fit.weights)) == 6, fit.weights


def test_the_gradient_matches_central_finite_differences(rng) -> None:
    phi = rng.normal(size=(40, 9, 7))
    ww = rng.uniform(0.5, 1.5, 40)
    w, prior = rng.uniform(0, 2, 7), rng.uniform(0, 1, 7)
    with jax.enable_x64(True):
        args = (jnp.asarray(phi), jnp.asarray(ww), jnp.asarray(prior), jnp.float64(0.3))
        f = lambda x: float(irl.objective(jnp.asarray(x), *args))  # noqa: E731
        grad = np.asarray(jax.grad(irl.objective)(jnp.asarray(w), *args))
        h = 1e-6
        fd = np.array([(f(w + h * e) - f(w - h * e)) / (2 * h) for e in np.eye(7)])
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-8)


def test_the_optimum_satisfies_the_conditions_of_a_bounded_maximum(rng) -> None:
    # a chooser who dislikes feature 0: its weight is held at the bound w = 0
    phi = _softmax_chooser(rng, np.array([-1.0, 1.0, 0.5, 0, 0, 0, 0]), 800, 20)
    fit = irl.fit_weights(phi, np.full(7, 0.2), l2=1e-3)
    assert fit.converged and fit.weights[0] == 0.0
    with jax.enable_x64(True):
        g = np.asarray(
            jax.grad(irl.objective)(
                jnp.asarray(fit.weights),
                jnp.asarray(phi),
                jnp.ones(800),
                jnp.full(7, 0.2),
                jnp.float64(1e-3),
            )
        )
    assert g[0] < 0 and np.all(np.abs(g[fit.weights > 0]) < 1e-6)


def test_the_fit_and_the_features_are_bit_identical_when_repeated() -> None:
    train = np.concatenate([_crossing(s) for s in range(3)])
    a = irl.fit_weights(train, np.asarray(_W))
    b = irl.fit_weights(train.copy(), np.asarray(_W))
    assert np.array_equal(a.weights, b.weights) and a.objective == b.objective
    d = simulate_crossing(SCENE_CFG, "follower", 20.0, n_frames=50, seed=0, robot_start_m=12.0)
    assert np.array_equal(_features(SCENE_CFG, PairTrajectory(**d)), _crossing(0))


# ---------------------------------------------------------------------------- the stage


@pytest.fixture(scope="module")
def sample(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("irl_sample") / "ingest"
    ingest(
        [SAMPLE / "recorded_trackfiles"], out, STAGE_CFG, maps_dir=SAMPLE / "maps", progress=False
    )
    return out


@pytest.fixture(scope="module")
def fitted(sample: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FitSummary]:
    out = tmp_path_factory.mktemp("irl_fit") / "weights.toml"
    return out, fit_reward(sample, out, STAGE_CFG, progress=False)


def test_the_weights_file_loads_as_a_valid_config_with_the_fitted_weights(fitted) -> None:
    out, summary = fitted
    cfg = load_config(out)
    assert cfg.human.weights == summary.fitted_weights
    assert summary.weights_toml == out and summary.report_json == report_path(out)
    assert cfg.human.features == STAGE_CFG.human.features
    assert dataclasses.replace(cfg.human, weights=STAGE_CFG.human.weights) == STAGE_CFG.human
    text = out.read_text()
    assert "held-out mean log-likelihood" in text and f"{summary.heldout.fitted:.4f}" in text
    config_from_dict(tomllib.loads(text))  # the [human] section alone


def test_the_report_compares_fitted_default_and_uniform_on_held_out_pairs(
    fitted, sample: Path
) -> None:
    out, summary = fitted
    report = summary.report
    assert json.loads(report_path(out).read_text()) == report
    held = report["heldout_mean_log_likelihood"]
    assert summary.heldout.fitted == held["fitted"] and summary.heldout.uniform == held["uniform"]
    assert summary.n_train_windows == report["n_train_windows"]
    k = STAGE_CFG.human.n_candidates
    assert held["uniform"] == pytest.approx(-np.log(k + 1))
    assert all(np.isfinite(v) for v in (held["fitted"], held["default"], held["default_best_beta"]))
    assert (
        report["train_mean_log_likelihood"]["fitted"]
        >= report["train_mean_log_likelihood"]["default_best_beta"] - 1e-6
    )
    assert report["fit"]["converged"]
    # both role assignments of a pair on the same side of the split
    rows = pq.read_table(sample / "interactions.parquet").to_pandas()
    held_ids = set(report["holdout_interactions"])
    sides = rows.assign(h=rows["interaction_id"].isin(held_ids)).groupby(
        rows.apply(pair_key, axis=1)
    )["h"]
    assert (sides.nunique() == 1).all() and 0 < len(held_ids) < len(rows)
    assert report["n_train_interactions"] + report["n_holdout_interactions"] == len(rows)


def test_the_stage_is_deterministic_and_the_seed_changes_the_split(
    fitted, sample: Path, tmp_path: Path
) -> None:
    _, summary = fitted
    again = fit_reward(sample, tmp_path / "w.toml", STAGE_CFG, progress=False)
    assert again.fitted_weights == summary.fitted_weights
    assert again.heldout == summary.heldout
    other = fit_reward(sample, tmp_path / "w2.toml", STAGE_CFG, seed=1, progress=False)
    assert other.report["holdout_interactions"] != summary.report["holdout_interactions"]


def test_the_cli_prints_the_held_out_log_likelihoods(sample: Path, tmp_path: Path) -> None:
    config = tmp_path / "cfg.toml"
    config.write_text((REPO / "configs" / "tiny.toml").read_text())
    with config.open("a") as f:
        f.write("\n[human]\n" + "".join(f"{k} = {v}\n" for k, v in SMALL.items()))
    out = tmp_path / "weights.toml"
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "fit-reward",
            str(sample),
            "--out",
            str(out),
            "--config",
            str(config),
            "--limit",
            "2",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "held-out mean log-likelihood per window: fitted" in r.output and "uniform" in r.output
    assert load_config(out).human.weights == tuple(
        json.loads(report_path(out).read_text())["fitted_weights"]
    )
    bad = runner.invoke(
        app,
        ["fit-reward", str(sample), "--out", str(out), "--config", str(config), "--holdout", "1.5"],
    )
    assert bad.exit_code == 2 and "--holdout" in bad.output
    missing = runner.invoke(app, ["fit-reward", str(tmp_path), "--out", str(out)])
    assert missing.exit_code == 2 and "interactions.parquet" in missing.output


def test_a_folder_without_interactions_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no interactions.parquet"):
        fit_reward(tmp_path, tmp_path / "w.toml", STAGE_CFG, progress=False)


def test_too_few_windows_are_one_clear_error(sample: Path, tmp_path: Path) -> None:
    with pytest.raises(NothingUsableError, match="too few windows"):
        fit_reward(sample, tmp_path / "w.toml", STAGE_CFG, window_stride=1000, progress=False)
    assert not (tmp_path / "w.toml").exists()


def test_an_empty_interaction_table_is_one_clear_error(sample: Path, tmp_path: Path) -> None:
    folder = tmp_path / "empty"
    folder.mkdir()
    table = pq.read_table(sample / "interactions.parquet")
    pq.write_table(table.slice(0, 0), folder / "interactions.parquet")
    for name in ("frames.parquet", "reference_paths.parquet"):
        (folder / name).symlink_to(sample / name)
    with pytest.raises(NothingUsableError, match="no interactions"):
        fit_reward(folder, tmp_path / "w.toml", STAGE_CFG, progress=False)


def test_non_finite_features_are_one_clear_error_naming_the_interaction(
    sample: Path, tmp_path: Path
) -> None:
    folder = tmp_path / "nan"
    folder.mkdir()
    table = pq.read_table(sample / "interactions.parquet")
    lengths = table.column("human_length_m").to_numpy().copy()
    lengths[0] = np.nan
    i = table.schema.get_field_index("human_length_m")
    pq.write_table(
        table.set_column(i, "human_length_m", [lengths]), folder / "interactions.parquet"
    )
    for name in ("frames.parquet", "reference_paths.parquet"):
        (folder / name).symlink_to(sample / name)
    first = table.column("interaction_id")[0].as_py()
    with pytest.raises(InputError, match="non-finite reward features") as err:
        fit_reward(folder, tmp_path / "w.toml", STAGE_CFG, holdout_fraction=0.5, progress=False)
    assert first in str(err.value)


@pytest.mark.parametrize(
    ("kwargs", "quoted"),
    [({"holdout_fraction": 0.0}, "0.0"), ({"holdout_fraction": 1.0}, "1.0"), ({"limit": 0}, "0")],
)
def test_bad_arguments_are_one_clear_usage_error(
    sample: Path, tmp_path: Path, kwargs, quoted
) -> None:
    with pytest.raises(UsageError, match=quoted):
        fit_reward(sample, tmp_path / "w.toml", STAGE_CFG, progress=False, **kwargs)


@pytest.mark.real_data
def test_a_small_fit_on_the_real_recordings_writes_valid_weights(tmp_path: Path) -> None:
    data = real_data_path("recorded_trackfiles", "DR_USA_Roundabout_FT")  # one scenario
    maps = real_data_path("maps")
    ingest([data], tmp_path / "ingest", STAGE_CFG, maps_dir=maps, progress=False)
    out = tmp_path / "weights.toml"
    summary = fit_reward(tmp_path / "ingest", out, STAGE_CFG, limit=4, progress=False)
    cfg = load_config(out)
    assert len(cfg.human.weights) == len(cfg.human.features)
    assert all(np.isfinite(w) and w >= 0 for w in cfg.human.weights)
    assert summary.heldout.fitted > summary.heldout.uniform
    assert summary.n_train_windows >= 20 and summary.n_holdout_windows >= 1
