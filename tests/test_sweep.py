"""`bayesbrt sweep`: variants as overlays, the rule stated before the run, one
table over shared work, resumable; bad recipes are one clear error."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bayesbrt_cli.config import overlay
from bayesbrt_cli.errors import ConfigError
from bayesbrt_cli.report.aggregate import ALL_SCENARIOS, choose_default
from bayesbrt_cli.stages.sweep import load_sweep, run_sweep

REPO = Path(__file__).resolve().parents[1]


def _pooled(rows: list[tuple[str, float, float]]) -> pd.DataFrame:
    """A sweep table's pooled bayes rows from (variant, paired diff, box miss %)."""
    return pd.DataFrame(
        [
            {
                "variant": v,
                "scenario": ALL_SCENARIOS,
                "monitor": "bayes",
                "paired_overconservatism_vs_full_pct": d,
                "box_miss_pct": m,
            }
            for v, d, m in rows
        ]
    )


def test_the_rule_takes_the_largest_reduction_within_the_box_miss_bound_among_eligible() -> None:
    table = _pooled(
        [
            ("a", -3.0, 1.0),
            ("b", -9.0, 4.9),  # chosen: the largest reduction within 5 %
            ("c", -15.0, 7.5),  # misses too often
            ("d", -20.0, 0.5),  # not eligible (e.g. centred or in-sample)
            ("e", float("nan"), 0.0),  # nothing paired: not comparable
        ]
    )
    eligible = {"a": True, "b": True, "c": True, "d": False, "e": True}
    chosen, reason = choose_default(table, eligible, 5.0)
    assert chosen == "b" and "9.0 points" in reason
    assert choose_default(table, eligible, 0.9)[0] is None
    assert choose_default(table, {**eligible, "d": True}, 5.0)[0] == "d"


def test_an_overlay_replaces_only_the_keys_it_names() -> None:
    base = {"human": {"betas": [0.1], "epsilon": 0.001}, "reach": {"n_px": 25}}
    merged = overlay(base, {"human": {"betas": [1.0, 2.0]}})
    assert merged == {"human": {"betas": [1.0, 2.0], "epsilon": 0.001}, "reach": {"n_px": 25}}
    assert base["human"]["betas"] == [0.1]  # the base is not changed


def _recipe(tmp_path: Path, variants: str, extra: str = "") -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(
        f"""
[sweep]
out = "{tmp_path / "out"}"
config = "{REPO / "configs" / "tiny.toml"}"
fit_limit = 5
{extra}
[ingest]
paths = ["{REPO / "data" / "sample" / "recorded_trackfiles"}"]
maps = "{REPO / "data" / "sample" / "maps"}"
[replay]
n_jobs = 1
limit = 2
{variants}
"""
    )
    return path


@pytest.mark.parametrize(
    ("variants", "extra", "said"),
    [
        ("", "", "no [[variants]]"),
        ('[[variants]]\nname = "a"\n[[variants]]\nname = "a"', "", "used twice"),
        ('[[variants]]\nname = "A b"', "", "variants[0].name"),
        ('[[variants]]\nname = "a"\ncolour = "red"', "", "unknown key variants[0].colour"),
        ('[[variants]]\nname = "a"\nfit = "in_sample"', "", "leave_one_scenario_out"),
        ('[[variants]]\nname = "a"\npreset = "/nonexistent/p.toml"', "", "not found"),
        ('[[variants]]\nname = "a"\npreset = [1]', "", "variants[0].preset must be a file"),
        ('[[variants]]\nname = "a"', "max_box_miss_pct = 120", "max_box_miss_pct"),
        ('[[variants]]\nname = "a"', "limit = 3", "unknown key sweep.limit"),
    ],
)
def test_a_bad_sweep_recipe_is_one_config_error(
    tmp_path: Path, variants: str, extra: str, said: str
) -> None:
    with pytest.raises(ConfigError, match=None) as info:
        load_sweep(_recipe(tmp_path, variants, extra))
    assert said in str(info.value) and "sweep.toml" in str(info.value)


