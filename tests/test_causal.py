"""A monitor sees only the past: the one-sided control estimates, and that no
model monitor's box at step i changes when the human's recording after frame i does."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bayesbrt_cli.adapters import configured_monitor_trace
from bayesbrt_cli.config import Config, HumanConfig
from bayesbrt_cli.human.monitors import PairTrajectory
from bayesbrt_cli.interaction.kinematics import causal_savgol_per_track, savgol_per_track
from bayesbrt_cli.metrics import box_misses
from tests.synthetic_humans import simulate_crossing

MODEL_MONITORS = ("bayes", "lambda_only", "beta_no_game")


def test_the_causal_derivative_is_exact_for_a_quadratic_once_the_window_is_full() -> None:
    t = np.arange(40) * 0.1
    speed = 3.0 + 1.5 * t - 0.8 * t**2
    accel = causal_savgol_per_track(speed, np.array([0]), np.array([40]), 11, 2, 1, 0.1)
    np.testing.assert_allclose(accel[2:], 1.5 - 1.6 * t[2:], atol=1e-9)  # order 2 from 3 frames
    assert accel[0] == 0.0  # one frame: no slope known


@pytest.mark.parametrize("cut", [0, 3, 10, 11, 25])
def test_a_causal_estimate_never_changes_when_the_track_is_cut_after_its_row(
    cut: int, rng: np.random.Generator
) -> None:
    lengths = np.array([30, 7, 18])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    values = rng.normal(size=int(lengths.sum())).cumsum()
    full = causal_savgol_per_track(values, starts, lengths, 11, 2, 1, 0.1)
    kept = np.minimum(lengths, cut + 1)
    rows = np.concatenate([np.arange(s, s + k) for s, k in zip(starts, kept, strict=True)])
    cut_starts = np.concatenate([[0], np.cumsum(kept)[:-1]])
    again = causal_savgol_per_track(values[rows], cut_starts, kept, 11, 2, 1, 0.1)
    # equal up to the summation order a CPU may pick for arrays of another length
    np.testing.assert_allclose(again, full[rows], rtol=0, atol=1e-12)
    # the centred filter does look ahead: it is the oracle's
    centred = savgol_per_track(values, starts, lengths, 11, 2, 1, 0.1)
    centred_cut = savgol_per_track(values[rows], cut_starts, kept, 11, 2, 1, 0.1)
    if cut >= 5:
        assert not np.allclose(centred_cut, centred[rows])


def _with_causal_estimates(d: dict, dt: float) -> dict:
    """The crossing's human controls as ingest estimates them from speed and heading."""
    n = len(d["human_speed_mps"])
    one = (np.array([0]), np.array([n]))
    d = dict(d)
    for name, source in (
        ("accel", d["human_speed_mps"]),
        ("yaw_rate", np.unwrap(d["human_psi_rad"])),
    ):
        unit = "mps2" if name == "accel" else "radps"
        d[f"human_{name}_{unit}"] = savgol_per_track(source, *one, 11, 2, 1, dt)
        d[f"human_{name}_causal_{unit}"] = causal_savgol_per_track(source, *one, 11, 2, 1, dt)
    return d


@pytest.mark.parametrize("estimate", ["causal", "centred"])
def test_no_monitor_box_at_step_i_depends_on_the_human_after_frame_i(estimate: str) -> None:
    cfg = Config(human=HumanConfig(control_estimate=estimate))
    d = simulate_crossing(cfg, "follower", 20.0, n_frames=64, seed=1, robot_start_m=15.0)
    dt = d["frame_period_s"]
    recorded = _with_causal_estimates(d, dt)
    cut = 35  # the human after frame 35 swerves and brakes hard instead
    after = slice(cut + 1, None)
    changed = dict(d)
    changed["human_speed_mps"] = d["human_speed_mps"].copy()
    changed["human_speed_mps"][after] = np.maximum(
        d["human_speed_mps"][after] - 2.0 * dt * np.arange(1, 64 - cut), 0.0
    )
    changed["human_psi_rad"] = d["human_psi_rad"].copy()
    changed["human_psi_rad"][after] += 0.05 * np.arange(1, 64 - cut)
    for axis in ("x", "y"):
        changed[f"human_{axis}_m"] = d[f"human_{axis}_m"].copy()
        changed[f"human_{axis}_m"][after] += 0.3 * np.arange(1, 64 - cut)
    changed = _with_causal_estimates(changed, dt)
    before = configured_monitor_trace(PairTrajectory(**recorded), cfg, MODEL_MONITORS)
    later = configured_monitor_trace(PairTrajectory(**changed), cfg, MODEL_MONITORS)
    seen = before.frames <= cut
    assert seen.sum() >= 10 and (~seen).sum() >= 5
    # float32 model: a leak of the future moves boxes and beliefs far beyond 1e-6
    close = lambda a, b: np.allclose(a, b, rtol=0, atol=1e-6)  # noqa: E731
    if estimate == "causal":
        for m in MODEL_MONITORS:
            assert close(later.boxes[m][seen], before.boxes[m][seen]), m
            assert close(later.beliefs[m][seen], before.beliefs[m][seen]), m
    else:  # the centred estimates see 0.5 s ahead: the check above has teeth
        assert any(
            not close(later.boxes[m][seen], before.boxes[m][seen])
            or not close(later.beliefs[m][seen], before.beliefs[m][seen])
            for m in MODEL_MONITORS
        )


def test_a_box_miss_is_a_guarded_box_that_does_not_contain_the_applied_one() -> None:
    guarded = np.array([[-3.0, 3.0, -0.6, 0.6], [-1.0, 1.0, -0.15, 0.15], [-1, 1, -0.15, 0.15]])
    applied = np.array([[-2.9, 2.0, 0.0, 0.6], [-0.5, 1.2, 0.0, 0.1], [-1, 1, -0.15, 0.15]])
    assert box_misses(guarded, applied).tolist() == [False, True, False]


def test_the_control_estimate_is_validated_and_part_of_the_config_hash() -> None:
    from bayesbrt_cli.config import config_from_dict
    from bayesbrt_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="control_estimate"):
        config_from_dict({"human": {"control_estimate": "future"}}, source="x.toml")
    centred = Config(human=HumanConfig(control_estimate="centred"))
    assert centred.hash != Config().hash
    assert dataclasses.replace(Config().human).control_estimate == "causal"


def test_on_the_eight_dev_locations_the_causal_estimates_track_the_centred_ones(
    dev_ingest_dir,
) -> None:
    import pyarrow.dataset as pads

    frames = pads.dataset(dev_ingest_dir / "frames.parquet").to_table().to_pandas()
    assert frames["interaction_id"].str.split("/").str[0].nunique() == 8
    for car in ("robot", "human"):
        for q, unit, bound in (("accel", "mps2", 0.2), ("yaw_rate", "radps", 0.01)):
            causal = frames[f"{car}_{q}_causal_{unit}"].to_numpy()
            centred = frames[f"{car}_{q}_{unit}"].to_numpy()
            ok = np.isfinite(centred)
            assert np.isfinite(causal[ok]).all()
            # the same signal, later and noisier: medians measured 0.065 m/s^2, 0.0017 rad/s
            gap = np.abs(causal[ok] - centred[ok])
            assert np.median(gap) < bound and gap.max() > 0, (car, q, np.median(gap))
