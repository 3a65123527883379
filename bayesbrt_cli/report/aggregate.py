"""Aggregation of replay results into the report's table (DESIGN.md section 6). Pandas and
numpy only: no plotting, no I/O.

One row of ``results.parquet`` is one interaction and monitor; each reported quantity is
a :class:`~bayesbrt_cli.metrics.Metric` of :mod:`bayesbrt_cli.metrics`
(its per-interaction columns, its aggregation over interactions, its unit and its
definition, the one written into ``summary.md``); :func:`summarize` runs every registered
metric's aggregation per scenario and monitor.

Intervals are percentile bootstrap intervals that resample interactions with replacement.
Within a scenario every monitor uses the same resampled interactions (paired), drawn from
a generator seeded by the report seed and the scenario's name, so a row does not depend on
which other rows are computed.
"""

from __future__ import annotations

import zlib

import numpy as np
import pandas as pd
import pyarrow as pa

from bayesbrt_cli.formats.report import summary_schema
from bayesbrt_cli.metrics import MonitorGroup, headroom_share, metrics
from bayesbrt_cli.stats import format_interval
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR, monitor_names

__all__ = [
    "ALL_SCENARIOS",
    "choose_default",
    "findings_markdown",
    "headline",
    "headroom_share",
    "monitor_order",
    "override_shares",
    "paper_findings",
    "summarize",
    "sweep_table",
]

ALL_SCENARIOS = "all"


def _seed_for(seed: int, scenario: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(scenario.encode())])


def override_shares(steps: pd.DataFrame, band: float) -> pd.DataFrame:
    """Per (scenario, interaction_id, monitor): ``override_share`` = share of the
    monitor's step rows with ``value <= level_m + band``.

    ``steps`` needs the columns scenario, interaction_id, monitor, value, level_m
    (STEPS_SCHEMA).
    """
    flagged = steps["value"].to_numpy(dtype=np.float64) <= (
        steps["level_m"].to_numpy(dtype=np.float64) + band
    )
    frame = steps[["scenario", "interaction_id", "monitor"]].assign(override=flagged)
    return (
        frame.groupby(["scenario", "interaction_id", "monitor"], sort=True, observed=True)[
            "override"
        ]
        .mean()
        .rename("override_share")
        .reset_index()
    )


def monitor_order(names) -> list[str]:
    """``names`` in the registry's order (``vocab.monitor_names``), any others after them,
    sorted (tables, figures)."""
    known = [m for m in monitor_names() if m in set(names)]
    return known + sorted(set(names) - set(known))


def _group_rows(
    frame: pd.DataFrame,
    scenario: str,
    monitors: list[str],
    samples: int,
    seed: int,
    confidence: float,
) -> list[dict]:
    """Summary rows of one scenario (or of all pooled): ``frame`` holds its results rows."""
    keys = (
        frame[["scenario", "interaction_id"]]
        .drop_duplicates()
        .sort_values(["scenario", "interaction_id"])
    )
    key_index = pd.MultiIndex.from_frame(keys)
    n = len(key_index)
    rng = _seed_for(seed, scenario)
    indices = rng.integers(0, n, size=(samples, n)) if n else np.zeros((samples, 0), int)

    def aligned(monitor: str, column: str) -> np.ndarray:
        if column not in frame.columns:  # an older results table: no such quantity
            return np.full(n, np.nan)
        rows = frame[frame["monitor"] == monitor].set_index(["scenario", "interaction_id"])
        return rows[column].astype("float64").reindex(key_index).to_numpy()

    replayed = set(frame["monitor"])
    out = []
    for monitor in monitors:
        rows = frame[frame["monitor"] == monitor]
        if rows.empty:
            continue
        group = MonitorGroup(
            monitor=monitor,
            rows=rows,
            aligned=aligned,
            columns=frozenset(frame.columns),
            has_reference=REFERENCE_MONITOR in replayed,
            has_oracle=ORACLE_MONITOR in replayed,
            indices=indices,
            confidence=confidence,
        )
        row = {"scenario": scenario, "monitor": monitor}
        for metric in metrics():
            row |= metric.aggregate(group)
        out.append(row)
    return out


