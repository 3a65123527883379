"""Hostile config values and recipes: every numeric setting declares its range once and a
value outside it (at the float limits, a huge integer, a bool, a list out of order) is
one ConfigError naming the file, the key, the value and the range; a recipe is checked
whole, data included, before any stage runs, and a bad one writes nothing; simulate
builds no bank under a config nobody named."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bayesbrt_cli.cli import app
from bayesbrt_cli.config import Bounds, Config, config_from_dict, load_config, read_toml
from bayesbrt_cli.errors import ConfigError
from tests.conftest import synthetic_rows, write_csv

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "sample"
TRACKS = SAMPLE / "recorded_trackfiles"
HUGE = int("9" * 400)  # a 400-digit integer: no float holds it


def _sections() -> dict[str, type]:
    return {f.name: type(getattr(Config(), f.name)) for f in dataclasses.fields(Config)}


def _bounded_fields() -> list[tuple[str, str, Bounds]]:
    return [
        (section, f.name, f.metadata["bounds"])
        for section, cls in _sections().items()
        for f in dataclasses.fields(cls)
        if "bounds" in f.metadata
    ]


def _toml_value(value) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return repr(value)


# --------------------------------------------------------------------------- config values


def test_every_numeric_setting_of_every_section_declares_its_range() -> None:
    """One declarative place: each number (or list of numbers) carries Bounds, and every
    default lies within them."""
    for section, cls in _sections().items():
        defaults = cls()
        for f in dataclasses.fields(cls):
            value = getattr(defaults, f.name)
            numeric = (isinstance(value, int | float) and not isinstance(value, bool)) or (
                isinstance(value, tuple) and value and not isinstance(value[0], str)
            )
            # an empty list's default says nothing of its elements: its annotation does
            numeric = numeric or (value == () and "float" in str(f.type))
            assert numeric == ("bounds" in f.metadata), f"{section}.{f.name}"
            if numeric:
                assert f.metadata["bounds"].problem(f"{section}.{f.name}", value) is None


@pytest.mark.parametrize(("section", "key", "bounds"), _bounded_fields())
def test_every_numeric_setting_refuses_infinity_nan_a_huge_integer_and_a_bool(
    section: str, key: str, bounds: Bounds
) -> None:
    for bad in (math.inf, -math.inf, math.nan, HUGE, -HUGE, True, bounds.hi * 10 + 1):
        value = [[bad]] if bounds.nested else [bad] if bounds.many else bad
        with pytest.raises(ConfigError) as info:
            config_from_dict({section: {key: value}}, source="hostile.toml")
        message = str(info.value)
        assert message.startswith("hostile.toml: ") and f"{section}.{key}" in message, message
        assert message.count("\n") == 0
        # a bool, or a float for a count, is refused by its type, before its range
        if not isinstance(bad, bool) and (isinstance(bad, int) or not bounds.integer):
            assert f"(allowed: {bounds.interval()})" in message, message


@pytest.mark.parametrize(
    ("body", "key", "quoted", "allowed"),
    [
        ("[ingest]\nframe_period_s = 1e-300", "ingest.frame_period_s", "1e-300", "[0.001, 10] s"),
        (f"[ingest]\nmin_overlap_s = {HUGE}", "ingest.min_overlap_s", "400 digits", "(0, 3600] s"),
        (f"[reach]\nn_px = {HUGE}", "reach.n_px", "400 digits", "[3, 1,000,000] nodes"),
        (
            "[reach]\na_h_levels_mps2 = [-inf, 0, inf]",
            "reach.a_h_levels_mps2[0]",
            "-inf",
            "[-20, 20] m/s^2",
        ),
        ("[reach]\na_r_lo_mps2 = -inf", "reach.a_r_lo_mps2", "-inf", "[-20, 20] m/s^2"),
        (
            "[reach]\na_h_levels_mps2 = [-1e300, 0, 1e300]",
            "reach.a_h_levels_mps2[0]",
            "-1e+300",
            "[-20, 20] m/s^2",
        ),
        ("[reach]\nv_max_mps = 1e300", "reach.v_max_mps", "1e+300", "(0, 100] m/s"),
        (
            "[ingest]\nsmoothing_window_s = 1e300",
            "ingest.smoothing_window_s",
            "1e+300",
            "(0, 10] s",
        ),
        ("[vehicle]\nlength_m = 1.7e308", "vehicle.length_m", "1.7e+308", "(0, 30] m"),
        ("[vehicle]\nlr_m = 1e308\nlf_m = 1e308", "vehicle.lr_m", "1e+308", "(0, 10] m"),
        ("[human]\nbetas = [0.1, nan]", "human.betas[1]", "nan", "(0, 1,000,000]"),
        (
            f"[human]\nweights = [1, 1, 1, 1, 1, 1, {HUGE}]",
            "human.weights[6]",
            "400 digits",
            "[0, 1,000,000]",
        ),
        ("[simulation]\nseed = -1", "simulation.seed", "-1", "[0, 9,223,372,036,854,775,807]"),
    ],
)
def test_a_config_number_at_the_float_limits_is_one_message_naming_file_key_value_and_range(
    tmp_path: Path, body: str, key: str, quoted: str, allowed: str
) -> None:
    config = tmp_path / "hostile.toml"
    config.write_text(body + "\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(
        app, ["ingest", str(TRACKS / "SAMPLE_Merge"), "--config", str(config), "--out", str(out)]
    )
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.output.count("error:") == 1
    for part in (str(config), key, quoted, f"(allowed: {allowed})"):
        assert part in result.output, (part, result.output)
    assert not out.exists()  # refused before the stage: nothing written


def test_an_integer_beyond_pythons_digit_limit_is_a_config_error_not_a_traceback(
    tmp_path: Path,
) -> None:
    config = tmp_path / "c.toml"
    config.write_text("[reach]\nn_px = " + "9" * 5000 + "\n")
    with pytest.raises(ConfigError, match="invalid TOML in the config file"):
        load_config(config)


@pytest.mark.parametrize(
    ("data", "quoted"),
    [
        ({"reach": {"n_px": True}}, "reach.n_px must be int, got True"),
        ({"reach": {"n_px": 25.0}}, "reach.n_px must be int, got 25.0"),
        ({"human": {"n_circles": HUGE}}, "human.n_circles must be an integer <= 8"),
        ({"reach": {"w_h_levels_radps": [0.6, -0.6]}}, "must be strictly increasing"),
        ({"reach": {"a_h_levels_mps2": [1.0]}}, "must hold at least 2 values"),
        ({"human": {"betas": [1.0, 1.0]}}, "must not repeat a value"),
        ({"reach": {"a_r_lo_mps2": 4.0}}, "must be below reach.a_r_hi_mps2"),
        ({"report": {"bootstrap_seed": False}}, "report.bootstrap_seed must be int, got False"),
    ],
)
def test_integers_refuse_bools_and_huge_values_and_lists_are_checked_element_and_order(
    data: dict, quoted: str
) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source="x.toml")
    assert quoted in str(info.value), str(info.value)


def test_every_shipped_config_preset_and_recipe_still_loads(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bayesbrt_cli.config import overlay
    from bayesbrt_cli.formats import study
    from bayesbrt_cli.stages.pipeline import load_recipe
    from bayesbrt_cli.stages.sweep import load_sweep

    monkeypatch.chdir(REPO)  # recipes' relative paths are relative to the repository
    configs = sorted((REPO / "configs").glob("*.toml"))
    assert len(configs) >= 9
    for path in configs:
        load_config(path)
    for path in sorted((REPO / "configs" / "presets").glob("*.toml")):
        config_from_dict(overlay(Config().to_dict(), read_toml(path)), source=str(path))
    loaded = 0
    for path in sorted((REPO / "pipelines").glob("*.toml")):
        raw = read_toml(path)
        if "sweep" in raw:
            load_sweep(path, data=tmp_path)
        elif "rows" in raw:
            load_config(study.load_recipe(path)["config"])
        else:
            load_recipe(path, data=tmp_path)
        loaded += 1
    assert loaded >= 9


# --------------------------------------------------------------------------- recipes

_RUN = """
[pipeline]
out = "{out}"
config = "{config}"

