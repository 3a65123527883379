"""Filters, heading handling and the bicycle inversion, against analytic references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrt_cli.interaction import kinematics as kin


def simulate_bicycle(
    state0: np.ndarray,
    accel_mps2: np.ndarray,
    steer_rad: np.ndarray,
    lr_m: float,
    lf_m: float,
    dt_s: float,
    substeps: int = 10,
) -> np.ndarray:
    """The forward model the estimators invert (tests only): roll out the kinematic bicycle model (centre of mass), controls held per step.

    Args:
      state0: (4,) [x_m, y_m, psi_rad, v_mps].
      accel_mps2, steer_rad: (T,) controls.
    Returns:
      (T + 1, 4) states, RK4 with ``substeps`` per step; speed kept >= 0.
    """

    def deriv(s: np.ndarray, a: float, beta: float) -> np.ndarray:
        x, y, psi, v = s
        return np.array(
            [v * math.cos(psi + beta), v * math.sin(psi + beta), v / lr_m * math.sin(beta), a]
        )

    states = np.empty((accel_mps2.shape[0] + 1, 4))
    states[0] = state0
    h = dt_s / substeps
    s = np.asarray(state0, dtype=np.float64).copy()
    for t in range(accel_mps2.shape[0]):
        a = float(accel_mps2[t])
        beta = float(kin.slip_angle_from_steering(np.asarray(steer_rad[t]), lr_m, lf_m))
        for _ in range(substeps):
            k1 = deriv(s, a, beta)
            k2 = deriv(s + 0.5 * h * k1, a, beta)
            k3 = deriv(s + 0.5 * h * k2, a, beta)
            k4 = deriv(s + h * k3, a, beta)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            s[3] = max(s[3], 0.0)
        states[t + 1] = s
    return states


def _polyfit_reference(segment: np.ndarray, window: int, order: int, deriv: int) -> np.ndarray:
    """Brute-force Savitzky-Golay: a least-squares polynomial per point (np.polyfit)."""
    n = segment.shape[0]
    if n < window:
        window = n if n % 2 else n - 1
        order = min(order, window - 1)
    half = window // 2
    out = np.empty(n)
    for i in range(n):
        a = min(max(i - half, 0), n - window)
        t = np.arange(a, a + window) - i
        coef = np.polyfit(t, segment[a : a + window], order)
        out[i] = np.polyval(np.polyder(coef, deriv) if deriv else coef, 0.0)
    return out


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(3, 40), min_size=1, max_size=6),
    deriv=st.integers(0, 1),
    seed=st.integers(0, 2**16),
)
def test_savgol_per_track_matches_a_brute_force_polynomial_fit_and_never_mixes_tracks(
    lengths: list[int], deriv: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    lengths_a = np.array(lengths)
    starts = np.concatenate([[0], np.cumsum(lengths_a)[:-1]])
    values = rng.normal(size=lengths_a.sum()) * 10
    got = kin.savgol_per_track(values, starts, lengths_a, 11, 2, deriv=deriv)
    want = np.concatenate(
        [
            _polyfit_reference(values[s : s + n], 11, 2, deriv)
            for s, n in zip(starts, lengths_a, strict=True)
        ]
    )
    np.testing.assert_allclose(got, want, atol=1e-8)


def test_savgol_derivative_is_exact_for_a_quadratic_and_has_second_order_error_on_a_sine() -> None:
    dt = 0.1
    t = np.arange(100) * dt
    quad = 3.0 + 2.0 * t - 0.7 * t**2
    starts, lengths = np.array([0]), np.array([100])
    d = kin.savgol_per_track(quad, starts, lengths, 11, 2, deriv=1, dt_s=dt)
    np.testing.assert_allclose(d, 2.0 - 1.4 * t, atol=1e-9)
    # a sine sampled ever finer: the centred derivative's error shrinks like h^2
    errors = []
    for dt in (0.1, 0.05, 0.025):
        t = np.arange(int(6 / dt)) * dt
        d = kin.savgol_per_track(np.sin(t), starts, np.array([t.size]), 11, 2, deriv=1, dt_s=dt)
        inner = slice(10, -10)
        errors.append(np.abs(d[inner] - np.cos(t[inner])).max())
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert (orders > 1.8).all(), orders


def test_unwrap_per_track_removes_jumps_inside_tracks_but_not_between_them() -> None:
    a = np.array([3.1, -3.1, -3.0, 0.5, 0.6])  # track 1 crosses pi; track 2 starts fresh
    out = kin.unwrap_per_track(a, np.array([0, 3]), np.array([3, 2]))
    np.testing.assert_allclose(out[:3], [3.1, 2 * np.pi - 3.1, 2 * np.pi - 3.0])
    np.testing.assert_allclose(out[3:], [0.5, 0.6])


def test_forward_fill_holds_the_last_valid_value_within_each_track() -> None:
    v = np.array([1.0, 2, 3, 4, 5, 6, 7])
    valid = np.array([0, 1, 0, 0, 1, 0, 0], bool)
    out = kin.forward_fill_per_track(v, valid, np.array([0, 3, 5]), np.array([3, 2, 2]), fill=-9.0)
    np.testing.assert_array_equal(out, [2, 2, 2, 5, 5, -9, -9])


def test_contiguous_segments_split_at_frame_gaps_and_track_changes() -> None:
    track = np.array([1, 1, 1, 1, 2, 2])
    frame = np.array([1, 2, 4, 5, 5, 6])
    starts, lengths = kin.contiguous_segments((track,), frame)
    np.testing.assert_array_equal(starts, [0, 2, 4])
    np.testing.assert_array_equal(lengths, [2, 2, 2])


def _bicycle_track(rng: np.random.Generator, n: int = 120, dt: float = 0.1):
    accel = np.clip(0.8 * np.sin(np.arange(n) * 0.07) + rng.normal(0, 0.1, n), -2, 2)
    steer = np.clip(
        0.25 * np.sin(np.arange(n) * 0.05) + np.cumsum(rng.normal(0, 0.005, n)), -0.4, 0.4
    )
    states = simulate_bicycle(np.array([0.0, 0.0, 0.3, 6.0]), accel, steer, 1.738, 1.058, dt)
    return states, accel, steer


def test_bicycle_inversion_then_forward_simulation_recovers_the_track(
    rng: np.random.Generator,
) -> None:
    dt, lr, lf = 0.1, 1.738, 1.058
    states, accel, steer = _bicycle_track(rng)
    # exact yaw rate and speed at the start of each step
    beta = kin.slip_angle_from_steering(steer, lr, lf)
    yaw_rate = states[:-1, 3] / lr * np.sin(beta)
    est, valid = kin.bicycle_steering_from_yaw_rate(states[:-1, 3], yaw_rate, lr, lf, 0.6, 0.5)
    assert valid.all()
    np.testing.assert_allclose(est, steer, atol=1e-9)
    # from the filtered recording (positions, psi, speed at 10 Hz) as ingest does it
    starts, lengths = np.array([0]), np.array([states.shape[0]])
    psi_rate = kin.savgol_per_track(states[:, 2], starts, lengths, 11, 2, deriv=1, dt_s=dt)
    acc_est = kin.savgol_per_track(states[:, 3], starts, lengths, 11, 2, deriv=1, dt_s=dt)
    steer_est, _ = kin.bicycle_steering_from_yaw_rate(states[:, 3], psi_rate, lr, lf, 0.6, 0.5)
    # sample-and-hold controls evaluated at mid-step replay the recording closely
    mid = lambda v: 0.5 * (v[:-1] + v[1:])  # noqa: E731
    replay = simulate_bicycle(states[0], mid(acc_est), mid(steer_est), lr, lf, dt)
    drift = np.hypot(*(replay[:, :2] - states[:, :2]).T)
    travelled = np.hypot(*np.diff(states[:, :2], axis=0).T).sum()
    assert drift.max() < 0.015 * travelled, (drift.max(), travelled)  # open loop, 12 s
    assert np.abs(replay[:, 2] - states[:, 2]).max() < 0.05
    # one step ahead from every recorded state: centimetres
    one_step = [
        simulate_bicycle(states[t], mid(acc_est)[t : t + 1], mid(steer_est)[t : t + 1], lr, lf, dt)[
            1
        ]
        for t in range(states.shape[0] - 1)
    ]
    step_err = np.hypot(*(np.array(one_step)[:, :2] - states[1:, :2]).T)
    assert np.median(step_err) < 0.005 and step_err.max() < 0.03, (
        np.median(step_err),
        step_err.max(),
    )


def test_steering_is_not_estimated_at_standstill() -> None:
    steer, valid = kin.bicycle_steering_from_yaw_rate(
        np.array([0.0, 0.2, 5.0]), np.array([0.3, 0.3, 0.3]), 1.738, 1.058, 0.6, 1.0
    )
    assert valid.tolist() == [False, False, True]
    assert math.isfinite(steer[2]) and steer[2] > 0


@pytest.mark.parametrize("flip_from", [0, 30])
def test_annotation_flips_are_turned_back_by_pi(flip_from: int) -> None:
    n = 60
    heading = np.full(n, 0.4)
    vx, vy = 5 * np.cos(heading), 5 * np.sin(heading)
    psi = heading.copy()
    psi[flip_from:] += np.pi  # an annotation flip: a jump of pi, or the whole track
    res = kin.correct_heading_flips(kin.wrap_angle(psi), vx, vy, np.array([0]), np.array([n]))
    assert res.status[0] == ("corrected_full_flip" if flip_from == 0 else "corrected_partial_flip")
    np.testing.assert_allclose(np.cos(res.psi_rad - heading), 1.0, atol=1e-9)


def test_a_car_reversing_smoothly_is_rejected_not_corrected() -> None:
    n = 60
    psi = np.full(n, 0.0)
    speed = np.concatenate([np.linspace(4, 0, 30), np.linspace(0, -4, 30)])  # slows, backs up
    res = kin.correct_heading_flips(psi, speed, 0 * speed, np.array([0]), np.array([n]))
    assert res.status[0] == "rejected_heading_opposite_velocity"


def test_concat_ranges_equals_the_concatenated_aranges() -> None:
    from bayesbrt_cli.interaction.kinematics import concat_ranges

    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(0, 12))
        starts = rng.integers(-20, 500, k).astype(rng.choice([np.int32, np.int64]))
        lengths = rng.integers(-2, 7, k)  # empty and negative lengths give nothing
        pairs = zip(starts.tolist(), lengths.tolist(), strict=True)
        want = [np.arange(s, s + n) for s, n in pairs]
        got = concat_ranges(starts, lengths)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, np.concatenate([np.zeros(0, np.int64), *want]))
