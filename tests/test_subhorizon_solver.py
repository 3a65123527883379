"""Tubes under time-varying (piecewise-constant in s) human bounds: the solver's
continuation over an interval of backward time and the relative system's sub-horizon
schedules, against today's one-box solve, invariants and an analytic toy."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from bayesbrt_cli.reach.brt import (
    advance_relative_brts,
    relative_time_step,
    relative_time_steps,
    solve_relative_brts,
    solve_relative_brts_schedule,
    sub_horizon_intervals,
)
from bayesbrt_cli.reach.dynamics import RelativeDynamics
from bayesbrt_cli.reach.grid import Grid, relative_grid
from bayesbrt_cli.reach.solver import (
    SolverSettings,
    TraceCounter,
    continue_tube,
    solve_tube,
    solve_tube_segments,
)

TINY = relative_grid(12.0, 8.0, 10.0, (17, 17, 12, 5, 5))
TINY_DYN = RelativeDynamics(v_max_mps=10.0)
FULL = (-4.0, 2.0, -0.6, 0.6)
NARROW = (-1.0, 1.0, -0.15, 0.15)
MID = (-2.0, 1.0, -0.3, 0.3)
FAST = SolverSettings(scheme="first_order", integrator="euler")
THREE = (0.0, 0.25, 0.5, 1.0)  # look-ahead boundaries, s: near [0, 0.25], far [0.5, 1]


def _nested(narrow: np.ndarray, wide: np.ndarray) -> bool:
    """No node inside the narrow schedule's BRT lies outside the wide one's."""
    return not ((narrow <= 0) & (wide > 0)).any()


# --------------------------------------------------------------------------- one sub-horizon


@pytest.mark.parametrize("settings", [FAST, SolverSettings()], ids=["first_order", "eno2"])
def test_a_schedule_with_one_sub_horizon_is_todays_solve_bit_for_bit(
    settings: SolverSettings,
) -> None:
    boxes = np.array([FULL, NARROW, MID])
    today, info = solve_relative_brts(TINY, TINY_DYN, boxes, FULL, 1.0, settings=settings)
    got, got_info = solve_relative_brts_schedule(
        TINY, TINY_DYN, boxes[:, None], (0.0, 1.0), FULL, settings=settings
    )
    np.testing.assert_array_equal(np.asarray(got), np.asarray(today))
    assert got_info["dt_s"] == (info["dt_s"],) and got_info["n_steps"] == (info["n_steps"],)


def test_sub_horizon_intervals_run_far_first_in_time_to_go() -> None:
    """Look-ahead [a, b] of T = 2 s is time-to-go [T - b, T - a]."""
    assert sub_horizon_intervals([0, 0.5, 1, 2]) == ((1.5, 2.0), (1.0, 1.5), (0.0, 1.0))
    assert sub_horizon_intervals([0, 2]) == ((0.0, 2.0),)
    for bad in ([0.5, 2], [0, 1, 1, 2], [0], [0, -1]):
        with pytest.raises(ValueError, match="boundaries"):
            sub_horizon_intervals(bad)


def test_each_sub_horizon_ends_on_a_whole_step_under_the_one_cfl_limit() -> None:
    """dt per sub-horizon: the one-box rule (the full box's CFL limit shortened to a whole
    number of steps) applied to that sub-horizon's length."""
    steps = relative_time_steps(TINY, TINY_DYN, FULL, THREE, FAST.cfl)
    _, info = solve_relative_brts(TINY, TINY_DYN, np.array([FULL]), FULL, 1.0, settings=FAST)
    for (dt, n), (s0, s1) in zip(steps, sub_horizon_intervals(THREE), strict=True):
        assert (dt, n) == relative_time_step(TINY, TINY_DYN, FULL, s1 - s0, FAST.cfl)
        assert dt * n == pytest.approx(s1 - s0, rel=1e-12)
        assert dt <= 1.0 / (info["n_steps"] - 1)  # under the limit the one-box dt obeys
    assert info["n_steps"] < sum(n for _, n in steps) <= info["n_steps"] + len(steps) - 1