[ingest]
paths = ["{data}"]
{extra}
"""

_SWEEP = """
[sweep]
out = "{out}"
config = "{config}"

[ingest]
paths = ["{data}"]
{extra}
[[variants]]
name = "fitted"
fit = "leave_one_scenario_out"
"""


@pytest.mark.parametrize(
    ("command", "template", "data", "extra", "key"),
    [
        ("run", _RUN, TRACKS, '[bank]\nbackend = "spark"\n', "bank.backend"),
        ("run", _RUN, TRACKS, '[replay]\nbackend = "spark"\n', "replay.backend"),
        (
            "run",
            _RUN,
            TRACKS,
            '[bank]\nbackend = "dask"\nscheduler = "not a url!!"\n',
            "bank.scheduler",
        ),
        ("run", _RUN, TRACKS, '[replay]\nscheduler = "tcp://h:8786"\n', "replay.scheduler"),
        ("run", _RUN, TRACKS, '[replay]\nmonitors = ["full", "psychic"]\n', "replay.monitors"),
        ("run", _RUN, TRACKS, f"[replay]\nlimit = {HUGE}\n", "replay.limit"),
        ("run", _RUN, TRACKS, "[replay]\nmonitors = []\n", "replay.monitors"),
        ("run", _RUN, TRACKS, "[bank]\nworkers = 0\n", "bank.workers"),
        ("run", _RUN, TRACKS, '[replay]\nscenarios = ["SAMPLE_Nowhere"]\n', "replay.scenarios"),
        ("run", _RUN, TRACKS / "NO_SUCH_FOLDER", "", "ingest.paths"),
        ("run", _RUN, TRACKS, 'maps = "/nonexistent/maps"\n', "ingest.maps"),
        ("sweep", _SWEEP, TRACKS / "SAMPLE_Merge", "", "variants[0].fit"),
        ("sweep", _SWEEP, TRACKS, '[replay]\nscenarios = ["SAMPLE_Merge"]\n', "variants[0].fit"),
        ("sweep", _SWEEP, TRACKS, '[bank]\nbackend = "spark"\n', "bank.backend"),
        ("sweep", _SWEEP, TRACKS, "", "sweep.max_box_miss_pct"),
        ("sweep", _SWEEP, TRACKS, "", "sweep.fit_limit"),
    ],
)
def test_a_bad_recipe_is_refused_whole_before_any_stage_and_writes_nothing(
    tmp_path: Path, command: str, template: str, data: Path, extra: str, key: str
) -> None:
    out = tmp_path / "out"
    text = template.format(out=out, config=REPO / "configs" / "tiny.toml", data=data, extra=extra)
    if key == "sweep.max_box_miss_pct":
        text = text.replace("[ingest]", "max_box_miss_pct = inf\n[ingest]")
    if key == "sweep.fit_limit":
        text = text.replace("[ingest]", f"fit_limit = {HUGE}\n[ingest]")
    recipe = tmp_path / "hostile_recipe.toml"
    recipe.write_text(text)
    result = CliRunner().invoke(app, [command, str(recipe), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.output.count("error:") == 1
    assert str(recipe) in result.output and key in result.output, result.output
    assert not out.exists(), sorted(p.name for p in out.iterdir())


def test_a_leave_one_scenario_out_sweep_whose_data_pairs_one_scenario_stops_before_any_bank(
    tmp_path: Path,
) -> None:
    """Two scenario folders, but one car alone in the second: only the ingest can tell,
    and the sweep stops right after it, before any bank is built."""
    data = tmp_path / "data"
    shutil.copytree(TRACKS / "SAMPLE_Merge", data / "SAMPLE_Merge")
    alone = [row for row in synthetic_rows() if row.startswith("1,")]
    write_csv(data / "SYN_Alone" / "vehicle_tracks_000.csv", alone)
    out = tmp_path / "out"
    recipe = tmp_path / "sweep.toml"
    recipe.write_text(
        _SWEEP.format(out=out, config=REPO / "configs" / "tiny.toml", data=data, extra="")
    )
    result = CliRunner().invoke(app, ["sweep", str(recipe), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "variants[0].fit" in result.output and "the ingest found interactions in 1" in (
        result.output
    )
    assert (out / "ingest").is_dir() and not (out / "banks").exists()


# --------------------------------------------------------------------------- simulate


def test_simulate_with_an_empty_bank_folder_and_no_config_asks_for_one_and_writes_nothing(
    tmp_path: Path,
) -> None:
    out, bank = tmp_path / "sim", tmp_path / "newbank"
    for extra in (["--bank", str(bank)], []):  # a named folder, or the default OUT/bank
        result = CliRunner().invoke(
            app,
            ["simulate", "--scene", "highway", "--human", "noisy", "--out", str(out), *extra],
        )
        assert result.exit_code == 2, result.output
        assert "holds no bank" in result.output and "--config" in result.output
        assert "Traceback" not in result.output and result.output.count("error:") == 1
        assert not out.exists() and not bank.exists()


def test_a_study_recipe_without_a_config_builds_no_bank(tmp_path: Path) -> None:
    out = tmp_path / "study"
    recipe = tmp_path / "study.toml"
    recipe.write_text(
        f'[simulation]\nout = "{out}"\n\n[[rows]]\nscene = "highway"\nhuman = "noisy"\n'
        'monitors = ["full"]\n'
    )
    result = CliRunner().invoke(app, ["simulate", "--recipe", str(recipe), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "holds no bank" in result.output and f"config in {recipe}" in result.output
    assert not out.exists()


def test_a_study_recipe_with_a_huge_interaction_count_is_refused_before_anything(
    tmp_path: Path,
) -> None:
    out = tmp_path / "study"
    recipe = tmp_path / "study.toml"
    recipe.write_text(
        f'[simulation]\nout = "{out}"\nconfig = "{REPO / "configs" / "tiny.toml"}"\n'
        f'interactions = {HUGE}\n\n[[rows]]\nscene = "highway"\nhuman = "noisy"\n'
        'monitors = ["full"]\n'
    )
    result = CliRunner().invoke(app, ["simulate", "--recipe", str(recipe), "--quiet"])
    assert result.exit_code == 2, result.output
    assert "simulation.interactions must be an integer <= 100,000" in result.output
    assert "(allowed: [1, 100,000] interactions)" in result.output and not out.exists()
