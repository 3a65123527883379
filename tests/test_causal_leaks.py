"""Nothing a monitor reads at frame K depends on the recording after K, from the CSV on:
heading-flip correction decided from the frames up to each one, route hypotheses that
never fall back to the recorded route (built from the whole track), and an end-to-end
check that perturbs both cars' futures and finds every non-oracle output up to K
bit-identical."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bayesbrt_cli.config import Config, HumanConfig, load_config
from bayesbrt_cli.interaction import kinematics as kin
from bayesbrt_cli.vocab import MODEL_MONITORS, ORACLE_MONITOR, REFERENCE_MONITOR
from tests.conftest import HEADER, TINY_CONFIG

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"


def _flip(psi, vx, vy, starts, lengths):
    return kin.correct_heading_flips(psi, vx, vy, starts, lengths, 2.0, 0.9, 2.5)


def _tracks_with_flips(rng: np.random.Generator):
    """Tracks that stop, go, reverse and carry annotation flips (pi jumps) at random."""
    lengths = np.array([70, 45, 90, 12, 60])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    psi, vx, vy = [], [], []
    for n in lengths:
        heading = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.normal(0, 0.02, n))
        speed = np.clip(np.cumsum(rng.normal(0, 0.6, n)) + rng.uniform(-1, 6), -3, 12)
        flips = np.cumsum(rng.random(n) < 0.05) % 2  # an annotation flip now and then
        psi.append(kin.wrap_angle(heading + math.pi * flips))
        vx.append(speed * np.cos(heading))
        vy.append(speed * np.sin(heading))
    return np.concatenate(psi), np.concatenate(vx), np.concatenate(vy), starts, lengths


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("cut", [1, 5, 20, 44, 69])
def test_a_corrected_heading_is_the_same_whatever_the_track_does_after_its_frame(
    seed: int, cut: int
) -> None:
    psi, vx, vy, starts, lengths = _tracks_with_flips(np.random.default_rng(seed))
    full = _flip(psi, vx, vy, starts, lengths)
    kept = np.minimum(lengths, cut)
    rows = np.concatenate([np.arange(s, s + k) for s, k in zip(starts, kept, strict=True)])
    cut_starts = np.concatenate([[0], np.cumsum(kept)[:-1]])
    again = _flip(psi[rows], vx[rows], vy[rows], cut_starts, kept)
    np.testing.assert_array_equal(again.psi_rad, full.psi_rad[rows])  # bit for bit


def test_a_car_that_moves_off_after_frame_k_with_a_flipped_heading_keeps_its_heading_up_to_k() -> (
    None
):
    """The whole-track rule would call this a full flip and turn the frames at rest too;
    at rest nothing tells a flip, so they keep their psi until the car moves."""
    n, k = 60, 30
    heading = np.full(n, 0.4)  # the true heading; the annotation says heading + pi
    speed = np.where(np.arange(n) <= k, 0.0, 5.0)  # stands, then moves off after frame k
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    psi = kin.wrap_angle(heading + math.pi)
    res = _flip(psi, vx, vy, np.array([0]), np.array([n]))
    assert res.status[0] == "corrected_full_flip"  # what the whole track shows
    np.testing.assert_array_equal(res.psi_rad[: k + 1], psi[: k + 1])
    np.testing.assert_allclose(np.cos(res.psi_rad[k + 1 :] - heading[k + 1 :]), 1.0, atol=1e-12)
    # the switch is a half turn in one frame: folded out of the heading yaw rates come from
    unwrapped = kin.unwrap_per_track(res.psi_rad, np.array([0]), np.array([n]))
    turning = kin.fold_half_turns(unwrapped, np.array([0]), np.array([n]))
    assert np.abs(np.diff(turning)).max() < 1e-12
    rate = kin.causal_savgol_per_track(turning, np.array([0]), np.array([n]), 11, 2, 1, 0.1)
    assert np.abs(rate).max() < 1e-9


def test_folding_half_turns_removes_pi_steps_per_track_and_keeps_the_bits_elsewhere() -> None:
    starts, lengths = np.array([0, 5]), np.array([5, 4])
    smooth = np.array([0.0, 0.1, 0.2, 0.3, 0.4, 3.0, 3.05, 3.1, 3.15])  # a new track at 5
    assert kin.fold_half_turns(smooth, starts, lengths) is smooth  # nothing to fold
    flipped = smooth.copy()
    flipped[2:5] += math.pi  # an annotation flip inside the first track
    flipped[7:] -= math.pi  # and one in the second
    folded = kin.fold_half_turns(flipped, starts, lengths)
    np.testing.assert_allclose(folded, smooth, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(folded[:2], smooth[:2])  # before the first fold: unchanged


def test_a_recording_without_a_flipped_track_keeps_every_heading_bit_for_bit(
    rng: np.random.Generator,
) -> None:
    """Only turned rows are rewrapped: one flipped track changes no other row's bits."""
    psi, vx, vy, starts, lengths = _tracks_with_flips(rng)
    res = _flip(psi, vx, vy, starts, lengths)
    turned = np.cos(res.psi_rad - psi) < 0
    assert turned.any() and (~turned).any()
    np.testing.assert_array_equal(res.psi_rad[~turned], psi[~turned])