def test_a_preset_with_a_bad_value_names_the_preset(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[human]\ncontrol_estimate = "tomorrow"\n')
    with pytest.raises(ConfigError) as info:
        load_sweep(_recipe(tmp_path, f'[[variants]]\nname = "a"\npreset = "{bad}"'))
    assert "bad.toml" in str(info.value) and "control_estimate" in str(info.value)


def test_the_sweep_shares_its_inputs_writes_one_table_and_resumes(tmp_path: Path) -> None:
    presets = REPO / "configs" / "presets"
    variants = f"""
[[variants]]
name = "centred"
preset = "{presets / "centred_upper_bound.toml"}"
[[variants]]
name = "loso"
fit = "leave_one_scenario_out"
"""
    sweep = load_sweep(_recipe(tmp_path, variants))
    said: list[str] = []
    result = run_sweep(sweep, progress=False, echo=said.append)
    out = tmp_path / "out"
    table = pd.read_parquet(result.sweep_parquet)
    scenarios = {"SAMPLE_Merge", "SAMPLE_RoundaboutEntry", ALL_SCENARIOS}
    for name in ("centred", "loso"):
        mine = table[(table["variant"] == name) & (table["monitor"] == "bayes")]
        assert set(mine["scenario"]) == scenarios, name
    assert result.chosen_variant in ("loso", None)  # never the non-causal upper bound
    assert sum("bank built" in s for s in said) == 1  # one bank for every variant
    assert sum("ingest wrote" in s for s in said) == 1
    # the leave-one-out fits: one per scenario, each on the other scenario only
    fits = sorted(p.parent.name for p in out.glob("fits/*/*/weights.toml"))
    assert fits == ["SAMPLE_Merge", "SAMPLE_RoundaboutEntry"]
    full = table[table["monitor"] == "full"]
    assert np.all(full["box_miss_pct"] == 0.0)  # the full box contains every applied box
    md = result.sweep_md.read_text()
    assert "no (upper bound)" in md and "The rule, fixed before the run" in md
    assert result.tradeoff_png.stat().st_size > 10_000
    # a rerun finds every step current and writes the same table
    again: list[str] = []
    rerun = run_sweep(load_sweep(_recipe(tmp_path, variants)), progress=False, echo=again.append)
    assert not any(w in s for s in again for w in ("replayed", "built", "fitted")), again
    pd.testing.assert_frame_equal(pd.read_parquet(rerun.sweep_parquet), table)


def test_a_run_recipe_applies_its_presets_in_order(tmp_path: Path) -> None:
    from bayesbrt_cli.stages.pipeline import load_recipe

    presets = REPO / "configs" / "presets"
    path = tmp_path / "run.toml"

    def write(names: list[str]) -> Path:
        listed = ", ".join(f'"{n}"' for n in names)
        path.write_text(
            f'[pipeline]\nout = "{tmp_path}/out"\nconfig = "{REPO / "configs" / "real.toml"}"\n'
            f"presets = [{listed}]\n"
            f'[ingest]\npaths = ["{REPO / "data" / "sample" / "recorded_trackfiles"}"]\n'
        )
        return path

    cfg = load_recipe(write([str(presets / "authors_code.toml"), str(presets / "paper.toml")])).cfg
    # authors_code's cumulative rule, then paper's betas and threshold rule on top of it
    assert cfg.human.betas == (0.1, 1.0, 20.0) and cfg.human.prune_rule == "threshold"
    assert cfg.human.mixing == "previous" and cfg.reach.n_px == 25  # real.toml's grid
    with pytest.raises(ConfigError) as info:
        load_recipe(write([str(tmp_path / "missing.toml")]))
    assert "run.toml" in str(info.value) and "missing.toml" in str(info.value)
