"""Pair extraction and path relations on scenes with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bayesbrt_cli.interaction.pairs import candidate_pairs, find_interactions
from tests.reference_pairs import classify_paths, resample_tracks

DT = 0.1


def _straight(x0: float, y0: float, heading: float, speed: float, n: int, t0: float = 0.0):
    t = t0 + np.arange(n) * DT
    xy = np.stack(
        [x0 + speed * (t - t0) * math.cos(heading), y0 + speed * (t - t0) * math.sin(heading)], 1
    )
    return xy, t


def _tracks(*tracks):
    """Stack (xy, first_frame, psi) tracks into find_interactions arguments."""
    lengths = np.array([xy.shape[0] for xy, _, _ in tracks])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    x = np.concatenate([xy[:, 0] for xy, _, _ in tracks])
    y = np.concatenate([xy[:, 1] for xy, _, _ in tracks])
    psi = np.concatenate([np.full(xy.shape[0], p) for xy, _, p in tracks])
    first = np.array([f for _, f, _ in tracks])
    return dict(
        group=np.zeros(len(tracks), np.int64),
        starts=starts,
        lengths=lengths,
        first_frame=first,
        x_m=x,
        y_m=y,
        psi_rad=psi,
    )


THRESHOLDS = dict(
    min_overlap_frames=40, half_x_m=20.0, half_y_m=20.0, min_in_domain_frames=40, max_closest_m=10.0
)


def test_a_follower_and_its_leader_form_both_ordered_interactions() -> None:
    lead, _ = _straight(0, 0, 0, 6, 80)
    follow, _ = _straight(-9, 0, 0, 6, 80)
    w = find_interactions(**_tracks((lead, 1, 0.0), (follow, 1, 0.0)), **THRESHOLDS)
    assert sorted(zip(w.robot.tolist(), w.human.tolist(), strict=False)) == [(0, 1), (1, 0)]
    np.testing.assert_allclose(w.min_distance_m, 9.0)
    assert (w.last_frame - w.first_frame + 1 == 80).all()


def test_the_domain_is_the_robots_frame_so_role_order_matters() -> None:
    # robot 0 heads +x; car 1 sits 15 m ahead, 12 m to the left, heading 45 deg:
    # in 0's frame (15, 12) is inside; in 1's frame 0 is at about (-19.1, 2.1): inside too.
    a, _ = _straight(0, 0, 0, 0.0, 60)
    b, _ = _straight(15, 12, 0, 0.0, 60)
    inside_both = find_interactions(
        **_tracks((a, 1, 0.0), (b, 1, math.pi / 4)), **{**THRESHOLDS, "max_closest_m": 20.0}
    )
    assert len(inside_both) == 2
    # car 1 rotated by 90 deg sees car 0 at (12, -15)... and with half_y = 14, only 0 -> 1 counts
    w = find_interactions(
        **_tracks((a, 1, 0.0), (b, 1, math.pi / 2)),
        **{**THRESHOLDS, "max_closest_m": 20.0, "half_y_m": 14.0},
    )
    assert list(zip(w.robot.tolist(), w.human.tolist(), strict=False)) == [(0, 1)]


def test_short_runs_far_cars_and_non_overlapping_tracks_are_not_interactions() -> None:
    base, _ = _straight(0, 0, 0, 5, 100)
    far, _ = _straight(0, 30, 0, 5, 100)  # 30 m to the side: outside the domain
    cases = {
        "far": [(base, 1, 0.0), (far, 1, 0.0)],
        # starts at frame 62, 5 m ahead of the other car: together for frames 62-100 only
        "overlap 3.9 s": [(base, 1, 0.0), (_straight(base[61, 0] + 5, 0, 0, 5, 100)[0], 62, 0.0)],
        "closest 12 m": [(base, 1, 0.0), (_straight(-12, 0, 0, 5, 100)[0], 1, 0.0)],
    }
    for name, tracks in cases.items():
        assert len(find_interactions(**_tracks(*tracks), **THRESHOLDS)) == 0, name


def test_the_window_is_the_longest_unbroken_run_inside_the_domain() -> None:
    robot, _ = _straight(0, 0, 0, 0.0, 200)
    # the human passes by: inside |px| <= 20 while x in [-20, 20], at 4 m/s -> 10 s = 101 frames
    human, _ = _straight(-40, 3, 0, 4.0, 200)
    w = find_interactions(**_tracks((robot, 1, 0.0), (human, 1, 0.0)), **THRESHOLDS)
    i = int(np.flatnonzero(w.robot == 0)[0])
    first_x = -40 + 4.0 * (w.first_frame[i] - 1) * DT
    last_x = -40 + 4.0 * (w.last_frame[i] - 1) * DT
    assert first_x == pytest.approx(-20, abs=0.01) and last_x == pytest.approx(20, abs=0.01)
    assert w.min_distance_m[i] == pytest.approx(3.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_windows_do_not_depend_on_the_chunking_or_the_threads(seed: int) -> None:
    rng = np.random.default_rng(seed)
    tracks = []
    for _ in range(30):  # cars on straight lines through a 60 m square, staggered starts
        x0, y0 = rng.uniform(-30, 30, 2)
        heading, speed = rng.uniform(-math.pi, math.pi), rng.uniform(0, 8)
        n = int(rng.integers(50, 300))
        tracks.append((_straight(x0, y0, heading, speed, n)[0], int(rng.integers(1, 200)), heading))
    args = _tracks(*tracks)
    whole = find_interactions(**args, **THRESHOLDS)
    assert len(whole) > 10
    for rows, threads in ((700, 1), (700, 2), (3000, 2)):
        split = find_interactions(**args, **THRESHOLDS, max_rows_per_chunk=rows, n_threads=threads)
        for name in whole.__dataclass_fields__:
            np.testing.assert_array_equal(getattr(split, name), getattr(whole, name), name)


@settings(max_examples=30, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 2), st.integers(1, 200), st.integers(1, 150)),
        min_size=2,
        max_size=25,
    )
)
def test_candidate_pairs_equal_brute_force_time_overlap(spec: list[tuple[int, int, int]]) -> None:
    group = np.array([g for g, _, _ in spec])
    first = np.array([f for _, f, _ in spec])
    lengths = np.array([n for _, _, n in spec])
    bbox = np.zeros((len(spec), 4))  # all boxes coincide: the time rule alone decides
    i, j = candidate_pairs(group, first, lengths, bbox, 40, 10.0)
    got = set(zip(i.tolist(), j.tolist(), strict=False))
    want = set()
    for a in range(len(spec)):
        for b in range(a + 1, len(spec)):
            overlap = min(first[a] + lengths[a], first[b] + lengths[b]) - max(first[a], first[b])
            if group[a] == group[b] and overlap >= 40:
                want.add((a, b))
    assert got == want


def test_same_lane_one_behind_the_other_is_following_with_the_analytic_pet() -> None:
    a, ta = _straight(0, 0, 0, 6, 150)
    b, tb = _straight(-9, 0, 0, 6, 150)
    rel = classify_paths(a, ta, b, tb, conflict_m=1.5, parallel_rad=math.radians(30), shared_m=8)
    assert rel.path_class == "following"
    # at the start of the shared stretch (A's first point): B enters the 1.5 m disc
    # (9 - 1.5) / 6 s after A was there, A left it 1.5 / 6 s after: PET = 6 / 6 = 1 s
    assert rel.pet_s == pytest.approx(1.0, abs=0.11)


def test_perpendicular_paths_cross_with_the_analytic_pet() -> None:
    a, ta = _straight(-30, 0, 0, 5, 120)  # reaches (0, 0) at t = 6 s
    b, tb = _straight(0, -40, math.pi / 2, 5, 140)  # reaches (0, 0) at t = 8 s
    rel = classify_paths(a, ta, b, tb, conflict_m=1.5, parallel_rad=math.radians(30), shared_m=8)
    assert rel.path_class == "crossing"
    assert rel.conflict_xy == pytest.approx((0.0, 0.0), abs=1.0)
    # A leaves the 1.5 m disc at 6.3 s, B enters it at 7.7 s
    assert rel.pet_s == pytest.approx(1.4, abs=0.25)


def test_a_ramp_joining_the_main_road_is_merging() -> None:
    main, tm = _straight(-40, 0, 0, 8, 120)
    # the ramp comes in at 30 degrees, joins at (0, 0), then drives along the main road
    ramp_in, t_in = _straight(-30 * math.cos(math.radians(30)), -15, math.radians(30), 8, 38)
    ramp_on, t_on = _straight(ramp_in[-1, 0] + 0.8, 0, 0, 8, 60, t0=t_in[-1] + DT)
    ramp_on[:, 1] = 0.0
    ramp = np.vstack([ramp_in, ramp_on])
    rel = classify_paths(main, tm, ramp, np.concatenate([t_in, t_on]), 1.5, math.radians(30), 8)
    assert rel.path_class == "merging"
    assert math.isfinite(rel.pet_s)


def test_neighbouring_lanes_never_meet() -> None:
    a, ta = _straight(0, 0, 0, 6, 100)
    b, tb = _straight(-5, 3.5, 0, 6, 100)
    rel = classify_paths(a, ta, b, tb, 1.5, math.radians(30), 8)
    assert rel.path_class == "none" and math.isnan(rel.pet_s)


def _scene_tracks():
    """Tracks of the scenes above plus a standstill and a U-turn: (xy (N, 2), t (N,))."""
    ramp_in, t_in = _straight(-30 * math.cos(math.radians(30)), -15, math.radians(30), 8, 38)
    ramp_on, t_on = _straight(ramp_in[-1, 0] + 0.8, 0, 0, 8, 60, t0=t_in[-1] + DT)
    ramp_on[:, 1] = 0.0
    out, t_out = _straight(10, 1, 0, 4, 60)
    back, t_back = _straight(out[-1, 0], 2.5, math.pi, 4, 60, t0=t_out[-1] + DT)
    return [
        _straight(0, 0, 0, 6, 150),
        _straight(-9, 0, 0, 6, 150),
        _straight(-30, 0, 0, 5, 120),
        _straight(0, -40, math.pi / 2, 5, 140),
        _straight(-40, 0, 0, 8, 120),
        (np.vstack([ramp_in, ramp_on]), np.concatenate([t_in, t_on])),
        _straight(-5, 3.5, 0, 6, 100),
        _straight(3, 0.5, 0, 0, 50),  # standing still: one resampled point
        (np.vstack([out, back]), np.concatenate([t_out, t_back])),
    ]


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_batched_path_relations_equal_the_one_pair_version(seed: int) -> None:
    from bayesbrt_cli.interaction.pairs import classify_path_pairs, resample_tracks_flat
    from bayesbrt_cli.vocab import PATH_CLASSES

    rng = np.random.default_rng(seed)
    tracks = [(xy + rng.normal(0, 0.3, xy.shape), t) for xy, t in _scene_tracks()]
    lengths = np.array([xy.shape[0] for xy, _ in tracks])
    starts = np.cumsum(lengths) - lengths
    x = np.concatenate([xy[:, 0] for xy, _ in tracks])
    y = np.concatenate([xy[:, 1] for xy, _ in tracks])
    t = np.concatenate([tt for _, tt in tracks])
    flat = resample_tracks_flat(x, y, starts, lengths, 1.0, 1.5)
    one = resample_tracks(x, y, starts, lengths, 1.0, 1.5)
    a, b = np.triu_indices(len(tracks))  # both orders matter: A plays xy_a
    a, b = np.concatenate([a, b]), np.concatenate([b, a])
    classes, pet, conflict = classify_path_pairs(
        flat, a, b, x, y, t, starts, lengths, 1.5, math.radians(30), 8.0
    )
    for i, j, c, p, xy in zip(a, b, classes, pet, conflict, strict=True):
        (xa, ta), (xb, tb) = tracks[i], tracks[j]
        rel = classify_paths(xa, ta, xb, tb, 1.5, math.radians(30), 8.0, resampled=(one[i], one[j]))
        assert PATH_CLASSES[c] == rel.path_class
        np.testing.assert_array_equal(p, rel.pet_s)
        np.testing.assert_array_equal(xy, rel.conflict_xy)