def test_before_the_first_lanelet_match_every_slot_is_the_line_along_the_heading() -> None:
    from bayesbrt_cli.adapters import route_paths as route_hypothesis_paths
    from bayesbrt_cli.formats.ingest import InteractionData
    from bayesbrt_cli.human.paths import heading_paths

    n = 30
    t = np.arange(n) * 0.1
    frames = {
        "frame_id": np.arange(n),
        "human_x_m": 5.0 * t,
        "human_y_m": 0.2 * t**2,
        "human_psi_rad": 0.04 * t,
        "human_lanelet_id": np.where(np.arange(n) < 12, -1, 7),
    }
    line = np.array([[-20.0, 0.0], [80.0, 0.0]])
    d = InteractionData("x/0/1-2", "x", frames, line, line + 9.0, (4.5, 1.8), (4.5, 1.8), {})
    h = Config().human
    args = (h.path_points, h.path_back_m, h.path_ahead_m)
    xy = np.stack([frames["human_x_m"], frames["human_y_m"]], axis=1)
    # no hypotheses at all (no map): the heading line at every frame
    (only,) = route_hypothesis_paths(d, Config())
    np.testing.assert_array_equal(only, heading_paths(xy, frames["human_psi_rad"], *args))
    # hypotheses from frame 12 on: before it the heading line, never the recorded route
    d = InteractionData(
        "x/0/1-2", "x", frames, line, line + 9.0, (4.5, 1.8), (4.5, 1.8), {7: [line, line + 1]}
    )
    slots = route_hypothesis_paths(d, Config())
    assert len(slots) == 2
    for slot in slots:
        np.testing.assert_array_equal(
            slot[:12], heading_paths(xy[:12], frames["human_psi_rad"][:12], *args)
        )
        assert np.abs(slot[12:, :, 1]).max() < 1.0 + 1e-9  # on the lanelet's lines


# ----------------------------------------------------------------- end to end, from a CSV


