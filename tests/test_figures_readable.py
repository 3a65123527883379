"""What a reader of the paper needs from the figures, checked on the matplotlib Figures the
plotting functions return (not on pixels): every drawn monitor and the oracle in a legend,
sizes that stay legible for many scenarios, labelled axes and ticks, each slice panel's
state, a note where a monitor stopped (its breach) or two sets coincide, readable titles."""

from __future__ import annotations

from pathlib import Path

import matplotlib.colors
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from bayesbrt_cli.config import load_config
from bayesbrt_cli.figure_style import (
    ORACLE_LABEL,
    beta_colors,
    interaction_title,
    legend_label,
    monitor_style,
    role_color,
)
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.report import figures
from bayesbrt_cli.simulate import figures as simulate_figures
from bayesbrt_cli.vocab import monitor_specs

REPO = Path(__file__).resolve().parents[1]
MONITORS = ("full", "bayes", "lambda_only", "beta_no_game", "least_conservative")
INTERACTION = "DR_USA_Roundabout_FT/vehicle_tracks_000/-1/3-1"
SCENARIO = "DR_USA_Roundabout_FT"
ROLES, BETAS = ["leader", "follower"], [0.1, 1.0, 20.0]
DPI = 150  # the report's


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


@pytest.fixture(scope="module")
def bank(tiny_bank_dir):
    cfg = load_config(REPO / "configs" / "tiny.toml")
    return load_bank(tiny_bank_dir, cfg)  # conftest: tiny's bank, built once per run


def summary_table(scenarios: list[str]) -> pd.DataFrame:
    """The evaluation figure's columns of a summary table, every monitor per scenario and
    the pooled "all"."""
    rows = []
    for k, scenario in enumerate([*scenarios, "all"]):
        for m, monitor in enumerate(MONITORS):
            over = 0.0 if monitor == "least_conservative" else 40.0 - 5 * m + k
            viol = 10.0 + 3 * m
            rows.append(
                {
                    "scenario": scenario,
                    "monitor": monitor,
                    "mean_overconservatism_pct": over,
                    "mean_overconservatism_pct_ci_lo": over * 0.8,
                    "mean_overconservatism_pct_ci_hi": over * 1.2,
                    "violation_pct": viol,
                    "violation_pct_ci_lo": viol - 5,
                    "violation_pct_ci_hi": viol + 5,
                }
            )
    return pd.DataFrame(rows)


def one_interaction(bank, full_breach: int = 3, n_steps: int = 8) -> pd.DataFrame:
    """STEPS_SCHEMA-like rows of one interaction: full is breached at ``full_breach`` (its
    rows stop there), bayes asks for the full box until step 2 (the same set as full),
    then a smaller one; the oracle uses the one-box bank's entry 0."""
    full_box = tuple(bank.boxes[0])
    rows = []
    for step in range(n_steps):
        state = {
            "px_m": 8.0 - 1.5 * step,
            "py_m": 2.0,
            "psi_rel_rad": 0.3 * step - 0.5,
            "v_r_mps": 5.0,
            "v_h_mps": 4.0 + 0.1 * step,
        }
        for monitor in ("full", "bayes", "least_conservative"):
            if monitor == "full" and step > full_breach:
                continue
            entry = 0 if monitor != "bayes" or step < 2 else len(bank.boxes) - 1
            box = tuple(bank.boxes[entry]) if monitor != "least_conservative" else full_box
            rows.append(
                {
                    "interaction_id": INTERACTION,
                    "scenario": SCENARIO,
                    "step": step,
                    "time_s": 0.1 * step,
                    "monitor": monitor,
                    **state,
                    "a_lo_mps2": box[0],
                    "a_hi_mps2": box[1],
                    "w_lo_radps": box[2],
                    "w_hi_radps": box[3],
                    "entry": entry,
                    "entry_a_lo_mps2": box[0],
                    "entry_a_hi_mps2": box[1],
                    "entry_w_lo_radps": box[2],
                    "entry_w_hi_radps": box[3],
                    "inside": monitor == "full" and step == full_breach,
                    "box_miss": monitor == "bayes" and step == 5,
                    "belief": [0.5 / 3] * 6 if monitor == "bayes" else None,
                }
            )
    return pd.DataFrame(rows)