def test_a_box_outside_the_full_box_is_refused() -> None:
    with pytest.raises(ValueError, match="not inside the full box"):
        solve_relative_brts_schedule(
            TINY, TINY_DYN, np.array([[NARROW, (-5.0, 1.0, -0.1, 0.1)]]), (0, 0.5, 1), FULL
        )


# --------------------------------------------------------------------------- the same box


@pytest.mark.parametrize(
    ("settings", "tol_max", "tol_999"),
    [(FAST, 5e-3, 2e-3), (SolverSettings(), 0.06, 0.015)],
    ids=["first_order", "eno2"],
)
def test_the_same_box_on_every_sub_horizon_agrees_with_the_one_box_solve(
    settings: SolverSettings, tol_max: float, tol_999: float
) -> None:
    """Three sub-horizons with one box solve the same PDE as the one-box solve; only the
    time steps differ (each sub-horizon ends on a whole step: 21 + 21 + 42 = 84 steps of
    1/84 s against 83 of 1/83 s here). So the difference is the time discretisation's,
    O(dt) = 1 % of a step's motion: under 5 mm for first order + Euler (smooth in dt);
    ENO2's stencil switching turns it into up to a few cm at a few nodes near kinks (as
    in test_reach's CFL comparison), 1.5 cm at the 99.9th percentile. And with the same
    dt (a one-box solve whose CFL gives 84 steps) the two are the same bits."""
    boxes = np.array([FULL, NARROW])
    one, info = solve_relative_brts(TINY, TINY_DYN, boxes, FULL, 1.0, settings=settings)
    sched, sched_info = solve_relative_brts_schedule(
        TINY, TINY_DYN, np.repeat(boxes[:, None], 3, axis=1), THREE, FULL, settings=settings
    )
    one, sched = np.asarray(one), np.asarray(sched)
    err = np.abs(sched - one)
    assert err.max() < tol_max and np.quantile(err, 0.999) < tol_999, err.max()
    assert ((sched <= 0) == (one <= 0)).mean() > 0.9999

    # the same dt: a one-box solve with as many steps as the schedule (only the
    # boundaries between its chunks of steps differ)
    n = sum(sched_info["n_steps"])
    assert n > info["n_steps"]
    cfl = settings.cfl * info["n_steps"] / n * (1 - 1e-6)
    same_dt = SolverSettings(settings.scheme, settings.integrator, cfl)
    ref, ref_info = solve_relative_brts(TINY, TINY_DYN, boxes, FULL, 1.0, settings=same_dt)
    assert ref_info["n_steps"] == n and set(sched_info["dt_s"]) == {ref_info["dt_s"]}
    np.testing.assert_array_equal(sched, np.asarray(ref))


# --------------------------------------------------------------------------- monotone


@pytest.fixture(scope="module")
def narrowed() -> np.ndarray:
    """First order + Euler (a monotone scheme away from the grid's edges): row 0 the
    full box on all three sub-horizons, row 1 + k the narrow box on sub-horizon k only,
    row 4 narrow everywhere, row 5 narrow on the near two and full on the far one."""
    rows = [[FULL] * 3]
    rows += [[NARROW if j == k else FULL for j in range(3)] for k in range(3)]
    rows += [[NARROW] * 3, [NARROW, NARROW, FULL]]
    values, _ = solve_relative_brts_schedule(
        TINY, TINY_DYN, np.array(rows), THREE, FULL, settings=FAST
    )
    return np.asarray(values)


@pytest.mark.parametrize("k", [0, 1, 2])
def test_narrowing_the_box_of_any_one_sub_horizon_never_grows_the_brt(
    narrowed: np.ndarray, k: int
) -> None:
    """The zero sets nest exactly. Values: with the nearest sub-horizon narrowed they are
    >= the full box's at every node (to float rounding); with a farther one narrowed,
    the nearer full-box stages start from higher values and first order's linear
    extrapolation at the grid's edges (not a monotone stencil) lets them fall below by up
    to about 1 cm, almost all at edge nodes (FACTS.md: check values with a tolerance)."""
    full, one = narrowed[0], narrowed[1 + k]
    assert _nested(one, full)
    assert (one <= 0).sum() < (full <= 0).sum()  # and the narrowing is felt
    assert (one - full).min() >= (-1e-6 if k == 0 else -0.02)
    core = (slice(2, -2), slice(2, -2), slice(None), slice(1, -1), slice(1, -1))
    assert (one - full)[core].min() >= -0.005


