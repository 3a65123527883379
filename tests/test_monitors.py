"""monitor_trace: the interface replay calls, boxes inside the full box, the oracle, and
defined results for stationary humans, missing frames and short interactions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bayesbrt_cli.adapters import configured_monitor_trace
from bayesbrt_cli.config import Config
from bayesbrt_cli.human.monitors import PairTrajectory, replay_frames
from bayesbrt_cli.vocab import MONITORS

CFG = Config()


def _straight_pair(n_frames: int = 70, human_speed: float = 5.0, rng=None) -> PairTrajectory:
    """Robot along +x, human along +y towards the crossing; noisy recorded controls."""
    t = np.arange(n_frames) * 0.1
    z = np.zeros(n_frames)
    rng = rng or np.random.default_rng(3)
    accel, yaw_rate = rng.normal(0, 1.5, n_frames), rng.normal(0, 0.4, n_frames)
    return PairTrajectory(
        frame_period_s=0.1,
        robot_x_m=1000 - 20 + 6 * t,
        robot_y_m=900 + z,
        robot_psi_rad=z,
        robot_speed_mps=z + 6,
        robot_accel_mps2=z,
        robot_yaw_rate_radps=z,
        robot_steer_rad=z.copy(),
        human_x_m=1000 + z,
        human_y_m=900 - 20 + human_speed * t,
        human_psi_rad=z + np.pi / 2,
        human_speed_mps=z + human_speed,
        human_accel_mps2=accel,
        human_yaw_rate_radps=yaw_rate,
        human_accel_causal_mps2=accel,
        human_yaw_rate_causal_radps=yaw_rate,
        robot_path_xy_m=np.array([[950.0, 900.0], [1050.0, 900.0]]),
        human_path_xy_m=np.array([[1000.0, 850.0], [1000.0, 950.0]]),
        robot_length_m=4.6,
        robot_width_m=1.8,
        human_length_m=4.4,
        human_width_m=1.7,
    )


def _inside_full_box(box: np.ndarray) -> bool:
    a_lo, a_hi, w_lo, w_hi = CFG.reach.full_box
    return bool(
        np.all(box[:, 0] >= a_lo)
        and np.all(box[:, 1] <= a_hi)
        and np.all(box[:, 2] >= w_lo)
        and np.all(box[:, 3] <= w_hi)
        and np.all(box[:, 0] <= box[:, 1])
        and np.all(box[:, 2] <= box[:, 3])
    )


def test_replay_frames_run_from_t_of_history_to_t_of_future() -> None:
    assert replay_frames(70, 20).tolist() == list(range(20, 50))
    assert replay_frames(40, 20).size == 0 and replay_frames(10, 20).size == 0


def test_every_monitor_gives_a_box_inside_the_full_box_at_every_step() -> None:
    traj = _straight_pair()
    trace = configured_monitor_trace(traj, CFG, MONITORS)
    assert trace.frames.tolist() == list(range(20, 50))
    for m in MONITORS:
        assert trace.boxes[m].shape == (30, 4) and _inside_full_box(trace.boxes[m]), m
    np.testing.assert_array_equal(trace.boxes["full"], np.tile(CFG.reach.full_box, (30, 1)))
    for m in ("bayes", "lambda_only", "beta_no_game"):
        b = trace.beliefs[m]
        assert b.shape == (30, len(trace.belief_labels[m]))
        np.testing.assert_allclose(b.sum(axis=1), 1.0, atol=1e-5)
        assert np.all((trace.n_kept[m] >= 1) & (trace.n_kept[m] <= CFG.human.n_candidates))
    assert trace.belief_labels["bayes"][0] == "leader/beta=0.1"
    assert trace.belief_labels["bayes"][-1] == "follower/beta=20"
    assert trace.beliefs["full"] is None and trace.n_kept["least_conservative"] is None


def test_least_conservative_is_the_clipped_min_max_of_the_true_future_controls() -> None:
    from bayesbrt_cli.interaction.kinematics import savgol_per_track

    t = np.arange(70) * 0.1
    traj = dataclasses.replace(
        _straight_pair(),
        human_speed_mps=5.0 + 3.0 * np.sin(2.0 * t),  # accelerations beyond +-4 m/s^2 clip
        human_psi_rad=np.pi / 2 + 0.4 * np.sin(1.5 * t),
    )
    trace = configured_monitor_trace(traj, CFG, ("least_conservative",))
    a_lo, a_hi, w_lo, w_hi = CFG.reach.full_box
    one = (np.array([0]), np.array([70]))
    # the ingest's centred estimates over the whole track; the oracle's agree wherever
    # their window ends by frame i + H (here: frames i .. i + 15)
    accel = savgol_per_track(traj.human_speed_mps, *one, 11, 2, 1, 0.1)
    yaw_rate = savgol_per_track(traj.human_psi_rad, *one, 11, 2, 1, 0.1)
    for s, i in enumerate(trace.frames):
        a, w = accel[i : i + 21], yaw_rate[i : i + 21]
        box = trace.boxes["least_conservative"][s]
        assert a_lo <= box[0] <= np.clip(a[:16].min(), a_lo, a_hi) + 1e-9
        assert np.clip(a[:16].max(), a_lo, a_hi) - 1e-9 <= box[1] <= a_hi
        assert w_lo <= box[2] <= np.clip(w[:16].min(), w_lo, w_hi) + 1e-9
        assert np.clip(w[:16].max(), w_lo, w_hi) - 1e-9 <= box[3] <= w_hi
    assert (trace.boxes["least_conservative"][:, 0] == a_lo).any()  # clipped


def test_a_stationary_human_and_missing_frames_give_finite_results() -> None:
    traj = _straight_pair(human_speed=0.0)
    traj = dataclasses.replace(
        traj,
        human_accel_mps2=np.zeros(70),
        human_yaw_rate_radps=np.zeros(70),
        human_accel_causal_mps2=np.zeros(70),
        human_yaw_rate_causal_radps=np.zeros(70),
        human_path_xy_m=np.array([[1000.0, 850.0], [1000.0, 850.0]]),  # degenerate path
    )
    trace = configured_monitor_trace(traj, CFG, MONITORS)
    for m in MONITORS:
        assert np.all(np.isfinite(trace.boxes[m])), m
    gappy = _straight_pair()
    x = gappy.human_x_m.copy()
    x[25:28] = np.nan
    gappy = dataclasses.replace(gappy, human_x_m=x)
    trace = configured_monitor_trace(gappy, CFG, MONITORS)
    for m in ("bayes", "lambda_only", "beta_no_game"):
        assert np.all(np.isfinite(trace.boxes[m])) and np.all(np.isfinite(trace.beliefs[m]))
        # windows holding a missing frame skip their update: the belief carries over
        np.testing.assert_array_equal(trace.beliefs[m][6], trace.beliefs[m][5])


def test_a_short_interaction_has_no_steps_and_an_unknown_monitor_is_an_error() -> None:
    trace = configured_monitor_trace(_straight_pair(n_frames=35), CFG, MONITORS)
    assert trace.frames.size == 0 and all(trace.boxes[m].shape == (0, 4) for m in MONITORS)
    with pytest.raises(ValueError, match="'oracle'"):
        configured_monitor_trace(_straight_pair(), CFG, ("oracle",))