def legend_texts(fig) -> list[str]:
    legends = list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend()]
    return [t.get_text() for legend in legends for t in legend.get_texts()]


def test_the_evaluation_legend_names_every_monitor_and_the_oracle() -> None:
    fig = figures.evaluation_figure(summary_table(["A", "B"]))
    texts = legend_texts(fig)
    assert ORACLE_LABEL in texts
    assert set(texts) == {legend_label(m) for m in MONITORS}
    # the oracle's bars (right panel) stand apart: outlined and hatched, not filled
    violations = fig.axes[1]
    hatched = [p for p in violations.patches if p.get_hatch()]
    assert len(hatched) == 3  # one per scenario and the pooled group


@pytest.mark.parametrize("n_scenarios", [1, 2, 8, 12])
def test_the_evaluation_figure_stays_legible_for_many_scenarios(n_scenarios: int) -> None:
    names = [f"DR_USA_Roundabout_{k:02d}" for k in range(n_scenarios)]
    fig = figures.evaluation_figure(summary_table(names))
    width_px, height_px = fig.get_size_inches() * DPI
    assert width_px <= 2000 and height_px <= 1300
    assert 1.0 <= width_px / height_px <= 3.0  # not a strip
    labels = [t.get_text() for t in fig.axes[1].get_xticklabels()]
    assert labels == [*names, "all scenarios"]


def test_the_entries_figure_labels_its_axes_and_explains_the_ticks() -> None:
    counts = pd.DataFrame(
        {
            "monitor": ["full", "bayes", "bayes", "least_conservative"],
            "entry": [0, 0, 1, 2],
            "n_steps": [10, 6, 4, 10],
        }
    )
    boxes = np.array([[-4.0, 3.0, -0.6, 0.6], [-1.0, 1.0, -0.6, 0.6], [0.0, 1.0, 0.15, 0.6]])
    fig = figures.entry_histogram_figure(counts, boxes)
    ax = fig.axes[0]
    xlabel = ax.get_xlabel()
    assert "bank entry" in xlabel and "m/s^2" in xlabel and "rad/s" in xlabel
    assert "acceleration" in xlabel and "yaw rate" in xlabel
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks[0].startswith("#0 (full)") and "a [-4, 3]" in ticks[0]
    assert all(t.startswith("#") for t in ticks)
    assert ORACLE_LABEL in legend_texts(fig)


def test_each_slice_panel_gives_its_state_and_the_breached_monitor_its_note(bank) -> None:
    steps = one_interaction(bank)
    fig = figures.slice_figure(bank, steps, [0, 3, 5, 7], bank.level)
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.get_title()]
    assert len(panels) == 4
    for ax, step in zip(panels, (0, 3, 5, 7), strict=True):
        row = steps[steps["step"] == step].iloc[0]
        title = ax.get_title()
        assert f"(step {step})" in title
        assert f"psi_rel {row['psi_rel_rad']:.2f} rad" in title
        assert f"vR {row['v_r_mps']:.1f} m/s" in title and f"vH {row['v_h_mps']:.1f} m/s" in title
    notes = ["\n".join(t.get_text() for t in ax.texts) for ax in panels]
    assert "Bayesian = full here" in notes[0]  # the same bank entry: the same set
    assert "full: breached here" in notes[1]
    for note in notes[2:]:
        assert "full: breached at step 3 (0.3 s), not drawn" in note
    texts = legend_texts(fig)
    assert ORACLE_LABEL in texts and "full" in texts and "Bayesian" in texts
    # 2 x 2 panels for four steps, not one long strip
    width_px, height_px = fig.get_size_inches() * DPI
    assert width_px <= 2000 and width_px / height_px < 1.5


