"""Sub-horizon boxes in the monitors, the oracle's window, and the replay's lookup and
metrics for them: one sub-horizon is today's box, per-sub-horizon candidate bounds are
the min/max over their steps, the sub-boxes' hull is the box over T, the oracle reads
nothing after frame i + H, the requested box's misses are counted beside the rounded
entry's, and the headroom share is -(paired) / (full - oracle)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pytest

from bayesbrt_cli.adapters import cached_human_model, monitor_settings
from bayesbrt_cli.adapters import oracle_controls as oracle_controls_of
from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import BankError
from bayesbrt_cli.evaluate import replay_interaction
from bayesbrt_cli.formats.bank import check_sub_horizons
from bayesbrt_cli.formats.ingest import InteractionData
from bayesbrt_cli.formats.replay import RESULTS_SCHEMA
from bayesbrt_cli.human import belief as bl
from bayesbrt_cli.human.game import game, human_candidates, sub_horizon_steps
from bayesbrt_cli.human.monitors import (
    PairTrajectory,
    frames_of,
    monitor_trace,
)
from bayesbrt_cli.interaction.kinematics import horizon_controls as oracle_controls
from bayesbrt_cli.interaction.kinematics import savgol_per_track
from bayesbrt_cli.metrics import box_misses, sub_box_misses
from bayesbrt_cli.reach.levels import Level
from bayesbrt_cli.reach.query import outward_boxes
from bayesbrt_cli.report.aggregate import summarize
from bayesbrt_cli.vocab import MONITORS

# smaller choice sets than the defaults: the model's cost shrinks, not its logic
CFG = dataclasses.replace(
    Config(),
    human=dataclasses.replace(
        Config().human,
        n_accel_profiles=8,
        n_yaw_rate_profiles=7,
        n_robot_accel_profiles=5,
        n_robot_steer_profiles=3,
    ),
)
SPLIT = (0.0, 0.5, 1.0, 2.0)  # look-ahead boundaries s: three sub-horizons


def _pair(n_frames: int = 70, seed: int = 3) -> PairTrajectory:
    """Robot along +x, human along +y towards the crossing, speeds and headings that vary
    (the oracle's controls are their derivatives), noisy one-sided estimates."""
    t = np.arange(n_frames) * 0.1
    z = np.zeros(n_frames)
    rng = np.random.default_rng(seed)
    speed = 5.0 + 2.0 * np.sin(1.3 * t) + rng.normal(0, 0.05, n_frames)
    psi = np.pi / 2 + 0.3 * np.sin(0.9 * t)
    accel, yaw_rate = rng.normal(0, 1.0, n_frames), rng.normal(0, 0.2, n_frames)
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
        human_y_m=900 - 20 + np.cumsum(speed) * 0.1,
        human_psi_rad=psi,
        human_speed_mps=speed,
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


@pytest.fixture(scope="module")
def traces():
    """The same interaction through every monitor with one sub-horizon and with three."""
    traj = _pair()
    model = cached_human_model(CFG, 0.1)
    one = monitor_settings(CFG)
    three = dataclasses.replace(one, sub_horizons_s=SPLIT)
    return (
        traj,
        monitor_trace(traj, model, one, MONITORS, oracle_controls_of(traj, CFG)),
        monitor_trace(traj, model, three, MONITORS, oracle_controls_of(traj, CFG)),
    )


# -- which steps a sub-horizon holds -------------------------------------------------------


def test_each_sub_horizon_holds_the_samples_inside_it_with_both_boundary_samples() -> None:
    # candidates: H = 20 steps at 0..1.9 s; the oracle: frames i..i+H, 0..2 s
    assert sub_horizon_steps(SPLIT, 20, 0.1) == ((0, 5), (5, 10), (10, 19))
    assert sub_horizon_steps(SPLIT, 21, 0.1) == ((0, 5), (5, 10), (10, 20))
    assert sub_horizon_steps((0.0, 2.0), 20, 0.1) == ((0, 19),)
    # a sub-horizon shorter than a step still holds the step whose hold covers it
    assert sub_horizon_steps((0.0, 0.52, 0.58, 2.0), 20, 0.1) == ((0, 5), (5, 5), (5, 19))
    with pytest.raises(ValueError, match="increase"):
        sub_horizon_steps((0.0, 1.0, 1.0, 2.0), 20, 0.1)


# -- candidates and beliefs ----------------------------------------------------------------


def test_per_sub_horizon_candidate_bounds_equal_a_numpy_reference_from_the_profiles() -> None:
    traj = _pair()
    settings = monitor_settings(CFG)
    model = cached_human_model(CFG, 0.1)
    frame, _ = frames_of(traj, settings, 20)
    one = jax.tree.map(lambda a: a[25], frame)
    steps = sub_horizon_steps(SPLIT, 20, 0.1)
    run = jax.jit(game, static_argnums=(2, 3, 4, 5))
    bounds = np.asarray(run(one, model, 20, 3, 2, steps).bounds)  # (K, 3, 4)
    u = np.asarray(human_candidates(one, model, 20))  # (K, H, 2)
    assert bounds.shape == (u.shape[0], 3, 4)
    for k, (lo, hi) in enumerate(steps):
        part = u[:, lo : hi + 1]
        expected = np.stack(
            [
                part[..., 0].min(1),
                part[..., 0].max(1),
                part[..., 1].min(1),
                part[..., 1].max(1),
            ],
            axis=1,
        )
        # float32 profiles: compiled and eager arithmetic may differ in the last bit
        np.testing.assert_allclose(bounds[:, k], expected, rtol=0, atol=1e-6)
    # one sub-horizon: over all H steps, as before
    whole = np.asarray(run(one, model, 20, 3, 2, None).bounds)
    np.testing.assert_allclose(
        whole[:, 0],
        np.stack([u[..., 0].min(1), u[..., 0].max(1), u[..., 1].min(1), u[..., 1].max(1)], 1),
        rtol=0,
        atol=1e-6,
    )
    # and the hull of the sub-horizons' bounds is that, bit for bit
    np.testing.assert_array_equal(np.asarray(bl.hull(bounds)), whole[:, 0])


def test_the_same_kept_candidates_bound_every_sub_horizon_and_their_hull_is_the_box(
    rng: np.random.Generator,
) -> None:
    k = 40
    lo = rng.uniform(-4, 0, (k, 3, 2))
    hi = lo + rng.uniform(0, 3, (k, 3, 2))
    cand = np.stack([lo[..., 0], hi[..., 0], lo[..., 1] / 6, hi[..., 1] / 6], axis=-1)
    full = np.array([-4.0, 3.0, -0.6, 0.6], np.float32)
    kept = rng.random(k) < 0.3
    sub = np.asarray(bl.bounds_of(cand, kept, full))  # (3, 4)
    over_t = np.stack(
        [cand[..., 0].min(1), cand[..., 1].max(1), cand[..., 2].min(1), cand[..., 3].max(1)], 1
    )
    box = np.asarray(bl.bounds_of(over_t, kept, full))  # (4,)
    np.testing.assert_array_equal(np.asarray(bl.hull(sub)), box)
    for j in range(3):
        ref = cand[kept, j]
        np.testing.assert_allclose(
            sub[j],
            np.clip(
                [ref[:, 0].min(), ref[:, 1].max(), ref[:, 2].min(), ref[:, 3].max()],
                [-4, -4, -0.6, -0.6],
                [3, 3, 0.6, 0.6],
            ),
            rtol=1e-6,
        )
    none = np.asarray(bl.bounds_of(cand, np.zeros(k, bool), full))
    np.testing.assert_array_equal(none, np.tile(full, (3, 1)))


def test_one_sub_horizon_gives_sub_boxes_equal_to_the_boxes(traces) -> None:
    _, one, _ = traces
    for m in MONITORS:
        assert one.sub_boxes[m].shape == (30, 1, 4), m
        np.testing.assert_array_equal(one.sub_boxes[m], one.boxes[m][:, None], err_msg=m)
    assert one.boundaries_s.tolist() == [0.0, 2.0]


def test_each_sub_box_lies_inside_the_box_and_the_hull_of_the_sub_boxes_is_the_box(
    traces,
) -> None:
    _, one, three = traces
    assert three.boundaries_s.tolist() == list(SPLIT)
    for m in MONITORS:
        sub, box = three.sub_boxes[m], three.boxes[m]
        assert sub.shape == (30, 3, 4), m
        assert (sub[..., 0] >= box[:, None, 0]).all() and (sub[..., 1] <= box[:, None, 1]).all()
        assert (sub[..., 2] >= box[:, None, 2]).all() and (sub[..., 3] <= box[:, None, 3]).all()
        hull = np.stack(
            [sub[..., 0].min(1), sub[..., 1].max(1), sub[..., 2].min(1), sub[..., 3].max(1)], 1
        )
        np.testing.assert_array_equal(hull, box, err_msg=m)
        # the split changes neither the box over T nor the beliefs: the same candidates
        np.testing.assert_array_equal(box, one.boxes[m], err_msg=m)
        if one.beliefs[m] is not None:
            np.testing.assert_array_equal(three.beliefs[m], one.beliefs[m])
    # the near sub-horizon's box is tighter than the box over T somewhere
    assert (
        np.diff(three.sub_boxes["bayes"][:, 0, :2], axis=1)
        < np.diff(three.boxes["bayes"][:, :2], axis=1) - 1e-6
    ).any()


# -- the oracle ----------------------------------------------------------------------------


def test_the_oracle_estimates_controls_from_frames_up_to_i_plus_h_only() -> None:
    traj = _pair()
    frames = np.arange(20, 50)
    accel, yaw_rate = oracle_controls(
        traj.human_speed_mps, traj.human_psi_rad, frames, 20, 0.1, 11, 2
    )
    assert accel.shape == yaw_rate.shape == (30, 21)
    for s, i in enumerate(frames):
        run = slice(i - 5, i + 21)  # five frames of history for the centred estimate at i
        one = (np.array([0]), np.array([26]))
        ref_a = savgol_per_track(traj.human_speed_mps[run], *one, 11, 2, 1, 0.1)[5:]
        ref_w = savgol_per_track(traj.human_psi_rad[run], *one, 11, 2, 1, 0.1)[5:]
        np.testing.assert_allclose(accel[s], ref_a, rtol=0, atol=1e-9)
        np.testing.assert_allclose(yaw_rate[s], ref_w, rtol=0, atol=1e-9)
    # frames i .. i + H - 5: the ingest's centred estimate over the whole track
    whole = savgol_per_track(traj.human_speed_mps, np.array([0]), np.array([70]), 11, 2, 1, 0.1)
    for s, i in enumerate(frames):
        np.testing.assert_allclose(accel[s, :16], whole[i : i + 16], rtol=0, atol=1e-9)


def test_the_oracle_never_reads_a_frame_past_i_plus_h(traces) -> None:
    traj, _, _ = traces
    model = cached_human_model(CFG, 0.1)
    settings = dataclasses.replace(monitor_settings(CFG), sub_horizons_s=SPLIT)
    cut = 55  # every frame after 55 changes: steps with i + 20 <= 55 must not see it
    later = slice(cut + 1, None)
    speed, psi = traj.human_speed_mps.copy(), traj.human_psi_rad.copy()
    speed[later] += np.linspace(0.5, 4.0, speed[later].size)
    psi[later] -= np.linspace(0.1, 0.8, psi[later].size)
    changed = dataclasses.replace(traj, human_speed_mps=speed, human_psi_rad=psi)
    lc = ("least_conservative",)
    before = monitor_trace(traj, model, settings, lc, oracle_controls_of(traj, CFG))
    after = monitor_trace(changed, model, settings, lc, oracle_controls_of(changed, CFG))
    seen = before.frames + 20 <= cut
    assert seen.sum() >= 10 and (~seen).sum() >= 5
    m = "least_conservative"
    np.testing.assert_array_equal(after.sub_boxes[m][seen], before.sub_boxes[m][seen])
    np.testing.assert_array_equal(after.boxes[m][seen], before.boxes[m][seen])
    # the check has teeth: the first step whose window holds a changed frame moves
    assert not np.array_equal(after.sub_boxes[m][~seen][0], before.sub_boxes[m][~seen][0])


def test_the_time_varying_oracle_is_the_drivers_controls_inside_each_sub_horizon(
    traces,
) -> None:
    traj, _, three = traces
    accel, yaw_rate = oracle_controls(
        traj.human_speed_mps, traj.human_psi_rad, three.frames, 20, 0.1, 11, 2
    )
    full = np.array(CFG.reach.full_box)
    for k, (lo, hi) in enumerate(sub_horizon_steps(SPLIT, 21, 0.1)):
        a, w = accel[:, lo : hi + 1], yaw_rate[:, lo : hi + 1]
        expected = np.stack([a.min(1), a.max(1), w.min(1), w.max(1)], axis=1)
        expected = np.clip(expected, full[[0, 0, 2, 2]], full[[1, 1, 3, 3]])
        np.testing.assert_array_equal(three.sub_boxes["least_conservative"][:, k], expected)


# -- box misses ----------------------------------------------------------------------------


def test_the_requested_box_miss_counts_a_miss_that_the_rounded_entry_hides() -> None:
    # two steps, two sub-horizons; the driver's controls per sub-horizon
    applied = np.array(
        [
            [[-0.5, 0.5, -0.05, 0.05], [-1.5, 0.5, 0.0, 0.05]],
            [[-0.5, 0.5, -0.05, 0.05], [-0.5, 0.5, 0.0, 0.05]],
        ]
    )
    requested = np.array(
        [
            [[-1.0, 1.0, -0.1, 0.1], [-1.0, 1.0, -0.1, 0.1]],  # far: -1.5 not covered
            [[-1.0, 1.0, -0.1, 0.1], [-1.0, 1.0, -0.1, 0.1]],
        ]
    )
    rounded = np.array(  # the lattice's levels at -2, 0, 2: rounded out, it covers -1.5
        [
            [[-2.0, 2.0, -0.2, 0.2], [-2.0, 2.0, -0.2, 0.2]],
            [[-2.0, 2.0, -0.2, 0.2], [-2.0, 2.0, -0.2, 0.2]],
        ]
    )
    req = sub_box_misses(requested, applied)
    ent = sub_box_misses(rounded, applied)
    assert req.tolist() == [[False, True], [False, False]]
    assert not ent.any()
    assert req.any(axis=1).sum() == 1 and ent.any(axis=1).sum() == 0
    # one sub-horizon: the plain box miss of before
    np.testing.assert_array_equal(
        sub_box_misses(requested[:, :1], applied[:, :1])[:, 0],
        box_misses(requested[:, 0], applied[:, 0]),
    )


class FakeBank:
    """A bank of J sub-horizons: on each, every box of a coarse lattice; an entry is one
    box per sub-horizon. V is 10 m everywhere (never inside); a slice's area grows with
    every box (near sub-horizons weigh more)."""

    A = np.array([-4.0, 0.0, 3.0])
    W = np.array([-0.6, 0.0, 0.6])

    def __init__(self, boundaries_s) -> None:
        self.folder = "fake_bank"
        self.sub_horizons_s = np.asarray(boundaries_s, dtype=np.float64)
        n_sub = self.sub_horizons_s.size - 1
        pairs = lambda v: [(i, j) for i in range(len(v)) for j in range(i, len(v))]  # noqa: E731
        boxes = [
            (self.A[a0], self.A[a1], self.W[w0], self.W[w1])
            for a0, a1 in pairs(self.A)
            for w0, w1 in pairs(self.W)
        ]
        self.lattice = {b: n for n, b in enumerate(boxes)}
        grid = np.stack(np.meshgrid(*[np.arange(len(boxes))] * n_sub, indexing="ij"), -1)
        combos = grid.reshape(-1, n_sub)  # entry e: lattice box combos[e, k] on sub-horizon k
        self.schedules = np.asarray(boxes)[combos]  # (E, J, 4)
        self.boxes = np.stack(
            [
                self.schedules[..., 0].min(1),
                self.schedules[..., 1].max(1),
                self.schedules[..., 2].min(1),
                self.schedules[..., 3].max(1),
            ],
            1,
        )
        self.radix = len(boxes) ** np.arange(n_sub)[::-1]
        self.grid = SimpleNamespace(ndim=5)
        self.calls: list[tuple] = []

    @property
    def paper_oracle(self) -> FakeBank:
        """Its lattice is the same on every sub-horizon, so every box over T is one of its
        schedules: the bank is its own one-box (paper's oracle) bank."""
        return self

    def lookup_many(self, boxes) -> np.ndarray:
        boxes = np.asarray(boxes, dtype=np.float64)
        self.calls.append(boxes.shape)
        n_sub = self.schedules.shape[1]
        per = boxes if boxes.ndim == 3 else np.repeat(boxes[:, None], n_sub, axis=1)
        i = outward_boxes(per.reshape(-1, 4), self.A, self.W)
        lattice = [
            self.lattice[(self.A[r[0]], self.A[r[1]], self.W[r[2]], self.W[r[3]])] for r in i
        ]
        return (np.asarray(lattice).reshape(-1, n_sub) * self.radix).sum(1).astype(np.int32)

    def value_at(self, entry: int, states) -> np.ndarray:
        return np.full(len(states), 10.0)

    def areas(self, entry: int, psi_v_r_v_h, planes) -> np.ndarray:
        s = self.schedules[entry]
        weights = np.linspace(2.0, 1.0, s.shape[0])
        width = ((s[:, 1] - s[:, 0]) + 5.0 * (s[:, 3] - s[:, 2])) @ weights
        return np.full(len(psi_v_r_v_h), 1.0 + width)


def _interaction(traj: PairTrajectory) -> InteractionData:
    n = traj.n_frames
    frames = {
        f.name: np.asarray(getattr(traj, f.name), dtype=np.float64)
        for f in dataclasses.fields(PairTrajectory)
        if f.name.startswith(("robot_", "human_"))
        and np.ndim(getattr(traj, f.name)) == 1
        and np.size(getattr(traj, f.name)) == n
    }
    frames |= {
        "frame_id": np.arange(n, dtype=np.int64),
        "time_s": np.arange(n) * 0.1,
        "px_m": frames["human_x_m"] - frames["robot_x_m"],
        "py_m": frames["human_y_m"] - frames["robot_y_m"],
        "psi_rel_rad": frames["human_psi_rad"] - frames["robot_psi_rad"],
        "v_r_mps": frames["robot_speed_mps"],
        "v_h_mps": frames["human_speed_mps"],
        "human_lanelet_id": np.full(n, -1, dtype=np.int64),
    }
    return InteractionData(
        interaction_id="SYN/0",
        scenario="SYN",
        frames=frames,
        robot_path_xy_m=traj.robot_path_xy_m,
        human_path_xy_m=traj.human_path_xy_m,
        robot_size_m=(traj.robot_length_m, traj.robot_width_m),
        human_size_m=(traj.human_length_m, traj.human_width_m),
    )


def _split_settings(monkeypatch, boundaries) -> None:
    """The monitors split at ``boundaries`` whatever the config says."""
    import bayesbrt_cli.adapters as adapters

    plain = adapters.monitor_settings
    monkeypatch.setattr(
        adapters,
        "monitor_settings",
        lambda cfg: dataclasses.replace(plain(cfg), sub_horizons_s=tuple(boundaries)),
    )


def test_a_sub_horizon_bank_is_looked_up_per_sub_horizon_and_scored_on_each(
    monkeypatch,
) -> None:
    _split_settings(monkeypatch, (0.0, 1.0, 2.0))
    bank = FakeBank((0.0, 1.0, 2.0))
    data = _interaction(_pair())
    steps, results, reason = replay_interaction(data, bank, CFG, MONITORS, Level.constant(0.0))
    assert reason is None
    # the model monitors' and full's boxes per sub-horizon; the paper's oracle's one box
    assert (30, 2, 4) in bank.calls and (30, 4) in bank.calls
    pa.Table.from_pandas(results, schema=RESULTS_SCHEMA, preserve_index=False)  # the schema
    rows = results.set_index("monitor")
    steps = steps.to_pandas()
    for m in MONITORS:
        row = rows.loc[m]
        own = steps[steps["monitor"] == m]
        assert len(row["n_steps_box_miss_by_sub_horizon"]) == 2
        assert row["n_steps_box_miss"] == own["box_miss"].sum()
        assert row["n_steps_box_miss_requested"] == own["box_miss_requested"].sum()
        # the entry contains the requested box: each of its misses is the request's too
        assert (~own["box_miss"] | own["box_miss_requested"]).all()
        assert max(row["n_steps_box_miss_by_sub_horizon"]) <= row["n_steps_box_miss"]
        assert row["n_steps_box_miss"] <= sum(row["n_steps_box_miss_by_sub_horizon"])
    assert rows.loc["full", "n_steps_box_miss_requested"] == 0
    # the paper's oracle scores itself 0; the time-varying one lies at or below it
    assert rows.loc["least_conservative", "mean_overconservatism_pct"] == 0.0
    assert rows.loc["least_conservative", "n_steps_box_miss"] == 0
    assert (results["tv_oracle_overconservatism_pct"] <= 1e-12).all()
    assert (results["tv_oracle_overconservatism_pct"] < 0).any()


def test_a_bank_whose_sub_horizons_differ_from_the_monitors_is_refused_naming_both(
    monkeypatch,
) -> None:
    with pytest.raises(BankError, match=r"\[0, 0\.5, 2\].*\[0, 1, 2\]"):
        check_sub_horizons(FakeBank((0.0, 0.5, 2.0)), (0.0, 1.0, 2.0))
    bank_of_one = SimpleNamespace(folder="old_bank")  # no sub_horizons_s: today's bank
    assert check_sub_horizons(bank_of_one, (0.0, 2.0)) == 1
    with pytest.raises(BankError, match="one"):
        check_sub_horizons(bank_of_one, (0.0, 1.0, 2.0))
    _split_settings(monkeypatch, (0.0, 1.0, 2.0))
    with pytest.raises(BankError, match="sub-horizons"):
        replay_interaction(
            _interaction(_pair()), FakeBank((0.0, 0.5, 2.0)), CFG, ("full",), Level.constant(0)
        )


# -- the report ----------------------------------------------------------------------------


def _results(paired: float, full: float, oracle: float) -> pd.DataFrame:
    rows = []
    for i in range(4):
        for monitor, over, pair in (
            ("full", full, 0.0),
            ("bayes", full + paired, paired),
            ("least_conservative", oracle, oracle - full),
        ):
            rows.append(
                {
                    "interaction_id": f"i{i}",
                    "scenario": "A" if i < 2 else "B",
                    "monitor": monitor,
                    "n_steps_available": 10,
                    "n_steps": 10,
                    "violated": False,
                    "breach_step": None,
                    "breach_time_s": None,
                    "mean_overconservatism_pct": over,
                    "n_steps_scored": 10,
                    "n_steps_lc_zero": 0,
                    "mean_area_m2": 10.0,
                    "n_steps_box_miss": 1 if monitor == "bayes" else 0,
                    "n_steps_box_miss_requested": 3 if monitor == "bayes" else 0,
                    "n_steps_box_miss_by_sub_horizon": [1, 0] if monitor == "bayes" else [0, 0],
                    "n_steps_box_miss_requested_by_sub_horizon": (
                        [2, 2] if monitor == "bayes" else [0, 0]
                    ),
                    "tv_oracle_overconservatism_pct": -5.0,
                    "mean_tv_oracle_area_m2": 9.0,
                    "paired_overconservatism_vs_full_pct": pair,
                    "n_steps_paired": 10,
                }
            )
    return pd.DataFrame(rows)


def test_the_headroom_share_is_the_paired_reduction_over_full_minus_the_oracle() -> None:
    s = summarize(_results(-10.0, 40.0, 0.0), samples=200, seed=0)
    s = s.set_index(["scenario", "monitor"])
    for scenario in ("A", "B", "all"):
        assert s.loc[(scenario, "bayes"), "headroom_recovered_pct"] == pytest.approx(25.0)
        assert s.loc[(scenario, "full"), "headroom_recovered_pct"] == pytest.approx(0.0)
        assert s.loc[(scenario, "least_conservative"), "headroom_recovered_pct"] == (
            pytest.approx(100.0)
        )
    bayes = s.loc[("all", "bayes")]
    assert bayes["headroom_recovered_pct_ci_lo"] == pytest.approx(25.0)  # no spread
    assert bayes["headroom_recovered_pct_ci_hi"] == pytest.approx(25.0)
    # both box-miss rates, and per sub-horizon
    assert bayes["box_miss_pct"] == pytest.approx(10.0)
    assert bayes["box_miss_requested_pct"] == pytest.approx(30.0)
    assert bayes["n_steps_box_miss_requested"] == 12
    assert list(bayes["box_miss_by_sub_horizon_pct"]) == pytest.approx([10.0, 0.0])
    assert list(bayes["box_miss_requested_by_sub_horizon_pct"]) == pytest.approx([20.0, 20.0])
    assert bayes["tv_oracle_overconservatism_pct"] == pytest.approx(-5.0)
    # an oracle above 0 shrinks the headroom: -10 / (40 - 20)
    shifted = summarize(_results(-10.0, 40.0, 20.0), samples=50, seed=0)
    pooled = shifted[(shifted["scenario"] == "all") & (shifted["monitor"] == "bayes")]
    assert pooled["headroom_recovered_pct"].iloc[0] == pytest.approx(50.0)
    # no headroom: no share
    flat = summarize(_results(-10.0, 0.0, 0.0), samples=50, seed=0)
    assert flat["headroom_recovered_pct"].isna().all()


def test_a_monitor_below_the_oracle_is_kept_below_it_and_the_report_says_so() -> None:
    from bayesbrt_cli.report.markdown import summary_markdown

    results = _results(-50.0, 40.0, 0.0)  # bayes at -10 %: below the oracle
    s = summarize(results, samples=50, seed=0)
    bayes = s[(s["scenario"] == "all") & (s["monitor"] == "bayes")].iloc[0]
    assert bayes["mean_overconservatism_pct"] == pytest.approx(-10.0)  # not clipped
    assert bayes["headroom_recovered_pct"] == pytest.approx(125.0)
    skipped = pd.DataFrame(columns=["interaction_id", "scenario", "reason"])
    r = Config().report
    manifest = {"config_hash": "x", "level": 0.0}
    text = summary_markdown(
        s, skipped, manifest, r.bootstrap_samples, r.bootstrap_seed, r.confidence, 0.5
    )
    assert "Below the oracle" in text and "all / bayes" in text
    assert "headroom recovered %" in text and "box miss, requested %" in text
    assert "## Box miss per sub-horizon" in text


def test_a_results_table_of_before_the_sub_horizons_still_summarizes() -> None:
    old = _results(-10.0, 40.0, 0.0).drop(
        columns=[
            "n_steps_box_miss_requested",
            "n_steps_box_miss_by_sub_horizon",
            "n_steps_box_miss_requested_by_sub_horizon",
            "tv_oracle_overconservatism_pct",
            "mean_tv_oracle_area_m2",
        ]
    )
    s = summarize(old, samples=50, seed=0)
    assert s["box_miss_requested_pct"].isna().all()
    assert s["box_miss_by_sub_horizon_pct"].map(len).eq(0).all()
    assert s["headroom_recovered_pct"].notna().any()


# -- a real bank of two sub-horizons -------------------------------------------------------


def test_a_replay_on_a_two_sub_horizon_bank_scores_each_sub_horizon(tmp_path) -> None:
    from pathlib import Path

    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.formats.bank import Bank
    from bayesbrt_cli.stages.build_bank import build_bank
    from bayesbrt_cli.stages.ingest import ingest
    from bayesbrt_cli.stages.replay import replay

    if not hasattr(Bank, "schedules"):
        pytest.skip("the bank has no sub-horizons here")
    repo = Path(__file__).resolve().parents[1]
    tiny = load_config(repo / "configs" / "tiny.toml")
    cfg = dataclasses.replace(
        tiny,
        # the far sub-horizon's lattice holds only the full box: 9 entries
        reach=dataclasses.replace(
            tiny.reach,
            sub_horizons_s=(0.5,),
            far_a_h_levels_mps2=((-4.0, 3.0),),
            far_w_h_levels_radps=((-0.6, 0.6),),
        ),
        human=dataclasses.replace(
            tiny.human,
            n_accel_profiles=8,
            n_yaw_rate_profiles=7,
            n_robot_accel_profiles=5,
            n_robot_steer_profiles=3,
        ),
    )
    build_bank(cfg, tmp_path / "bank", progress=False)
    sample = repo / "data" / "sample"
    ingest(
        [sample / "recorded_trackfiles"],
        tmp_path / "ingest",
        cfg,
        maps_dir=sample / "maps",
        progress=False,
    )
    monitors = ("full", "bayes", "least_conservative")
    replay(
        tmp_path / "ingest",
        tmp_path / "bank",
        tmp_path / "replay",
        cfg,
        monitors=monitors,
        limit=1,
        progress=False,
    )
    results = pd.read_parquet(tmp_path / "replay" / "results.parquet").set_index("monitor")
    steps = pd.read_parquet(tmp_path / "replay" / "steps")
    assert len(results) >= len(monitors)
    for m, row in results.groupby(level=0):
        for _, r in row.iterrows():
            near, far = r["n_steps_box_miss_by_sub_horizon"]
            assert far == 0, m  # the far entry is the full box on every step
            assert r["n_steps_box_miss"] == near
            assert r["n_steps_box_miss_requested"] >= r["n_steps_box_miss"]
            assert len(r["n_steps_box_miss_requested_by_sub_horizon"]) == 2
    oracle = results.loc[["least_conservative"]]
    assert (oracle["mean_overconservatism_pct"].dropna() == 0).all()
    # the paper's oracle is read from the bank's one-box bank: its entries are boxes over T
    # of the nearest lattice, which this bank's far lattice (the full box only) lacks
    from bayesbrt_cli.formats.bank import load_bank

    one_box = load_bank(tmp_path / "bank" / "oracle")
    assert len(one_box.sub_horizons_s) == 2 and one_box.grid == load_bank(tmp_path / "bank").grid
    lc = steps[steps["monitor"] == "least_conservative"]
    entry_boxes = lc[[f"entry_{c}" for c in ("a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps")]]
    np.testing.assert_array_equal(entry_boxes.to_numpy(), one_box.boxes[lc["entry"].to_numpy()])
    assert (lc["entry_a_hi_mps2"] < 3.0).any() or (lc["entry_a_lo_mps2"] > -4.0).any()
    assert (
        steps["tv_oracle_area_m2"]
        <= steps.groupby(["interaction_id", "step"])["area_m2"].transform("max") + 1e-9
    ).all()