def summarize(
    results: pd.DataFrame,
    samples: int,
    seed: int,
    confidence: float = 0.95,
    overrides: pd.DataFrame | None = None,
) -> pd.DataFrame:
    """The report's table: one row per scenario x monitor, then the scenario ``"all"``
    (every interaction pooled) per monitor; columns those of
    :func:`~bayesbrt_cli.formats.report.summary_schema` (every registered metric's).

    Args:
        results: rows of RESULTS_SCHEMA (one per interaction and monitor).
        samples: bootstrap resamples of interactions (B).
        seed: the bootstrap seed (``report.bootstrap_seed``).
        confidence: the intervals' coverage (0.95: the 2.5 and 97.5 percentiles).
        overrides: optional :func:`override_shares` output; without it ``override_pct``
            is NaN.

    Percentages are in percent (0-100). NaN marks a statistic with no data (a monitor
    with no scored interaction; the difference against full when full was not replayed).
    """
    if samples < 1:
        raise ValueError(f"samples must be >= 1, got {samples!r}")
    frame = results.copy()
    frame["scenario"] = frame["scenario"].astype(str)
    frame["interaction_id"] = frame["interaction_id"].astype(str)
    if overrides is not None and not overrides.empty:
        frame = frame.merge(
            overrides.astype({"scenario": str, "interaction_id": str}),
            on=["scenario", "interaction_id", "monitor"],
            how="left",
        )
    monitors = monitor_order(frame["monitor"].unique())
    rows: list[dict] = []
    for scenario in sorted(frame["scenario"].unique()):
        rows += _group_rows(
            frame[frame["scenario"] == scenario], scenario, monitors, samples, seed, confidence
        )
    if not frame.empty:
        rows += _group_rows(frame, ALL_SCENARIOS, monitors, samples, seed, confidence)
    schema = summary_schema()
    table = pd.DataFrame(rows, columns=schema.names)
    return table.astype(
        {f.name: "int64" for f in schema if pa.types.is_integer(f.type)}
        | {f.name: "float64" for f in schema if pa.types.is_floating(f.type)}
    )


# the report's one line per monitor (every scenario pooled), in the order printed
HEADLINE = (
    "violation_pct",
    "mean_overconservatism_pct",
    "headroom_recovered_pct",
    "box_miss_pct",
    "box_miss_requested_pct",
    "n_interactions",
)


def headline(summary: pd.DataFrame) -> dict[str, dict[str, float | int]]:
    """{monitor: {column: value}} of the :data:`HEADLINE` columns over all scenarios."""
    return {
        row["monitor"]: {
            name: int(row[name]) if name.startswith("n_") else float(row[name]) for name in HEADLINE
        }
        for _, row in summary[summary["scenario"] == ALL_SCENARIOS].iterrows()
    }


# ------------------------------------------------------------------------------- the sweep

SWEEP_MONITOR = PROPOSED_MONITOR  # the monitor a variant is judged by


def sweep_table(
    results_by_variant: dict[str, pd.DataFrame], samples: int, seed: int, confidence: float = 0.95
) -> pd.DataFrame:
    """One :func:`summarize` table per variant, stacked, with a ``variant`` column first.
    Every variant is resampled with the same seed, so two variants that replayed the same
    interactions are compared on the same resamples."""
    parts = []
    for name, results in results_by_variant.items():
        table = summarize(results, samples=samples, seed=seed, confidence=confidence)
        parts.append(table.assign(variant=name))
    columns = ["variant", *summary_schema().names]
    if not parts:
        return pd.DataFrame(columns=columns)
    return pd.concat(parts, ignore_index=True)[columns]


