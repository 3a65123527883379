"""The identity hashes (bayesbrt_cli.formats.keys): a field declared identity=False in
config.py is hashed at its default, so it never splits one output into two."""

from __future__ import annotations

import dataclasses

from bayesbrt_cli.config import Config, ReachConfig, is_identity, load_config
from bayesbrt_cli.formats import keys

from .conftest import TINY_CONFIG


def _reach(cfg: Config, **changes) -> Config:
    return dataclasses.replace(cfg, reach=dataclasses.replace(cfg.reach, **changes))


def test_resource_knobs_are_not_identity_and_change_no_hash() -> None:
    flagged = {f.name for f in dataclasses.fields(ReachConfig) if not is_identity(f)}
    assert flagged == {"memory_budget_mb", "max_time_steps"}
    cfg = load_config(TINY_CONFIG)
    other = _reach(cfg, memory_budget_mb=20.0, max_time_steps=50)
    assert keys.bank_config_hash(other) == keys.bank_config_hash(cfg)
    assert keys.config_hash(other) == keys.config_hash(cfg)
    assert keys.identity_config(other) == cfg
    assert keys.bank_config_hash(_reach(cfg, horizon_s=1.5)) != keys.bank_config_hash(cfg)


def test_at_the_defaults_the_hashes_are_the_configs_own() -> None:
    for cfg in (Config(), load_config(TINY_CONFIG)):
        assert keys.identity_config(cfg) is cfg  # nothing to reset: the same object
        assert keys.ingest_config_hash(cfg) == cfg.section_hash("vehicle", "ingest")
        assert keys.bank_config_hash(cfg) == cfg.section_hash("vehicle", "reach")
        assert keys.report_config_hash(cfg) == cfg.section_hash("report")
        assert keys.config_hash(cfg) == cfg.hash
