"""``summary.md``: the summary table, the notes below it, the paper's findings, the
skipped interactions and the definitions. The table's cells and the definitions are
those of the registered metrics (:mod:`bayesbrt_cli.metrics`)."""

from __future__ import annotations

import pandas as pd

from bayesbrt_cli.metrics import definitions, table_cells
from bayesbrt_cli.report.aggregate import ALL_SCENARIOS, findings_markdown, paper_findings
from bayesbrt_cli.stats import format_interval, format_number
from bayesbrt_cli.vocab import ORACLE_MONITOR, PROPOSED_MONITOR, REFERENCE_MONITOR, monitor_spec

__all__ = [
    "SAMPLE_SCENARIO_PREFIX",
    "SYNTHETIC_SAMPLE_NOTE",
    "is_synthetic_sample",
    "level_text",
    "summary_markdown",
]


SAMPLE_SCENARIO_PREFIX = "SAMPLE_"  # the embedded sample's scenarios (scripts/make_sample_data.py)
SYNTHETIC_SAMPLE_NOTE = (
    "The embedded sample is synthetic (generated drivers on generated maps, a few "
    "interactions): these verdicts show that the pipeline runs, and are no evidence for or "
    "against the paper."
)


def is_synthetic_sample(scenarios) -> bool:
    """Whether every scenario (besides the pooled row) is one of the embedded synthetic
    sample's."""
    names = {str(s) for s in scenarios} - {ALL_SCENARIOS}
    return bool(names) and all(n.startswith(SAMPLE_SCENARIO_PREFIX) for n in names)


def level_text(manifest: dict) -> str:
    """The replay's level as the report states it: its description, or the constant."""
    return manifest.get("level_description") or f"{float(manifest['level']):.4g} m"


def _ci(row, name: str) -> str:
    return format_interval(row[name], row[f"{name}_ci_lo"], row[f"{name}_ci_hi"])


def summary_markdown(
    summary: pd.DataFrame,
    skipped: pd.DataFrame,
    manifest: dict,
    bootstrap_samples: int,
    bootstrap_seed: int,
    confidence: float,
    band: float,
) -> str:
    """The Markdown report of a :func:`~bayesbrt_cli.report.aggregate.summarize` table:
    the table, skipped interactions by reason, the definitions (``band``: the override
    band, m)."""
    conf = f"{confidence * 100:g} %"
    cells = table_cells()
    lines = [
        "# bayesbrt report",
        "",
        f"Replay config hash `{manifest['config_hash']}`, BRT level {level_text(manifest)}, "
        f"{bootstrap_samples} bootstrap resamples of interactions "
        f"(seed {bootstrap_seed}); brackets: {conf} percentile intervals.",
        "",
        "| scenario | monitor | " + " | ".join(c.header for c in cells) + " |",
        "| --- | --- | " + " | ".join(c.align for c in cells) + " |",
    ]
    for _, row in summary.iterrows():
        lines.append(
            f"| {row['scenario']} | {row['monitor']} | "
            + " | ".join(c.cell(row) for c in cells)
            + " |"
        )
    lines += _below_oracle_lines(summary)
    lines += _sub_horizon_lines(summary)
    if (summary["monitor"] == PROPOSED_MONITOR).any() and (
        summary["monitor"] == REFERENCE_MONITOR
    ).any():
        label = monitor_spec(PROPOSED_MONITOR).label
        lines += [
            "",
            f"## The paper's four findings for the {label} monitor ({PROPOSED_MONITOR})",
            "",
        ]
        if is_synthetic_sample(summary["scenario"]):
            lines += [SYNTHETIC_SAMPLE_NOTE, ""]
        lines += findings_markdown(paper_findings(summary))
    lines += ["", "## Skipped interactions", ""]
    if skipped.empty:
        lines.append("None.")
    else:
        lines += ["| scenario | reason | interactions |", "| --- | --- | ---: |"]
        counts = skipped.groupby(["scenario", "reason"]).size().reset_index(name="n")
        for _, row in counts.sort_values(["scenario", "reason"]).iterrows():
            lines.append(f"| {row['scenario']} | {row['reason']} | {row['n']} |")
        lines.append(f"| {ALL_SCENARIOS} | (every reason) | {len(skipped)} |")
    lines += ["", "## Definitions", ""]
    lines += [f"- {text}" for text in definitions(band)]
    lines += [
        "- intervals: percentile bootstrap over interactions, the same resamples for every "
        "monitor of a scenario.",
        "",
    ]
    return "\n".join(lines)


def _below_oracle_lines(summary: pd.DataFrame) -> list[str]:
    """A note for every row whose mean over-conservatism lies below the oracle's 0."""
    below = summary[
        (summary["monitor"] != ORACLE_MONITOR) & (summary["mean_overconservatism_pct"] < 0)
    ]
    if below.empty:
        return []
    lines = [
        "",
        "Below the oracle (mean over-conservatism < 0, kept as it is): the monitor's BRT is "
        "smaller than the one-box oracle's, its boxes per sub-horizon being tighter than "
        "the driver's box over T:",
        "",
    ]
    for _, row in below.iterrows():
        lines.append(
            f"- {row['scenario']} / {row['monitor']}: {_ci(row, 'mean_overconservatism_pct')} "
            f"% (time-varying oracle: {format_number(row['tv_oracle_overconservatism_pct'])} %)"
        )
    return lines


def _sub_horizon_lines(summary: pd.DataFrame) -> list[str]:
    """The box-miss rates per sub-horizon where there is more than one sub-horizon."""
    per = summary["box_miss_by_sub_horizon_pct"]
    n_sub = max((len(v) for v in per if v is not None and len(v)), default=0)
    if n_sub < 2:
        return []

    def cells(values) -> str:
        if values is None or len(values) != n_sub:
            return " | ".join(["n/a"] * n_sub)
        return " | ".join(format_number(v) for v in values)

    head = " | ".join(f"k = {k}" for k in range(n_sub))
    lines = [
        "",
        "## Box miss per sub-horizon (k = 0 the nearest)",
        "",
        "Percent of replayed steps whose box on sub-horizon k (the rounded entry's, then the "
        "requested one's) did not contain the driver's controls inside it.",
        "",
        f"| scenario | monitor | entry: {head} | requested: {head} |",
        "| --- | --- |" + " ---: |" * (2 * n_sub),
    ]
    for _, row in summary.iterrows():
        lines.append(
            f"| {row['scenario']} | {row['monitor']} | {cells(row['box_miss_by_sub_horizon_pct'])} "
            f"| {cells(row['box_miss_requested_by_sub_horizon_pct'])} |"
        )
    return lines
