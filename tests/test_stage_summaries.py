"""Every stage returns a frozen summary (a dataclass that refuses assignment), on the
smallest inputs the stages' own tests use."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from bayesbrt_cli.config import config_from_dict, load_config
from bayesbrt_cli.stages.build_bank import build_bank
from bayesbrt_cli.stages.fit_reward import FitSummary, LogLikelihoods, fit_reward
from bayesbrt_cli.stages.ingest import ingest
from bayesbrt_cli.stages.pipeline import PipelineSummary, load_recipe, run_pipeline
from bayesbrt_cli.stages.simulate import SimulateSummary, StudySummary, run_study, simulate
from bayesbrt_cli.stages.sweep import SweepSummary, load_sweep, run_sweep

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
TINY = REPO / "configs" / "tiny.toml"
SMALL_MODEL = (
    "\n[human]\nn_accel_profiles = 8\nn_yaw_rate_profiles = 7\n"
    "n_robot_accel_profiles = 5\nn_robot_steer_profiles = 3\n"
    "\n[report]\nslice_interactions = 1\nslice_times = 1\nbootstrap_samples = 200\n"
)


def _frozen(summary, cls) -> None:
    assert isinstance(summary, cls) and dataclasses.is_dataclass(summary)
    first = dataclasses.fields(summary)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(summary, first, None)


@pytest.fixture(scope="module")
def small_config(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("summaries") / "tiny_small.toml"
    path.write_text(TINY.read_text() + SMALL_MODEL)
    return path


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory):
    """The tiny grid with the study's human model and a short interaction (test_simulate's)."""
    data = tomllib.loads((REPO / "configs" / "simulation.toml").read_text())
    data["reach"] = {**tomllib.loads(TINY.read_text())["reach"], "level_target_floor_m": 0.5}
    data["simulation"] = {**data.get("simulation", {}), "duration_s": 0.5}
    data["simulation"]["figure_interactions"] = 1
    cfg = config_from_dict(data)
    folder = tmp_path_factory.mktemp("summaries_bank") / "bank"
    build_bank(cfg, folder, progress=False)
    return cfg, folder


def test_simulate_returns_a_frozen_summary_of_read_only_rows(study, tmp_path: Path) -> None:
    cfg, bank = study
    summary = simulate("highway", "modeled", ["full"], tmp_path, cfg, bank, n=1, progress=False)
    _frozen(summary, SimulateSummary)
    assert [r["monitor"] for r in summary.rows] == ["full"]
    with pytest.raises(TypeError):
        summary.rows[0]["monitor"] = "bayes"  # type: ignore[index]
    assert summary.summary_parquet.exists() and summary.summary_md.exists()


def test_a_study_recipe_returns_a_frozen_summary(study, tmp_path: Path) -> None:
    cfg, bank = study
    config = tmp_path / "sim.toml"
    # the study's config with the tiny grid, as one file
    recipe = tmp_path / "study.toml"
    recipe.write_text(
        f'[simulation]\nout = "{tmp_path / "out"}"\nbank = "{bank}"\ninteractions = 1\n'
        f'config = "{config}"\n[[rows]]\nscene = "highway"\nhuman = "modeled"\n'
        'monitors = ["full"]\n'
    )
    config.write_text(_toml(cfg.to_dict()))
    summary = run_study(recipe, progress=False)
    _frozen(summary, StudySummary)
    assert [r["monitor"] for r in summary.rows] == ["full"]
    assert summary.tables_md.exists() and all(p.exists() for p in summary.written)


def _toml(sections: dict) -> str:
    """A config's dict as TOML (its values are numbers, strings, booleans and lists)."""
    import json

    lines = []
    for name, values in sections.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in values.items() if v is not None]
    return "\n".join(lines) + "\n"


def test_fit_reward_returns_a_frozen_summary(small_config: Path, tmp_path: Path) -> None:
    cfg = load_config(small_config)
    ingest([SAMPLE / "recorded_trackfiles"], tmp_path / "i", cfg, SAMPLE / "maps", progress=False)
    summary = fit_reward(tmp_path / "i", tmp_path / "w.toml", cfg, limit=2, progress=False)
    _frozen(summary, FitSummary)
    _frozen(summary.heldout, LogLikelihoods)
    assert summary.weights_toml == tmp_path / "w.toml" and summary.report_json.exists()
    assert len(summary.fitted_weights) == len(summary.features)


def test_run_and_sweep_return_frozen_summaries(small_config: Path, tmp_path: Path) -> None:
    recipe = tmp_path / "run.toml"
    recipe.write_text(
        f'[pipeline]\nout = "{tmp_path / "run"}"\nconfig = "{small_config}"\n'
        f'[ingest]\npaths = ["{SAMPLE / "recorded_trackfiles"}"]\nmaps = "{SAMPLE / "maps"}"\n'
        "[replay]\nlimit = 1\n"
    )
    ran = run_pipeline(load_recipe(recipe), progress=False, echo=lambda line: None)
    _frozen(ran, PipelineSummary)
    assert ran.folder("report") == ran.report_dir == tmp_path / "run" / "report"
    assert ran.report_html is None
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        f'[sweep]\nout = "{tmp_path / "sweep"}"\nconfig = "{small_config}"\n'
        f'[ingest]\npaths = ["{SAMPLE / "recorded_trackfiles"}"]\nmaps = "{SAMPLE / "maps"}"\n'
        '[replay]\nlimit = 1\n[[variants]]\nname = "base"\n'
    )
    swept = run_sweep(load_sweep(sweep), progress=False, echo=lambda line: None)
    _frozen(swept, SweepSummary)
    assert swept.sweep_parquet.exists() and swept.tradeoff_png.exists()
