"""The closed loop on a sub-horizon bank: each model monitor asks for one box per
sub-horizon of look-ahead and the loop reads the bank's schedule around them; a bank of
other sub-horizons is refused; the study's sub-horizon and +5 m/s^2 recipes load."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bayesbrt_cli.adapters import cached_human_model, horizon_steps
from bayesbrt_cli.cli import app
from bayesbrt_cli.config import config_from_dict, load_config
from bayesbrt_cli.errors import BankError, ConfigError
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.study import load_recipe, recipe_config
from bayesbrt_cli.human.game import Frame, human_candidates, sub_horizon_steps
from bayesbrt_cli.simulate import human_type, make_scene, run_interaction
from bayesbrt_cli.simulate.loop import check_bank_sub_horizons, scene_model
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stages.simulate import simulate

REPO = Path(__file__).resolve().parents[1]
# tiny's lattice on [0, 0.5] s of look-ahead, the full box only on [0.5, 1] s: 9 schedules
SUB2 = {
    "sub_horizons_s": [0.5],
    "far_a_h_levels_mps2": [[-4.0, 3.0]],
    "far_w_h_levels_radps": [[-0.6, 0.6]],
}


def _config(reach: dict | None = None, human: dict | None = None):
    """The tiny grid with the study's human model (configs/simulation.toml), 1.5 s
    interactions (15 steps; the tiny horizon is 1 s, so the belief updates from step 10),
    ``reach`` and ``human`` overriding."""
    data = tomllib.loads((REPO / "configs" / "simulation.toml").read_text())
    data["reach"] = {
        **tomllib.loads((REPO / "configs" / "tiny.toml").read_text())["reach"],
        "level_target_floor_m": 0.5,
        **(reach or {}),
    }
    data["human"] = {**data["human"], **(human or {})}
    data["simulation"] = {**data["simulation"], "duration_s": 1.5}
    return config_from_dict(data)


@pytest.fixture(scope="module")
def sub2(tmp_path_factory):
    """A J = 2 bank and its config; the model monitors keep only their most likely
    candidate (the cumulative rule at a mass of 1e-9), so that each step's boxes are one
    candidate's bounds inside each sub-horizon and can be found in the choice set."""
    cfg = _config(SUB2, {"prune_rule": "cumulative", "cumulative_mass": 1e-9})
    folder = tmp_path_factory.mktemp("simsub2") / "bank"
    build_bank(cfg, folder, progress=False)
    return cfg, load_bank(folder, cfg)


def _write_config(path: Path, reach: dict) -> Path:
    data = tomllib.loads((REPO / "configs" / "simulation.toml").read_text())
    data["reach"] = {**tomllib.loads((REPO / "configs" / "tiny.toml").read_text())["reach"]}
    data["reach"].update(reach)
    lines = []
    for section, values in data.items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in values.items()]
        lines.append("")
    path.write_text("\n".join(lines).replace("True", "true").replace("False", "false"))
    return path


# ----------------------------------------------------------------------------- the loop


