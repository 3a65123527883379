"""The simulated study's files (``bayesbrt simulate``, :mod:`bayesbrt_cli.stages.simulate`):
one results table per row (an interaction each) and its per-step table, both stamped with
the config hash, the bank and the run key; Tables I-III are written beside them. And its
recipe (pipelines/simulation.toml: :func:`load_recipe`, :func:`recipe_config`)."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa

from bayesbrt_cli.config import (
    Config,
    SimulationConfig,
    bounds_of,
    check_table,
    load_config,
    read_toml,
    with_presets,
)
from bayesbrt_cli.errors import ConfigError, UsageError
from bayesbrt_cli.vocab import (
    HUMAN_KINDS,
    PROPOSED_MONITOR,
    REFERENCE_MONITOR,
    SCENES,
    closed_loop_monitors,
)

__all__ = [
    "RESULTS_SCHEMA",
    "ROW_KEYS",
    "STATE_COLUMNS",
    "STEPS_SCHEMA",
    "STUDY_KEYS",
    "check_row_names",
    "load_recipe",
    "recipe_config",
]

STATE_COLUMNS = ["x_m", "y_m", "psi_rad", "v_mps"]  # each car's state in the step table


RESULTS_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("human", pa.string()),
        ("monitor", pa.string()),
        ("interaction", pa.int64()),
        ("collided", pa.bool_()),
        ("collision_step", pa.int64()),
        ("override_rate", pa.float64()),  # share of steps, 0..1
        ("reward", pa.float64()),  # R_R of the executed trajectory (dimensionless)
        ("n_steps", pa.int64()),
        ("min_value_m", pa.float64()),
        ("level_m", pa.float64()),  # the level (a level field's maximum)
        ("seconds", pa.float64()),
    ]
)


STEPS_SCHEMA = pa.schema(
    [
        ("scene", pa.string()),
        ("human", pa.string()),
        ("monitor", pa.string()),
        ("interaction", pa.int64()),
        ("step", pa.int64()),
        ("time_s", pa.float64()),
        *[(f"robot_{c}", pa.float64()) for c in STATE_COLUMNS],
        *[(f"human_{c}", pa.float64()) for c in STATE_COLUMNS],
        ("robot_accel_mps2", pa.float64()),
        ("robot_steer_rad", pa.float64()),
        ("human_accel_mps2", pa.float64()),
        ("human_yaw_rate_radps", pa.float64()),
        ("px_m", pa.float64()),
        ("py_m", pa.float64()),
        ("psi_rel_rad", pa.float64()),
        ("v_r_mps", pa.float64()),
        ("v_h_mps", pa.float64()),
        ("value_m", pa.float64()),
        ("override", pa.bool_()),
        ("a_lo_mps2", pa.float64()),
        ("a_hi_mps2", pa.float64()),
        ("w_lo_radps", pa.float64()),
        ("w_hi_radps", pa.float64()),
        ("entry", pa.int64()),
        ("n_kept", pa.int64()),
        ("belief", pa.list_(pa.float64())),
    ]
)


# ----------------------------------------------------------------------------- the recipe


STUDY_KEYS = {
    "out": str,
    "config": str,
    "presets": list,  # overlays on the config, in order (configs/presets/)
    "bank": str,
    "interactions": bounds_of(SimulationConfig, "interactions"),  # overrides that setting
}
ROW_KEYS = {"scene": str, "human": str, "monitors": list}


def load_recipe(path: str | Path) -> dict:
    """A simulation recipe (pipelines/simulation.toml): ``[simulation]`` out, config,
    optional presets (overlaid on the config in order, as a pipeline's), bank, optional
    interactions; ``[[rows]]`` scene, human, monitors."""
    path = Path(path)
    data = read_toml(path, "simulation recipe")
    head = data.get("simulation")
    rows = data.get("rows")
    if not isinstance(head, dict) or not isinstance(rows, list) or not rows:
        raise ConfigError(f"{path}: needs a [simulation] table and at least one [[rows]] entry")
    check_table(path, "simulation", head, STUDY_KEYS, label="[simulation]")
    for i, row in enumerate(rows):
        check_table(path, f"rows[{i}]", row, ROW_KEYS)
        if "scene" not in row:
            raise ConfigError(f"{path}: rows[{i}] needs scene, human, monitors; got {row!r}")
        check_row_names(row["scene"], row.get("human", ""), row.get("monitors"))
    n = head.get("interactions")
    if n is not None and n < 1:
        raise ConfigError(f"{path}: [simulation] interactions must be an integer >= 1, got {n!r}")
    return {
        "out": Path(head.get("out", "out/simulation")),
        "config": head.get("config"),
        "presets": list(head.get("presets", [])),
        "bank": head.get("bank"),
        "interactions": n,
        "rows": rows,
    }


def recipe_config(recipe: dict, recipe_path: str | Path) -> Config:
    """The study's config: the recipe's config file (None: the defaults) with its presets
    overlaid in order; a bad config or preset is one ConfigError naming the recipe."""
    cfg = load_config(recipe["config"])
    return with_presets(cfg, recipe["presets"], Path(recipe_path), "simulation.presets")


def check_row_names(scene: str, human: str, monitors) -> tuple[str, ...]:
    """A study row's monitors (``None`` or empty: full and bayes) after checking its scene,
    human type and monitors (distinct, each one the closed loop can run); UsageError
    otherwise."""
    if scene not in SCENES:
        raise UsageError(f"unknown scene {scene!r} (known: {', '.join(SCENES)})")
    if human not in HUMAN_KINDS:
        raise UsageError(f"unknown human type {human!r} (known: {', '.join(HUMAN_KINDS)})")
    monitors = tuple(monitors) if monitors else (str(REFERENCE_MONITOR), str(PROPOSED_MONITOR))
    known = closed_loop_monitors()
    bad = [m for m in monitors if m not in known]
    if bad or len(set(monitors)) != len(monitors):
        raise UsageError(
            f"--monitors must be distinct names from {', '.join(known)}, got {list(monitors)!r}"
        )
    return monitors
