"""The report stage: aggregation against hand computation, the bootstrap, the figures, the
slice plane, and bad replay folders. The replay folder is synthetic (written here to the
formats.replay schemas) over a real tiny bank."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import matplotlib.figure
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.config import load_config
from bayesbrt_cli.errors import InputError, NothingUsableError, UsageError
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.replay import RESULTS_SCHEMA, SKIPPED_SCHEMA, STEPS_SCHEMA
from bayesbrt_cli.formats.report import SUMMARY_SCHEMA
from bayesbrt_cli.reach.query import interpolate, slice_area, slice_plane
from bayesbrt_cli.report import figures
from bayesbrt_cli.report.aggregate import override_shares, summarize
from bayesbrt_cli.report.selection import choose_interactions
from bayesbrt_cli.stages.report import report
from bayesbrt_cli.stats import bootstrap_means, percentile_interval

REPO = Path(__file__).resolve().parents[1]
MONITORS = ("full", "bayes", "lambda_only", "beta_no_game", "least_conservative")
OVER_PCT = {"full": 80.0, "bayes": 30.0, "lambda_only": 20.0, "beta_no_game": 75.0}
OVER_PCT["least_conservative"] = 0.0
LABELS = [f"{r}/beta={b:g}" for r in ("leader", "follower") for b in (0.1, 1.0, 20.0)]


@pytest.fixture(scope="module")
def cfg():
    base = load_config(REPO / "configs" / "tiny.toml")
    return dataclasses.replace(base, report=dataclasses.replace(base.report, bootstrap_samples=400))


@pytest.fixture(scope="module")
def bank(cfg, tiny_bank_dir):
    return load_bank(tiny_bank_dir, cfg)  # conftest: tiny's bank, built once per run


def _results_rows(spec: list[tuple]) -> pd.DataFrame:
    """Results rows from (interaction, scenario, monitor, violated, mean_oc, lc_zero)."""
    rows = []
    for interaction, scenario, monitor, violated, mean_oc, lc_zero in spec:
        rows.append(
            {
                "interaction_id": interaction,
                "scenario": scenario,
                "monitor": monitor,
                "n_steps_available": 10,
                "n_steps": 6 if violated else 10,
                "violated": violated,
                "breach_step": 5 if violated else None,
                "breach_time_s": 0.5 if violated else None,
                "mean_overconservatism_pct": mean_oc,
                "n_steps_scored": (5 if violated else 10) - lc_zero,
                "n_steps_lc_zero": lc_zero,
                "mean_area_m2": 10.0,
                "n_steps_box_miss": 0,
                "paired_overconservatism_vs_full_pct": None,
                "n_steps_paired": 0,
            }
        )
    return pd.DataFrame(rows)


# -- aggregation ---------------------------------------------------------------------------


def test_summary_numbers_match_hand_computation() -> None:
    results = _results_rows(
        [
            ("i1", "A", "full", True, 50.0, 0),
            ("i2", "A", "full", False, 30.0, 2),
            ("i3", "A", "full", False, None, 10),  # every step had A_lc = 0: unscored
            ("i1", "A", "bayes", False, 10.0, 0),
            ("i2", "A", "bayes", False, -20.0, 2),  # negative: kept, not clipped
            ("i3", "A", "bayes", True, None, 5),
            ("j1", "B", "full", False, 100.0, 1),
            ("j1", "B", "bayes", False, 40.0, 1),
        ]
    )
    s = summarize(results, samples=200, seed=0).set_index(["scenario", "monitor"])
    a_full, a_bayes = s.loc[("A", "full")], s.loc[("A", "bayes")]
    assert a_full["n_interactions"] == 3 and a_full["n_interactions_violated"] == 1
    assert a_full["violation_pct"] == pytest.approx(100 / 3)
    assert a_full["mean_overconservatism_pct"] == pytest.approx(40.0)
    assert a_full["n_interactions_scored"] == 2 and a_full["n_interactions_unscored"] == 1
    assert a_bayes["mean_overconservatism_pct"] == pytest.approx(-5.0)
    assert a_bayes["violation_pct"] == pytest.approx(100 / 3)
    # paired over interactions scored by both: (10-50 + -20-30) / 2
    assert a_bayes["overconservatism_vs_full_pct"] == pytest.approx(-45.0)
    assert a_full["n_steps"] == 6 + 10 + 10 and a_full["n_steps_lc_zero"] == 12
    assert a_full["n_steps_scored"] == 5 + 8 + 0
    every = s.loc[("all", "bayes")]
    assert every["n_interactions"] == 4
    assert every["mean_overconservatism_pct"] == pytest.approx((10 - 20 + 40) / 3)
    assert every["violation_pct"] == pytest.approx(25.0)
    assert list(s.index.get_level_values(0)) == ["A", "A", "B", "B", "all", "all"]


def test_box_miss_and_the_paired_difference_match_hand_computation() -> None:
    results = _results_rows(
        [
            ("i1", "A", "full", False, 50.0, 0),
            ("i2", "A", "full", True, 30.0, 0),
            ("i1", "A", "bayes", False, 10.0, 0),
            ("i2", "A", "bayes", False, 20.0, 0),
        ]
    )
    bayes = results["monitor"] == "bayes"
    results.loc[bayes, "n_steps_box_miss"] = [1, 4]  # of 10 steps each
    results.loc[bayes, "paired_overconservatism_vs_full_pct"] = [-40.0, -6.0]
    results.loc[bayes, "n_steps_paired"] = [10, 5]
    results.loc[~bayes, "paired_overconservatism_vs_full_pct"] = 0.0
    s = summarize(results, samples=500, seed=0).set_index(["scenario", "monitor"])
    b, f = s.loc[("A", "bayes")], s.loc[("A", "full")]
    assert b["box_miss_pct"] == pytest.approx(5 / 20 * 100) and b["n_steps_box_miss"] == 5
    assert f["box_miss_pct"] == 0.0
    # pooled ratio: resampling {i1, i2} gives 10 %, 25 % or 40 %
    assert 10.0 - 1e-9 <= b["box_miss_pct_ci_lo"] <= b["box_miss_pct_ci_hi"] <= 40.0 + 1e-9
    assert b["paired_overconservatism_vs_full_pct"] == pytest.approx(-23.0)
    assert b["n_steps_paired"] == 15
    # the unpaired difference scores full's violated interaction on its own steps
    assert b["overconservatism_vs_full_pct"] == pytest.approx(-25.0)


def test_bootstrap_interval_contains_the_estimate_is_seeded_and_narrows() -> None:
    rng = np.random.default_rng(1)

    def table(n: int) -> pd.DataFrame:
        oc = rng.normal(30.0, 20.0, n)
        hit = rng.random(n) < 0.3
        return _results_rows(
            [(f"i{k:04d}", "A", "bayes", bool(hit[k]), float(oc[k]), 0) for k in range(n)]
        )

    small, large = table(20), table(400)
    a = summarize(small, samples=1000, seed=7).iloc[0]
    b = summarize(small, samples=1000, seed=7).iloc[0]
    c = summarize(small, samples=1000, seed=8).iloc[0]
    big = summarize(large, samples=1000, seed=7).iloc[0]
    for name in ("violation_pct", "mean_overconservatism_pct"):
        assert a[f"{name}_ci_lo"] <= a[name] <= a[f"{name}_ci_hi"]
        assert a[f"{name}_ci_lo"] == b[f"{name}_ci_lo"] and a[f"{name}_ci_hi"] == b[f"{name}_ci_hi"]
        assert (big[f"{name}_ci_hi"] - big[f"{name}_ci_lo"]) < 0.5 * (
            a[f"{name}_ci_hi"] - a[f"{name}_ci_lo"]
        )
    assert a["mean_overconservatism_pct_ci_lo"] != c["mean_overconservatism_pct_ci_lo"]


def test_bootstrap_means_agree_with_a_loop_and_skip_nan() -> None:
    values = np.array([1.0, np.nan, 3.0, 10.0])
    idx = np.random.default_rng(0).integers(0, 4, size=(50, 4))
    boot = bootstrap_means(values, idx)
    for row, draw in zip(boot, idx, strict=True):
        picked = values[draw][~np.isnan(values[draw])]
        assert (np.isnan(row) and picked.size == 0) or row == pytest.approx(picked.mean())
    lo, hi = percentile_interval(np.arange(101.0), 0.9)
    assert (lo, hi) == (pytest.approx(5.0), pytest.approx(95.0))


def test_a_monitor_identical_to_full_has_zero_difference() -> None:
    rng = np.random.default_rng(2)
    oc = rng.normal(40.0, 15.0, 30)
    spec = []
    for k, value in enumerate(oc):
        for monitor in ("full", "bayes", "lambda_only"):
            v = value if monitor != "bayes" else value - 10.0
            spec.append((f"i{k}", "A", monitor, k % 5 == 0, float(v), 0))
    s = summarize(_results_rows(spec), samples=300, seed=0).set_index(["scenario", "monitor"])
    same = s.loc[("A", "lambda_only")]
    assert same["overconservatism_vs_full_pct"] == 0.0
    assert same["overconservatism_vs_full_pct_ci_lo"] == 0.0
    assert same["overconservatism_vs_full_pct_ci_hi"] == 0.0
    assert s.loc[("A", "bayes"), "overconservatism_vs_full_pct"] == pytest.approx(-10.0)
    assert s.loc[("A", "full"), "overconservatism_vs_full_pct"] == 0.0


def test_override_share_counts_steps_within_the_band() -> None:
    steps = pd.DataFrame(
        {
            "scenario": ["A"] * 4,
            "interaction_id": ["i1"] * 4,
            "monitor": ["full"] * 4,
            "value": [5.0, 1.5, 0.9, np.inf],
            "level_m": [0.5, 0.5, 0.0, 0.5],  # a level field: the level differs per step
        }
    )
    shares = override_shares(steps, band=1.0)
    assert shares["override_share"].iloc[0] == pytest.approx(0.5)
    steps["level_m"] = [0.5, 0.4, 0.0, 0.5]  # 1.5 > 0.4 + 1: the second step is not flagged
    assert override_shares(steps, band=1.0)["override_share"].iloc[0] == pytest.approx(0.25)


# -- slice plane ---------------------------------------------------------------------------


def test_slice_plane_agrees_with_slice_area_and_interpolate(bank) -> None:
    g = bank.grid
    values = bank.values(0)
    psi, v_r, v_h = 0.37, 3.3, 6.1
    plane = slice_plane(values, g, psi, v_r, v_h)
    assert plane.shape == (g.shape[0], g.shape[1]) and plane.dtype == np.float64
    field = bank.level.plane(g, v_r, v_h)  # the calibrated level on the slice's nodes
    for level in (0.0, field, 2.0):
        expected = (plane <= level).sum() * g.spacing[0] * g.spacing[1]
        assert slice_area(values, g, psi, v_r, v_h, level) == pytest.approx(expected)
    assert bank.area(0, psi, v_r, v_h) == pytest.approx(slice_area(values, g, psi, v_r, v_h, field))
    xx, yy = np.meshgrid(g.axis(0), g.axis(1), indexing="ij")
    states = np.stack([xx.ravel(), yy.ravel(), *(np.full(xx.size, c) for c in (psi, v_r, v_h))], 1)
    np.testing.assert_allclose(plane.ravel(), interpolate(values, g, states), atol=1e-9)
    # at a grid node in (psi, vR, vH): the stored slice itself
    node = slice_plane(values, g, g.axis(2)[3], g.axis(3)[2], g.axis(4)[1])
    np.testing.assert_allclose(node, np.asarray(values[:, :, 3, 2, 1], dtype=np.float64))


# -- a synthetic replay folder -------------------------------------------------------------


def _entry(bank, box) -> int:
    return bank.lookup(box)


def write_replay(folder: Path, cfg, bank, n_per_scenario: int = 3) -> Path:
    """A replay folder in the formats.replay schemas: two scenarios, every monitor; bayes
    is violated by the last interaction of scenario B; one skipped interaction."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "steps").mkdir(exist_ok=True)
    meta = {b"config_hash": cfg.hash.encode(), b"belief_labels": json.dumps(LABELS).encode()}
    boxes = {
        "full": cfg.reach.full_box,
        "bayes": (0.0, 3.0, -0.6, 0.6),  # levels of configs/tiny.toml
        "lambda_only": (-4.0, 0.0, 0.0, 0.6),
        "beta_no_game": cfg.reach.full_box,
        "least_conservative": (0.0, 3.0, 0.0, 0.6),
    }
    step_rows, result_rows = [], []
    n_steps = 8
    for s, scenario in enumerate(("A_roundabout", "B_merge")):
        for k in range(n_per_scenario):
            interaction = f"{scenario[0]}{k:02d}"
            for monitor in MONITORS:
                entry = _entry(bank, boxes[monitor])
                box = bank.boxes[entry]
                breach = 4 if (s == 1 and k == n_per_scenario - 1 and monitor == "bayes") else None
                last = breach if breach is not None else n_steps - 1
                areas = []
                for step in range(last + 1):
                    t = step * 0.1
                    px, py, psi = 8.0 - 1.5 * step - k, 2.0 + 0.2 * s, 0.3 * step - 0.5
                    v_r, v_h = 5.0, 4.0 + 0.1 * k
                    state = np.array([[px, py, psi, v_r, v_h]])
                    value = float(bank.value_at(entry, state)[0])
                    level = float(bank.level.at(bank.grid, state)[0])
                    inside = step == breach
                    if inside:
                        value = min(value, level - 0.1)
                    area = bank.area(entry, psi, v_r, v_h)
                    areas.append(area)
                    belief = None
                    if monitor in ("bayes", "lambda_only", "beta_no_game"):
                        raw = np.array([1.0 + step, 1, 1, 2, 2 + k, 1.0])
                        belief = (raw / raw.sum()).tolist()
                    step_rows.append(
                        {
                            "interaction_id": interaction,
                            "scenario": scenario,
                            "step": step,
                            "frame_id": 100 + step,
                            "time_s": t,
                            "monitor": monitor,
                            "px_m": px,
                            "py_m": py,
                            "psi_rel_rad": psi,
                            "v_r_mps": v_r,
                            "v_h_mps": v_h,
                            "a_lo_mps2": boxes[monitor][0] + 0.1,
                            "a_hi_mps2": boxes[monitor][1] - 0.1,
                            "w_lo_radps": boxes[monitor][2],
                            "w_hi_radps": boxes[monitor][3],
                            "entry": entry,
                            "entry_a_lo_mps2": box[0],
                            "entry_a_hi_mps2": box[1],
                            "entry_w_lo_radps": box[2],
                            "entry_w_hi_radps": box[3],
                            "value": value,
                            "level_m": level,
                            "area_m2": area,
                            "inside": inside,
                            "box_miss": monitor == "bayes" and step % 3 == 0,
                            "belief": belief,
                            "n_candidates_kept": 10 if belief else None,
                        }
                    )
                result_rows.append(
                    {
                        "interaction_id": interaction,
                        "scenario": scenario,
                        "monitor": monitor,
                        "n_steps_available": n_steps,
                        "n_steps": last + 1,
                        "violated": breach is not None,
                        "breach_step": breach,
                        "breach_time_s": None if breach is None else breach * 0.1,
                        "mean_overconservatism_pct": OVER_PCT[monitor] - 5.0 * k,
                        "n_steps_scored": last + 1 - (breach is not None),
                        "n_steps_lc_zero": 0,
                        "mean_area_m2": float(np.mean(areas)),
                        "n_steps_box_miss": (last + 3) // 3 if monitor == "bayes" else 0,
                        "paired_overconservatism_vs_full_pct": (
                            OVER_PCT[monitor] - OVER_PCT["full"]
                        ),
                        "n_steps_paired": last,
                    }
                )
    steps = pa.Table.from_pylist(step_rows, schema=STEPS_SCHEMA).replace_schema_metadata(meta)
    half = steps.num_rows // 2
    pq.write_table(steps.slice(0, half), folder / "steps" / "00000.parquet")
    pq.write_table(steps.slice(half), folder / "steps" / "00001.parquet")
    results = pa.Table.from_pylist(result_rows, schema=RESULTS_SCHEMA)
    pq.write_table(results.replace_schema_metadata(meta), folder / "results.parquet")
    skipped = pa.Table.from_pylist(
        [{"interaction_id": "A99", "scenario": "A_roundabout", "reason": "too short"}],
        schema=SKIPPED_SCHEMA,
    )
    pq.write_table(skipped.replace_schema_metadata(meta), folder / "skipped.parquet")
    manifest = {
        "config_hash": cfg.hash,
        "config": json.loads(json.dumps(cfg.to_dict())),
        "bank": str(bank.folder.resolve()),
        "level": bank.level.max_m,
        "level_kind": "field",
        "level_description": bank.level.describe(),
        "level_key": bank.level.key,
        "monitors": list(MONITORS),
        "n_interactions": 2 * n_per_scenario + 1,
        "n_replayed": 2 * n_per_scenario,
        "n_skipped": 1,
    }
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