def test_a_loop_on_a_two_sub_horizon_bank_reads_the_schedule_of_each_sub_horizons_box(
    sub2,
) -> None:
    cfg, bank = sub2
    scene = make_scene("highway", cfg.simulation, 0)
    r = run_interaction(scene, human_type("unmodeled", cfg.simulation), "bayes", bank, cfg, (0, 1))
    n = len(r.values)
    assert r.sub_boxes.shape == (n, 2, 4) and r.boxes.shape == (n, 4)
    assert np.all(r.n_kept == 1)  # the most likely candidate only

    # each step's entry is the bank's schedule around the two boxes, each rounded outward
    np.testing.assert_array_equal(r.entries, bank.lookup_many(r.sub_boxes))
    schedules = bank.schedules[r.entries]  # (n, 2, 4)
    assert np.all(schedules[..., [0, 2]] <= r.sub_boxes[..., [0, 2]] + 1e-9)
    assert np.all(schedules[..., [1, 3]] >= r.sub_boxes[..., [1, 3]] - 1e-9)
    np.testing.assert_array_equal(schedules[:, 1], np.tile(cfg.reach.full_box, (n, 1)))

    # each step's two boxes are one candidate's min/max inside each sub-horizon (the
    # unmodeled driver's choice set is anchored at its constant control)
    model = scene_model(cfg, scene)
    dt = cfg.ingest.frame_period_s
    horizon = horizon_steps(cfg, dt)
    frame = Frame(*([np.zeros(2, np.float32)] * len(Frame._fields)))
    frame = frame._replace(human_control=np.asarray(r.human_controls[0], np.float32))
    u = np.asarray(human_candidates(frame, model, horizon), np.float64)  # (K, H, 2)
    steps = sub_horizon_steps([0.0, 0.5, cfg.reach.horizon_s], horizon, dt)
    assert steps == ((0, 5), (5, horizon - 1))
    bounds = np.stack(
        [
            np.stack([c[..., 0].min(1), c[..., 0].max(1), c[..., 1].min(1), c[..., 1].max(1)], 1)
            for c in (u[:, lo : hi + 1] for lo, hi in steps)
        ],
        axis=1,
    )  # (K, 2, 4)
    for i in range(n):
        match = np.all(np.abs(bounds - r.sub_boxes[i]) < 1e-6, axis=(1, 2))
        assert match.any(), (i, r.sub_boxes[i])
    # on some steps that candidate varies over the horizon: the near box is not the box
    # over T, which is the hull of the two
    assert np.any(np.abs(r.sub_boxes[:, 0] - r.boxes).max(axis=1) > 1e-3)
    np.testing.assert_array_equal(r.boxes[:, [0, 2]], r.sub_boxes[..., [0, 2]].min(axis=1))
    np.testing.assert_array_equal(r.boxes[:, [1, 3]], r.sub_boxes[..., [1, 3]].max(axis=1))


def test_the_full_monitor_on_a_two_sub_horizon_bank_reads_the_full_box_on_both(sub2) -> None:
    cfg, bank = sub2
    scene = make_scene("roundabout", cfg.simulation, 1)
    r = run_interaction(scene, human_type("modeled", cfg.simulation), "full", bank, cfg, (0, 2))
    full = np.asarray(cfg.reach.full_box)
    np.testing.assert_array_equal(r.sub_boxes, np.broadcast_to(full, r.sub_boxes.shape))
    assert set(r.entries.tolist()) == {bank.lookup(full)}


def test_a_one_sub_horizon_loop_keeps_its_box_as_its_only_sub_horizon(tmp_path: Path) -> None:
    """J = 1 runs today's program (tests/test_simulate.py, unchanged, checks its runs); its
    boxes per sub-horizon are its boxes."""
    cfg = _config()
    build_bank(cfg, tmp_path / "bank", progress=False)
    bank = load_bank(tmp_path / "bank", cfg)
    scene = make_scene("highway", cfg.simulation, 0)
    r = run_interaction(scene, human_type("modeled", cfg.simulation), "bayes", bank, cfg, (0, 3))
    np.testing.assert_array_equal(r.sub_boxes, r.boxes[:, None])
    np.testing.assert_array_equal(r.entries, bank.lookup_many(r.boxes))
    # the same bank read by a config that splits the horizon is refused
    split = _config(SUB2)
    with pytest.raises(BankError, match=r"sub-horizons \[0, 1\] s differ .* \[0, 0.5, 1\] s"):
        run_interaction(scene, human_type("modeled", split.simulation), "bayes", bank, split, (0,))


# ----------------------------------------------------------------------------- refusals


@pytest.mark.parametrize(
    ("reach", "theirs"),
    [({}, r"\[0, 2\]"), ({"sub_horizons_s": [0.3]}, r"\[0, 0.3, 1\]")],
    ids=["one sub-horizon", "another split"],
)
def test_a_bank_of_other_sub_horizons_is_refused_before_the_loop_runs(sub2, reach, theirs) -> None:
    _, bank = sub2
    cfg = _config({**SUB2, **reach} if reach else None)
    scene = make_scene("highway", cfg.simulation, 0)
    with pytest.raises(BankError, match=rf"\[0, 0.5, 1\] s differ from the monitors' {theirs} s"):
        run_interaction(scene, human_type("modeled", cfg.simulation), "bayes", bank, cfg, (0,))


def test_the_sub_horizon_check_passes_equal_splits_and_plain_banks() -> None:
    class Plain:  # a bank object of before sub-horizons: no sub_horizons_s at all
        folder = "old"

    class Split:
        folder = "split"
        sub_horizons_s = np.array([0.0, 0.5, 1.0])

    assert check_bank_sub_horizons(Plain(), [0.0, 2.0]) == 1
    assert check_bank_sub_horizons(Split(), np.array([0.0, 0.5, 1.0]) + 1e-12) == 2
    with pytest.raises(BankError, match="split: the bank's sub-horizons"):
        check_bank_sub_horizons(Split(), [0.0, 1.0])


