"""Configuration: defaults, the written-out default file, validation and hashing."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest

from bayesbrt_cli.config import Config, IngestConfig, config_from_dict, load_config
from bayesbrt_cli.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def test_the_default_config_file_equals_the_built_in_defaults() -> None:
    assert load_config(REPO / "configs" / "default.toml") == Config()


def test_the_hash_changes_with_any_value_and_only_with_the_sections_asked_for() -> None:
    base = Config()
    other = dataclasses.replace(base, ingest=dataclasses.replace(base.ingest, min_overlap_s=5.0))
    assert base.hash != other.hash
    assert base.section_hash("vehicle") == other.section_hash("vehicle")
    assert base.section_hash("ingest") != other.section_hash("ingest")
    assert Config().hash == base.hash  # deterministic


@pytest.mark.parametrize(
    ("data", "quoted"),
    [
        ({"ingest": {"min_overlap_s": 0}}, "0"),
        ({"ingest": {"smoothing_polyorder": 9}}, "9"),
        ({"ingest": {"smoothing_window_s": 0.1}}, "1 frames"),
        ({"ingest": {"pair_rule": "x"}}, "'x'"),
        ({"ingest": {"min_overlap_s": "4"}}, "'4'"),
        ({"vehicle": {"max_steer_rad": 2.0}}, "2.0"),
        ({"vehicle": {"wheelbase": 2.0}}, "wheelbase"),
        ({"grid": {}}, "[grid]"),
        ({"reach": {"level_field_ring_m": -1.0}}, "-1.0"),
        ({"reach": {"level_field_ring_m": True}}, "True"),
        ({"reach": {"level_field_bin_coverage": 0.999}}, "0.999"),
        ({"reach": {"level_target_floor_m": -0.5}}, "-0.5"),
        ({"reach": {"level_target_floor_m": 0.5, "level_field_ring_m": 0.0}}, "level field"),
        ({"simulation": {"planner_safety_margin_m": "0"}}, "'0'"),
        ({"reach": {"reference_pxy_factor": 5}}, "5"),
        ({"reach": {"reference_pxy_factor": True}}, "True"),
        ({"simulation": {"filter_lookahead": "yes"}}, "'yes'"),
    ],
)
def test_bad_values_are_config_errors_that_quote_them(data: dict, quoted: str) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data, source="x.toml")
    assert quoted in str(info.value) and "x.toml" in str(info.value)


def test_integers_are_accepted_for_float_settings() -> None:
    cfg = config_from_dict({"ingest": {"min_overlap_s": 5}})
    assert cfg.ingest.min_overlap_s == 5.0 and isinstance(cfg.ingest.min_overlap_s, float)


def test_the_smoothing_window_is_an_odd_number_of_frames() -> None:
    assert IngestConfig().smoothing_window_frames == 11
    assert IngestConfig(smoothing_window_s=1.2).smoothing_window_frames == 13


def test_the_config_knows_the_same_schemes_and_integrators_as_the_solver() -> None:
    # both read vocab.py, so that loading a config does not import JAX
    from bayesbrt_cli.config import ReachConfig
    from bayesbrt_cli.vocab import Integrator, Scheme

    for scheme in Scheme:
        assert ReachConfig(scheme=str(scheme)).scheme is scheme
    for integrator in Integrator:
        assert ReachConfig(integrator=str(integrator)).integrator is integrator


def test_a_choice_is_parsed_into_its_member_and_written_as_its_string() -> None:

    from bayesbrt_cli.config import config_from_dict
    from bayesbrt_cli.vocab import Mixing, Role, Scheme

    cfg = config_from_dict(
        {
            "reach": {"scheme": "weno5"},
            "human": {"mixing": "previous"},
            "simulation": {"human_role": "leader"},
        }
    )
    assert cfg.reach.scheme is Scheme.WENO5 and cfg.human.mixing is Mixing.PREVIOUS
    assert cfg.simulation.human_role is Role.LEADER
    as_dict = cfg.to_dict()
    assert type(as_dict["reach"]["scheme"]) is str and as_dict["reach"]["scheme"] == "weno5"
    assert all(type(f) is str for f in as_dict["human"]["features"])
    assert "<" not in repr(as_dict)  # no member left in the serialized form
    assert config_from_dict(as_dict).hash == cfg.hash


def test_the_paper_preset_has_the_shape_the_method_asks_for() -> None:
    """configs/paper.toml: px, py in [-20, 20] m, speeds [0, 14] m/s, at least
    41 x 41 x 24 x 12 x 12 nodes, at least 200 boxes whose levels span the full human box
    a in [-4, 3] m/s^2, w in [-0.6, 0.6] rad/s; stored compactly."""
    from bayesbrt_cli.reach.query import lattice_boxes

    r = load_config(REPO / "configs" / "paper.toml").reach
    assert (r.px_half_extent_m, r.py_half_extent_m, r.v_max_mps) == (20.0, 20.0, 14.0)
    assert min(r.n_px, r.n_py) >= 41 and r.n_psi >= 24 and r.n_v >= 12
    boxes = lattice_boxes(r.a_h_levels_mps2, r.w_h_levels_radps)
    assert len(boxes) >= 200
    assert tuple(boxes[0]) == (-4.0, 3.0, -0.6, 0.6)
    assert r.storage == "uint8" and r.mirror_entries


def test_a_reference_refined_in_px_py_is_part_of_a_banks_identity_only_when_set() -> None:
    from bayesbrt_cli.formats.bank import bank_config_hash

    base = config_from_dict({})
    assert bank_config_hash(config_from_dict({"reach": {"reference_pxy_factor": 1}})) == (
        bank_config_hash(base)
    )  # a bank built before the setting existed keeps its identity
    assert bank_config_hash(config_from_dict({"reach": {"reference_pxy_factor": 2}})) != (
        bank_config_hash(base)
    )


def test_every_refusal_names_the_differing_settings_one_way() -> None:
    from bayesbrt_cli.config import config_differences

    stored = {"reach": {"n_px": 25, "a_h_levels_mps2": [-4.0, 3.0]}, "vehicle": {"width_m": 1.8}}
    current = {
        "reach": {"n_px": 41, "a_h_levels_mps2": (-4.0, 3.0), "storage": "float16"},
        "vehicle": {"width_m": 1.8},
    }
    # a tuple and the list JSON gave back are equal; a key the output predates is listed
    assert config_differences(stored, current) == [
        "reach.n_px (25 there, 41 here)",
        "reach.storage (None there, 'float16' here)",
    ]
    # ... unless it is at its default
    defaults = {"reach": {"storage": "float16"}}
    assert config_differences(stored, current, defaults) == ["reach.n_px (25 there, 41 here)"]
    assert config_differences(current, current) == []


def test_every_made_under_another_config_refusal_is_one_error_with_one_wording() -> None:
    """The bank folder, the ingest output and the report's --config refuse an input made
    under another config with OtherConfigError (exit 2) and the same sentence."""
    import ast

    from bayesbrt_cli.errors import EXIT_USAGE, OtherConfigError

    err = OtherConfigError(
        "out/bank", "holds a bank built", ["reach.n_px (25 there, 41 here)"], "remove it"
    )
    assert str(err) == (
        "out/bank: holds a bank built under another config; differing: "
        "reach.n_px (25 there, 41 here); remove it"
    )
    assert err.exit_code == EXIT_USAGE and err.differences == ["reach.n_px (25 there, 41 here)"]
    # every function that lists differing settings raises this error with them
    package = Path(__file__).resolve().parents[1] / "bayesbrt_cli"
    callers = []
    for path in package.rglob("*.py"):
        for fn in ast.walk(ast.parse(path.read_text())):
            if not isinstance(fn, ast.FunctionDef) or fn.name == "config_differences":
                continue
            names = {n.id for n in ast.walk(fn) if isinstance(n, ast.Name)}
            if "config_differences" in names:
                callers.append(fn.name)
                assert "OtherConfigError" in names, (path, fn.name)
    assert len(callers) == 3, callers


def test_configs_and_recipes_are_checked_by_one_validator_with_one_wording(tmp_path: Path) -> None:
    """config.check_table: an unknown key, a wrong type, a bool where a number goes and a
    non-table get the same sentence in a config section and in a recipe's table."""
    from bayesbrt_cli.config import check_table, config_from_dict
    from bayesbrt_cli.stages.pipeline import load_recipe

    cases = [
        ({"reach": {"cfl": True}}, "reach.cfl must be a number, got True"),
        ({"reach": {"n_px": 2.5}}, "reach.n_px must be int, got 2.5"),
        ({"reach": {"a_h_levels_mps2": 3.0}}, "reach.a_h_levels_mps2 must be a list, got 3.0"),
        ({"reach": {"nx": 3}}, "unknown key reach.nx (known: "),
        ({"reach": 3}, "[reach] must be a table, got 3"),
    ]
    for data, message in cases:
        with pytest.raises(ConfigError) as info:
            config_from_dict(data, source="c.toml")
        assert str(info.value).startswith("c.toml: ") and message in str(info.value)
    recipe = tmp_path / "r.toml"
    for text, message in (
        (
            '[pipeline]\nout = "o"\n[ingest]\npaths = ["x"]\nn_jobs = true\n',
            "ingest.n_jobs must be int, got True",
        ),
        ('[pipeline]\nout = "o"\n[ingest]\npaths = "x"\n', "ingest.paths must be a list, got 'x'"),
        ('[pipeline]\nout = "o"\n[bank]\nthreads = 2\n', "unknown key bank.threads (known: "),
    ):
        recipe.write_text(text)
        with pytest.raises(ConfigError, match=re.escape(message)):
            load_recipe(recipe)
    with pytest.raises(
        ConfigError, match=re.escape("x.toml: rows[0].n must be a number, got True")
    ):
        check_table("x.toml", "rows[0]", {"n": True}, {"n": (int, float)})