def choose_default(
    table: pd.DataFrame,
    eligible: dict[str, bool],
    max_box_miss_pct: float,
    monitor: str = SWEEP_MONITOR,
) -> tuple[str | None, str]:
    """The rule stated before the run: among the ``eligible`` variants (causal
    inputs, the map's route hypotheses, no in-sample weights), the one with the largest pooled paired over-conservatism
    reduction against full whose pooled box-miss rate is at most ``max_box_miss_pct``.
    Returns (variant or None, the reason in one sentence)."""
    pooled = table[(table["scenario"] == ALL_SCENARIOS) & (table["monitor"] == monitor)]
    candidates = []
    for row in pooled.itertuples(index=False):
        if not eligible.get(row.variant, False):
            continue
        reduction = -float(row.paired_overconservatism_vs_full_pct)
        if np.isnan(reduction) or np.isnan(row.box_miss_pct):
            continue
        if row.box_miss_pct <= max_box_miss_pct:
            candidates.append((reduction, row.variant, float(row.box_miss_pct)))
    if not candidates:
        return None, (
            f"no eligible variant kept its pooled box-miss rate at or below {max_box_miss_pct:g} %"
        )
    reduction, name, miss = max(candidates)
    return name, (
        f"{name}: the largest pooled paired reduction ({reduction:.1f} points) among the "
        f"eligible variants with box miss <= {max_box_miss_pct:g} % ({miss:.1f} %)"
    )


FINDINGS = (
    ("less over-conservative than full", "paired_overconservatism_vs_full_pct", "below"),
    ("violated less often than full", "violation_vs_full_pct", "below"),
    ("more conservative than the oracle", "mean_overconservatism_pct", "above"),
)


def paper_findings(table: pd.DataFrame, monitor: str = SWEEP_MONITOR) -> pd.DataFrame:
    """The paper's four real-data findings for ``monitor``, per scenario of a
    :func:`summarize` table: (i) less over-conservative than full (paired), (ii) violated
    less often than full (paired), (iii) still more conservative than the oracle, (iv) the
    recorded drivers still violate it. A finding ``holds`` when its whole interval lies on the
    paper's side of 0, is ``reversed`` when it lies on the other, and is ``not shown``
    when the interval contains 0; (iv) holds when at least one interaction violated.
    Columns: scenario, finding, verdict, evidence."""
    rows = []
    mine = table[table["monitor"] == monitor]
    for _, row in mine.iterrows():
        for text, column, side in FINDINGS:
            value, lo, hi = row[column], row[f"{column}_ci_lo"], row[f"{column}_ci_hi"]
            if np.isnan(value):
                verdict = "no data"
            elif (hi < 0) if side == "below" else (lo > 0):
                verdict = "holds"
            elif (lo > 0) if side == "below" else (hi < 0):
                verdict = "reversed"
            else:
                verdict = "not shown"
            rows.append(
                {
                    "scenario": row["scenario"],
                    "finding": text,
                    "verdict": verdict,
                    "evidence": format_interval(value, lo, hi),
                }
            )
        n_violated, n = int(row["n_interactions_violated"]), int(row["n_interactions"])
        rows.append(
            {
                "scenario": row["scenario"],
                "finding": "recorded drivers still violate it",
                "verdict": "holds" if n_violated > 0 else "not shown",
                "evidence": (
                    f"{n_violated} of {n} interactions ("
                    + format_interval(
                        row["violation_pct"], row["violation_pct_ci_lo"], row["violation_pct_ci_hi"]
                    )
                    + " %)"
                ),
            }
        )
    return pd.DataFrame(rows, columns=["scenario", "finding", "verdict", "evidence"])


def findings_markdown(findings) -> list[str]:
    """Markdown lines: one row per scenario, one column per finding, each cell the verdict
    (holds / not shown / reversed) and its evidence (estimate [95 % interval])."""
    names = list(dict.fromkeys(findings["finding"]))
    lines = [
        "| scenario | "
        + " | ".join(f"({i}) {n}" for i, n in zip("i ii iii iv".split(), names, strict=False))
        + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for scenario, rows in findings.groupby("scenario", sort=False):
        cells = {r.finding: f"{r.verdict}: {r.evidence}" for r in rows.itertuples(index=False)}
        lines.append(f"| {scenario} | " + " | ".join(cells.get(n, "-") for n in names) + " |")
    lines += [
        "",
        "holds: the 95 % interval lies on the paper's side of 0 (for (iv): at least one "
        "violated interaction); not shown: the interval contains 0; reversed: it lies on the "
        "other side. (i) paired over-conservatism difference (points), (ii) paired violation "
        "difference (points), (iii) over-conservatism against the oracle (%).",
    ]
    return lines
