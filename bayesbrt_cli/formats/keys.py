"""Every identity hash and run key the outputs carry, in one place.

A *config hash* names what an output is made from: the config sections a stage's outputs
depend on (:func:`ingest_config_hash`: ``[vehicle]`` and ``[ingest]``; :func:`bank_config_hash`:
``[vehicle]`` and ``[reach]``; :func:`replay_config_hash`; :func:`report_config_hash`;
:func:`config_hash`: the whole config). A field declared ``identity=False`` in
``config.py`` (a resource knob: ``reach.memory_budget_mb``, ``reach.max_time_steps``) is
hashed at its default, so two configs that differ only there make the same outputs under
the same hash (and the hashes of outputs made at the defaults are the ones they always
had). A *run key* names one run's inputs besides the config (a bank's checksums, the
interactions, the format version), so that a stage resumes only over outputs of the same
inputs: :func:`stage_key` (the pipeline's stage stamps), :func:`replay_run_key`,
:func:`simulate_run_key`, :func:`ingest_part_key`.

Every value is 16 (config hashes) or 24 (run keys) hexadecimal digits of SHA-256.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Iterable, Sequence
from typing import Any

from bayesbrt_cli.config import Config, is_identity

__all__ = [
    "FIT_BELIEF_ONLY",
    "REPLAY_SECTIONS",
    "bank_config_hash",
    "config_hash",
    "fit_inputs",
    "identity_config",
    "ingest_config_hash",
    "ingest_part_key",
    "replay_config_hash",
    "replay_run_key",
    "report_config_hash",
    "section_hash",
    "simulate_run_key",
    "stage_key",
]

# what the replay's step records depend on besides the bank
REPLAY_SECTIONS = ("vehicle", "ingest", "human", "replay")


def identity_config(cfg: Config) -> Config:
    """``cfg`` with every field declared ``identity=False`` at its default."""
    changes = {}
    for section_field in dataclasses.fields(cfg):
        section = getattr(cfg, section_field.name)
        defaults = type(section)()
        reset = {
            f.name: getattr(defaults, f.name)
            for f in dataclasses.fields(section)
            if not is_identity(f) and getattr(section, f.name) != getattr(defaults, f.name)
        }
        if reset:
            changes[section_field.name] = dataclasses.replace(section, **reset)
    return dataclasses.replace(cfg, **changes) if changes else cfg


def section_hash(cfg: Config, *sections: str) -> str:
    """The hash of the named sections of ``cfg``, identity fields only
    (:meth:`~bayesbrt_cli.config.Config.section_hash` of :func:`identity_config`)."""
    return identity_config(cfg).section_hash(*sections)


def config_hash(cfg: Config) -> str:
    """The whole config's hash, identity fields only (the study's rows, a fit's report)."""
    return identity_config(cfg).hash


def ingest_config_hash(cfg: Config) -> str:
    """What an ingest's tables are made from: ``[vehicle]`` and ``[ingest]``."""
    return section_hash(cfg, "vehicle", "ingest")


def bank_config_hash(cfg: Config) -> str:
    """A bank's identity: ``[vehicle]`` and ``[reach]``."""
    return section_hash(cfg, "vehicle", "reach")


def replay_config_hash(cfg: Config) -> str:
    """What the step records depend on besides the bank: vehicle, ingest, human model,
    replay (:data:`REPLAY_SECTIONS`)."""
    return section_hash(cfg, *REPLAY_SECTIONS)


def report_config_hash(cfg: Config) -> str:
    """What a report's tables depend on besides its replay: ``[report]``."""
    return section_hash(cfg, "report")


# the [human] settings of the belief alone: a reward fit scores windows at beta = 1, so
# variants that differ only in these share one fit
FIT_BELIEF_ONLY = (
    "betas",
    "lambda_only_beta",
    "epsilon",
    "prune_rule",
    "cumulative_mass",
    "mixing",
    "mixing_weight",
)


def fit_inputs(cfg: Config) -> dict:
    """What a reward fit depends on: the vehicle and ingest sections' hash and the human
    section without :data:`FIT_BELIEF_ONLY`."""
    human = {k: v for k, v in cfg.to_dict()["human"].items() if k not in FIT_BELIEF_ONLY}
    return {"sections": ingest_config_hash(cfg), "human": human}


def stage_key(*parts: Any) -> str:
    """A pipeline stage's stamp key: the JSON of its parts (its name, output format,
    inputs' keys, config hash, options)."""
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:24]


def replay_run_key(
    cfg: Config,
    bank_hash: str,
    bank_sha256: Iterable[str],
    oracle_sha256: Iterable[str] | None,
    monitors: Sequence[str],
    level_key: str,
    interaction_ids: Sequence[str],
    version: str,
    added_columns: Sequence[str] = (),
) -> str:
    """A replay shard's key: the replay config, the bank (its config hash and entries'
    checksums; a sub-horizon bank's one-box oracle bank's too, ``None`` where the bank is
    its own oracle), the results columns of metrics registered beyond the format's own
    (none normally: then the key is the format's as it always was), the monitors, the
    level, the shard's interactions, the format."""
    h = hashlib.sha256()
    oracle = () if oracle_sha256 is None else (json.dumps(sorted(oracle_sha256)),)
    added = (json.dumps(list(added_columns)),) if added_columns else ()
    for part in (
        replay_config_hash(cfg),
        bank_hash,
        json.dumps(sorted(bank_sha256)),
        *oracle,
        *added,
        json.dumps(list(monitors)),
        level_key,
        json.dumps(list(interaction_ids)),
        version,
    ):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


def simulate_run_key(
    cfg: Config,
    n_interactions: int,
    bank_hash: str | None,
    bank_sha256: Iterable[str],
    level_key: str,
) -> str:
    """A study row's key: the config, the number of interactions, and the bank itself (its
    config hash, every entry's checksum, the level used), so that a bank rebuilt or
    replaced under the same config is never read through stale rows."""
    payload = {
        "config_hash": config_hash(cfg),
        "interactions": n_interactions,
        "bank_config_hash": bank_hash,
        "bank_entries_sha256": list(bank_sha256),
        "level": level_key,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def ingest_part_key(
    content: str,
    file_name: str,
    recording: str,
    map_digest: str | None,
    ingest_hash: str,
    versions: Sequence[str],
) -> str:
    """An ingest file's part key: its content's checksum (or, unreadable, its state), its
    name and recording name, its map's checksum (``None``: no map), the ingest config
    hash and the formats' versions (the tables' and the part cache's)."""
    h = hashlib.sha256()
    for part in (content, file_name, recording, map_digest or "", ingest_hash, *versions):
        h.update(part.encode())
    return h.hexdigest()[:24]