@pytest.fixture(scope="module")
def replay_dir(cfg, bank, tmp_path_factory) -> Path:
    return write_replay(tmp_path_factory.mktemp("replay") / "replay", cfg, bank)


@pytest.fixture(scope="module")
def reported(replay_dir, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("report")
    return report(replay_dir, out, progress=False), out


def test_report_writes_the_table_markdown_and_figures(reported, cfg) -> None:
    info, out = reported
    table = pq.read_table(out / "summary.parquet")
    assert table.schema.remove_metadata() == SUMMARY_SCHEMA.remove_metadata()
    assert table.schema.metadata[b"config_hash"] == cfg.hash.encode()
    summary = table.to_pandas().set_index(["scenario", "monitor"])
    assert summary.loc[("B_merge", "bayes"), "n_interactions_violated"] == 1
    assert summary.loc[("all", "bayes"), "violation_pct"] == pytest.approx(100 / 6)
    # results' mean over-conservatism: OVER_PCT[monitor] - 5 * k, k = 0, 1, 2
    assert summary.loc[("all", "bayes"), "mean_overconservatism_pct"] == pytest.approx(25.0)
    assert summary.loc[("all", "bayes"), "overconservatism_vs_full_pct"] == pytest.approx(-50.0)
    assert summary.loc[("all", "full"), "override_pct"] >= 0
    assert info.headline["bayes"]["violation_pct"] == pytest.approx(100 / 6)
    text = (out / "summary.md").read_text()
    assert "| B_merge | bayes |" in text and "too short" in text
    names = {p.name for p in info.figures}
    assert {"evaluation.png", "evaluation.pdf"} <= names
    assert any(n.startswith("slices_") and n.endswith(".png") for n in names)
    assert not any(
        n.startswith(("slices_", "belief_", "boxes_")) and n.endswith(".pdf") for n in names
    )
    assert any(n.startswith("belief_") and n.endswith(".png") for n in names)
    assert any(n.startswith("boxes_") and n.endswith(".png") for n in names)
    assert {"entries.png", "entries.pdf"} <= names
    assert "four findings" in text and "| all |" in text
    for path in info.figures:
        assert path.parent == out / "figures" and path.stat().st_size > 1000
    # the interaction bayes violated is drawn
    assert "B_merge/B02" in info.interactions
    assert len(info.interactions) <= cfg.report.slice_interactions + 1


def test_report_is_deterministic(replay_dir, reported, tmp_path) -> None:
    _, first = reported
    report(replay_dir, tmp_path, progress=False)
    a = pd.read_parquet(first / "summary.parquet")
    b = pd.read_parquet(tmp_path / "summary.parquet")
    pd.testing.assert_frame_equal(a, b)


def test_plot_functions_return_figures(replay_dir, bank, cfg, reported) -> None:
    summary = pd.read_parquet(reported[1] / "summary.parquet")
    steps = pd.read_parquet(replay_dir / "steps" / "00000.parquet")
    one = steps[steps["interaction_id"] == steps["interaction_id"].iloc[0]]
    roles, betas = ["leader", "follower"], [0.1, 1.0, 20.0]
    made = [
        figures.evaluation_figure(summary),
        figures.slice_figure(bank, one, [0, 3, 7], bank.level),
        figures.belief_figure(one, roles, betas),
    ]
    import matplotlib.pyplot as plt

    evaluation, slices, belief = made
    # the evaluation figure: a bar per (scenario, monitor) with data, heights = the table's
    left, right = evaluation.axes[:2]
    # (over-conservatism is measured against least_conservative: it is not drawn there)
    drawn = ~summary["monitor"].isin(["oracle", "least_conservative"])
    shown = summary[drawn]["mean_overconservatism_pct"].dropna()
    heights = sorted(round(p.get_height(), 6) for p in left.patches)
    assert heights == sorted(round(float(h), 6) for h in shown)
    assert len(right.patches) == summary["violation_pct"].notna().sum()
    # the slice figure: one panel per step, each with both cars and at least one BRT contour
    panels = [ax for ax in slices.axes if ax.get_title().startswith("t = ")]
    assert [ax.get_title().split("(step ")[1].split(")")[0] for ax in panels] == ["0", "3", "7"]
    for ax in panels:
        assert len(ax.patches) >= 2  # the robot's and the human's outlines
    assert any(ax.collections for ax in panels)  # contours of {V <= level}
    # the belief figure: P(role) and P(beta) stacked, each stack's top at 1 at every step
    role_areas, beta_areas = belief.axes[0].collections, belief.axes[1].collections
    assert len(role_areas) == 2 and len(beta_areas) == 3
    for areas in (role_areas, beta_areas):
        top = areas[-1].get_paths()[0].vertices[:, 1]
        n_steps = int((one["monitor"] == "bayes").sum())
        assert np.isclose(top, 1.0, atol=1e-5).sum() >= n_steps and top.max() < 1.0 + 1e-5
    for fig in made:
        assert isinstance(fig, matplotlib.figure.Figure)
        plt.close(fig)


def test_car_outline_is_an_oriented_rectangle() -> None:
    from bayesbrt_cli.figure_style import car_outline

    outline = car_outline(2.0, -1.0, math.pi / 2, 4.6, 1.8)
    np.testing.assert_allclose(outline[0], [2.0 - 0.9, -1.0 + 2.3], atol=1e-12)
    np.testing.assert_allclose(outline[0], outline[-1])
    assert np.ptp(outline[:, 1]) == pytest.approx(4.6)


def test_chosen_interactions_are_deterministic_and_include_a_bayes_violation() -> None:
    results = _results_rows(
        [
            ("i1", "A", "full", False, 10.0, 0),
            ("i1", "A", "bayes", False, 5.0, 0),
            ("i2", "A", "full", False, 10.0, 0),
            ("i2", "A", "bayes", True, 5.0, 0),
        ]
    )
    results.loc[0, "mean_area_m2"] = 50.0  # i1: the largest full - bayes difference
    assert choose_interactions(results, 1) == [("A", "i1"), ("A", "i2")]
    assert choose_interactions(results, 1) == choose_interactions(results.iloc[::-1], 1)


# -- bad input -----------------------------------------------------------------------------


def _copy(replay_dir: Path, dest: Path) -> Path:
    import shutil

    shutil.copytree(replay_dir, dest)
    return dest


def test_missing_results_is_an_input_error(replay_dir, tmp_path) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    (folder / "results.parquet").unlink()
    with pytest.raises(InputError, match="results.parquet"):
        report(folder, tmp_path / "out", progress=False)


def test_missing_or_corrupt_manifest_is_an_input_error(replay_dir, tmp_path) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    (folder / "manifest.json").write_text("{not json")
    with pytest.raises(InputError, match="manifest.json"):
        report(folder, tmp_path / "out", progress=False)
    (folder / "manifest.json").unlink()
    with pytest.raises(InputError, match="not a replay folder"):
        report(folder, tmp_path / "out", progress=False)


def test_steps_of_an_older_replay_format_ask_for_a_rerun(replay_dir, tmp_path) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    shard = folder / "steps" / "00000.parquet"
    table = pq.read_table(shard)
    pq.write_table(table.drop_columns(["level_m"]), shard)  # replay format 1 had no level_m
    with pytest.raises(InputError, match="00000.parquet.*missing level_m; rerun bayesbrt replay"):
        report(folder, tmp_path / "out", progress=False)


def test_a_corrupted_shard_is_an_input_error_naming_it(replay_dir, tmp_path) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    shard = folder / "steps" / "00001.parquet"
    data = shard.read_bytes()
    shard.write_bytes(data[: len(data) // 3])
    with pytest.raises(InputError, match="00001.parquet"):
        report(folder, tmp_path / "out", progress=False)


def test_an_empty_results_table_is_nothing_usable(replay_dir, tmp_path, cfg) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    empty = RESULTS_SCHEMA.empty_table().replace_schema_metadata({b"config_hash": cfg.hash})
    pq.write_table(empty, folder / "results.parquet")
    with pytest.raises(NothingUsableError, match="1 too short"):
        report(folder, tmp_path / "out", progress=False)


def test_results_of_another_config_hash_are_refused(replay_dir, tmp_path) -> None:
    folder = _copy(replay_dir, tmp_path / "r")
    table = pq.read_table(folder / "results.parquet")
    pq.write_table(
        table.replace_schema_metadata({b"config_hash": b"0123456789abcdef"}),
        folder / "results.parquet",
    )
    with pytest.raises(InputError, match="config_hash"):
        report(folder, tmp_path / "out", progress=False)


def test_a_config_other_than_the_replays_is_refused(replay_dir, cfg, tmp_path) -> None:
    other = dataclasses.replace(cfg, vehicle=dataclasses.replace(cfg.vehicle, width_m=1.7))
    with pytest.raises(UsageError, match="vehicle.width_m"):
        report(replay_dir, tmp_path / "out", cfg=other, progress=False)
    # another report section is fine: it is what the report stage varies
    fewer = dataclasses.replace(cfg, report=dataclasses.replace(cfg.report, bootstrap_samples=50))
    info = report(replay_dir, tmp_path / "ok", cfg=fewer, progress=False)
    assert info.summary_parquet.exists()


def test_belief_axes_come_from_the_labels_or_the_configs_betas() -> None:
    from bayesbrt_cli.report.selection import belief_axes

    labels = json.dumps(LABELS).encode()
    assert belief_axes(labels, 6) == (["leader", "follower"], [0.1, 1.0, 20.0])
    assert belief_axes(None, 4, (1.0, 5.0)) == (["leader", "follower"], [1.0, 5.0])
    assert belief_axes(b"{not json", 6) == (["leader", "follower"], [0.1, 1.0, 20.0])


def test_the_papers_findings_are_judged_by_their_intervals() -> None:
    from bayesbrt_cli.report.aggregate import paper_findings

    spec = []
    for k in range(30):
        spec.append((f"i{k}", "A", "full", k < 6, 60.0 + k, 0))
        spec.append((f"i{k}", "A", "bayes", k < 6, 20.0 + k, 0))  # 40 points less, always
    results = _results_rows(spec)
    bayes = results["monitor"] == "bayes"
    results.loc[bayes, "paired_overconservatism_vs_full_pct"] = -40.0
    found = paper_findings(summarize(results, samples=300, seed=0))
    verdict = found[found["scenario"] == "A"].set_index("finding")["verdict"]
    assert verdict["less over-conservative than full"] == "holds"
    assert verdict["violated less often than full"] == "not shown"  # the same interactions
    assert verdict["more conservative than the oracle"] == "holds"
    assert verdict["recorded drivers still violate it"] == "holds"
    # an oracle-beating monitor reverses (iii)
    results.loc[bayes, "mean_overconservatism_pct"] = -10.0
    found = paper_findings(summarize(results, samples=300, seed=0)).set_index(
        ["scenario", "finding"]
    )
    assert found.loc[("A", "more conservative than the oracle"), "verdict"] == "reversed"