def test_simulate_with_a_bank_of_other_sub_horizons_is_one_message_and_exit_2(
    sub2, tmp_path: Path
) -> None:
    _, bank = sub2
    config = _write_config(tmp_path / "plain.toml", {"level_target_floor_m": 0.5})
    result = CliRunner().invoke(
        app,
        [
            "simulate", "--scene", "highway", "--human", "modeled", "--monitors", "full",
            "--out", str(tmp_path / "sim"), "--config", str(config), "--bank", str(bank.folder),
            "--n", "1", "--quiet",
        ],
    )  # fmt: skip
    assert result.exit_code == 2, result.output
    assert "sub_horizons_s" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "sim" / "rows").exists()


def test_the_stage_writes_a_two_sub_horizon_row(sub2, tmp_path: Path) -> None:
    cfg, bank = sub2
    summary = simulate(
        "highway", "unmodeled", ["bayes"], tmp_path, cfg, bank.folder, n=1, progress=False
    )
    assert [r["interactions"] for r in summary.rows] == [1]
    assert (tmp_path / "rows" / "highway__unmodeled__bayes.parquet").exists()


# ----------------------------------------------------------------------------- recipes


def test_the_sub_horizon_recipe_is_the_main_study_plus_the_preset(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    path = REPO / "pipelines" / "simulation_subhorizon.toml"
    recipe, main = load_recipe(path), load_recipe(REPO / "pipelines" / "simulation.toml")
    cfg = recipe_config(recipe, path)
    assert recipe["presets"] == ["configs/presets/sub2_near05.toml"]
    assert recipe["bank"] == "out/simulation_subhorizon/bank" and recipe["rows"] == main["rows"]
    assert cfg.reach.sub_horizons_s == (0.5,)
    assert cfg.reach.far_a_h_levels_mps2 == ((-4.0, 3.0),)
    base = load_config(main["config"]).to_dict()
    ours = cfg.to_dict()
    for key in ("sub_horizons_s", "far_a_h_levels_mps2", "far_w_h_levels_radps"):
        ours["reach"].pop(key)
    assert ours == base  # nothing else changed


def test_the_accel5_recipe_changes_only_the_humans_top_acceleration(monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    path = REPO / "pipelines" / "simulation_accel5.toml"
    recipe, main = load_recipe(path), load_recipe(REPO / "pipelines" / "simulation.toml")
    cfg, base = (
        recipe_config(recipe, path),
        recipe_config(main, REPO / "pipelines" / "simulation.toml"),
    )
    assert recipe["bank"] == "out/simulation_accel5/bank" and recipe["rows"] == main["rows"]
    assert cfg.reach.full_box == (-4.0, 5.0, -0.6, 0.6) and base.reach.full_box[1] == 3.0
    ours, theirs = cfg.to_dict(), base.to_dict()
    assert ours["reach"].pop("a_h_levels_mps2")[:8] == theirs["reach"].pop("a_h_levels_mps2")
    assert ours == theirs  # the one change
    # the simulated human's choice set (the game's) now reaches +5 m/s^2
    dt = cfg.ingest.frame_period_s
    for c, top in ((cfg, 5.0), (base, 3.0)):
        model = cached_human_model(c, dt)
        frame = Frame(*([np.zeros(2, np.float32)] * len(Frame._fields)))
        u = np.asarray(human_candidates(frame, model, horizon_steps(c, dt)))
        assert u[..., 0].max() == pytest.approx(top)


def test_a_recipes_missing_preset_is_one_config_error_naming_the_recipe(tmp_path: Path) -> None:
    recipe = tmp_path / "r.toml"
    recipe.write_text(
        '[simulation]\nconfig = "configs/tiny.toml"\npresets = ["nowhere.toml"]\n'
        '[[rows]]\nscene = "highway"\nhuman = "modeled"\nmonitors = ["full"]\n'
    )
    with pytest.raises(ConfigError, match=r"r\.toml: simulation\.presets: .*nowhere\.toml"):
        recipe_config(load_recipe(recipe), recipe)
    recipe.write_text(recipe.read_text().replace('["nowhere.toml"]', '"one.toml"'))
    with pytest.raises(ConfigError, match="presets"):
        load_recipe(recipe)