def test_a_narrow_near_box_with_the_full_far_box_lies_between_all_narrow_and_all_full(
    narrowed: np.ndarray,
) -> None:
    full, narrow, mixed = narrowed[0], narrowed[4], narrowed[5]
    assert _nested(narrow, mixed) and _nested(mixed, full)
    assert (narrow <= 0).sum() < (mixed <= 0).sum() < (full <= 0).sum()
    assert (mixed - full).min() >= -1e-6 and (narrow - mixed).min() >= -0.02


# --------------------------------------------------------------------------- analytic


def _speed_times_gradient(coords, grads, c):
    """H = c(s) |p| in 1-D: dV/ds = c |V_x| moves the level sets of |x| - r by -c per
    second of s (c < 0: the set grows at speed -c; c > 0: it shrinks, the tube holding
    the target)."""
    (p,) = grads
    return c * jnp.abs(p)


_LINE = Grid((-5.0,), (5.0,), (201,), (False,))


def _zero_level(values: np.ndarray) -> float:
    """Where V crosses 0 on x > 0 (linear interpolation between nodes), m."""
    x = _LINE.axis(0)
    v = np.asarray(values, np.float64)
    i = np.nonzero((x[:-1] >= 0) & (v[:-1] <= 0) & (v[1:] > 0))[0][0]
    return float(x[i] + (x[i + 1] - x[i]) * -v[i] / (v[i + 1] - v[i]))


def _line_tube(speeds, intervals):
    (x,) = _LINE.axes_broadcast(np.float32)
    target = jnp.abs(jnp.asarray(x)) - 1.0
    alphas = (jnp.full((1,), max(abs(c) for c in speeds), jnp.float32),)
    params = [jnp.asarray(c, jnp.float32) for c in speeds]
    values, info = solve_tube_segments(
        _speed_times_gradient, target, _LINE, (x,), params, alphas, intervals
    )
    return np.asarray(values), info


def test_the_zero_level_moves_by_the_integral_of_the_speed_over_time_to_go() -> None:
    """Growth speeds 0.2, 1.0, 0.5 m/s over s in [0, 0.5], [0.5, 1], [1, 2]: the zero
    level of |x| - 1 ends at 1 + 0.1 + 0.5 + 0.5 = 2.1 m (|x| - r is linear away from
    x = 0, where ENO2 is exact: the error is float rounding, 1e-8 m)."""
    values, info = _line_tube([-0.2, -1.0, -0.5], [(0.0, 0.5), (0.5, 1.0), (1.0, 2.0)])
    assert _zero_level(values) == pytest.approx(2.1, abs=1e-4)
    assert len(info["n_steps"]) == 3 and info["n_steps"][2] > info["n_steps"][0]
    # the same integral in one interval at the mean speed gives the same level
    mean, _ = _line_tube([-0.55], [(0.0, 2.0)])
    assert _zero_level(mean) == pytest.approx(_zero_level(values), abs=1e-4)


def test_the_order_of_the_sub_horizons_matters_as_the_game_says() -> None:
    """A human 1 m/s faster than the robot over one half second and 1 m/s slower over the
    other (x' = u + d, H = (U - D)|p|). Fast near (look-ahead [0, 0.5], solved last):
    the human closes 0.5 m before the robot can push back, the tube's radius is 1.5 m.
    Fast far: the robot first opens 0.5 m, the human then closes it, radius 1 m (the
    target): the same integral of c, a different BRT."""
    intervals = [(0.0, 0.5), (0.5, 1.0)]  # solve order: far sub-horizon first
    fast_near, _ = _line_tube([1.0, -1.0], intervals)
    fast_far, _ = _line_tube([-1.0, 1.0], intervals)
    assert _zero_level(fast_near) == pytest.approx(1.5, abs=1e-4)
    assert _zero_level(fast_far) == pytest.approx(1.0, abs=1e-4)


