"""`bayesbrt run`: a recipe chains the four stages, a rerun skips what is current, a
changed input reruns what depends on it, and bad recipes get one clear message."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.stages.pipeline import PipelineSummary, load_recipe, run_pipeline

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
SMALL_MODEL = (
    "\n[human]\nn_accel_profiles = 8\nn_yaw_rate_profiles = 7\n"
    "n_robot_accel_profiles = 5\nn_robot_steer_profiles = 3\n"
    # one drawn interaction and fewer resamples: the report's figures are not tested here
    "\n[report]\nslice_interactions = 1\nslice_times = 1\nbootstrap_samples = 200\n"
)


def _recipe(tmp_path: Path) -> Path:
    config = tmp_path / "tiny_small.toml"
    config.write_text((REPO / "configs" / "tiny.toml").read_text() + SMALL_MODEL)
    recipe = tmp_path / "recipe.toml"
    recipe.write_text(
        f"""
[pipeline]
out = "{tmp_path / "out"}"
config = "{config}"

[ingest]
paths = ["{{data}}/recorded_trackfiles"]
maps = "{{data}}/maps"

[replay]
n_jobs = 1
limit = 2
"""
    )
    return recipe


@pytest.fixture(scope="module")
def recipe_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _recipe(tmp_path_factory.mktemp("pipeline"))


@pytest.fixture(scope="module")
def built(recipe_file: Path) -> PipelineSummary:
    """The recipe run once (every test below starts from its outputs, in any order)."""
    said: list[str] = []
    dirs = run_pipeline(load_recipe(recipe_file, data=SAMPLE), progress=False, echo=said.append)
    return dirs


def test_run_chains_the_stages_and_a_rerun_skips_what_is_current(
    recipe_file: Path, built: PipelineSummary
) -> None:
    recipe = load_recipe(recipe_file, data=SAMPLE)
    dirs = built
    for stage, outputs in {
        "ingest": ["interactions.parquet", "frames.parquet"],
        "bank": ["manifest.json", "index.parquet"],
        "replay": ["results.parquet", "manifest.json"],
        "report": ["summary.md", "summary.parquet"],
    }.items():
        for name in outputs:
            assert (dirs.folder(stage) / name).exists(), (stage, name)
    again: list[str] = []
    run_pipeline(recipe, progress=False, echo=again.append)
    assert sum("is current" in line for line in again) == 4, again
    # a changed report section reruns the report only
    (dirs.report_dir / "summary.md").unlink()
    third: list[str] = []
    run_pipeline(recipe, progress=False, echo=third.append)
    assert sum("is current" in line for line in third) == 3, third
    assert (dirs.report_dir / "summary.md").exists()


def test_the_cli_runs_a_recipe(recipe_file: Path, built: PipelineSummary) -> None:
    result = CliRunner().invoke(app, ["run", str(recipe_file), "--data", str(SAMPLE), "--quiet"])
    assert result.exit_code == 0, result.output
    assert "summary.md" in result.output
    assert result.output.count("is current") == 4  # after the first run: nothing to redo


@pytest.mark.parametrize(
    ("text", "quoted"),
    [
        ('[pipeline]\nout = "o"\n[ingest]\npaths = ["x"]\n[replay]\nnjobs = 2\n', "replay.njobs"),
        ('[pipeline]\nout = "o"\n[ingest]\npaths = ["x"]\n[extra]\n', "[extra]"),
        ('[pipeline]\nout = "o"\n[ingest]\npaths = []\n', "ingest.paths"),
        ('[pipeline]\nout = "o"\n[ingest]\npaths = ["{data}/r"]\n', "--data"),
        ('[pipeline]\nout = "o"\n[ingest]\npaths = ["x"]\n[replay]\nn_jobs = "2"\n', "n_jobs"),
        ("[pipeline\n", "invalid TOML"),
    ],
)
def test_bad_recipes_get_one_message_naming_the_problem(
    tmp_path: Path, text: str, quoted: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_recipe(path)
    assert quoted in str(err.value) and str(path) in str(err.value)
    result = CliRunner().invoke(app, ["run", str(path)])
    assert result.exit_code == 2 and "Traceback" not in result.output


def test_the_shipped_recipes_are_valid(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # recipes' relative paths are relative to the current folder
    from bayesbrt_cli.config import load_config
    from bayesbrt_cli.stages.sweep import load_sweep

    for name in ("demo", "real", "paper", "dev", "results_dev"):
        recipe = load_recipe(REPO / "pipelines" / f"{name}.toml", data=tmp_path)
        assert recipe.ingest_paths and all(
            str(tmp_path) in str(p) or "data/sample" in str(p) for p in recipe.ingest_paths
        )
        assert recipe.cfg.hash == load_config(recipe.config_path).hash or name == "results_dev"
    # the results' default is the fine lattice on the real.toml grid
    chosen = load_recipe(REPO / "pipelines" / "results_dev.toml", data=tmp_path).cfg
    assert len(chosen.reach.a_h_levels_mps2) == 8 and chosen.reach.n_px == 25
    sweep = load_sweep(REPO / "pipelines" / "sweep_dev.toml", data=tmp_path)
    assert len(sweep.variants) == 9 and sweep.max_box_miss_pct == 5.0
    # the two upper bounds, each for one reason: the recorded route, the centred controls
    assert [v.name for v in sweep.variants if not v.eligible] == [
        "fine_lattice_recorded_route",
        "centred_upper_bound",
    ]
    assert [v.name for v in sweep.variants if not v.online] == ["fine_lattice_recorded_route"]
    assert [v.name for v in sweep.variants if not v.causal] == ["centred_upper_bound"]
    # the chosen default is what results_dev replays: fine_lattice with the map's routes
    assert chosen.human.route_source == "map"


def test_a_new_bank_format_reruns_the_bank_stage(
    recipe_file: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import bayesbrt_cli.formats.bank as bank_format
    import bayesbrt_cli.stages.pipeline as pipeline_stage

    recipe = load_recipe(recipe_file, data=SAMPLE)
    run_pipeline(recipe, progress=False, echo=lambda line: None)  # everything current
    # a new version of the code: every module that names the format sees the new one
    monkeypatch.setattr(bank_format, "VERSION", "bayesbrt-bank/test")
    monkeypatch.setattr(pipeline_stage, "BANK_VERSION", "bayesbrt-bank/test")
    said: list[str] = []
    run_pipeline(recipe, progress=False, echo=said.append)
    assert any("ingest is current" in line for line in said), said
    assert not any("bank is current" in line for line in said), said  # rebuilt, then replayed
    assert not any("replay is current" in line for line in said), said
