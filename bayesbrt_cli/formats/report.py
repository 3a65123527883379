"""The report's outputs (:mod:`bayesbrt_cli.stages.report`)::

    OUT/summary.parquet   one row per scenario and monitor (and the scenario "all"):
                          percentages and areas with their bootstrap intervals, stamped
                          with the replay's config hash, the level and the bootstrap's
                          settings (:func:`summary_metadata`)
    OUT/summary.md        the same table in Markdown, skipped interactions, definitions
    OUT/figures/          evaluation, entries, slices_<id>, belief_<id>, boxes_<id>

The summary's columns after scenario and monitor are those of the registered metrics
(:func:`bayesbrt_cli.metrics.summary_fields`), in order."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa

from bayesbrt_cli.formats.files import write_atomic, write_parquet
from bayesbrt_cli.metrics import SHIPPED_SUMMARY_COLUMNS, metrics, summary_fields

__all__ = [
    "LIST_COLUMNS",
    "PUBLISHED_NAMES",
    "SUMMARY_COLUMNS",
    "SUMMARY_SCHEMA",
    "owned",
    "summary_metadata",
    "summary_schema",
    "write_summary",
]

SUMMARY_KEYS = (
    pa.field("scenario", pa.string(), nullable=False),
    pa.field("monitor", pa.string(), nullable=False),
)


def summary_schema() -> pa.Schema:
    """``summary.parquet``'s schema: the keys, then every registered metric's columns (read
    at call time, so that a metric registered later is written)."""
    return pa.schema([*SUMMARY_KEYS, *summary_fields()])


SUMMARY_SCHEMA = summary_schema()  # the format's own metrics
SUMMARY_COLUMNS = SUMMARY_SCHEMA.names
# percent per sub-horizon: list<float64> columns
LIST_COLUMNS = tuple(f.name for f in SUMMARY_SCHEMA if pa.types.is_list(f.type))

# the published set (a generation of OUT: see bayesbrt_cli.formats.files)
PUBLISHED_NAMES = ("summary.parquet", "summary.md", "figures")

_UNITS = "*_pct: percent (0-100); *_vs_full_pct: percentage points; *_m2: m^2"


def owned(name: str) -> bool:
    """Whether an entry of a published report is the report's own: a table or a figure."""
    return name in PUBLISHED_NAMES or (
        name.endswith((".png", ".pdf")) and name.startswith(("evaluation", "slices_", "belief_"))
    )


def summary_metadata(
    *,
    config_hash: str,
    report_config_hash: str,
    level: float,
    level_kind: str,
    override_band_m: float,
    bootstrap_samples: int,
    bootstrap_seed: int,
    confidence: float,
) -> dict[bytes, bytes]:
    """``summary.parquet``'s schema metadata: the replay's config hash, the report
    section's, the level (m; ``level_kind`` constant or field), the override band (m),
    the bootstrap's settings and the units (those of metrics registered beyond the
    format's own appended)."""
    added = []
    for m in metrics():
        names = [f.name for f in m.summary if f.name not in SHIPPED_SUMMARY_COLUMNS]
        if names and m.unit:
            added.append(f"{', '.join(names)}: {m.unit}")
    return {
        b"config_hash": config_hash.encode(),
        b"report_config_hash": report_config_hash.encode(),
        b"level": repr(level).encode(),
        b"level_kind": level_kind.encode(),
        b"override_band_m": repr(override_band_m).encode(),
        b"bootstrap": json.dumps(
            {
                "samples": bootstrap_samples,
                "seed": bootstrap_seed,
                "confidence": confidence,
                "resampling": "interactions, paired across monitors within a scenario",
            }
        ).encode(),
        b"units": "; ".join([_UNITS, *added]).encode(),
    }


def write_summary(folder: Path, summary, markdown: str, metadata: dict[bytes, bytes]):
    """``summary.parquet`` (the summary frame in :func:`summary_schema`) and ``summary.md``
    into ``folder``, each atomically; returns their paths."""
    table = pa.Table.from_pandas(summary, schema=summary_schema(), preserve_index=False)
    parquet, md = Path(folder) / "summary.parquet", Path(folder) / "summary.md"
    write_parquet(parquet, table, metadata)
    write_atomic(md, lambda p: p.write_text(markdown, encoding="utf-8"))
    return parquet, md