def _write(table: pd.DataFrame, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    table.to_csv(path, index=False, float_format="%.3f")
    return path


def _perturb(table, track, after, lateral_m, brake_mps, turn_rad, flip=False):
    """``track``'s rows after frame ``after``: a swerve of up to ``lateral_m``, a speed
    drop of ``brake_mps`` over 1 s (positions with it), psi turned by up to ``turn_rad``;
    with ``flip`` its annotated psi also points backwards from there on."""
    d = table.copy()
    rows = (d.track_id == track) & (d.frame_id > after)
    j = (d.frame_id[rows] - after).to_numpy(float)
    psi = d.psi_rad[rows].to_numpy()
    c, s = np.cos(psi), np.sin(psi)
    dv = -brake_mps * np.minimum(j, 10) / 10
    along = np.cumsum(dv) * 0.1
    off = lateral_m * np.minimum(j / 30, 1)
    d.loc[rows, "x"] += along * c - off * s
    d.loc[rows, "y"] += along * s + off * c
    d.loc[rows, "vx"] += dv * c
    d.loc[rows, "vy"] += dv * s
    d.loc[rows, "psi_rad"] = kin.wrap_angle(
        psi + turn_rad * np.minimum(j / 30, 1) + (math.pi if flip else 0.0)
    )
    return d


def _creeping_pair(n_frames: int, k: int, moves_off: bool) -> pd.DataFrame:
    """Car 1 drives along +x at 2 m/s; car 2 creeps in the next lane at 1.5 m/s (below the
    flip check's 2 m/s) and, with ``moves_off``, accelerates after frame k."""
    t = np.arange(n_frames) * 0.1  # frame t / 0.1 + 1
    after = np.clip(t - k * 0.1, 0, None) * moves_off
    x2, v2 = 996.0 + 1.5 * t + 0.75 * after**2, 1.5 + 1.5 * after
    rows = []
    for track, x, y, v in ((1, 1000.0 + 2.0 * t, 1000.0, 2.0 + 0 * t), (2, x2, 1003.5, v2)):
        for f in range(n_frames):
            rows.append([track, f + 1, 100 * (f + 1), "car", x[f], y, v[f], 0.0, 0.0, 4.6, 1.8])
    return pd.DataFrame(rows, columns=HEADER.split(","))


#: frame columns replay loads that no monitor reads: the human's centred estimates (the
#: oracle's; they see 0.5 s ahead), allowed to change at frames up to K
NOT_READ_BY_MONITORS = ("human_accel_mps2", "human_yaw_rate_radps")
#: step-record columns scored against the oracle: allowed to change
ORACLE_COLUMNS = ("box_miss", "box_miss_requested", "tv_oracle_area_m2")


def _recordings(case: str, k: int, horizon: int) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """(recorded, perturbed after k, the interaction id's tail robot-human)."""
    if case == "sample_merge_with_its_map":
        src = pd.read_csv(
            SAMPLE / "recorded_trackfiles" / "SAMPLE_Merge" / "vehicle_tracks_000.csv"
        )
        # the human (2) swerves, brakes and turns after k; the robot (1) after its plan's
        # horizon and the centred estimates' half window: its plan is its own to know
        changed = _perturb(src, 2, k, 1.5, 2.0, 0.1)
        changed = _perturb(changed, 1, k + horizon + 6, 0.3, 0.0, 0.02)
        return src, changed, "1-2"
    # no map; the human moves off only after k, its heading annotated backwards there
    recorded = _creeping_pair(80, k, moves_off=False)
    changed = _perturb(_creeping_pair(80, k, moves_off=True), 2, k, 1.0, 0.0, 0.0, flip=True)
    return recorded, changed, "1-2"


@pytest.mark.parametrize("case", ["sample_merge_with_its_map", "synthetic_no_map_flip_after_k"])
def test_a_perturbed_future_changes_no_ingested_column_and_no_monitor_output_up_to_frame_k(
    case: str, tmp_path: Path, tiny_bank_dir: Path
) -> None:
    from bayesbrt_cli.adapters import horizon_steps, route_paths
    from bayesbrt_cli.evaluate import interaction_trace, replay_interaction
    from bayesbrt_cli.formats.bank import load_bank
    from bayesbrt_cli.formats.ingest import load_interactions, read_interaction_data
    from bayesbrt_cli.stages.ingest import ingest

    cfg = load_config(TINY_CONFIG)  # the default method with the tiny bank's [reach]
    assert cfg.human.route_source == "map" and cfg.human.control_estimate == "causal"
    horizon = horizon_steps(cfg, cfg.ingest.frame_period_s)
    k = 100 if case.startswith("sample") else 45
    scenario = "SAMPLE_Merge" if case.startswith("sample") else "SYN_Creep"
    maps = SAMPLE / "maps" if case.startswith("sample") else None
    recorded, changed, pair = _recordings(case, k, horizon)
    data, reports = {}, {}
    for name, table in (("recorded", recorded), ("changed", changed)):
        csv = _write(table, tmp_path / name / scenario / "vehicle_tracks_000.csv")
        summary = ingest([csv.parent], tmp_path / f"{name}_out", cfg, maps_dir=maps, progress=False)
        reports[name] = summary
        rows, paths = load_interactions(tmp_path / f"{name}_out", cfg)
        rows = rows[rows["interaction_id"].str.endswith(f"/{pair}")]
        assert len(rows) == 1
        data[name] = read_interaction_data(tmp_path / f"{name}_out", rows, paths)[0]
    a, b = data["recorded"], data["changed"]
    fa, fb = a.frames, b.frames
    # the same interaction window (the selection of data is decided on whole tracks)
    np.testing.assert_array_equal(fa["frame_id"], fb["frame_id"])
    frame = np.asarray(fa["frame_id"])
    seen = frame <= k
    assert seen.sum() > horizon + 10 and (~seen).sum() > horizon + 10
    # the future did change, and the recorded route with it
    assert not np.array_equal(
        np.asarray(fa["human_x_m"])[~seen], np.asarray(fb["human_x_m"])[~seen]
    )
    if maps is None:
        assert not np.array_equal(a.human_path_xy_m, b.human_path_xy_m)
        # the whole-track rule calls the human's heading a full flip: it would turn the
        # frames up to k as well
        assert reports["changed"].report["tracks_corrected_by_reason"] == {"full flip": 1}
        assert reports["recorded"].report["tracks_corrected_by_reason"] == {}
    else:  # the robot's route (its own plan) is unchanged: its path may be read
        np.testing.assert_array_equal(a.robot_path_xy_m, b.robot_path_xy_m)

    # 1. every column the monitors read, bit for bit at frames up to k
    for column in fa:
        if column in NOT_READ_BY_MONITORS:
            continue
        np.testing.assert_array_equal(
            np.asarray(fa[column])[seen], np.asarray(fb[column])[seen], err_msg=column
        )
    # 2. the route hypotheses' paths
    for pa_, pb_ in zip(route_paths(a, cfg), route_paths(b, cfg), strict=True):
        np.testing.assert_array_equal(pa_[seen], pb_[seen])
    # 3. every monitor's boxes, per-sub-horizon boxes, beliefs and kept counts
    monitors = (REFERENCE_MONITOR, *MODEL_MONITORS, ORACLE_MONITOR)
    ta = interaction_trace(a, cfg, monitors, cfg.ingest.frame_period_s)
    tb = interaction_trace(b, cfg, monitors, cfg.ingest.frame_period_s)
    np.testing.assert_array_equal(ta.frames, tb.frames)
    step_seen = frame[ta.frames] <= k
    assert step_seen.sum() >= 10 and (~step_seen).sum() >= 10
    for m in monitors[:-1]:
        for name in ("boxes", "sub_boxes", "beliefs", "n_kept"):
            x, y = getattr(ta, name).get(m), getattr(tb, name).get(m)
            if x is None:
                assert y is None
                continue
            np.testing.assert_array_equal(x[step_seen], y[step_seen], err_msg=f"{m} {name}")
    # 4. the step records of a replay against a bank: all but the oracle's columns
    bank = load_bank(tiny_bank_dir)
    sa, _, why_a = replay_interaction(a, bank, cfg, monitors[:-1], bank.level)
    sb, _, why_b = replay_interaction(b, bank, cfg, monitors[:-1], bank.level)
    assert why_a is None and why_b is None
    sa, sb = sa.to_pandas(), sb.to_pandas()
    sa, sb = sa[sa["frame_id"] <= k], sb[sb["frame_id"] <= k]
    # (a monitor's records end at its first breach: up to k, at the same step)
    assert len(sa) == len(sb) and set(sa["monitor"]) == set(monitors[:-1])
    for column in sa.columns:
        if column not in ORACLE_COLUMNS:
            assert sa[column].equals(sb[column]), column
    # the check has teeth: the recorded route (the upper-bound preset) reads the future
    if maps is None:
        upper = Config(human=HumanConfig(route_source="recorded"))
        ua = interaction_trace(a, upper, ("bayes",), cfg.ingest.frame_period_s)
        ub = interaction_trace(b, upper, ("bayes",), cfg.ingest.frame_period_s)
        assert not all(
            np.array_equal(getattr(ua, n)["bayes"][step_seen], getattr(ub, n)["bayes"][step_seen])
            for n in ("boxes", "beliefs", "n_kept")
        )