def test_the_slice_sets_are_filled_and_the_oracle_an_outline(bank) -> None:
    steps = one_interaction(bank)
    fig = figures.slice_figure(bank, steps, [3], bank.level)
    ax = fig.axes[0]
    oracle = matplotlib.colors.to_rgba(monitor_style("least_conservative")[0])
    filled = [c for c in ax.collections if getattr(c, "filled", False)]
    lines = [c for c in ax.collections if not getattr(c, "filled", True)]
    assert filled and lines
    fill_colours = {tuple(np.round(c.get_facecolor()[0][:3], 3)) for c in filled}
    assert tuple(np.round(oracle[:3], 3)) not in fill_colours
    # the oracle's outline is drawn last, over the filled sets
    assert max(c.get_zorder() for c in lines) > max(c.get_zorder() for c in filled)


def test_the_belief_figure_keeps_one_colour_per_hypothesis_and_says_what_it_shows(bank) -> None:
    steps = one_interaction(bank)
    fig = figures.belief_figure(steps, ROLES, BETAS)
    role_ax, beta_ax, a_ax, _ = fig.axes[:4]
    # stacked areas: equal probabilities stay visible side by side
    assert len(role_ax.collections) == 2 and len(beta_ax.collections) == 3
    hypothesis_colours = [
        matplotlib.colors.to_hex(c.get_facecolor()[0])
        for c in (*role_ax.collections, *beta_ax.collections)
    ]
    monitor_colours = {matplotlib.colors.to_hex(s.colour) for s in monitor_specs()}
    assert len(set(hypothesis_colours)) == 5 and not set(hypothesis_colours) & monitor_colours
    labels = legend_texts(fig)
    assert any(t.startswith("leader") for t in labels)
    assert any(t.startswith("beta = 0.1") for t in labels)
    assert figures.BREACH_LABEL in labels and ORACLE_LABEL in labels
    # monitors whose lines overlap differ in line style
    styles = {(line.get_color(), line.get_linestyle()) for line in a_ax.get_lines()}
    assert len({s for _, s in styles}) >= 2
    title = fig.get_suptitle()
    assert title == interaction_title(INTERACTION, SCENARIO)
    assert "robot car 3, human car 1" in title
    texts = " ".join(ax.get_title() for ax in fig.axes)
    assert "Bayesian" in texts and "bayes " not in texts


def test_the_box_trace_names_the_monitor_and_its_breach(bank) -> None:
    steps = one_interaction(bank)
    fig = figures.box_trace_figure(steps, monitor="full")
    labels = legend_texts(fig)
    assert "full breached (step 3); replay stops" in labels
    assert figures.ORACLE_BOX_LABEL in labels


def test_interaction_titles_read_as_cars_and_recordings() -> None:
    assert interaction_title(INTERACTION, SCENARIO) == (
        "DR_USA_Roundabout_FT: robot car 3, human car 1 (vehicle_tracks_000, case -1)"
    )
    assert interaction_title("B02", "B_merge") == "interaction B02 (B_merge)"
    assert interaction_title("12") == "interaction 12"


def test_hypothesis_colours_are_stable_and_apart() -> None:
    assert role_color("leader", 0) == role_color("leader", 5)
    assert role_color("leader", 0) != role_color("follower", 1)
    assert len(set(beta_colors(3))) == 3 and beta_colors(1) == ["0.4"]


def test_the_simulated_belief_figure_uses_the_same_panels() -> None:
    n = 6
    steps = pd.DataFrame(
        {
            "step": range(n),
            "time_s": np.arange(n) * 0.1,
            "belief": [[1 / 6] * 6] * n,
            "a_lo_mps2": -1.0,
            "a_hi_mps2": 1.0,
            "w_lo_radps": -0.3,
            "w_hi_radps": 0.3,
            "scene": "roundabout",
            "human": "modeled",
        }
    )
    fig = simulate_figures.belief_figure(steps, BETAS)
    assert len(fig.axes[0].collections) == 2 and len(fig.axes[1].collections) == 3
    assert [ax.get_ylabel() for ax in fig.axes[2:4]] == [
        "a_hi - a_lo (m/s^2)",
        "w_hi - w_lo (rad/s)",
    ]
    assert "Bayesian" in fig.get_suptitle()
