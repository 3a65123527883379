"""Adding a monitor is one registration: two toy monitors, registered at run time through
``vocab.register_monitor`` with no edit of the package, go through the config, replay and
report on generated data (the embedded sample, the tiny bank) and get their rows, columns
and figures like the built-in ones.

- ``leader_only``: a belief variant, the belief over the leader row only at its own two
  rationality levels.
- ``narrow_box``: a fixed narrow box (``MonitorKind.BOXES``), the same at every step.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from bayesbrt_cli.config import config_from_dict, load_config, overlay
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.figure_style import drawing_order, monitor_style
from bayesbrt_cli.simulate.loop import closed_loop_monitors
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.replay import replay
from bayesbrt_cli.stages.report import report
from bayesbrt_cli.vocab import (
    MONITORS,
    GameRow,
    MonitorKind,
    MonitorSpec,
    monitor_names,
    monitor_spec,
    register_monitor,
    unregister_monitor,
)

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
TINY = REPO / "configs" / "tiny.toml"

NARROW_BOX = (-0.5, 0.5, -0.05, 0.05)  # m/s^2, rad/s: inside tiny's full box
TOY_BETAS = (1.0, 20.0)


def narrow_boxes(traj, frames, boundaries_s, settings) -> np.ndarray:
    """(S, J, 4) the same narrow box at every step and sub-horizon."""
    return np.broadcast_to(np.asarray(NARROW_BOX), (len(frames), len(boundaries_s) - 1, 4))


TOYS = (
    MonitorSpec(
        "leader_only",
        MonitorKind.BELIEF,
        "leader only",
        "#8c564b",
        rows=(GameRow.LEADER,),
        betas=TOY_BETAS,
    ),
    MonitorSpec("narrow_box", MonitorKind.BOXES, "narrow box", "#17becf", boxes=narrow_boxes),
)
TOY_NAMES = tuple(s.name for s in TOYS)


@pytest.fixture(scope="module")
def toys():
    """The toy monitors, registered for this module only (the registry is the process's)."""
    for spec in TOYS:
        register_monitor(spec)
    yield TOYS
    for spec in TOYS:
        unregister_monitor(spec.name)


@pytest.fixture(scope="module")
def cfg(toys):
    """tiny.toml with small choice sets, replaying the toys beside full, bayes and the
    oracle: read from a config's tables, as a TOML file gives them."""
    tiny = load_config(TINY)
    human = {
        "n_accel_profiles": 8,
        "n_yaw_rate_profiles": 7,
        "n_robot_accel_profiles": 5,
        "n_robot_steer_profiles": 3,
    }
    monitors = ["full", "bayes", *TOY_NAMES, "least_conservative"]
    return config_from_dict(
        overlay(tiny.to_dict(), {"human": human, "replay": {"monitors": monitors}}), "toy"
    )


@pytest.fixture(scope="module")
def replayed(tmp_path_factory: pytest.TempPathFactory, cfg, tiny_bank_dir: Path) -> Path:
    root = tmp_path_factory.mktemp("extend_monitor")
    ingest(
        [SAMPLE / "recorded_trackfiles"], root / "ingest", cfg, maps_dir=SAMPLE / "maps",
        progress=False,
    )  # fmt: skip
    replay(root / "ingest", tiny_bank_dir, root / "replay", cfg, progress=False)
    return root / "replay"


def test_the_registry_holds_the_toys_after_the_built_in_monitors(toys) -> None:
    assert monitor_names()[: len(MONITORS)] == MONITORS
    assert monitor_names()[len(MONITORS) :] == TOY_NAMES
    assert monitor_names(MonitorKind.BELIEF)[-1] == "leader_only"
    assert monitor_style("narrow_box") == ("#17becf", "narrow box")
    assert drawing_order(["narrow_box", "full", "gone"]) == ["full", "narrow_box"]
    # a belief monitor runs in the closed loop; one computed from a recording does not
    assert "leader_only" in closed_loop_monitors() and "narrow_box" not in closed_loop_monitors()
    assert not monitor_spec("narrow_box").oracle and monitor_spec("least_conservative").oracle


def test_registration_refuses_a_taken_name_and_a_built_in_one(toys) -> None:
    with pytest.raises(ValueError, match="registered already"):
        register_monitor(TOYS[0])
    with pytest.raises(ValueError, match="built in"):
        register_monitor(dataclasses.replace(monitor_spec("bayes"), label="x"), replace=True)
    with pytest.raises(ValueError, match="built in"):
        unregister_monitor("bayes")
    with pytest.raises(ValueError, match="rows"):
        MonitorSpec("bad", MonitorKind.BELIEF, "bad", "#000000", rows=("pedestrian",))
    with pytest.raises(ValueError, match="colour"):
        MonitorSpec("bad", MonitorKind.FULL, "bad", "tab:red")


def test_config_validation_accepts_registered_names_only(cfg) -> None:
    assert cfg.replay.monitors == ("full", "bayes", *TOY_NAMES, "least_conservative")
    with pytest.raises(ConfigError, match="replay.monitors must be distinct names"):
        config_from_dict({"replay": {"monitors": ["full", "not_registered"]}})


def test_replay_writes_the_toys_rows_with_sensible_values(replayed: Path, cfg) -> None:
    results = pd.read_parquet(replayed / "results.parquet")
    steps = pd.read_parquet(replayed / "steps")
    assert len(results) > 0
    per_monitor = results.groupby("monitor")["interaction_id"].nunique()
    assert set(per_monitor.index) == set(cfg.replay.monitors)
    assert per_monitor.nunique() == 1  # every monitor on every replayed interaction
    full_box = np.asarray(cfg.reach.full_box)
    box_columns = ["a_lo_mps2", "a_hi_mps2", "w_lo_radps", "w_hi_radps"]

    narrow = steps[steps["monitor"] == "narrow_box"]
    assert len(narrow) and np.allclose(narrow[box_columns].to_numpy(), NARROW_BOX)
    assert narrow["belief"].isna().all() and narrow["n_candidates_kept"].isna().all()
    # its bank entry is the box rounded outward: it holds the box, inside the full box
    entry = narrow[[f"entry_{c}" for c in box_columns]].to_numpy()
    assert (entry[:, [0, 2]] <= np.asarray(NARROW_BOX)[[0, 2]] + 1e-9).all()
    assert (entry[:, [1, 3]] >= np.asarray(NARROW_BOX)[[1, 3]] - 1e-9).all()
    # a narrower box, a smaller BRT: its area never exceeds full's at the same step
    keys = ["interaction_id", "step"]
    both = narrow.merge(steps[steps["monitor"] == "full"], on=keys, suffixes=("", "_full"))
    assert len(both) and (both["area_m2"] <= both["area_m2_full"] + 1e-9).all()

    leader = steps[steps["monitor"] == "leader_only"]
    assert len(leader)
    beliefs = np.stack(leader["belief"].to_numpy())
    assert beliefs.shape == (len(leader), len(TOY_BETAS))  # one row x two betas
    assert np.allclose(beliefs.sum(axis=1), 1.0, atol=1e-5)
    assert (leader["n_candidates_kept"] >= 1).all()
    boxes = leader[box_columns].to_numpy()
    assert (boxes[:, 0] <= boxes[:, 1]).all() and (boxes[:, 2] <= boxes[:, 3]).all()
    assert (boxes[:, [0, 2]] >= full_box[[0, 2]] - 1e-9).all()
    assert (boxes[:, [1, 3]] <= full_box[[1, 3]] + 1e-9).all()

    shard = next((replayed / "steps").iterdir())
    labels = json.loads(pq.read_schema(shard).metadata[b"belief_labels"])
    assert labels["leader_only"] == ["leader/beta=1", "leader/beta=20"]
    manifest = json.loads((replayed / "manifest.json").read_text())
    assert manifest["monitors"] == list(cfg.replay.monitors)


def test_report_summarises_and_draws_the_toys(replayed: Path, tmp_path: Path) -> None:
    out = report(replayed, tmp_path / "report", progress=False)
    summary = pd.read_parquet(out.summary_parquet)
    pooled = summary[summary["scenario"] == "all"].set_index("monitor")
    for name in TOY_NAMES:
        assert name in pooled.index
        row = pooled.loc[name]
        assert row["n_interactions"] > 0
        assert 0 <= row["violation_pct"] <= 100
        assert 0 <= row["box_miss_pct"] <= 100
    # the narrow box's BRT is never larger than full's: never more over-conservative
    assert (
        pooled.loc["narrow_box", "mean_overconservatism_pct"]
        <= pooled.loc["full", "mean_overconservatism_pct"] + 1e-9
    )
    # the registry's order: after the built-in monitors in every table
    order = list(summary[summary["scenario"] == "all"]["monitor"])
    assert order.index("narrow_box") > order.index("bayes")
    text = Path(out.summary_md).read_text()
    assert "| all | leader_only |" in text and "| all | narrow_box |" in text