def test_a_tube_split_on_its_own_time_steps_is_the_whole_solve_bit_for_bit() -> None:
    """dx = 0.05 m, alpha = 1, CFL 0.75: dt = 0.0375 s, so boundaries at 0.3 and 0.6 s of
    a 1.2 s solve fall on its steps: the continued tube runs the same steps."""
    (x,) = _LINE.axes_broadcast(np.float32)
    target = jnp.abs(jnp.asarray(x)) - 1.0
    alphas = (jnp.ones((1,), jnp.float32),)
    c = jnp.asarray([[-0.4], [-0.9]], jnp.float32)  # a batch of two speeds
    whole, info = solve_tube(_speed_times_gradient, target, _LINE, (x,), c, alphas, 1.2,
                             batch_shape=(2,))  # fmt: skip
    parts, parts_info = solve_tube_segments(
        _speed_times_gradient, target, _LINE, (x,), [c] * 3, alphas,
        [(0.0, 0.3), (0.3, 0.6), (0.6, 1.2)], batch_shape=(2,),
    )  # fmt: skip
    assert parts_info["n_steps"] == (8, 8, 16) and info["n_steps"] == 32
    np.testing.assert_array_equal(np.asarray(parts), np.asarray(whole))
    # continue_tube by hand, in chunks, from one shared set of values at s = 0.6
    half, _ = solve_tube(_speed_times_gradient, target, _LINE, (x,), c, alphas, 0.6,
                         batch_shape=(2,))  # fmt: skip
    calls = []
    rest, _ = continue_tube(_speed_times_gradient, half, target, _LINE, (x,), c, alphas,
                            (0.6, 1.2), batch_shape=(2,), between_chunks=lambda: calls.append(1),
                            chunk_s=1e-4)  # fmt: skip
    assert len(calls) > 1
    np.testing.assert_array_equal(np.asarray(rest), np.asarray(whole))


# --------------------------------------------------------------------------- sharing


def test_a_far_solve_shared_by_its_nearer_boxes_gives_each_whole_schedules_bits() -> None:
    """The tree: each far box solved once (batch 1), then continued for several nearer
    box pairs at once, against every schedule solved whole in one batch."""
    far_boxes = [FULL, MID]
    near = [[NARROW, NARROW], [NARROW, MID], [MID, FULL]]
    schedules = np.array([[*n, f] for f in far_boxes for n in near])
    whole, _ = solve_relative_brts_schedule(TINY, TINY_DYN, schedules, THREE, FULL, settings=FAST)
    whole = np.asarray(whole)
    for i, far_box in enumerate(far_boxes):
        far, far_info = advance_relative_brts(
            TINY, TINY_DYN, np.array([[far_box]]), THREE, FULL, first=2, settings=FAST
        )
        assert far.shape == (1, *TINY.shape) and far_info["interval_s"] == ((0.0, 0.5),)
        got, info = advance_relative_brts(
            TINY, TINY_DYN, np.array(near), THREE, FULL, values=far[0], settings=FAST
        )
        assert info["interval_s"] == ((0.75, 1.0), (0.5, 0.75))
        np.testing.assert_array_equal(np.asarray(got), whole[i * 3 : (i + 1) * 3])


def test_a_run_from_the_target_must_include_the_far_sub_horizon() -> None:
    with pytest.raises(ValueError, match="far sub-horizon"):
        advance_relative_brts(TINY, TINY_DYN, np.array([[NARROW]]), THREE, FULL, first=0)


def test_schedules_of_any_boxes_and_boundaries_compile_once() -> None:
    boxes = np.array([[FULL, MID, NARROW], [NARROW, MID, FULL]])
    solve_relative_brts_schedule(TINY, TINY_DYN, boxes, THREE, FULL, settings=FAST)
    before = TraceCounter.count
    for shift, bounds in ((0.1, (0.0, 0.3, 0.6, 1.0)), (0.2, (0.0, 0.1, 0.9, 1.0))):
        solve_relative_brts_schedule(
            TINY, TINY_DYN, boxes + [shift, 0, 0, 0], bounds, FULL, settings=FAST
        )
    # and the plain one-box solve of the same batch size is the same program
    solve_relative_brts(TINY, TINY_DYN, boxes[:, 0], FULL, 1.0, settings=FAST)
    assert TraceCounter.count == before
