"""The browsable report's assembly (``OUT/html/``, :mod:`bayesbrt_cli.report.html`): the
replay's tables, its bank (the BRT slices) and its ingest folder (tracks, reference paths,
maps), each read once, turned into the index's overview and one page per interaction."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from bayesbrt_cli.config import Config
from bayesbrt_cli.errors import BankError, BayesbrtError, InputError
from bayesbrt_cli.formats.bank import load_bank
from bayesbrt_cli.formats.files import link_or_copy
from bayesbrt_cli.formats.ingest import (
    ingest_generation,
    load_interactions,
    map_files,
    read_interaction_data,
)
from bayesbrt_cli.formats.replay import STEPS_SCHEMA, read_table
from bayesbrt_cli.interaction.lanelet_map import load_lanelet_map
from bayesbrt_cli.report import html as html_report
from bayesbrt_cli.report.aggregate import findings_markdown, monitor_order, paper_findings
from bayesbrt_cli.report.html import HTML_FOLDER
from bayesbrt_cli.report.html_data import (
    HTML_STEP_COLUMNS,
    interaction_payload,
    interaction_rows,
    lanelet_outlines,
)
from bayesbrt_cli.report.markdown import SYNTHETIC_SAMPLE_NOTE, is_synthetic_sample, level_text
from bayesbrt_cli.report.selection import DEFAULT_BETAS, belief_axes, replayed_level
from bayesbrt_cli.stats import format_interval, format_number
from bayesbrt_cli.vocab import PROPOSED_MONITOR, REFERENCE_MONITOR

__all__ = ["write_html"]


def _ci(row, name: str) -> str:
    return format_interval(row[name], row[f"{name}_ci_lo"], row[f"{name}_ci_hi"])


def write_html(
    staged: Path,
    *,
    manifest: dict,
    results: pd.DataFrame,
    summary: pd.DataFrame,
    shards: list[Path],
    cfg: Config,
    labels: bytes | None,
    figures: list[Path],
    notes: list[str],
    progress: bool,
) -> Path:
    """The browsable report ``staged/html/`` (:mod:`bayesbrt_cli.report.html`): the
    replay's tables, its bank (the BRT slices) and its ingest folder (tracks, reference
    paths, maps), each read once; a page per replayed interaction, built shard by shard.
    Without the bank or the ingest folder the pages leave the slices or the tracks out
    (a note says so). Returns the path of ``index.html``."""
    config_hash = str(manifest["config_hash"])
    html_notes: list[str] = []
    bank = level = None
    try:
        bank = load_bank(manifest.get("bank", ""))
        level = replayed_level(bank, manifest)
    except BankError as err:
        bank = None
        html_notes.append(f"BRT slices left out: {err}")
    keys = set(
        zip(results["scenario"].astype(str), results["interaction_id"].astype(str), strict=True)
    )
    data, durations, maps = {}, {}, {}
    ingest_dir = manifest.get("interactions")
    try:
        if not ingest_dir:
            raise InputError("manifest.json", "interactions", "names no ingest folder")
        folder = ingest_generation(ingest_dir)
        rows, paths = load_interactions(folder, cfg)
        ids = list(zip(rows["scenario"], rows["interaction_id"], strict=True))
        rows = rows[[k in keys for k in ids]]
        ids = list(zip(rows["scenario"], rows["interaction_id"], strict=True))
        durations = dict(zip(ids, rows["duration_s"], strict=True))
        for item in read_interaction_data(folder, rows, paths):
            data[(item.scenario, item.interaction_id)] = item
        scenarios = {s for s, _ in keys}
        for scenario, osm in map_files(folder).items():
            if scenario in scenarios:
                try:
                    maps[scenario] = lanelet_outlines(load_lanelet_map(osm).lanelets)
                except BayesbrtError as err:
                    html_notes.append(f"map of {scenario} left out: {err}")
    except BayesbrtError as err:
        html_notes.append(f"tracks and maps left out (the replay's ingest folder): {err}")
    betas = tuple(getattr(getattr(cfg, "human", None), "betas", DEFAULT_BETAS))
    pages = {k: html_report.page_name(*k) for k in sorted(keys)}

    def each_page():
        axes = None
        for shard in shards:
            table = read_table(shard, STEPS_SCHEMA, config_hash, columns=HTML_STEP_COLUMNS)
            frame = table.to_pandas()
            by_monitor = results.groupby(["scenario", "interaction_id"], sort=False)
            for (scenario, interaction), rows in frame.groupby(
                ["scenario", "interaction_id"], sort=True
            ):
                key = (str(scenario), str(interaction))
                if key not in pages:
                    continue
                if axes is None:
                    beliefs = rows["belief"].dropna()
                    n = len(beliefs.iloc[0]) if len(beliefs) else 6
                    axes = belief_axes(labels, n, betas)
                item = data.get(key)
                payload = interaction_payload(
                    key[0],
                    key[1],
                    rows,
                    by_monitor.get_group(key),
                    item.frames if item is not None else None,
                    {"robot": item.robot_path_xy_m, "human": item.human_path_xy_m}
                    if item is not None
                    else {},
                    {"robot": item.robot_size_m, "human": item.human_size_m}
                    if item is not None
                    else {
                        "robot": (cfg.vehicle.length_m, cfg.vehicle.width_m),
                        "human": (cfg.vehicle.length_m, cfg.vehicle.width_m),
                    },
                    axes[0],
                    axes[1],
                    bank=bank,
                    level=level,
                    duration_s=durations.get(key),
                )
                yield html_report.InteractionPage(
                    name=pages[key],
                    title=html_report.interaction_title(*key),
                    payload=payload,
                    map_scenario=key[0] if key[0] in maps else None,
                )

    conf = f"{cfg.report.confidence * 100:g} %"
    head = ("scenario", "monitor", "interactions", "violated", "violation %")
    head += ("over-conservatism %", "paired vs full (pp)", "headroom recovered %")
    head += ("box miss %", "override %")
    summary_rows = tuple(
        (
            str(r["scenario"]),
            html_report.monitor_legend([r["monitor"]])[0]["label"],
            str(r["n_interactions"]),
            str(r["n_interactions_violated"]),
            _ci(r, "violation_pct"),
            _ci(r, "mean_overconservatism_pct"),
            _ci(r, "paired_overconservatism_vs_full_pct"),
            _ci(r, "headroom_recovered_pct"),
            _ci(r, "box_miss_pct"),
            format_number(r["override_pct"]),
        )
        for _, r in summary.iterrows()
    )
    findings, findings_note = None, ""
    if {PROPOSED_MONITOR, REFERENCE_MONITOR} <= set(summary["monitor"]):
        table = paper_findings(summary)
        names = list(dict.fromkeys(table["finding"]))
        cells = []
        for scenario, group in table.groupby("scenario", sort=False):
            got = {r.finding: f"{r.verdict}: {r.evidence}" for r in group.itertuples(index=False)}
            cells.append((str(scenario), *(got.get(n, "-") for n in names)))
        numbered = [f"({i}) {n}" for i, n in zip("i ii iii iv".split(), names, strict=False)]
        findings = (("scenario", *numbered), tuple(cells))
        findings_note = findings_markdown(table)[-1]
        if is_synthetic_sample(summary["scenario"]):
            findings_note = f"{SYNTHETIC_SAMPLE_NOTE} {findings_note}"
    overview = html_report.ReportOverview(
        title="bayesbrt report",
        lines=(
            f"Replay config hash {config_hash}, BRT level {level_text(manifest)}; "
            f"brackets: {conf} bootstrap intervals over interactions "
            f"({cfg.report.bootstrap_samples} resamples).",
            f"{len(pages)} interactions replayed, monitors: "
            + ", ".join(m["label"] for m in html_report.monitor_legend(_monitors(results))),
        ),
        summary=(head, summary_rows),
        findings=findings,
        findings_note=findings_note,
        monitors=tuple(_monitors(results)),
        interactions=tuple(interaction_rows(results, durations, pages)),
        figures=tuple(p for p in figures if p.suffix == ".png"),
        notes=tuple(notes + html_notes),
    )
    info = html_report.write_html_report(
        staged / HTML_FOLDER,
        overview,
        each_page(),
        maps,
        link_or_copy,
        n_pages=len(pages),
        progress=progress,
    )
    return info["index"]


def _monitors(results: pd.DataFrame) -> list[str]:
    return monitor_order(results["monitor"].unique())
